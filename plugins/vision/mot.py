"""MOTChallenge text files: detections in, tracks out, so SORT can be checked against published sequences."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .sort import Sort, TrackOutput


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
            frame = float(parts[0])
            x, y, w, h = (float(v) for v in parts[2:6])
            score = float(parts[6]) if len(parts) > 6 else 1.0
        except ValueError:
            raise MotFormatError(f"{p}:{lineno}: expected 'frame,id,x,y,w,h,score,...', got {line.strip()!r}") from None
        if not (frame.is_integer() and frame >= 1):  # also rejects nan and inf
            raise MotFormatError(f"{p}:{lineno}: frame must be a whole number >= 1, got {parts[0]!r}")
        if not all(map(math.isfinite, (x, y, w, h, score))):
            raise MotFormatError(f"{p}:{lineno}: x, y, w, h and score must be finite numbers, got {line.strip()!r}")
        if w <= 0 or h <= 0:
            raise MotFormatError(f"{p}:{lineno}: the box must have a positive size")
        frames.setdefault(int(frame), []).append([x, y, x + w, y + h, score])
    if not frames:
        raise MotFormatError(f"{p}: no detections")
    return {f: np.asarray(rows) for f, rows in frames.items()}


def track_sequence(dets: dict[int, np.ndarray], tracker: Sort) -> Iterator[tuple[int, int, tuple[float, ...]]]:
    """Run ``tracker`` over every frame from 1 to the last one with detections, empty frames included, as the
    reference SORT does. Yields ``(frame, track_id, (x1, y1, x2, y2))``.

    An empty frame ages the live tracks and reports none of them; once no track is alive, the rest of a gap would
    change nothing but the tracker's frame count, so it is counted instead of run: a gap of any length costs at most
    ``max_age + 1`` updates, and the output is the same.
    """
    empty = np.empty((0, 5))
    done = 0  # the last frame run or counted
    for frame in sorted(dets):
        for gap in range(done + 1, frame):
            if not len(tracker):
                tracker.frame_count += frame - gap
                break
            yield from _rows(gap, tracker.update(empty))
        done = frame
        yield from _rows(frame, tracker.update(dets[frame]))


def _rows(frame: int, tracks: Iterable[TrackOutput]) -> Iterator[tuple[int, int, tuple[float, ...]]]:
    for t in tracks:
        yield frame, t.track_id, t.box


def format_mot(rows: Iterable[tuple[int, int, tuple[float, ...]]]) -> Iterator[str]:
    """MOT result lines ``frame,id,x,y,w,h,1,-1,-1,-1`` with two decimals."""
    for frame, tid, (x1, y1, x2, y2) in rows:
        yield f"{frame},{tid},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},1,-1,-1,-1"
