"""``robot-runtime perceive PATH`` and ``robot-runtime track-mot DET.txt``.

Both print to stdout and raise :class:`VisionInputError` (a ``UserError``: one line, exit code 2) on bad input, or
the file source's ``MediaError`` (a ``UserError`` too) for a video that breaks off after its first frames.
:func:`main` runs either in-process with its own error handling, for tests and scripts.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

import numpy as np

from robot_runtime.errors import UserError
from robot_runtime.hardware.media import MediaError, open_video

from .bodypose import POSE_ESTIMATORS
from .faces import DETECTORS, FACE_RANGES, DetectorError
from .mot import MotFormatError, format_mot, read_mot, track_sequence
from .sort import Sort


class VisionInputError(UserError):
    """An input file or option the vision commands cannot use."""


def _add_tracker_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-age", type=int, default=1, help="frames a track survives unmatched (default 1)")
    p.add_argument("--min-hits", type=int, default=3, help="matches in a row before a track is shown (default 3)")
    p.add_argument("--iou-threshold", type=float, default=0.3, help="least IoU to match (default 0.3)")


def _tracker(a: argparse.Namespace) -> Sort:
    try:
        return Sort(a.max_age, a.min_hits, a.iou_threshold)
    except ValueError as e:
        raise VisionInputError(str(e)) from None


# -- track-mot -------------------------------------------------------------------------------------------------------
def add_track_mot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("detections", help="MOT-format detections: frame,-1,x,y,w,h,score,... per line")
    _add_tracker_args(p)


def run_track_mot(a: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    tracker = _tracker(a)
    try:
        dets = read_mot(a.detections)
    except MotFormatError as e:
        raise VisionInputError(str(e)) from None
    for line in format_mot(track_sequence(dets, tracker)):
        out.write(line + "\n")
    return 0


# -- perceive --------------------------------------------------------------------------------------------------------
def add_perceive_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", help="an image (PNG, JPEG, ...) or a video file")
    p.add_argument("--detector", default="mediapipe", choices=DETECTORS, help="face detector (default mediapipe)")
    p.add_argument("--face-range", default="short", choices=FACE_RANGES,
                   help="BlazeFace model for --detector mediapipe: short (default, within ~2 m) or full")
    p.add_argument("--pose", default="mediapipe", choices=POSE_ESTIMATORS, help="pose estimator (default mediapipe)")
    p.add_argument("--yolo-face-weights", default="", help="YOLOv8 face weights, for --detector yolo")
    p.add_argument("--yolo-pose-weights", default="", help="YOLOv8-pose weights, for --pose yolo")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: all)")
    p.add_argument("--every", type=int, default=1, help="process every n-th video frame (default 1)")
    _add_tracker_args(p)


def read_frames(path: str, every: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """``(index, RGB image)`` of an image file (one frame) or of every ``every``-th frame of a video.

    Videos are read as the file source reads them, so a cut or corrupt file fails the same way (a ``MediaError``
    naming the file, once the frames that can be decoded have been given)."""
    import cv2

    p = Path(path)
    if p.is_dir():
        raise VisionInputError(f"{p}: is a directory, not an image or a video")
    if not p.is_file():
        raise VisionInputError(f"{p}: no such file")
    image = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if image is not None:
        yield 0, cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        return
    try:
        video = open_video(p)
    except MediaError as e:
        raise VisionInputError(f"{p}: not an image, and {str(e).removeprefix(f'{p}: ')}") from None
    for index, (_, rgb) in enumerate(video):
        if index % every == 0:
            yield index, rgb


def run_perceive(a: argparse.Namespace, out: TextIO | None = None) -> int:
    from .perception import PerceptionConfig, build_perceiver
    from .pipeline import to_json

    out = out or sys.stdout
    if a.every < 1 or a.max_frames < 0:
        raise VisionInputError("--every must be >= 1 and --max-frames >= 0")
    _tracker(a)  # check the tracker options before loading any model
    frames = read_frames(a.path, a.every)
    first = next(frames)  # reading fails before model loading does
    config = PerceptionConfig(
        detector=a.detector, face_range=a.face_range, pose=a.pose, yolo_face_weights=a.yolo_face_weights,
        yolo_pose_weights=a.yolo_pose_weights, max_age=a.max_age, min_hits=a.min_hits,
        iou_threshold=a.iou_threshold,
    )
    try:
        perceiver = build_perceiver(config)
    except DetectorError as e:
        raise VisionInputError(str(e)) from None
    try:
        n = 0
        for index, image in _chain(first, frames):
            out.write(json.dumps(to_json(perceiver.process(image), index)) + "\n")
            out.flush()
            n += 1
            if a.max_frames and n >= a.max_frames:
                break
    finally:
        perceiver.close()
    return 0


def _chain(first: tuple[int, np.ndarray], rest: Iterator[tuple[int, np.ndarray]]) -> Iterator[tuple[int, np.ndarray]]:
    yield first
    yield from rest


# -- wiring ----------------------------------------------------------------------------------------------------------
COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[..., int]]] = {
    "perceive": ("faces, poses and tracks of an image or video, one JSON line per frame", add_perceive_args,
                 run_perceive),
    "track-mot": ("SORT on MOT-format detections, MOT-format tracks to stdout", add_track_mot_args, run_track_mot),
}


def main(argv: list[str], out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run ``perceive`` or ``track-mot`` in-process: ``main(["track-mot", "det.txt"])``. Returns the exit code."""
    err = err or sys.stderr
    name, rest = (argv[0], argv[1:]) if argv else ("", [])
    if name not in COMMANDS:
        err.write(f"robot-runtime: error: unknown command {name!r}: expected one of {', '.join(COMMANDS)}\n")
        return 2
    help_text, add, run = COMMANDS[name]
    parser = argparse.ArgumentParser(prog=f"robot-runtime {name}", description=help_text)
    add(parser)
    try:
        a = parser.parse_args(rest)
    except SystemExit as e:  # argparse has printed its one-line usage error
        return int(e.code or 0)
    try:
        return run(a, out)
    except (UserError, OSError) as e:
        err.write(f"robot-runtime: error: {e}\n")
        return 2
