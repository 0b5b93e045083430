"""Body keypoints in the paper's layout: OpenPose COCO-18, flattened joint by joint to 54 numbers.

Pose estimators give their own layouts (mediapipe's 33 BlazePose landmarks, YOLOv8-pose's 17 COCO keypoints);
both are mapped here, with the neck (absent from both) the midpoint of the shoulders and confidence the lower of the
two. x and y are scaled to [-1, 1] over the image width and height. A joint that is missing (below the confidence
threshold, or outside the image) is all zeros, so its confidence is 0.
"""

from __future__ import annotations

import numpy as np

COCO18 = (
    "nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "r_hip", "r_knee",
    "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear",
)
J = {name: i for i, name in enumerate(COCO18)}
NECK = J["neck"]

# Source index of every COCO-18 joint except the neck (None); the subject's own left/right, as in both sources.
_FROM_BLAZEPOSE = (0, None, 12, 14, 16, 11, 13, 15, 24, 26, 28, 23, 25, 27, 5, 2, 8, 7)
_FROM_COCO17 = (0, None, 6, 8, 10, 5, 7, 9, 12, 14, 16, 11, 13, 15, 2, 1, 4, 3)
_SHOULDERS = {"blazepose": (12, 11), "coco17": (6, 5)}


def to_coco18(points: np.ndarray, layout: str) -> np.ndarray:
    """``(n, 3)`` pixel keypoints ``x, y, confidence`` in ``layout`` ('blazepose' or 'coco17') -> ``(18, 3)`` pixels."""
    table = {"blazepose": _FROM_BLAZEPOSE, "coco17": _FROM_COCO17}[layout]
    out = np.zeros((18, 3))
    for j, src in enumerate(table):
        if src is not None:
            out[j] = points[src]
    r, l = (points[i] for i in _SHOULDERS[layout])
    out[NECK] = ((r[0] + l[0]) / 2, (r[1] + l[1]) / 2, min(r[2], l[2]))
    return out


def clean(joints: np.ndarray, width: int, height: int, min_confidence: float) -> np.ndarray:
    """Zero the joints below ``min_confidence`` or outside the image (``(18, 3)`` pixels, copied)."""
    out = np.array(joints, dtype=float)
    x, y, c = out[:, 0], out[:, 1], out[:, 2]
    missing = (c < min_confidence) | (x < 0) | (x > width - 1) | (y < 0) | (y > height - 1) | ~np.isfinite(out).all(1)
    out[missing] = 0.0
    return out


def to_vector(joints: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(18, 3)`` pixel joints (missing ones zero) -> the 54-vector, x and y in [-1, 1], missing joints all zero."""
    v = np.zeros((18, 3), dtype=np.float32)
    present = joints[:, 2] > 0
    v[present, 0] = 2.0 * joints[present, 0] / max(width - 1, 1) - 1.0
    v[present, 1] = 2.0 * joints[present, 1] / max(height - 1, 1) - 1.0
    v[present, 2] = joints[present, 2]
    return v.reshape(54)


def from_vector(vec: np.ndarray, width: int, height: int) -> np.ndarray:
    """The 54-vector back to ``(18, 3)`` pixel joints (missing joints stay zero)."""
    j = np.asarray(vec, dtype=float).reshape(18, 3).copy()
    present = j[:, 2] > 0
    j[present, 0] = (j[present, 0] + 1.0) / 2.0 * max(width - 1, 1)
    j[present, 1] = (j[present, 1] + 1.0) / 2.0 * max(height - 1, 1)
    return j
