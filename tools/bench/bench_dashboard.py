"""How smoothly the dashboard feeds its pages: frames per second delivered to 1 and to 5 pages, and the latency a
frame gains between its publication on the bus and its arrival in a page (JPEG encoding and the rate limit included).

A real photo is published as a 30 fps camera (with its face boxes) into a runtime on the real clock; the pages are
WebSocket clients in the same process that parse every message, as a browser would. A last run adds a page that
never reads, to show it costs the others nothing. Baselines measured in the same process: the camera's own rate
(``source_fps``) and the cost of encoding one frame alone (``encode_ms_p50``).

    .venv/bin/python tools/bench/bench_dashboard.py [--seconds 4] [--fps 30]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import sys
import time
from pathlib import Path

import aiohttp
import cv2
import numpy as np

from robot_runtime import config as cfg
from robot_runtime import topics as T
from robot_runtime.app import build_runtime
from robot_runtime_plugins.dashboard import encode, plugin

ROOT = Path(__file__).resolve().parents[2]
PHOTO = ROOT.parent / "shared" / "testdata" / "images" / "face_recognition_two_people.jpg"


def p95(xs: list[float]) -> float:
    return float(np.percentile(xs, 95)) if xs else float("nan")


def load_frame() -> tuple[np.ndarray, tuple[T.Box, ...]]:
    bgr = cv2.imread(str(PHOTO))
    if bgr is None:
        sys.exit(f"bench_dashboard: test photo {PHOTO} is missing (the shared test data folder sits beside the repo)")
    bgr = cv2.resize(bgr, (640, 376), interpolation=cv2.INTER_AREA)
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    faces = cascade.detectMultiScale(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), 1.1, 5, minSize=(30, 30))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), tuple(T.Box(x, y, x + w, y + h) for x, y, w, h in faces)


def stalled(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    s.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
    return s


async def scenario(n_pages: int, seconds: float, fps: float, image: np.ndarray, boxes: tuple[T.Box, ...],
                   with_stalled: bool = False) -> dict[str, float]:
    config = cfg.load(data={"runtime": {"plugins": [], "clock": "real"}, "dashboard": {"port": 0}})
    rt = build_runtime(config, extra=(plugin,), core=False)
    published: dict[int, float] = {}
    rt.bus.tap(lambda topic, msg: published.__setitem__(msg.seq, time.perf_counter()) if topic is T.FRAME else None)
    await rt.start()
    d = rt.runners["dashboard"].instance
    arrivals: list[list[float]] = [[] for _ in range(n_pages)]
    latencies: list[float] = []
    sock = stalled(d.server.port) if with_stalled else None
    async with aiohttp.ClientSession() as session:
        pages = [await session.ws_connect(d.url + "ws", max_msg_size=0) for _ in range(n_pages)]

        async def read(i: int, ws: aiohttp.ClientWebSocketResponse) -> None:
            async for m in ws:
                msg = json.loads(m.data)
                if msg["type"] == "frame":
                    now = time.perf_counter()
                    arrivals[i].append(now)
                    if msg["seq"] in published:
                        latencies.append(now - published[msg["seq"]])

        readers = [asyncio.create_task(read(i, ws)) for i, ws in enumerate(pages)]
        people = tuple(T.Person(i + 1, b) for i, b in enumerate(boxes))
        t0 = time.perf_counter()
        sent = 0
        while (now := time.perf_counter()) - t0 < seconds:
            await rt.bus.publish(T.FRAME, T.Frame(index=sent, frame_time=now - t0, image=image))
            await rt.bus.publish(T.PERCEPTION, T.Perception(frame_index=sent, frame_time=now - t0, image_size=(640, 376),
                                                            faces=boxes, people=people))
            sent += 1
            await asyncio.sleep(max(0.0, t0 + sent / fps - time.perf_counter()))
        elapsed = time.perf_counter() - t0
        await asyncio.sleep(0.2)
        for r in readers:
            r.cancel()
        for ws in pages:
            await ws.close()
    if sock is not None:
        sock.close()
    await rt.shutdown()
    warm = 0.5  # ignore the first half second (connection set-up)
    rates = [sum(1 for a in arr if a - t0 >= warm) / (elapsed - warm) for arr in arrivals]
    return {"fps_min": min(rates), "fps_mean": statistics.fmean(rates), "source_fps": sent / elapsed,
            "latency_ms_p50": 1000 * statistics.median(latencies), "latency_ms_p95": 1000 * p95(latencies)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--fps", type=float, default=30.0, help="camera rate (the dashboard sends at most max_fps = 15)")
    a = ap.parse_args()
    if a.seconds <= 0.5 or a.fps <= 0:
        print("bench_dashboard: --seconds must be > 0.5 and --fps > 0", file=sys.stderr)
        return 2
    image, boxes = load_frame()
    enc = []
    for _ in range(30):
        t = time.perf_counter()
        encode.jpeg_data_url(image, 75, 960)
        enc.append(time.perf_counter() - t)
    encode_ms = 1000 * statistics.median(enc)
    one = asyncio.run(scenario(1, a.seconds, a.fps, image, boxes))
    five = asyncio.run(scenario(5, a.seconds, a.fps, image, boxes))
    stall = asyncio.run(scenario(5, a.seconds, a.fps, image, boxes, with_stalled=True))
    for name, r in (("1 page", one), ("5 pages", five), ("5 pages + 1 stalled", stall)):
        print(f"{name:20s} fps min {r['fps_min']:5.1f} mean {r['fps_mean']:5.1f} (camera {r['source_fps']:.1f}); "
              f"bus->page latency p50 {r['latency_ms_p50']:5.1f} ms p95 {r['latency_ms_p95']:5.1f} ms")
    print(f"encoding one 640x376 frame alone: {encode_ms:.1f} ms (median)")
    out = {
        "fps_1": round(one["fps_min"], 2),
        "fps_5": round(five["fps_min"], 2),
        "latency_ms_p95": round(max(one["latency_ms_p95"], five["latency_ms_p95"]), 2),
        "fps_5_with_stalled_page": round(stall["fps_min"], 2),
        "latency_ms_p95_with_stalled_page": round(stall["latency_ms_p95"], 2),
        "source_fps": round(five["source_fps"], 2),
        "max_fps": 15.0,
        "fps_5_over_max_fps": round(five["fps_min"] / 15.0, 3),
        "encode_ms_p50": round(encode_ms, 2),
        "latency_p95_over_encode": round(max(one["latency_ms_p95"], five["latency_ms_p95"]) / encode_ms, 2),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
