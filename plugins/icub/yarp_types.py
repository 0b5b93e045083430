"""The YARP data types the iCub streams, decoded from their binary Bottle form.

* ``yarp::sig::Image`` (ImageNetworkHeader.h): a list of 4 — vocab ``mat``, the pixel-code vocab, an int list
  ``(depth imgSize quantum width height)`` and a blob of ``imgSize`` bytes whose rows may be padded to ``quantum``.
* ``yarp::sig::Sound`` (YARP >= 3.5, Sound.cpp): a list of 5 — ints ``samples channels bytesPerSample frequency``
  and an int16 list of ``samples * channels`` values, one channel after the other (not interleaved).
* ``yarp::sig::Vector``: a homogeneous float64 list (``/iKinGazeCtrl/angles:o``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .bottle import BottleError, Vocab, decode

_CHANNELS = {"rgb": 3, "bgr": 3, "rgba": 4, "bgra": 4, "mono": 1}


@dataclass(frozen=True, eq=False)
class Sound:
    samples: np.ndarray  # (n, channels) int16
    rate: int


def decode_image(payload: memoryview) -> np.ndarray:
    """An (H, W, 3) uint8 RGB copy of a YARP image (rgb, bgr, rgba, bgra or mono pixels)."""
    items, _ = decode(payload)
    if len(items) != 4 or not isinstance(items[0], Vocab) or items[0].name != "mat":
        raise BottleError("not a YARP image: expected the list (mat <pixel code> (depth size quantum w h) <blob>)")
    code = items[1].name if isinstance(items[1], Vocab) else str(items[1])
    depth, size, _quantum, width, height = (int(v) for v in items[2])
    blob = items[3]
    if code not in _CHANNELS or _CHANNELS[code] != depth:
        raise BottleError(f"unsupported YARP pixel code {code!r} with depth {depth} (rgb, bgr, rgba, bgra, mono)")
    if height <= 0 or width <= 0 or len(blob) != size or size < height * width * depth:
        raise BottleError(f"inconsistent YARP image header: {width}x{height}x{depth} in {len(blob)} bytes")
    rows = np.frombuffer(blob, np.uint8).reshape(height, size // height)[:, : width * depth]
    px = rows.reshape(height, width, depth)
    if code == "rgb":
        return px.copy()
    if code == "bgr":
        return np.ascontiguousarray(px[:, :, ::-1])
    if code == "rgba":
        return np.ascontiguousarray(px[:, :, :3])
    if code == "bgra":
        return np.ascontiguousarray(px[:, :, 2::-1])
    return np.repeat(px, 3, axis=2)


def decode_sound(payload: memoryview) -> Sound:
    items, _ = decode(payload)
    if len(items) != 5 or not isinstance(items[4], np.ndarray):
        raise BottleError("not a YARP sound: expected (samples channels bytesPerSample frequency <int16 list>)")
    n, channels, bps, rate = (int(v) for v in items[:4])
    data = items[4]
    if bps != 2 or data.dtype != np.int16 or len(data) != n * channels or channels < 1 or rate <= 0:
        raise BottleError(f"unsupported YARP sound: {n} samples x {channels} channels, {bps} bytes, {rate} Hz")
    return Sound(np.ascontiguousarray(data.reshape(channels, n).T), rate)


def decode_vector(payload: memoryview) -> np.ndarray:
    items, _ = decode(payload)
    arr: Any = items
    return np.asarray(arr, dtype=np.float64)
