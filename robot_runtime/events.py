"""The events log: every bus message as one JSON line (``run --events PATH``, and recordings).

Each line is ``{"topic", "t", "seq", "type", "payload"}``. Arrays and images are summarised (shape, dtype and, for
small ones, the values), never dumped, so the log stays readable and small. Each line is flushed as written: a crash
loses nothing already logged.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import IO, Any

import numpy as np

from .bus import Message, Topic

SMALL_ARRAY = 64  # arrays up to this many elements are written out in full (probabilities, weights, poses)


def summarise(value: Any) -> Any:
    """A JSON-friendly view of a message field."""
    if isinstance(value, np.ndarray):
        if value.size <= SMALL_ARRAY:
            return np.round(value.astype(float), 5).tolist() if value.dtype.kind == "f" else value.tolist()
        return {"array": list(value.shape), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: summarise(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name not in ("t", "seq")}
    if isinstance(value, dict):
        return {str(k): summarise(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [summarise(v) for v in value]
    if isinstance(value, float):
        return round(value, 6)
    return value


def to_record(topic: Topic[Any], msg: Message) -> dict[str, Any]:
    return {"topic": topic.name, "t": round(msg.t, 6), "seq": msg.seq, "type": type(msg).__name__,
            "payload": summarise(msg)}


def to_json_line(topic: Topic[Any], msg: Message) -> str:
    return json.dumps(to_record(topic, msg), separators=(",", ":"), default=str)


class EventLog:
    """A bus tap writing JSON lines to a file."""

    def __init__(self, path: str | Path, exclude: tuple[str, ...] = ()) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = open(self.path, "w", encoding="utf-8", buffering=1)  # line-buffered
        self.exclude = set(exclude)
        self.count = 0

    def __call__(self, topic: Topic[Any], msg: Message) -> None:
        if self._f is None or topic.name in self.exclude:
            return
        self._f.write(to_json_line(topic, msg) + "\n")
        self.count += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """Read an events log back; a last line cut short by a crash is skipped."""
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out
