"""Logging with structlog: a console renderer for people, JSON lines with ``--log-json``.

Every record carries the runtime clock time (``clock``), and modules' records carry their ``plugin`` name.
Logs go to stderr, so stdout stays clean for commands that print results (``robot-runtime vad`` ...).
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog

from .clock import Clock

_clock: Clock | None = None


def bind_clock(clock: Clock) -> None:
    """Stamp records with this clock's time from now on (the runtime does this when it starts)."""
    global _clock
    _clock = clock


def _add_clock(_: Any, __: str, event: dict[str, Any]) -> dict[str, Any]:
    if _clock is not None:
        event.setdefault("clock", round(_clock.now(), 3))
    return event


def _drop_traceback(_: Any, __: str, event: dict[str, Any]) -> dict[str, Any]:
    """Without --debug a crash is reported as module + message on one line; the runtime goes on."""
    event.pop("exc_info", None)
    return event


class _CurrentStderr:
    """Writes to whatever ``sys.stderr`` is at the time of writing (pytest swaps it), not at configure time."""

    def write(self, s: str) -> int:
        return sys.stderr.write(s)

    def flush(self) -> None:
        sys.stderr.flush()


def configure(level: str = "info", json: bool = False, stream: Any = None, debug: bool = False) -> None:
    lvl = getattr(logging, level.upper(), logging.INFO)
    processors: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        _add_clock,
    ]
    if not debug:
        processors.append(_drop_traceback)
    if json:
        processors += [structlog.processors.format_exc_info, structlog.processors.JSONRenderer()]
    else:
        processors.append(structlog.dev.ConsoleRenderer(colors=False))
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(lvl),
        logger_factory=structlog.PrintLoggerFactory(stream or _CurrentStderr()),  # type: ignore[arg-type]
        cache_logger_on_first_use=False,
    )
