"""Benchmark of the pure-Python YARP client: 640x480 images per second and command round-trip time.

A second process plays the robot (tests/yarp_fake_server.py: name server, a camera streaming 640x480 RGB frames as
fast as its reader acknowledges them over the tcp carrier, an RPC port answering ``[ok]``). This process opens the
iCub camera and a text-carrier RPC port with the real client and measures:

* ``image_fps``: frames delivered by ``Camera.images()`` (received, decoded to RGB) per second;
* ``rpc_ms_p50`` / ``rpc_ms_p95``: round trip of ``set mou hap`` -> ``[ok]`` through ``TextPort.call``;
* baselines measured the same way in the same run: ``raw_rpc_ms_p50`` (the same bytes over a bare asyncio socket,
  no Bottle formatting or queue) and ``raw_image_fps`` (frames read by a bare tcp-carrier reader that does not
  decode), with their ratios.

Targets (issue 10): image_fps > 60, rpc_ms_p50 < 2. The last line is a JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from yarp_fake_server import FakeYarp, image_blocks  # noqa: E402


async def serve(seconds: float) -> None:
    net = await FakeYarp().start()
    cam = await net.add_output("/bench/cam", acks=True)
    await net.add_input("/bench/rpc", reply=lambda line: "[ok]")
    frame = image_blocks(np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8))
    print(net.port, flush=True)
    end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < end:
        if cam.readers:
            await cam.write(frame, envelope=f"{i} {time.time():.6f}")
            i += 1
        else:
            await asyncio.sleep(0.001)
    await net.stop()


async def measure(port: int, seconds: float, calls: int) -> dict[str, float]:
    from robot_runtime.clock import RealClock
    from robot_runtime_plugins.icub.devices import ICubCamera
    from robot_runtime_plugins.icub.input_port import InputPort
    from robot_runtime_plugins.icub.names import NameClient
    from robot_runtime_plugins.icub.text_port import TextPort

    class Quiet:
        def __getattr__(self, name: str):  # noqa: ANN204
            return lambda *a, **k: None

    clock, log = RealClock(), Quiet()
    names = NameClient("127.0.0.1", port)

    # -- RPC round trip, then the same bytes over a bare socket ------------------------------------------------------
    rpc = TextPort(names, "/bench/rpc", "/bench/me:rpc", clock, log)
    await rpc.open()
    for _ in range(20):
        await rpc.call(["set", "mou", "hap"])
    rtt = []
    for _ in range(calls):
        t0 = time.perf_counter()
        await rpc.call(["set", "mou", "hap"])
        rtt.append((time.perf_counter() - t0) * 1e3)
    await rpc.close()
    contact = await names.query("/bench/rpc")
    assert contact is not None
    r, w = await asyncio.open_connection(contact.host, contact.port)
    w.write(b"CONNECT /bench/raw\n")
    await r.readline()  # Welcome
    raw = []
    for _ in range(calls + 20):
        t0 = time.perf_counter()
        w.write(b"d\nset mou hap\n")
        await r.readline()
        raw.append((time.perf_counter() - t0) * 1e3)
    w.close()
    raw = raw[20:]

    # -- images: decoded by the camera, then a reader that only counts messages ------------------------------------
    async def run_camera(decode: bool) -> tuple[float, int, int]:
        port_ = InputPort(names, "/bench/cam:i" if decode else "/bench/raw:i", "/bench/cam", clock, log)
        await port_.open()
        cam = ICubCamera(port_, clock.now())
        n, t_end = 0, time.perf_counter() + seconds
        t0 = time.perf_counter()
        if decode:
            async for _ in cam.images():
                n += 1
                if time.perf_counter() > t_end:
                    break
        else:
            while time.perf_counter() < t_end:
                await port_.next()
                n += 1
        dt = time.perf_counter() - t0
        received, dropped = port_.received, port_.dropped
        await port_.close()
        return n / dt, received, dropped

    fps, received, dropped = await run_camera(decode=True)
    raw_fps, _, _ = await run_camera(decode=False)
    p50, p95 = statistics.median(rtt), float(np.percentile(rtt, 95))
    raw50 = statistics.median(raw)
    return {
        "image_fps": round(fps, 1), "image_received": received, "image_dropped": dropped,
        "raw_image_fps": round(raw_fps, 1), "image_fps_ratio_to_raw": round(fps / raw_fps, 3),
        "rpc_ms_p50": round(p50, 3), "rpc_ms_p95": round(p95, 3), "raw_rpc_ms_p50": round(raw50, 3),
        "rpc_ratio_to_raw": round(p50 / raw50, 2), "image_size": "640x480", "calls": calls,
        "seconds_per_image_run": seconds,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="duration of each image run")
    ap.add_argument("--calls", type=int, default=500, help="RPC round trips")
    ap.add_argument("--serve", type=float, default=0.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        asyncio.run(serve(args.serve))
        return 0
    child = subprocess.Popen([sys.executable, __file__, "--serve", str(3 * args.seconds + 30)],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        port = int(child.stdout.readline())
        result = asyncio.run(measure(port, args.seconds, args.calls))
    finally:
        child.terminate()
        child.wait(5)
    for k, v in result.items():
        print(f"{k:>24}: {v}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
