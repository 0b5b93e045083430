"""The bridge's cost: small control messages and 640x480 frames between two runtime processes on loopback (Zenoh,
peer mode), against the same traffic between two modules of one runtime.

Both runs go bus -> subscriber: in one process directly; across processes bus -> bridge tap -> sender thread ->
Zenoh -> receiving thread -> event loop -> bus -> subscriber. Latency is publish-to-handler, on the machine's
monotonic clock (shared by the processes). Phases: a flood of reliable control messages (throughput), control
messages paced at 1 kHz (latency), frames at 30 fps (latency, delivered fps), frames as fast as they go (``latest``:
what arrives is the newest). The last line is JSON: ``ctrl_msgs_per_s``, ``ctrl_p99_ms``, ``frame_fps``,
``frame_p99_ms`` (the bridge run) and the same for one process, with ratios.

    .venv/bin/python tools/bench/bench_bridge.py [--flood 20000] [--seconds 5] [--jpeg 0] [--express]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime import Message, Module, Topic, hookimpl, latest, reliable
from robot_runtime import config as cfg
from robot_runtime.app import build_runtime
from robot_runtime.clock import RealClock
from robot_runtime.runtime import Runtime

BRIDGE = "robot_runtime_plugins.bridge.plugin"
W, H = 640, 480


@dataclass(frozen=True)
class Ctrl(Message):
    phase: str
    n: int
    sent_ns: int


@dataclass(frozen=True, eq=False)
class Img(Message):
    phase: str
    n: int
    sent_ns: int
    image: np.ndarray


CTRL = Topic("bench.ctrl", Ctrl, reliable(4096))
ACK = Topic("bench.ack", Ctrl, reliable())  # the receiver's answer to a "sync": everything before it has arrived
IMG = Topic("bench.frame", Img, latest())


class Receiver(Module):
    """Records (phase, n, publish-to-handler latency) of everything it is handed."""

    name = "bench_receiver"
    subscribes = (CTRL, IMG)
    publishes = (ACK,)
    got: list[tuple[str, str, int, int, int]] = []  # (topic, phase, n, sent_ns, recv_ns)
    done: asyncio.Event | None = None

    async def start(self) -> None:
        Receiver.done = asyncio.Event()
        self.ctx.subscribe(CTRL, self.on)
        self.ctx.subscribe(IMG, self.on)

    async def on(self, m: Any) -> None:
        now = time.monotonic_ns()
        Receiver.got.append(("ctrl" if isinstance(m, Ctrl) else "frame", m.phase, m.n, m.sent_ns, now))
        if m.phase == "sync":
            await self.ctx.publish(ACK, Ctrl("ack", m.n, 0))
        if m.phase == "end" and Receiver.done is not None:
            Receiver.done.set()


class Plugin:
    name = "bench"

    def __init__(self, *modules: type) -> None:
        self.modules = list(modules)

    @hookimpl
    def robot_runtime_modules(self) -> list[type]:
        return self.modules

    @hookimpl
    def robot_runtime_topics(self) -> list[Topic[Any]]:
        return [CTRL, IMG, ACK]


def make_runtime(bridge: dict[str, Any] | None, receiver: bool) -> Runtime:
    data: dict[str, Any] = {"runtime": {"plugins": [BRIDGE] if bridge else [], "source": "remote" if bridge else "demo",
                                        "dashboard": "off", "log_level": "warning"}}
    if bridge:
        data["bridge"] = bridge
    config = cfg.load(data=data)
    extra = (Plugin(Receiver),) if receiver else (Plugin(),)
    rt = build_runtime(config, extra=extra, core=False)
    assert isinstance(rt.clock, RealClock)
    return rt


# -- traffic -----------------------------------------------------------------------------------------------------
def scene_images(n: int = 4) -> list[np.ndarray]:
    """640x480 frames of the demo scene (what JPEG would really compress), else noise (the worst case for it)."""
    try:
        import cv2

        from robot_runtime.hardware.demo import SCENE_VIDEO

        cap = cv2.VideoCapture(str(SCENE_VIDEO))
        out = []
        while len(out) < n:
            ok, bgr = cap.read()
            if not ok:
                break
            for _ in range(10):
                cap.grab()
            out.append(np.ascontiguousarray(cv2.resize(bgr, (W, H))[:, :, ::-1]))
        cap.release()
        if len(out) == n:
            return out
    except Exception:
        pass
    return [np.random.default_rng(i).integers(0, 256, (H, W, 3), dtype=np.uint8) for i in range(n)]


async def settle(rt: Runtime, k: int) -> None:
    """Wait until the receiver has handled everything sent so far (it acknowledges a "sync"), so that one phase's
    backlog does not count against the next."""
    acked = asyncio.Event()
    undo = rt.bus.tap(lambda topic, m: acked.set() if topic.name == ACK.name and m.n == k else None)
    try:
        await rt.bus.publish(CTRL, Ctrl("sync", k, time.monotonic_ns()))
        await asyncio.wait_for(acked.wait(), 60)
    finally:
        undo()
    await asyncio.sleep(0.2)


async def traffic(rt: Runtime, flood: int, seconds: float) -> None:
    bus = rt.bus
    ns = time.monotonic_ns
    for phase, length in (("warmup", 0.5), ("paced", seconds)):
        t0 = time.monotonic()
        for n in range(int(length * 1000)):  # 1 kHz, on an absolute grid
            await asyncio.sleep(max(0.0, t0 + n / 1000 - time.monotonic()))
            await bus.publish(CTRL, Ctrl(phase, n, ns()))
    await settle(rt, 1)
    for n in range(flood):
        await bus.publish(CTRL, Ctrl("flood", n, ns()))
        if n % 64 == 0:
            await asyncio.sleep(0)  # let the receivers (and the bridge's sender) run
    await settle(rt, 2)
    images = scene_images()
    t0 = time.monotonic()
    for n in range(int(seconds * 30)):
        await asyncio.sleep(max(0.0, t0 + n / 30 - time.monotonic()))
        bus.publish_nowait(IMG, Img("frames", n, ns(), images[n % 4]))
    await settle(rt, 3)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 2.0:
        bus.publish_nowait(IMG, Img("max", n, ns(), images[n % 4]))
        n += 1
        await asyncio.sleep(0.001)
    await settle(rt, 4)
    await bus.publish(CTRL, Ctrl("end", 0, ns()))


def summarise(got: list[tuple[str, str, int, int, int]], flood: int, seconds: float) -> dict[str, float]:
    def of(phase: str) -> list[tuple[str, str, int, int, int]]:
        return [g for g in got if g[1] == phase]

    def pct(phase: str, q: float) -> float:
        lat = [(r - s) / 1e6 for _, _, _, s, r in of(phase)]
        return round(float(np.percentile(lat, q)), 3) if lat else float("nan")

    def window_p99(phase: str) -> float:
        """The median over 1 s windows of each window's p99: what a stall of the shared machine does not skew."""
        got = of(phase)
        if not got:
            return float("nan")
        t0 = got[0][3]
        windows: dict[int, list[float]] = {}
        for _, _, _, s, r in got:
            windows.setdefault(int((s - t0) // 1_000_000_000), []).append((r - s) / 1e6)
        return round(float(np.median([np.percentile(w, 99) for w in windows.values()])), 3)

    def worst(phase: str) -> float:
        lat = [(r - s) / 1e6 for _, _, _, s, r in of(phase)]
        return round(max(lat), 3) if lat else float("nan")

    fl = of("flood")
    span = (max(g[4] for g in fl) - min(g[3] for g in fl)) / 1e9 if fl else float("nan")
    fr = of("frames")
    mx = of("max")
    mx_span = (max(g[4] for g in mx) - min(g[4] for g in mx)) / 1e9 if len(mx) > 1 else float("nan")
    return {
        "ctrl_msgs_per_s": round(len(fl) / span, 1) if fl else 0.0,
        "ctrl_lost": flood - len(fl),
        "ctrl_p50_ms": pct("paced", 50), "ctrl_p99_ms": pct("paced", 99),
        "ctrl_p99_ms_1s_median": window_p99("paced"), "ctrl_max_ms": worst("paced"),
        "frame_fps": round(len(fr) / seconds, 2), "frame_p50_ms": pct("frames", 50), "frame_p99_ms": pct("frames", 99),
        "frame_max_ms": worst("frames"),
        "frame_max_fps": round((len(mx) - 1) / mx_span, 1) if len(mx) > 1 else 0.0,
    }


# -- roles --------------------------------------------------------------------------------------------------------
async def in_process(flood: int, seconds: float) -> dict[str, float]:
    Receiver.got = []
    rt = make_runtime(None, receiver=True)
    await rt.start()
    try:
        await traffic(rt, flood, seconds)
        assert Receiver.done is not None
        await asyncio.wait_for(Receiver.done.wait(), 30)
    finally:
        await rt.shutdown()
    return summarise(Receiver.got, flood, seconds)


async def receiver(connect: str, timeout: float) -> None:
    Receiver.got = []
    rt = make_runtime({"name": "bench-rx", "connect": [connect], "subscribe": [CTRL.name, IMG.name],
                       "publish": [ACK.name]}, receiver=True)
    await rt.start()
    try:
        assert Receiver.done is not None
        await asyncio.wait_for(Receiver.done.wait(), timeout)
    finally:
        stats = rt.services["bridge"].stats() if "bridge" in rt.services else {}
        await rt.shutdown()
    print(json.dumps({"got": Receiver.got, "bridge": stats}))


async def across(flood: int, seconds: float, jpeg: int, express: bool) -> tuple[dict[str, float], dict[str, Any]]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    rt = make_runtime({"name": "bench-tx", "listen": [ep], "publish": [CTRL.name, IMG.name], "subscribe": [ACK.name],
                       "jpeg_quality": jpeg, "express": express}, receiver=False)
    await rt.start()
    child = subprocess.Popen([sys.executable, __file__, "--role", "receiver", "--connect", ep],
                             stdout=subprocess.PIPE, text=True)
    try:
        bridge = rt.services["bridge"]
        deadline = time.monotonic() + 30
        while not bridge.peers:
            if time.monotonic() > deadline or child.poll() is not None:
                raise SystemExit("bench_bridge: the receiver process never joined")
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.3)  # its subscriptions are declared before its token, but let them settle
        await traffic(rt, flood, seconds)
        out, _ = await asyncio.to_thread(child.communicate, timeout=60)
        tx = bridge.stats()
    finally:
        if child.poll() is None:
            child.kill()
        await rt.shutdown()
    res = json.loads(out.strip().splitlines()[-1])
    got = [tuple(g) for g in res["got"]]
    return summarise(got, flood, seconds), {"sender": tx["out"], "receiver": res["bridge"].get("in", {})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("main", "receiver"), default="main")
    ap.add_argument("--connect", default="")
    ap.add_argument("--flood", type=int, default=20000, help="control messages in the throughput phase")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the paced phases")
    ap.add_argument("--jpeg", type=int, default=0, help="bridge jpeg_quality (0: raw frames)")
    ap.add_argument("--express", action="store_true", help="bridge express = true: no batching by Zenoh")
    a = ap.parse_args()
    if a.role == "receiver":
        asyncio.run(receiver(a.connect, timeout=120))
        return 0
    local = asyncio.run(in_process(a.flood, a.seconds))
    print("one process:   ", json.dumps(local))
    remote, counters = asyncio.run(across(a.flood, a.seconds, a.jpeg, a.express))
    print("two processes: ", json.dumps(remote))
    print("bridge counters:", json.dumps(counters))
    result: dict[str, Any] = dict(remote)
    result.update({f"local_{k}": v for k, v in local.items()})
    for k in ("ctrl_msgs_per_s", "ctrl_p99_ms", "frame_p99_ms", "frame_max_fps"):
        if local.get(k):
            result[f"{k}_ratio"] = round(remote[k] / local[k], 2)
    result["targets_met"] = bool(remote["frame_fps"] >= 29 and remote["frame_p99_ms"] < 20 and remote["ctrl_p99_ms"] < 2)
    result.update({"jpeg_quality": a.jpeg, "express": a.express, "frame_bytes": W * H * 3})
    if a.jpeg:
        from robot_runtime_plugins.bridge.codec import Encoder

        enc = Encoder("bench", IMG.name, Img, jpeg_quality=a.jpeg)
        result["frame_bytes_jpeg"] = len(enc.encode(Img("x", 0, 0, scene_images(1)[0])))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    sys.exit(main())
