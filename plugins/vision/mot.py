"""MOTChallenge text files: detections in, tracks out, so SORT can be checked against published sequences."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .sort import Sort


class MotFormatError(ValueError):
    """A MOT file that cannot be read; the message names the file and line."""


def read_mot(path: str | Path) -> dict[int, np.ndarray]:
    """Rows of a MOT file (``frame,id,x,y,w,h,score,...``) grouped by frame: ``{frame: (n, 5) x1,y1,x2,y2,score}``."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MotFormatError(f"{p}: no such file") from None
    except (IsADirectoryError, UnicodeDecodeError, PermissionError) as e:
        raise MotFormatError(f"{p}: cannot read as text ({e.__class__.__name__})") from None
    frames: dict[int, list[list[float]]] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = line.replace(" ", "").split(",")
        try:
            if len(parts) < 6:
                raise ValueError
            frame = int(float(parts[0]))
            x, y, w, h = (float(v) for v in parts[2:6])
            score = float(parts[6]) if len(parts) > 6 else 1.0
        except ValueError:
            raise MotFormatError(f"{p}:{lineno}: expected 'frame,id,x,y,w,h,score,...', got {line.strip()!r}") from None
        if w <= 0 or h <= 0 or frame < 1:
            raise MotFormatError(f"{p}:{lineno}: frame must be >= 1 and the box must have a positive size")
        frames.setdefault(frame, []).append([x, y, x + w, y + h, score])
    if not frames:
        raise MotFormatError(f"{p}: no detections")
    return {f: np.asarray(rows) for f, rows in frames.items()}


def track_sequence(dets: dict[int, np.ndarray], tracker: Sort) -> Iterator[tuple[int, int, tuple[float, ...]]]:
    """Run ``tracker`` over every frame from 1 to the last one with detections (empty frames included).
    Yields ``(frame, track_id, (x1, y1, x2, y2))``."""
    empty = np.empty((0, 5))
    for frame in range(1, max(dets) + 1):
        for t in tracker.update(dets.get(frame, empty)):
            yield frame, t.track_id, t.box


def format_mot(rows: Iterable[tuple[int, int, tuple[float, ...]]]) -> Iterator[str]:
    """MOT result lines ``frame,id,x,y,w,h,1,-1,-1,-1`` with two decimals."""
    for frame, tid, (x1, y1, x2, y2) in rows:
        yield f"{frame},{tid},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},1,-1,-1,-1"
