"""The webcam source without a webcam: a missing device is a clear error; unplugging is simulated with fakes."""

from __future__ import annotations

import asyncio
import queue
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from robot_runtime.clock import FakeClock
from robot_runtime.hardware.webcam import WebcamBackend, WebcamCamera, WebcamConfig, WebcamMicrophone
from robot_runtime.module import ModuleError


class Log:
    def __init__(self) -> None:
        self.events: list[str] = []

    def _add(self, event: str, **kw: Any) -> None:
        self.events.append(event)

    info = warning = error = debug = _add


async def until(pred: Callable[[], bool], timeout: float = 5.0) -> None:
    """Wait for a worker thread to hand something over (not for time to pass: the clock is fake)."""
    async def poll() -> None:
        while not pred():
            await asyncio.sleep(0.002)

    await asyncio.wait_for(poll(), timeout)


class FakeCapture:
    """A capture whose reads the test feeds: an image, or None for 'unplugged'."""

    def __init__(self) -> None:
        self.feed: queue.Queue[np.ndarray | None] = queue.Queue()
        self.released = False

    def read(self) -> tuple[bool, Any]:
        img = self.feed.get(timeout=10)
        return (img is not None), img

    def release(self) -> None:
        self.released = True
        self.feed.put(None)  # unblock a grabber still waiting

    def isOpened(self) -> bool:  # noqa: N802
        return True


def bgr(value: int) -> np.ndarray:
    img = np.zeros((4, 6, 3), np.uint8)
    img[..., 0] = value  # blue in BGR: must come out as the last channel in RGB
    return img


async def test_camera_that_does_not_exist_lists_what_does():
    with pytest.raises(ModuleError) as e:
        await WebcamBackend().open(WebcamConfig(camera=42), FakeClock(), Log())
    msg = str(e.value)
    assert "\n" not in msg
    assert "camera 42 cannot be opened" in msg and "cameras that exist:" in msg and "microphones:" in msg


async def test_camera_unplugged_mid_run_retries_with_backoff_and_resumes():
    clock, log = FakeClock(), Log()
    first, second = FakeCapture(), FakeCapture()
    offers = [None, None, second]  # at once and after 0.5 s nothing; after 1 s more, the camera is back
    cam = WebcamCamera(lambda: offers.pop(0), clock, log, origin=0.0, first=first)
    got: list[Any] = []

    async def consume() -> None:
        async for item in cam.images():
            got.append(item)

    task = asyncio.ensure_future(consume())
    first.feed.put(bgr(10))
    await until(lambda: len(got) == 1)
    assert got[0].image[0, 0].tolist() == [0, 0, 10]  # converted to RGB
    first.feed.put(None)  # unplugged
    await until(lambda: "camera_retry" in log.events)
    assert log.events[:2] == ["camera_lost", "camera_retry"]
    assert first.released
    await clock.advance(0.5)  # first backoff: the opener finds nothing
    await until(lambda: log.events.count("camera_retry") == 2)
    await clock.advance(0.99)
    assert "camera_reconnected" not in log.events  # the second delay doubled to 1 s
    await clock.advance(0.02)
    await until(lambda: "camera_reconnected" in log.events)
    second.feed.put(bgr(20))
    await until(lambda: len(got) == 2)
    assert got[1].image[0, 0, 2] == 20
    assert got[1].time == pytest.approx(1.51)  # the gap shows on the timeline
    await cam.close()
    second.feed.put(None)
    await asyncio.wait_for(task, 5)


class FakeStream:
    def __init__(self, on_block: Callable[[np.ndarray], None], on_end: Callable[[], None]) -> None:
        self.on_block, self.on_end = on_block, on_end
        self.started = self.closed = False

    def start(self) -> None:
        self.started = True

    def close(self) -> None:
        self.closed = True


async def test_microphone_lost_and_back():
    clock, log = FakeClock(), Log()
    streams: list[FakeStream] = []
    failures = [OSError("Error opening InputStream: Device unavailable")]

    def factory(on_block: Callable[[np.ndarray], None], on_end: Callable[[], None]) -> FakeStream:
        if len(streams) == 1 and failures:
            raise failures.pop()
        s = FakeStream(on_block, on_end)
        streams.append(s)
        return s

    mic = WebcamMicrophone(factory, clock, log, origin=0.0)
    got: list[Any] = []

    async def consume() -> None:
        async for b in mic.blocks():
            got.append(b)

    task = asyncio.ensure_future(consume())
    await until(lambda: len(streams) == 1 and streams[0].started)
    for k in range(3):
        streams[0].on_block(np.full((320, 1), k, np.int16))
    await until(lambda: len(got) == 3)
    assert [b.time for b in got] == pytest.approx([0.0, 0.02, 0.04])
    streams[0].on_end()  # PortAudio ended the stream: the device went away
    await until(lambda: "microphone_retry" in log.events)
    assert log.events[:2] == ["microphone_lost", "microphone_retry"] and streams[0].closed
    await clock.advance(0.5)
    await until(lambda: len(streams) == 2 and streams[1].started)
    streams[1].on_block(np.full((320, 1), 9, np.int16))
    await until(lambda: len(got) == 4)
    assert got[3].time == pytest.approx(0.5) and got[3].samples[0, 0] == 9
    await mic.close()
    streams[1].on_end()
    await asyncio.wait_for(task, 5)
