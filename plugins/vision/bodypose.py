"""Body pose estimators behind one interface: mediapipe Pose (default) or YOLOv8-pose, both giving COCO-18 joints.

mediapipe Pose finds one person per image. To cover everyone in view, when there are several faces it is run on a
region around each face (wide enough for the arms, reaching down the body) and the landmarks are mapped back; a
result whose nose is not on that face is discarded (the region caught a neighbour). With one face or none it runs on
the whole frame in tracking mode, which is faster on video. The tracking pass also runs on a frame after one with at
most one face whatever this frame holds, so a caller may start it before the faces are known (the pipeline runs it
beside the face detector) and mediapipe's tracker sees the same frames either way. YOLOv8-pose finds every person in
one pass.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .faces import DetectorError, FaceDetection, load_yolo
from .keypoints import J, clean, to_coco18

YOLO_POSE_HELP = (
    "set yolo_pose_weights ([perception] in the config, --yolo-pose-weights on the command line) to a "
    "YOLOv8-pose model (.pt), e.g. yolov8n-pose.pt from https://github.com/ultralytics/assets/releases, "
    "or use pose = 'mediapipe'"
)

# Region searched for the body of a face, in face widths (sideways) and face heights (up and down).
_HALF_WIDTH_FACES = 2.5
_UP_FACES = 0.75
_DOWN_FACES = 7.0


@dataclass(frozen=True, eq=False)
class BodyPose:
    """One person's joints, ``(18, 3)`` pixels ``x, y, confidence`` in COCO-18 order, missing joints zero."""

    joints: np.ndarray
    mouth: tuple[float, float] | None = None  # mouth centre in pixels, where the estimator gives mouth landmarks


class PoseEstimator(Protocol):
    name: str

    def estimate(self, image: np.ndarray, faces: list[FaceDetection]) -> list[BodyPose]: ...


@runtime_checkable
class TrackingPoseEstimator(Protocol):
    """A pose estimator with a whole-frame pass that may run before the faces are known (see MediapipePose)."""

    name: str

    def track_next(self) -> bool: ...

    def track(self, image: np.ndarray) -> list[BodyPose]: ...

    def estimate(self, image: np.ndarray, faces: list[FaceDetection],
                 tracked: list[BodyPose] | None = None) -> list[BodyPose]: ...


def body_region(box: tuple[float, float, float, float], width: int, height: int) -> tuple[int, int, int, int]:
    """The part of the frame where the body of the face ``box`` should be: ``x0, y0, x1, y1`` integer pixels."""
    x1, y1, x2, y2 = box
    fw, fh = x2 - x1, y2 - y1
    cx = (x1 + x2) / 2
    rx0 = int(max(0, cx - _HALF_WIDTH_FACES * fw))
    rx1 = int(min(width, cx + _HALF_WIDTH_FACES * fw))
    ry0 = int(max(0, y1 - _UP_FACES * fh))
    ry1 = int(min(height, y1 + _DOWN_FACES * fh))
    return rx0, ry0, rx1, ry1


def nose_on_face(pose: BodyPose, box: tuple[float, float, float, float], margin: float = 0.25) -> bool:
    """The pose's nose lies inside the face box grown by ``margin`` of its size on each side."""
    nose = pose.joints[J["nose"]]
    if nose[2] <= 0:
        return False
    x1, y1, x2, y2 = box
    mx, my = margin * (x2 - x1), margin * (y2 - y1)
    return bool(x1 - mx <= nose[0] <= x2 + mx and y1 - my <= nose[1] <= y2 + my)


def _pose_class(threads: int) -> Any:
    """mediapipe's ``Pose``, or with ``threads`` > 1 a subclass whose models run on that many XNNPACK threads.

    mediapipe 0.10.21 builds the Pose graph from a file and offers no option for the inference calculators' thread
    count, so the subclass sets it in the graph config that ``SolutionBase`` builds before starting the graph."""
    from mediapipe.calculators.tensor.inference_calculator_pb2 import InferenceCalculatorOptions
    from mediapipe.python.solutions import pose as mp_pose

    if threads <= 1:
        return mp_pose.Pose

    class ThreadedPose(mp_pose.Pose):  # type: ignore[misc, valid-type]
        def _initialize_graph_interface(self, *args: Any, **kwargs: Any) -> Any:
            config = super()._initialize_graph_interface(*args, **kwargs)
            nodes = [n for n in config.node if n.calculator == "InferenceCalculatorCpu"]
            if not nodes:
                raise DetectorError("pose estimator 'mediapipe': no inference node to set pose_threads on "
                                    "(is mediapipe 0.10.21 installed?)")
            for n in nodes:
                n.options.Extensions[InferenceCalculatorOptions.ext].delegate.xnnpack.num_threads = threads
            return config

    return ThreadedPose


