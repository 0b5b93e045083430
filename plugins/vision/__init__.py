"""Seeing: face detection (mediapipe, Haar, YOLO), body pose in COCO-18, the paper's face crop, SORT tracking and
speaker selection. Entry point: :mod:`robot_runtime_plugins.vision.plugin`."""
