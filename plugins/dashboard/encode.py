"""Turning bus messages into what the page draws: JPEG data URLs and small JSON objects.

Everything here is plain functions of the message, so it runs on a worker thread (``ctx.run_blocking``) and is
tested without a server. Images are encoded once per message and the same text goes to every page.
"""

from __future__ import annotations

import base64
import dataclasses
import json
from typing import Any

import cv2
import numpy as np

from robot_runtime import topics as T

ARRAY_LIMIT = 256  # arrays bigger than this are sent as their shape only


def jpeg_data_url(image_rgb: np.ndarray, quality: int = 80, max_width: int = 0) -> tuple[str, int, int]:
    """An RGB uint8 image as a ``data:image/jpeg;base64,...`` URL, downscaled to ``max_width`` if wider.

    Returns (url, width, height) of the encoded image.
    """
    img = np.ascontiguousarray(image_rgb)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    if max_width and w > max_width:
        h, w = max(1, round(h * max_width / w)), max_width
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV fails only on impossible input
        raise ValueError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii"), w, h


def attention_overlay(crop_rgb: np.ndarray, saliency: np.ndarray, size: int = 200, alpha: float = 0.5) -> np.ndarray:
    """The saliency map as a jet heat map blended over the face crop, both upscaled to ``size`` x ``size``."""
    crop = cv2.resize(np.ascontiguousarray(crop_rgb, dtype=np.uint8), (size, size), interpolation=cv2.INTER_LINEAR)
    sal = np.nan_to_num(np.asarray(saliency, dtype=np.float32))
    if sal.ndim != 2:
        raise ValueError(f"saliency must be a 2-D map, got shape {sal.shape}")
    lo, hi = float(sal.min()), float(sal.max())
    norm = (sal - lo) / (hi - lo) if hi > lo else np.zeros_like(sal)
    heat = cv2.applyColorMap((cv2.resize(norm, (size, size)) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    heat = cv2.cvtColor(heat, cv2.COLOR_BGR2RGB)
    return cv2.addWeighted(crop, 1.0 - alpha, heat, alpha, 0.0)


def modality_weights(expl: T.Explanation) -> tuple[float, float] | None:
    """(face, pose) weights averaged over the frames of an estimate, summing to 1; None if the model gave none."""
    w = expl.modality_weights
    if w is None:
        return None
    w = np.asarray(w, dtype=np.float64).reshape(-1, 2)
    if not len(w):
        return None
    mean = np.clip(w.mean(axis=0), 0.0, None)
    total = float(mean.sum())
    if total <= 0 or not np.isfinite(total):
        return None
    return float(mean[0] / total), float(mean[1] / total)


def boxes_of(p: T.Perception | None) -> list[dict[str, Any]]:
    """Face boxes with their track ids (tracked people first; untracked detections without an id)."""
    if p is None:
        return []
    out = [_box(person.box, person.track_id) for person in p.people]
    if not out:
        out = [_box(b, None) for b in p.faces]
    return out


def _box(b: T.Box, track_id: int | None) -> dict[str, Any]:
    return {"x1": float(b.x1), "y1": float(b.y1), "x2": float(b.x2), "y2": float(b.y2),
            "score": round(float(b.score), 3), "id": track_id}


def pose_list(pose: np.ndarray | None) -> list[float] | None:
    if pose is None:
        return None
    arr = np.asarray(pose, dtype=np.float64).reshape(-1)
    if arr.size != 54:
        return None
    return [round(float(v), 4) for v in np.nan_to_num(arr)]


def jsonable(value: Any) -> Any:
    """A message or any field of one as JSON-ready data; big arrays become ``{"shape": [...]}``."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        if value.size > ARRAY_LIMIT:
            return {"shape": list(value.shape), "dtype": str(value.dtype)}
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, str | int | bool) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    return str(value)


def dumps(obj: Any) -> str:
    """Compact JSON; NaN is never emitted (browsers reject it)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)
