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
from .errors import UserError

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
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # "x": never overwrite. An existing file is a user's data (an earlier log, or an input named by mistake).
            self._f: IO[str] | None = open(self.path, "x", encoding="utf-8", buffering=1)  # line-buffered
        except FileExistsError:
            raise UserError(f"--events {path}: already exists; choose a new file (it was left as it is)") from None
        except OSError as e:
            raise UserError(f"--events {path}: cannot create it ({e.strerror})") from None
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

    def discard(self) -> None:
        """Close and delete the log when nothing was written to it (the run did not start)."""
        self.close()
        if self.count == 0:
            self.path.unlink(missing_ok=True)


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """Read an events log back.

    Only a last line cut short (the run was killed mid-write) is skipped; a bad line anywhere else means a damaged
    file or not an events log at all, and skipping it would silently lose events, so the error names the line.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise UserError(f"{p}: not an events log (not UTF-8 text)") from None
    out = []
    for n, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if n == len(lines):
                break
            raise UserError(f"{p} line {n}: not a JSON line; the events log is damaged") from None
        if not (isinstance(record, dict) and isinstance(record.get("topic"), str)
                and isinstance(record.get("payload"), dict)):
            raise UserError(f"{p} line {n}: not an event (expected an object with a topic and a payload)")
        out.append(record)
    return out
