"""Ground truth for a recorded session: a CSV of utterances, or the operator's labels in the session's messages.

CSV: a header with at least ``utterance_start,utterance_end,addressee`` (seconds on the recording's timeline, i.e.
the times in its ``frames.csv``; addressee ROBOT / LEFT / RIGHT) and optionally ``speaker`` (left / centre / right:
which person in view speaks, as in the demo scene's ``scene.csv``). Operator labels: ``operator.label`` messages in
``messages.jsonl`` (logged from the dashboard); each names an utterance id, or none for the latest utterance.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_runtime.events import read_events
from robot_runtime.topics import OPERATOR_LABEL, UTTERANCE_ENDED, UTTERANCE_STARTED

from .dataset import DatasetError, label_index, read_text

SPEAKERS = ("left", "centre", "center", "right")


@dataclass(frozen=True)
class TrueUtterance:
    utterance: int  # CSV row number from 1, or the recorded utterance id
    start: float  # recording timeline
    end: float
    label: int  # index into CLASSES
    speaker: str | None = None  # left | centre | right


def read_truth_csv(path: str | Path) -> list[TrueUtterance]:
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"ground truth {path} not found")
    out = []
    reader = csv.DictReader(io.StringIO(read_text(path), newline=""))
    need = {"utterance_start", "utterance_end", "addressee"}
    if reader.fieldnames is None or not need <= set(reader.fieldnames):
        raise DatasetError(f"{path}: needs a header with utterance_start,utterance_end,addressee "
                           f"(got {','.join(reader.fieldnames or [])})")
    for i, row in enumerate(reader, start=1):
        where = f"{path} row {i}: "
        try:
            start, end = float(row["utterance_start"]), float(row["utterance_end"])
        except (TypeError, ValueError):
            raise DatasetError(f"{where}utterance_start/utterance_end must be numbers") from None
        if not (math.isfinite(start) and math.isfinite(end)):
            raise DatasetError(f"{where}utterance_start/utterance_end must be finite numbers, got {start}, {end}")
        if end <= start:
            raise DatasetError(f"{where}utterance_end {end} is not after utterance_start {start}")
        speaker = (row.get("speaker") or "").strip().lower() or None
        if speaker is not None and speaker not in SPEAKERS:
            raise DatasetError(f"{where}speaker {speaker!r} is not one of left, centre, right")
        out.append(TrueUtterance(i, start, end, label_index(row["addressee"] or "", where),
                                 "centre" if speaker == "center" else speaker))
    return out


def session_events(folder: Path) -> list[dict[str, Any]]:
    p = folder / "messages.jsonl"
    if not p.is_file():
        raise DatasetError(f"{folder}: no messages.jsonl in the recording")
    return read_events(p)


@contextmanager
def message_fields(path: Path) -> Iterator[None]:
    """Around code that reads the payloads of a session's messages: a missing field is a DatasetError naming the
    file, not a KeyError."""
    try:
        yield
    except KeyError as e:
        raise DatasetError(f"{path}: a message lacks the field {e}") from None


def recorded_utterances(events: list[dict[str, Any]], origin: float) -> dict[int, tuple[float, float]]:
    """utterance id -> (onset, end) on the recording timeline, from ``utterance.ended`` (or started, open-ended)."""
    out: dict[int, tuple[float, float]] = {}
    for e in events:
        p = e["payload"]
        if e["topic"] == UTTERANCE_STARTED.name:
            out.setdefault(int(p["utterance_id"]), (p["onset"] - origin, float("inf")))
        elif e["topic"] == UTTERANCE_ENDED.name:
            out[int(p["utterance_id"])] = (p["onset"] - origin, p["end"] - origin)
    return out


def operator_truth(events: list[dict[str, Any]], origin: float, where: str = "") -> list[TrueUtterance]:
    """The operator's labels; a later label for the same utterance replaces an earlier one."""
    utts = recorded_utterances(events, origin)
    labels: dict[int, int] = {}
    latest: int | None = None
    for e in events:
        if e["topic"] == UTTERANCE_STARTED.name:
            latest = int(e["payload"]["utterance_id"])
        elif e["topic"] == OPERATOR_LABEL.name:
            uid = e["payload"].get("utterance_id")
            uid = latest if uid is None else int(uid)
            if uid is not None:
                labels[uid] = label_index(e["payload"]["addressee"], where)
    return [TrueUtterance(u, utts[u][0], utts[u][1], lab) for u, lab in sorted(labels.items())
            if u in utts and utts[u][1] != float("inf")]


def overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))


def match_recorded(truth: list[TrueUtterance], utts: dict[int, tuple[float, float]]) -> dict[int, TrueUtterance]:
    """recorded utterance id -> the true utterance it overlaps most (each recorded utterance at most one)."""
    out = {}
    for uid, span in utts.items():
        best = max(truth, key=lambda t: overlap(span, (t.start, t.end)), default=None)
        if best is not None and overlap(span, (best.start, best.end)) > 0:
            out[uid] = best
    return out
