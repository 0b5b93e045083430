"""A training-free addressee estimator: where the speaker's head points.

Head yaw from the COCO-18 face joints (nose, eyes, ears) in the 54-vector pose. Model the head as a sphere seen
from the camera: a point at angle a around the vertical axis lands at x = R sin(a + yaw). The ears sit at +-90 deg,
so their midpoint is 0 and their half-distance R cos(yaw) while the nose is at R sin(yaw):
(nose - mid) / half = tan(yaw). The eyes sit at about +-30 deg, which gives tan(yaw) tan(15 deg) instead. With one
ear hidden the head is turned far (``TURNED_DEG``) towards the nose's side of the visible ear.

Left and right. The camera faces the speaker, so the image is mirrored with respect to the speaker's own sides:
the speaker's right ear appears on the image's left. LEFT and RIGHT are the robot's (REFERENCE.md 1), and the robot
looks out along the camera, so the robot's right is the image's right. A speaker who turns towards the image's
right (positive yaw here; the speaker's own left) faces whoever stands on the robot's right: RIGHT. A face that
looks into the camera is frontal wherever it is in the image, so yaw near 0 means the speaker faces the robot.
``mirrored=True`` is for cameras whose frames come flipped (selfie previews): it swaps the two sides.
"""

from __future__ import annotations

import math

import numpy as np

from .explain import place
from .online import OnlineResult

NOSE, R_EYE, L_EYE, R_EAR, L_EAR = 0, 14, 15, 16, 17
EYE_FACTOR = math.tan(math.radians(15))  # eyes at +-30 deg around the head
TURNED_DEG = 60.0


def head_yaw(pose: np.ndarray, min_confidence: float = 0.05) -> float | None:
    """Yaw in degrees, positive when the face turns towards the image's right; None without a nose and an ear or
    eye pair (or one ear) to compare it with. ``pose``: the (54,) vector, x and y in [-1, 1]."""
    j = np.asarray(pose, dtype=np.float64).reshape(18, 3)
    seen = j[:, 2] > min_confidence
    if not seen[NOSE]:
        return None
    nose = j[NOSE, 0]
    for a, b, factor in ((R_EAR, L_EAR, 1.0), (R_EYE, L_EYE, EYE_FACTOR)):
        if seen[a] and seen[b]:
            half = abs(j[b, 0] - j[a, 0]) / 2
            if half < 1e-6:
                continue
            mid = (j[a, 0] + j[b, 0]) / 2
            return math.degrees(math.atan((nose - mid) / half / factor))
    for ear in (R_EAR, L_EAR):
        if seen[ear] and not seen[R_EAR + L_EAR - ear]:
            return math.copysign(TURNED_DEG, nose - j[ear, 0])
    return None


def yaw_probs(yaw: float, threshold: float = 20.0, softness: float = 6.0, mirrored: bool = False) -> np.ndarray:
    """(ROBOT, LEFT, RIGHT) from a yaw: logistic steps at +-threshold. P(RIGHT) + P(LEFT) < 1 always, since the two
    steps' arguments sum to -2 threshold / softness < 0, so P(ROBOT) stays positive."""
    if mirrored:
        yaw = -yaw
    right = 1.0 / (1.0 + math.exp(-(yaw - threshold) / softness))
    left = 1.0 / (1.0 + math.exp(-(-yaw - threshold) / softness))
    return np.array([1.0 - left - right, left, right])


class GeometricEstimator:
    """Same interface as :class:`online.OnlineEstimator`; the estimate uses the median yaw of frames 1..n."""

    name = "geometric"

    def __init__(self, threshold: float = 20.0, softness: float = 6.0, mirrored: bool = False) -> None:
        self.threshold, self.softness, self.mirrored = threshold, softness, mirrored
        self.reset()

    def reset(self) -> None:
        self._yaws: list[float | None] = []
        self._crops: list[np.ndarray | None] = []

    @property
    def n_frames(self) -> int:
        return len(self._yaws)

    def add_frame(self, crop: np.ndarray | None, pose: np.ndarray) -> None:
        self._yaws.append(head_yaw(pose))
        self._crops.append(crop)

    def estimate(self, n: int | None = None) -> OnlineResult:
        n = self.n_frames if n is None else n
        if not 1 <= n <= self.n_frames:
            raise ValueError(f"cannot estimate over {n} frames: {self.n_frames} seen")
        yaws = [y for y in self._yaws[:n] if y is not None]
        crop = next((c for c in reversed(self._crops[:n]) if c is not None), None)
        if not yaws:
            probs = np.full(3, 1.0 / 3)
            text = "I could not see where the speaker's head points (no nose with ears or eyes in the pose)."
        else:
            yaw = float(np.median(yaws))
            probs = yaw_probs(yaw, self.threshold, self.softness, self.mirrored)
            text = self.describe(yaw, probs)
        return OnlineResult(probs=probs, n_frames=n, modality_weights=None, frame_weights=None, saliency=None,
                            saliency_frame=None, crop=crop, sentence=text)

    def describe(self, yaw: float, probs: np.ndarray) -> str:
        from robot_runtime.topics import CLASSES

        i = int(np.argmax(probs))
        side = yaw if not self.mirrored else -yaw  # positive: towards the robot's right
        turn = f"{abs(side):.0f}° to the robot's {'right' if side > 0 else 'left'}"
        head = f"The speaker faces the robot (head turned {turn})" if CLASSES[i] == "ROBOT" else f"The speaker's head is turned {turn}"
        return f"{head}, so the addressee is {place(CLASSES[i])} ({round(100 * probs[i])} %)."
