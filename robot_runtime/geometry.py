"""Image points to robot-centric angles: the one pinhole model every module uses.

A point at image column ``x`` of an image ``w`` pixels wide lies ``atan((w/2 - x) / f)`` to the left of the
optical axis, with ``f = (w/2) / tan(hfov/2)`` (square pixels: the same ``f`` maps rows to elevation, ``y < h/2``
is up). So a face left of the image centre gets a positive azimuth, the runtime's convention. Where the optical
axis points is ``head.state``'s ``camera_azimuth`` / ``camera_elevation``: the head's orientation when the camera
rides on it (a robot), 0 for a camera that stays put (a webcam, a file).
"""

from __future__ import annotations

import math


def focal_px(width: float, hfov_deg: float) -> float:
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def image_to_angles(x: float, y: float, size: tuple[int, int], hfov_deg: float,
                    camera: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    """(azimuth, elevation) in degrees of image point (x, y), for a camera looking at ``camera``."""
    w, h = size
    f = focal_px(w, hfov_deg)
    return (camera[0] + math.degrees(math.atan2(w / 2.0 - x, f)),
            camera[1] + math.degrees(math.atan2(h / 2.0 - y, f)))
