"""Image position -> robot-centric angles, and angles -> left / front / right bins.

The camera is modelled as a pinhole with square pixels whose horizontal field of view is ``hfov_deg``: a point at
image column ``x`` in an image ``w`` pixels wide is ``atan((w/2 - x) / f)`` to the left of the optical axis, with
``f = (w/2) / tan(hfov/2)``. So a face left of the image centre (``x < w/2``) gets a *positive* offset, matching the
runtime's convention that azimuth is positive to the robot's left. The same focal length maps rows to elevation
(``y < h/2`` is up, positive). The camera looks where the head looks, so the person's azimuth is the head azimuth
plus that offset.
"""

from __future__ import annotations

import math

from robot_runtime.topics import Side


def focal_px(width: float, hfov_deg: float) -> float:
    return (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def image_to_angles(
    x: float, y: float, size: tuple[int, int], head: tuple[float, float], hfov_deg: float
) -> tuple[float, float]:
    """Robot-centric (azimuth, elevation) in degrees of image point (x, y) seen with the head at ``head``."""
    w, h = size
    f = focal_px(w, hfov_deg)
    az = math.degrees(math.atan2(w / 2.0 - x, f))
    el = math.degrees(math.atan2(h / 2.0 - y, f))
    return head[0] + az, head[1] + el


def side_of(azimuth: float, edges: tuple[float, float]) -> Side:
    """``right`` below ``edges[0]``, ``left`` above ``edges[1]``, ``front`` in between (edges included)."""
    lo, hi = edges
    if azimuth < lo:
        return "right"
    if azimuth > hi:
        return "left"
    return "front"


def in_view(azimuth: float, head_azimuth: float, hfov_deg: float, margin_deg: float = 0.0) -> bool:
    """Whether an azimuth lies inside the camera's horizontal field of view (shrunk by ``margin_deg`` each side)."""
    return abs(azimuth - head_azimuth) <= hfov_deg / 2.0 - margin_deg
