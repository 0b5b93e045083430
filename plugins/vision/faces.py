"""Face detectors behind one interface, chosen by name in the config: ``mediapipe``, ``haar`` or ``yolo``.

Each takes an RGB uint8 image and returns :class:`FaceDetection` objects in pixels. Heavy imports happen when a
detector is built, so the plugin loads without them and a missing package is a clear :class:`DetectorError`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

YOLO_FACE_HELP = (
    "set yolo_face_weights ([perception] in the config, --yolo-face-weights on the command line) to a "
    "YOLOv8 face model (.pt), e.g. yolov8n-face.pt from https://github.com/akanametov/yolov8-face/releases "
    "(ultralytics ships no face weights), or use detector = 'mediapipe'"
)


class DetectorError(Exception):
    """A detector that cannot be built (missing package or weights); the message says how to fix it."""


@dataclass(frozen=True, eq=False)
class FaceDetection:
    """One face: corner box in pixels, a score in [0, 1], and landmarks where the detector gives them."""

    box: tuple[float, float, float, float]
    score: float
    # Pixel (x, y) of named landmarks: right_eye, left_eye, nose, mouth (the subject's own left and right).
    landmarks: dict[str, tuple[float, float]] | None = None


class FaceDetector(Protocol):
    name: str

    def detect(self, image: np.ndarray) -> list[FaceDetection]: ...


def _clip_box(x1: float, y1: float, x2: float, y2: float, w: int, h: int) -> tuple[float, float, float, float]:
    return max(0.0, x1), max(0.0, y1), min(float(w), x2), min(float(h), y2)


FACE_RANGES = ("short", "full")


class MediapipeFaces:
    """BlazeFace from mediapipe 0.10.21, whose weights ship in the wheel: the ``short`` range model (faces within
    about 2 m, the fastest) or the ``full`` range one (smaller, farther faces; also in the wheel)."""

    name = "mediapipe"
    _LANDMARKS = ("right_eye", "left_eye", "nose", "mouth")  # the first four of BlazeFace's six keypoints

    def __init__(self, min_score: float = 0.5, face_range: str = "short") -> None:
        if face_range not in FACE_RANGES:
            raise DetectorError(f"unknown BlazeFace range {face_range!r}: choose short or full")
        try:
            from mediapipe.python.solutions import face_detection
        except ImportError as e:
            raise DetectorError(f"face detector 'mediapipe' needs mediapipe==0.10.21 ({e})") from None
        self._fd = face_detection.FaceDetection(
            model_selection=FACE_RANGES.index(face_range), min_detection_confidence=min_score)

    def detect(self, image: np.ndarray) -> list[FaceDetection]:
        h, w = image.shape[:2]
        result = self._fd.process(np.ascontiguousarray(image))
        out: list[FaceDetection] = []
        for d in result.detections or ():
            rb = d.location_data.relative_bounding_box
            box = _clip_box(rb.xmin * w, rb.ymin * h, (rb.xmin + rb.width) * w, (rb.ymin + rb.height) * h, w, h)
            if box[2] <= box[0] or box[3] <= box[1]:
                continue
            kps = d.location_data.relative_keypoints
            marks = {n: (kps[i].x * w, kps[i].y * h) for i, n in enumerate(self._LANDMARKS) if i < len(kps)}
            out.append(FaceDetection(box, float(d.score[0]), marks or None))
        return out

    def close(self) -> None:
        self._fd.close()


class HaarFaces:
    """OpenCV's frontal-face Haar cascade (bundled with opencv-python 4.x): no extra dependency, no landmarks.

    A cascade gives no probability; the score is its last-stage weight through a logistic, so stronger
    detections score higher but the number is not calibrated.
    """

    name = "haar"

    def __init__(self, min_score: float = 0.5, min_size: int = 30) -> None:
        import cv2

        path = Path(cv2.data.haarcascades) / "haarcascade_frontalface_default.xml"
        self._cascade = cv2.CascadeClassifier(str(path))
        if self._cascade.empty():
            raise DetectorError(f"face detector 'haar': no cascade at {path} (opencv-python 5.x ships none; use 4.x)")
        self._cv2, self.min_score, self.min_size = cv2, min_score, min_size

    def detect(self, image: np.ndarray) -> list[FaceDetection]:
        cv2 = self._cv2
        gray = cv2.equalizeHist(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
        rects, _, weights = self._cascade.detectMultiScale3(
            gray, scaleFactor=1.1, minNeighbors=5, minSize=(self.min_size, self.min_size), outputRejectLevels=True
        )
        out = []
        for (x, y, w, h), wt in zip(rects, np.ravel(weights)):
            score = 1.0 / (1.0 + math.exp(-float(wt)))
            if score >= self.min_score:
                out.append(FaceDetection((float(x), float(y), float(x + w), float(y + h)), score))
        return out


def offline_ultralytics() -> None:
    """Keep ultralytics from reaching the network (hub checks, font and asset downloads)."""
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_VERBOSE", "False")


def load_yolo(weights: str | Path | Any, what: str, help_text: str) -> Any:
    """An ultralytics ``YOLO`` from a weights path (or an already built model object, as tests pass)."""
    if not isinstance(weights, str | Path):
        return weights
    if not str(weights):
        raise DetectorError(f"{what} needs weights: {help_text}")
    path = Path(weights).expanduser()
    if not path.is_file():
        raise DetectorError(f"{what}: no weights file at {path}: {help_text}")
    offline_ultralytics()
    try:
        from ultralytics import YOLO
    except ImportError:
        raise DetectorError(f"{what} needs ultralytics: pip install 'robot-runtime[yolo]'") from None
    try:
        return YOLO(str(path))
    except Exception as e:  # a corrupt or foreign file: say which
        raise DetectorError(f"{what}: cannot load {path} ({e.__class__.__name__}: {e})") from None


class YoloFaces:
    """A YOLOv8 face model through ultralytics (the paper's detector). Uses 5-point landmarks when the model has
    them (yolov8-face: eyes, nose, mouth corners)."""

    name = "yolo"

    def __init__(self, weights: str | Path | Any, min_score: float = 0.5, imgsz: int = 640) -> None:
        self._model = load_yolo(weights, "face detector 'yolo'", YOLO_FACE_HELP)
        self.min_score, self.imgsz = min_score, imgsz

    def detect(self, image: np.ndarray) -> list[FaceDetection]:
        h, w = image.shape[:2]
        bgr = np.ascontiguousarray(image[:, :, ::-1])  # ultralytics takes numpy images as OpenCV BGR
        r = self._model.predict(bgr, verbose=False, conf=self.min_score, imgsz=self.imgsz)[0]
        boxes = r.boxes.xyxy.cpu().numpy() if r.boxes is not None else np.empty((0, 4))
        scores = r.boxes.conf.cpu().numpy() if r.boxes is not None else np.empty(0)
        kps = r.keypoints.xy.cpu().numpy() if getattr(r, "keypoints", None) is not None else None
        out = []
        for i, (b, s) in enumerate(zip(boxes, scores)):
            box = _clip_box(*map(float, b), w, h)
            if box[2] <= box[0] or box[3] <= box[1]:
                continue
            marks = None
            if kps is not None and kps.shape[1] >= 5:  # right eye, left eye, nose, right and left mouth corner
                p = kps[i]
                mouth = ((p[3][0] + p[4][0]) / 2, (p[3][1] + p[4][1]) / 2)
                marks = {"right_eye": tuple(p[0]), "left_eye": tuple(p[1]), "nose": tuple(p[2]), "mouth": mouth}
            out.append(FaceDetection(box, float(s), marks))
        return out


DETECTORS = ("mediapipe", "haar", "yolo")


def make_detector(name: str, *, min_score: float = 0.5, yolo_weights: str | Any = "",
                  face_range: str = "short") -> FaceDetector:
    if name == "mediapipe":
        return MediapipeFaces(min_score, face_range)
    if name == "haar":
        return HaarFaces(min_score)
    if name == "yolo":
        return YoloFaces(yolo_weights, min_score)
    raise DetectorError(f"unknown face detector {name!r}: choose one of {', '.join(DETECTORS)}")
