"""One frame in, everything seen out: face detection, body pose, face crops and SORT tracks, joined per person.

This is plain synchronous code (the ``perception`` module runs it on a worker thread, the CLI and the benchmark call
it directly). Faces are what is tracked, as in the paper (YOLO faces + SORT); each track's person gets the pose whose
nose lies on its face, and the face crop cut by the paper's rule from that pose (or, without one, around the face
box). A person's ``box`` is the face *detection* the track was matched to, not the filter's smoothed box, so the
crop and the box always describe the same pixels.

The face detector and the pose estimator's whole-frame tracking pass do not depend on each other, so when the pose
estimator can start that pass before the faces are known (mediapipe Pose after a frame with at most one face), it
runs on a worker thread while the detector runs on the caller's: mediapipe releases the GIL, and on two cores a
frame then takes about as long as the pose model alone. Both are joined before anything else happens, so the result
is the same as running them one after the other (``concurrent=False``).
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from robot_runtime import topics

from .bodypose import BodyPose, PoseEstimator, TrackingPoseEstimator, nose_on_face
from .crop import Square, crop, square_from_box, square_from_pose
from .faces import FaceDetection, FaceDetector
from .keypoints import J, to_vector
from .sort import Sort


@dataclass(frozen=True, eq=False)
class PersonView:
    """One tracked person in one frame."""

    track_id: int
    face: FaceDetection
    track_box: tuple[float, float, float, float]  # the Kalman filter's box
    pose: BodyPose | None
    square: Square  # where the crop was cut
    crop: np.ndarray  # (50, 50, 3) uint8
    mouth_open: float | None  # mouth-to-nose distance over eye distance; None without landmarks


@dataclass(frozen=True, eq=False)
class FrameView:
    width: int
    height: int
    faces: list[FaceDetection]
    poses: list[BodyPose]
    people: list[PersonView] = field(default_factory=list)

    def pose_vectors(self) -> list[np.ndarray]:
        return [to_vector(p.joints, self.width, self.height) for p in self.poses]


def match_poses(faces: list[FaceDetection], poses: list[BodyPose]) -> dict[int, int]:
    """``{face_index: pose_index}``: each face gets at most one pose whose nose is on it, nearest nose first."""
    if not faces or not poses:
        return {}
    big = 1e6
    cost = np.full((len(faces), len(poses)), big)
    for i, f in enumerate(faces):
        cx, cy = (f.box[0] + f.box[2]) / 2, (f.box[1] + f.box[3]) / 2
        size = max(f.box[2] - f.box[0], f.box[3] - f.box[1], 1.0)
        for k, p in enumerate(poses):
            if nose_on_face(p, f.box):
                nose = p.joints[J["nose"]]
                cost[i, k] = np.hypot(nose[0] - cx, nose[1] - cy) / size
    rows, cols = linear_sum_assignment(cost)
    return {int(r): int(c) for r, c in zip(rows, cols) if cost[r, c] < big}


def mouth_opening(face: FaceDetection, pose: BodyPose | None) -> float | None:
    """How far the mouth is below the nose, in eye distances: rises when the jaw opens. From the face detector's
    landmarks when it gives them, else from the pose's mouth and eyes."""
    m = face.landmarks
    if m and all(k in m for k in ("right_eye", "left_eye", "nose", "mouth")):
        eye, nose, mouth = np.subtract(m["left_eye"], m["right_eye"]), m["nose"], m["mouth"]
    elif pose is not None and pose.mouth is not None and min(pose.joints[[J["r_eye"], J["l_eye"], J["nose"]], 2]) > 0:
        eye = pose.joints[J["l_eye"], :2] - pose.joints[J["r_eye"], :2]
        nose, mouth = pose.joints[J["nose"], :2], pose.mouth
    else:
        return None
    d_eye = float(np.hypot(*eye))
    if d_eye < 1.0:
        return None
    return float(np.hypot(mouth[0] - nose[0], mouth[1] - nose[1])) / d_eye


