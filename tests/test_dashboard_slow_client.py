"""A page that never reads must not grow the runtime's memory nor delay the bus, nor starve the other pages."""

from __future__ import annotations

import asyncio
import json
import socket
import time
import tracemalloc

import aiohttp
import numpy as np

from robot_runtime import topics as T
from robot_runtime_plugins.dashboard import plugin


def stalled_websocket(port: int) -> socket.socket:
    """Open a WebSocket to the dashboard and then never read a byte (a frozen browser tab, a dead Wi-Fi link)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    s.sendall(
        f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    return s


async def test_a_page_that_never_reads(make_runtime):
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(4)]  # ~300 kB per JPEG
    async with make_runtime([plugin], config={"dashboard": {"port": 0, "max_fps": 15, "jpeg_quality": 90}}) as h:
        d = h.module("dashboard")
        stalled = stalled_websocket(d.server.port)
        async with aiohttp.ClientSession() as s, s.ws_connect(d.url + "ws") as good:
            for _ in range(100):
                await asyncio.sleep(0.01)
                if len(d.hub.clients) == 2:
                    break
            assert len(d.hub.clients) == 2
            received = 0

            async def read_good() -> None:
                nonlocal received
                async for m in good:
                    if json.loads(m.data)["type"] == "frame":
                        received += 1

            reader = asyncio.create_task(read_good())
            tracemalloc.start()
            base = None
            worst_publish = 0.0
            n = 150
            for i in range(n):
                await h.bus.publish(T.FRAME, T.Frame(index=i, frame_time=i / 15, image=noise[i % 4]))
                t0 = time.perf_counter()
                await h.bus.publish(T.TRANSCRIPT, T.Transcript(utterance_id=i, onset=0.0, end=0.1, text="x" * 200))
                worst_publish = max(worst_publish, time.perf_counter() - t0)
                await h.advance(1 / 15)
                await asyncio.sleep(0.002)  # let the sockets move
                if i == 20:
                    base = tracemalloc.get_traced_memory()[0]
            grown = tracemalloc.get_traced_memory()[0] - base
            tracemalloc.stop()
            await asyncio.sleep(0.3)
            reader.cancel()
            slow = next(c for c in d.hub.clients if c.stats.sent < received)
            stats = h.bus.stats()
        t0 = time.perf_counter()
        await d.stop()  # the stalled page must not hold up shutdown either
        stop_s = time.perf_counter() - t0
        stalled.close()
        # the stalled page holds at most one message per view and the log; everything older was dropped, not queued
        assert slow.pending <= len(d.hub.state) + d.hub.log_size
        assert slow.stats.replaced > 50
        assert grown < 12e6, f"memory grew by {grown / 1e6:.1f} MB while a page was stalled"
        assert worst_publish < 0.05, f"a reliable publish waited {worst_publish * 1000:.0f} ms"
        assert stats["transcript"]["subscribers"]["dashboard"]["depth"] == 0
        assert received >= 0.6 * n, f"the reading page got only {received} of {n} frames"
        assert stop_s < 2.5, f"stopping the dashboard took {stop_s:.1f} s with a stalled page"