class MediapipePose:
    """mediapipe 0.10.21 Pose with ``model_complexity=1``, the one model whose weights ship in the wheel
    (complexities 0 and 2 download theirs on first use). ``threads`` > 1 splits each model run over that many
    threads (XNNPACK): 2 nearly halve a frame's pose time on two idle cores, but their workers wait for each other
    at every layer, so on cores busy with other work a frame takes longer than with 1."""

    name = "mediapipe"

    def __init__(self, min_confidence: float = 0.5, min_visibility: float = 0.5, threads: int = 1) -> None:
        try:
            pose_class = _pose_class(threads)
        except ImportError as e:
            raise DetectorError(f"pose estimator 'mediapipe' needs mediapipe==0.10.21 ({e})") from None
        self._pose_class, self.min_confidence, self.min_visibility = pose_class, min_confidence, min_visibility
        self._video = self._make(static=False)
        self._still: Any = None
        self._last_faces = 0  # faces on the previous frame: decides whether the tracking pass runs (see track_next)

    def _make(self, static: bool) -> Any:
        return self._pose_class(
            static_image_mode=static, model_complexity=1, min_detection_confidence=self.min_confidence,
            min_tracking_confidence=self.min_confidence,
        )

    def _run(self, model: Any, image: np.ndarray, x0: int, y0: int, w: int, h: int) -> BodyPose | None:
        """Pose of the one person in ``image`` (a region at ``x0, y0`` of a ``w`` x ``h`` frame), in frame pixels."""
        result = model.process(np.ascontiguousarray(image))
        if result.pose_landmarks is None:
            return None
        rh, rw = image.shape[:2]
        pts = np.array([(x0 + p.x * rw, y0 + p.y * rh, p.visibility) for p in result.pose_landmarks.landmark])
        joints = clean(to_coco18(pts, "blazepose"), w, h, self.min_visibility)
        mouth = None
        ml, mr = pts[9], pts[10]  # BlazePose mouth_left, mouth_right
        if min(ml[2], mr[2]) >= self.min_visibility:
            mouth = (float(ml[0] + mr[0]) / 2, float(ml[1] + mr[1]) / 2)
        return BodyPose(joints, mouth)

    def track_next(self) -> bool:
        """Whether :meth:`track` runs on the next frame whatever faces it holds (it does after a frame with at most
        one face), so that a caller may run it before the faces are known and pass its result to :meth:`estimate`."""
        return self._last_faces <= 1

    def track(self, image: np.ndarray) -> list[BodyPose]:
        """The whole-frame pass in tracking mode: the person mediapipe's tracker follows, or none."""
        h, w = image.shape[:2]
        pose = self._run(self._video, image, 0, 0, w, h)
        return [pose] if pose is not None else []

    def estimate(self, image: np.ndarray, faces: list[FaceDetection],
                 tracked: list[BodyPose] | None = None) -> list[BodyPose]:
        """Poses of the people whose ``faces`` are given. ``tracked`` is :meth:`track` of this ``image`` when the
        caller ran it already because :meth:`track_next` said so; otherwise the pass runs here when due, so the
        tracker's state is the same whichever way it is called."""
        h, w = image.shape[:2]
        if tracked is None and (len(faces) <= 1 or self._last_faces <= 1):
            tracked = self.track(image)
        self._last_faces = len(faces)
        if len(faces) <= 1:
            return tracked or []
        if self._still is None:
            self._still = self._make(static=True)
        out = []
        for face in faces:
            rx0, ry0, rx1, ry1 = body_region(face.box, w, h)
            if rx1 - rx0 < 8 or ry1 - ry0 < 8:
                continue
            pose = self._run(self._still, image[ry0:ry1, rx0:rx1], rx0, ry0, w, h)
            if pose is not None and nose_on_face(pose, face.box):
                out.append(pose)
        return out

    def close(self) -> None:
        self._video.close()
        if self._still is not None:
            self._still.close()


class YoloPose:
    """YOLOv8-pose through ultralytics: every person in one pass, COCO-17 keypoints mapped to COCO-18."""

    name = "yolo"

    def __init__(self, weights: str | Path | Any, min_score: float = 0.5, min_visibility: float = 0.5,
                 imgsz: int = 640) -> None:
        self._model = load_yolo(weights, "pose estimator 'yolo'", YOLO_POSE_HELP)
        self.min_score, self.min_visibility, self.imgsz = min_score, min_visibility, imgsz

    def estimate(self, image: np.ndarray, faces: list[FaceDetection]) -> list[BodyPose]:
        h, w = image.shape[:2]
        bgr = np.ascontiguousarray(image[:, :, ::-1])
        r = self._model.predict(bgr, verbose=False, conf=self.min_score, imgsz=self.imgsz)[0]
        if getattr(r, "keypoints", None) is None:
            raise DetectorError("pose estimator 'yolo': the model gives no keypoints (is it a -pose model?)")
        data = r.keypoints.data.cpu().numpy()  # (n, 17, 3): x, y, confidence in pixels
        if data.ndim != 3 or data.shape[1:] != (17, 3):
            return []
        return [BodyPose(clean(to_coco18(p, "coco17"), w, h, self.min_visibility)) for p in data]


POSE_ESTIMATORS = ("mediapipe", "yolo", "off")


def make_pose_estimator(name: str, *, min_confidence: float = 0.5, min_visibility: float = 0.5,
                        yolo_weights: str | Any = "", threads: int = 1) -> PoseEstimator | None:
    if name == "mediapipe":
        return MediapipePose(min_confidence, min_visibility, threads)
    if name == "yolo":
        return YoloPose(yolo_weights, min_confidence, min_visibility)
    if name == "off":
        return None
    raise DetectorError(f"unknown pose estimator {name!r}: choose one of {', '.join(POSE_ESTIMATORS)}")
