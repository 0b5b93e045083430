"""Putting a run together: config -> plugins -> runtime, plus the outputs a user asks for on the command line."""

from __future__ import annotations

import sys
from typing import Any, TextIO

from . import config as cfg
from . import plugins as pl
from .bus import Message, Topic
from .clock import FakeClock, RealClock
from .events import EventLog
from .runtime import Runtime
from .topics import DECISION, ESTIMATE, TRANSCRIPT, UTTERANCE_ENDED, UTTERANCE_STARTED

DASHBOARD_SOURCES = ("webcam", "demo")


def dashboard_on(config: cfg.Config) -> bool:
    """``[runtime] dashboard``: "on", "off", or "auto" (served for the webcam and demo sources)."""
    mode = config.runtime.dashboard
    return mode == "on" or (mode == "auto" and config.runtime.source in DASHBOARD_SOURCES)


def build_runtime(config: cfg.Config, extra: tuple[object, ...] = (), core: bool = True) -> Runtime:
    names = list(config.runtime.plugins)
    want = dashboard_on(config)
    if want and "dashboard" not in names:
        names.append("dashboard")
    plugins = pl.load(names, extra=extra, core=core)
    plugins.validate(config)  # the [dashboard] table is checked even when the dashboard is off for this source
    if not want and "dashboard" in names:
        plugins.modules.pop("dashboard", None)
    clock = FakeClock() if config.runtime.clock == "fake" else RealClock()
    return Runtime(config, plugins, clock)


class ConsoleEcho:
    """Prints what a person watching a run wants to see: utterances, transcripts, estimates, decisions."""

    def __init__(self, out: TextIO = sys.stdout) -> None:
        self.out = out

    def __call__(self, topic: Topic[Any], msg: Message) -> None:
        m: Any = msg
        if topic is UTTERANCE_STARTED:
            line = f"[{m.t:7.2f}] utterance {m.utterance_id} started at {m.onset:.2f} s"
        elif topic is UTTERANCE_ENDED:
            line = f"[{m.t:7.2f}] utterance {m.utterance_id} ended ({m.onset:.2f}-{m.end:.2f} s)"
        elif topic is TRANSCRIPT:
            line = f"[{m.t:7.2f}]   heard: {m.text!r}"
        elif topic is ESTIMATE:
            kind = "final estimate" if m.final else "estimate"
            probs = " ".join(f"{c}={p:.2f}" for c, p in zip(("ROBOT", "LEFT", "RIGHT"), m.probs, strict=True))
            line = f"[{m.t:7.2f}]   {kind} ({m.estimator}, {m.n_frames} frames): {m.label}  [{probs}]"
            if m.final:
                line += f"\n           explanation: {m.explanation.sentence}"
        elif topic is DECISION:
            fix = " (corrected)" if m.corrected else ""
            line = f"[{m.t:7.2f}]   decision: addressee {m.addressee}{fix}, action {m.action}. {m.reason}".rstrip()
        else:
            return
        print(line, file=self.out, flush=True)


async def run_app(rt: Runtime, events: str | None = None, record: str | None = None, duration: float | None = None,
                  echo: bool = True) -> int:
    undo = []
    log: EventLog | None = None
    recorder: Any = None
    try:
        if events:
            log = EventLog(events)
        if record:
            from .hardware.recording import Recorder

            recorder = Recorder(record)
    except BaseException:
        if log is not None:
            log.discard()  # the empty file this call just made, so the same command can be run again
        raise
    for tap in (log, recorder):
        if tap is not None:
            undo.append(rt.bus.tap(tap))
    if echo:
        undo.append(rt.bus.tap(ConsoleEcho()))
    driver = rt.clock.auto() if isinstance(rt.clock, FakeClock) else None
    try:
        return await rt.run(duration=duration)
    finally:
        for u in undo:
            u()
        if driver is not None:
            driver.cancel()
        if log is not None:
            log.close()
        if recorder is not None:
            recorder.close()
