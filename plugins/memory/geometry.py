"""Robot-centric angles -> left / front / right bins, and what the camera can see.

Image positions become angles through :mod:`robot_runtime.geometry` (the runtime's one pinhole model).
"""

from __future__ import annotations

from robot_runtime.geometry import image_to_angles
from robot_runtime.topics import Side

__all__ = ["image_to_angles", "in_view", "side_of"]


def side_of(azimuth: float, edges: tuple[float, float]) -> Side:
    """``right`` below ``edges[0]``, ``left`` above ``edges[1]``, ``front`` in between (edges included)."""
    lo, hi = edges
    if azimuth < lo:
        return "right"
    if azimuth > hi:
        return "left"
    return "front"


def in_view(azimuth: float, camera_azimuth: float, hfov_deg: float, margin_deg: float = 0.0) -> bool:
    """Whether an azimuth lies inside the camera's horizontal field of view (shrunk by ``margin_deg`` each side)."""
    return abs(azimuth - camera_azimuth) <= hfov_deg / 2.0 - margin_deg