class Perceiver:
    """Detector + pose estimator + tracker, stepped one frame at a time.

    A lock serialises :meth:`process` and :meth:`close`: a module being stopped may still have a frame in flight on
    a worker thread, and the models must not be released under it. With ``concurrent`` (the default) a pose
    estimator that offers ``track_next``/``track`` runs its tracking pass on a thread of its own beside the detector.
    """

    def __init__(self, detector: FaceDetector, pose: PoseEstimator | None, tracker: Sort,
                 concurrent: bool = True) -> None:
        self.detector, self.pose, self.tracker = detector, pose, tracker
        self._lock = threading.Lock()
        self._closed = False
        self._tracking = pose if concurrent and isinstance(pose, TrackingPoseEstimator) else None
        self._ahead = ThreadPoolExecutor(1, thread_name_prefix="pose-track") if self._tracking else None

    def process(self, image: np.ndarray) -> FrameView:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image.dtype} {image.shape}")
        with self._lock:
            if self._closed:
                raise RuntimeError("this Perceiver is closed")
            return self._process(image)

    def _process(self, image: np.ndarray) -> FrameView:
        h, w = image.shape[:2]
        image = image.view()
        image.flags.writeable = False  # mediapipe then reads the caller's pixels instead of copying them per model
        tracking: Future[list[BodyPose]] | None = None
        if self._tracking is not None and self._ahead is not None and self._tracking.track_next():
            tracking = self._ahead.submit(self._tracking.track, image)
        try:
            faces = self.detector.detect(image)
        except BaseException:
            if tracking is not None:
                wait([tracking])  # the pose model is not left running on a frame nobody waits for
            raise
        if self._tracking is not None and tracking is not None:
            poses = self._tracking.estimate(image, faces, tracking.result())
        else:
            poses = self.pose.estimate(image, faces) if self.pose is not None else []
        pose_of = match_poses(faces, poses)
        dets = np.array([[*f.box, f.score] for f in faces]).reshape(-1, 5)
        people = []
        for t in self.tracker.update(dets):
            face = faces[t.det_index]
            pose = poses[pose_of[t.det_index]] if t.det_index in pose_of else None
            sq = square_from_pose(pose.joints, w, h) if pose is not None else None
            if sq is None:
                sq = square_from_box(face.box, w, h)
            people.append(PersonView(t.track_id, face, t.box, pose, sq, crop(image, sq), mouth_opening(face, pose)))
        return FrameView(w, h, faces, poses, people)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._ahead is not None:
                self._ahead.shutdown()
            for part in (self.detector, self.pose):
                close = getattr(part, "close", None)
                if close is not None:
                    close()


def to_box(face: FaceDetection) -> topics.Box:
    return topics.Box(*face.box, score=face.score)


def to_message(view: FrameView, frame_index: int, frame_time: float) -> topics.Perception:
    """The bus message for one frame."""
    vectors = view.pose_vectors()
    index = {id(p): i for i, p in enumerate(view.poses)}
    people = tuple(
        topics.Person(
            track_id=p.track_id,
            box=to_box(p.face),
            pose=vectors[index[id(p.pose)]] if p.pose is not None else None,
            crop=p.crop,
        )
        for p in view.people
    )
    return topics.Perception(
        frame_index=frame_index, frame_time=frame_time, image_size=(view.width, view.height),
        faces=tuple(to_box(f) for f in view.faces), poses=tuple(vectors), people=people,
    )


def to_json(view: FrameView, frame_index: int) -> dict[str, object]:
    """One line of ``robot-runtime perceive``: faces with scores, 54-vectors, and tracks with their pose index."""
    index = {id(p): i for i, p in enumerate(view.poses)}
    r2 = lambda v: round(float(v), 2)  # noqa: E731
    return {
        "frame": frame_index,
        "size": [view.width, view.height],
        "faces": [{"box": [r2(v) for v in f.box], "score": round(f.score, 4)} for f in view.faces],
        "poses": [[round(float(v), 4) for v in vec] for vec in view.pose_vectors()],
        "tracks": [
            {
                "id": p.track_id,
                "box": [r2(v) for v in p.face.box],
                "pose": index[id(p.pose)] if p.pose is not None else None,
                "crop": [p.square.x, p.square.y, p.square.side],
            }
            for p in view.people
        ],
    }
