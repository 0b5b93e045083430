"""The paper's face crop: a square around the nose, sized from the head's joints, resized to 50x50.

Rule (REFERENCE.md section 2): centre on the nose; radius r = max(0.6*|nose-neck|, |nose-r_ear|, |nose-l_ear|, 30 px)
over the joints that are present; a square of side 2r, shifted (not cut) to stay inside the frame; bilinear resize to
50x50. Without a nose there is no pose-based crop: :func:`square_from_box` gives a square around a face box instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .keypoints import J

CROP_SIZE = 50
MIN_RADIUS = 30.0


@dataclass(frozen=True)
class Square:
    """A square region of the frame, integer pixels: top-left corner and side."""

    x: int
    y: int
    side: int

    @property
    def center(self) -> tuple[float, float]:
        return self.x + self.side / 2, self.y + self.side / 2


def _fit(cx: float, cy: float, r: float, width: int, height: int) -> Square:
    side = int(round(min(2 * r, width, height)))
    x = int(round(cx - side / 2))
    y = int(round(cy - side / 2))
    x = min(max(x, 0), width - side)
    y = min(max(y, 0), height - side)
    return Square(x, y, side)


def square_from_pose(joints: np.ndarray, width: int, height: int) -> Square | None:
    """The crop square from ``(18, 3)`` pixel joints (missing joints have confidence 0); None without a nose."""
    nose = joints[J["nose"]]
    if nose[2] <= 0:
        return None
    r = MIN_RADIUS
    for name, factor in (("neck", 0.6), ("r_ear", 1.0), ("l_ear", 1.0)):
        j = joints[J[name]]
        if j[2] > 0:
            r = max(r, factor * float(np.hypot(j[0] - nose[0], j[1] - nose[1])))
    return _fit(float(nose[0]), float(nose[1]), r, width, height)


def square_from_box(box: tuple[float, float, float, float], width: int, height: int) -> Square:
    """Fallback when no pose goes with a face: a square on the box centre, as big as the box's larger side."""
    x1, y1, x2, y2 = box
    r = max(MIN_RADIUS, (x2 - x1) / 2, (y2 - y1) / 2)
    return _fit((x1 + x2) / 2, (y1 + y2) / 2, r, width, height)


def crop(image: np.ndarray, sq: Square, size: int = CROP_SIZE) -> np.ndarray:
    """Cut ``sq`` out of an ``(H, W, 3)`` uint8 image and resize it to ``size`` x ``size`` (bilinear)."""
    patch = image[sq.y : sq.y + sq.side, sq.x : sq.x + sq.side]
    return cv2.resize(patch, (size, size), interpolation=cv2.INTER_LINEAR)
