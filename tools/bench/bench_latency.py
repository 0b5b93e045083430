"""Decision latency of the whole pipeline on a file or demo source with the fake clock.

Runs hardware -> hearing -> vision -> addressee -> memory -> controller -> actions -> speech on the scene (the demo
by default) and measures, from a bus tap that stamps every message with ``time.perf_counter()``:

* decision: ``utterance ended`` -> the controller's DECISION for that utterance;
* action: ``utterance ended`` -> the first command after the decision (face, gaze or speech; the face is only
  re-sent when it changes, so for a reply this is usually the reply itself);
* reply: ``utterance ended`` -> the reply's SAY (this includes waiting for speech-to-text);
* frame -> estimate: a camera frame's publication -> the online (every 0.8 s) estimate whose last frame it was.

Each in clock time (the fake clock stands still while work runs in threads, so clock latencies show scheduling on
the timeline) and in wall time (what a real run would add). The baseline, measured in the same process, is one hop
on an idle bus (publish -> handler); ratios say how many such hops each latency costs. The robot's template reply is
shortened to "Okay." so that its own voice hides fewer of the scene's utterances.

Last line: JSON with ``decision_ms_p95`` (wall) and ``frame_to_estimate_ms_p95`` (wall), among others.
Target: decision_ms_p95 < 50 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
from dataclasses import dataclass
from typing import Any

from robot_runtime import Bus, Message, RealClock, Topic, reliable
from robot_runtime import config as cfg
from robot_runtime import log as logsetup
from robot_runtime.app import build_runtime
from robot_runtime.clock import FakeClock
from robot_runtime.topics import DECISION, ESTIMATE, FACE, FRAME, LOOK_AT, SAY, UTTERANCE_ENDED

PLUGINS = [f"robot_runtime_plugins.{p}.plugin" for p in
           ("hearing", "vision", "addressee", "memory", "controller", "actions", "speech")]


def pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    k = (len(s) - 1) * q
    lo, hi = int(k), min(int(k) + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def ms(x: float | None) -> float | None:
    return None if x is None else round(1000 * x, 3)


class Tap:
    def __init__(self) -> None:
        self.rows: list[tuple[str, Any, float]] = []
        self.frames: dict[float, tuple[float, float]] = {}  # frame_time -> (clock t, wall)

    def __call__(self, topic: Topic[Any], msg: Message) -> None:
        wall = time.perf_counter()
        if topic is FRAME:
            self.frames[round(msg.frame_time, 6)] = (msg.t, wall)  # type: ignore[attr-defined]
        elif topic.name in (UTTERANCE_ENDED.name, DECISION.name, ESTIMATE.name, FACE.name, LOOK_AT.name, SAY.name):
            self.rows.append((topic.name, msg, wall))


async def run_once(source: str, video: str | None, audio: str | None, estimator: str, tap: Tap) -> float:
    data: dict[str, Any] = {
        "runtime": {"source": source, "clock": "fake", "plugins": PLUGINS, "dashboard": "off", "log_level": "warning"},
        "speech": {"template": "Okay."},
        "addressee": {"estimator": estimator},
    }
    if source == "file":
        data["source"] = {"file": {k: v for k, v in (("video", video), ("audio", audio)) if v}}
    rt = build_runtime(cfg.load(data=data))
    undo = rt.bus.tap(tap)
    assert isinstance(rt.clock, FakeClock)
    driver = rt.clock.auto()
    t0 = time.perf_counter()
    try:
        await rt.run(handle_signals=False)
    finally:
        undo()
        driver.cancel()
    return time.perf_counter() - t0


@dataclass(frozen=True)
class Ping(Message):
    n: int


async def bus_hop_s(n: int = 2000) -> float:
    """The baseline: one publish -> handler hop on an idle bus, median wall seconds."""
    bus = Bus(RealClock())
    topic = Topic("bench.hop", Ping, reliable())
    got: list[float] = []
    arrived = asyncio.Event()

    def handler(m: Ping) -> None:
        got.append(time.perf_counter())
        arrived.set()

    task = asyncio.ensure_future(bus.subscribe(topic, handler).run())
    hops = []
    for i in range(n):
        arrived.clear()
        t = time.perf_counter()
        await bus.publish(topic, Ping(i))
        await arrived.wait()
        hops.append(got[-1] - t)
    task.cancel()
    return statistics.median(hops)


def analyse(tap: Tap) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {k: [] for k in (
        "decision_wall", "decision_clock", "action_wall", "action_clock", "reply_wall", "reply_clock",
        "frame_wall", "frame_clock")}
    rows = tap.rows
    ended = {m.utterance_id: (m, w) for name, m, w in rows if name == UTTERANCE_ENDED.name}
    for uid, (em, ew) in ended.items():
        dec = next(((m, w) for name, m, w in rows if name == DECISION.name and m.utterance_id == uid), None)
        if dec is None:
            continue
        dm, dw = dec
        out["decision_wall"].append(dw - ew)
        out["decision_clock"].append(dm.t - em.t)
        act = next(((m, w) for name, m, w in rows
                     if name in (FACE.name, LOOK_AT.name, SAY.name) and m.seq > dm.seq), None)
        if act is not None:
            out["action_wall"].append(act[1] - ew)
            out["action_clock"].append(act[0].t - em.t)
        rep = next(((m, w) for name, m, w in rows
                    if name == SAY.name and m.kind == "reply" and m.utterance_id == uid), None)
        if rep is not None:
            out["reply_wall"].append(rep[1] - ew)
            out["reply_clock"].append(rep[0].t - em.t)
    for name, m, w in rows:
        if name == ESTIMATE.name and m.frame_times and not m.final:  # a final estimate waits for the end by design
            f = tap.frames.get(round(m.frame_times[-1], 6))
            if f is not None:
                out["frame_wall"].append(w - f[1])
                out["frame_clock"].append(m.t - f[0])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--source", default="demo", choices=("demo", "file"))
    ap.add_argument("--video")
    ap.add_argument("--audio")
    ap.add_argument("--repeat", type=int, default=1, help="play the scene this many times")
    ap.add_argument("--estimator", default="xae", choices=("xae", "geometric"),
                    help="addressee estimator (default xae, the paper's network with the packaged checkpoint: the "
                         "heavier path; config.toml's default is geometric)")
    a = ap.parse_args()
    if a.source == "file" and not (a.video or a.audio):
        print("bench_latency: --source file needs --video and/or --audio", file=sys.stderr)
        return 2
    logsetup.configure("warning")  # logs to stderr; stdout carries the figures
    tap = Tap()
    walls = [asyncio.run(run_once(a.source, a.video, a.audio, a.estimator, tap)) for _ in range(max(1, a.repeat))]
    hop = asyncio.run(bus_hop_s())
    r = analyse(tap)
    for key, label in (("decision", "ended -> decision"), ("action", "ended -> first action"),
                       ("reply", "ended -> reply (includes STT)"), ("frame", "frame -> estimate")):
        w, c = r[f"{key}_wall"], r[f"{key}_clock"]
        print(f"{label:32s} n={len(w):3d}  wall p50 {ms(pct(w, .5))} ms  p95 {ms(pct(w, .95))} ms   "
              f"clock p50 {ms(pct(c, .5))} ms  p95 {ms(pct(c, .95))} ms")
    print(f"baseline: one bus hop {1e6 * hop:.1f} us (median); scene played {len(walls)}x in "
          f"{sum(walls):.1f} s wall")
    d95 = pct(r["decision_wall"], .95)
    f95 = pct(r["frame_wall"], .95)
    result = {
        "decision_ms_p50": ms(pct(r["decision_wall"], .5)), "decision_ms_p95": ms(d95),
        "decision_clock_ms_p95": ms(pct(r["decision_clock"], .95)),
        "action_ms_p95": ms(pct(r["action_wall"], .95)), "reply_ms_p95": ms(pct(r["reply_wall"], .95)),
        "frame_to_estimate_ms_p50": ms(pct(r["frame_wall"], .5)), "frame_to_estimate_ms_p95": ms(f95),
        "frame_to_estimate_clock_ms_p95": ms(pct(r["frame_clock"], .95)),
        "n_decisions": len(r["decision_wall"]), "n_estimates": len(r["frame_wall"]),
        "bus_hop_us": round(1e6 * hop, 2),
        "decision_hops_p95": None if d95 is None else round(d95 / hop, 1),
        "target_decision_ms_p95": 50.0, "meets_target": d95 is not None and d95 * 1000 < 50.0,
        "source": a.source, "estimator": a.estimator, "wall_s": round(sum(walls), 1),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
