"""The ``perception`` module: camera frames in, faces, poses, crops and tracks out, at the estimator's frame rate.

Each frame is processed on a worker thread. ``camera.frame`` is a ``latest`` topic, so frames that arrive while one
is being processed are dropped rather than queued, and frames closer together than ``1 / rate_hz`` are skipped, so
the output keeps to the addressee estimator's 12.5 Hz whatever the camera's rate.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from robot_runtime.config import setting
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import FRAME, PERCEPTION, Frame

from .bodypose import POSE_ESTIMATORS, make_pose_estimator
from .faces import DETECTORS, FACE_RANGES, DetectorError, make_detector
from .messages import MOUTH, MouthOpening
from .pipeline import Perceiver, to_message
from .sort import Sort


@dataclass(frozen=True)
class PerceptionConfig:
    detector: str = setting("mediapipe", choices=DETECTORS, help="face detector: mediapipe (BlazeFace), haar, yolo")
    face_range: str = setting(
        "short", choices=FACE_RANGES, help="mediapipe BlazeFace model: short (within ~2 m, fastest) or full range")
    pose: str = setting("mediapipe", choices=POSE_ESTIMATORS, help="body pose: mediapipe, yolo (YOLOv8-pose), off")
    pose_threads: int = setting(
        0, min=0, max=16, help="threads per mediapipe Pose run (XNNPACK): 2 nearly halve its time on idle cores "
        "but make it several times slower when the cores are busy with other work; 0: 2 with 4 or more cores, else 1")
    rate_hz: float = setting(12.5, min=0.1, max=120.0, help="frames processed per second at most (paper: 12.5)")
    min_face_score: float = setting(0.5, min=0.0, max=1.0, help="drop faces scored below this")
    min_joint_confidence: float = setting(
        0.5, min=0.0, max=1.0, help="joints below this confidence count as missing (confidence 0)")
    yolo_face_weights: str = setting("", help="YOLOv8 face weights (.pt), for detector = 'yolo'")
    yolo_pose_weights: str = setting("", help="YOLOv8-pose weights (.pt), for pose = 'yolo'")
    max_age: int = setting(1, min=0, help="SORT: frames a track survives without a detection")
    min_hits: int = setting(3, min=0, help="SORT: consecutive matches before a track is reported")
    iou_threshold: float = setting(0.3, min=0.0, max=1.0, help="SORT: least IoU for a detection to match a track")


def pose_threads(setting_value: int) -> int:
    """The configured thread count, or for 0 the default: 2 where a core is likely free for the second (4 or more
    cores), else 1 (on 2 cores the rest of the pipeline keeps the other one busy, and a split run then waits)."""
    if setting_value:
        return setting_value
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 2 if cores >= 4 else 1


def build_perceiver(c: PerceptionConfig, concurrent: bool = True) -> Perceiver:
    """Detector, pose estimator and tracker as configured. Raises :class:`DetectorError` with a fix-it message.
    ``concurrent=False`` runs the two models one after the other (same results; for comparisons)."""
    detector = make_detector(c.detector, min_score=c.min_face_score, yolo_weights=c.yolo_face_weights,
                             face_range=c.face_range)
    pose = make_pose_estimator(c.pose, min_confidence=0.5, min_visibility=c.min_joint_confidence,
                               yolo_weights=c.yolo_pose_weights, threads=pose_threads(c.pose_threads))
    return Perceiver(detector, pose, Sort(c.max_age, c.min_hits, c.iou_threshold), concurrent)


class PerceptionModule(Module):
    name = "perception"
    Config = PerceptionConfig
    publishes = (PERCEPTION, MOUTH)
    subscribes = (FRAME,)

    async def start(self) -> None:
        c: PerceptionConfig = self.config
        try:
            self.perceiver = await self.ctx.run_blocking(build_perceiver, c)
        except DetectorError as e:
            raise ModuleError(f"[perception] {e}") from None
        self._period = 1.0 / c.rate_hz
        self._due = float("-inf")
        self.processed = 0
        self.ctx.subscribe(FRAME, self.on_frame)
        self.ctx.log.info("perception_ready", detector=c.detector, pose=c.pose, rate_hz=c.rate_hz)

    async def on_frame(self, frame: Frame) -> None:
        # Take a frame once the next slot is near (a quarter period early is fine), so a 30 fps camera still gives
        # about rate_hz; after a stall the grid restarts from the current frame.
        if frame.frame_time < self._due - 0.25 * self._period:
            return
        self._due = max(self._due, frame.frame_time) + self._period
        view = await self.ctx.run_blocking(self.perceiver.process, frame.image)
        self.processed += 1
        await self.ctx.publish(PERCEPTION, to_message(view, frame.index, frame.frame_time))
        openings = tuple((p.track_id, p.mouth_open) for p in view.people if p.mouth_open is not None)
        await self.ctx.publish(MOUTH, MouthOpening(frame.index, frame.frame_time, openings))

    async def stop(self) -> None:
        perceiver = getattr(self, "perceiver", None)
        if perceiver is not None:
            perceiver.close()
