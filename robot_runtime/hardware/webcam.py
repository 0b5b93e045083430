"""The ``webcam`` source: an OpenCV camera and the default microphone through sounddevice (PortAudio).

The camera is read on its own thread, which keeps only the newest frame (a live source must never queue stale
images). The microphone delivers 20 ms blocks from PortAudio's callback. Either device failing mid-run (unplugged)
is logged, retried with backoff on the runtime clock (0.5 s doubling to 5 s), and resumes; times continue from the
runtime clock, so the gap shows on the timeline. No device at start is a one-line ModuleError listing the devices
that do exist. Frame times are the clock time when the frame reaches the event loop (a few ms after capture).
"""

from __future__ import annotations

import asyncio
import contextlib
import glob
import sys
import threading
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..config import setting
from ..module import ModuleError
from .interfaces import AudioBlock, Backend, Camera, CameraImage, Devices, Microphone

BACKOFF = (0.5, 5.0)  # first retry delay, cap


class Capture(Protocol):
    """What we use of ``cv2.VideoCapture`` (tests inject a fake)."""

    def read(self) -> tuple[bool, Any]: ...

    def release(self) -> None: ...

    def isOpened(self) -> bool: ...  # noqa: N802 - OpenCV's name


@contextlib.contextmanager
def _quiet_opencv() -> Iterator[None]:
    """OpenCV logs an error line for every index it cannot open; we report missing cameras ourselves."""
    import cv2

    if not hasattr(cv2, "setLogLevel"):  # an OpenCV build without log control
        yield
        return
    old = cv2.getLogLevel()
    cv2.setLogLevel(0)  # silent
    try:
        yield
    finally:
        cv2.setLogLevel(old)


def _api() -> int:
    """V4L2 on Linux (skips the other backends' probing and their error lines), else OpenCV's choice."""
    import cv2

    return cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY


def camera_indices(limit: int = 10) -> list[int]:
    """Camera indices that open. On Linux only the /dev/video* nodes are tried, so this stays quick."""
    import cv2

    if sys.platform.startswith("linux"):
        candidates = sorted(int(p[len("/dev/video"):]) for p in glob.glob("/dev/video[0-9]*")
                            if p[len("/dev/video"):].isdigit() and int(p[len("/dev/video"):]) < limit)
    else:
        candidates = list(range(limit))
    found = []
    with _quiet_opencv():
        for i in candidates:
            cap = cv2.VideoCapture(i, _api())
            if cap.isOpened():
                found.append(i)
            cap.release()
    return found


def microphones() -> list[str]:
    """Input devices PortAudio knows, as ``"index: name"``; empty without PortAudio or devices."""
    try:
        import sounddevice as sd

        return [f"{i}: {d['name']}" for i, d in enumerate(sd.query_devices()) if d.get("max_input_channels", 0) > 0]
    except Exception:  # no PortAudio library (OSError) or no host API
        return []


def devices_line() -> str:
    cams = camera_indices()
    mics = microphones()
    return (f"cameras that exist: {', '.join(map(str, cams)) or 'none'}; "
            f"microphones: {'; '.join(mics) or 'none'}")


def open_capture(index: int, width: int, height: int, fps: float) -> Capture | None:
    import cv2

    with _quiet_opencv():
        cap = cv2.VideoCapture(index, _api())
    if not cap.isOpened():
        cap.release()
        return None
    cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
    cap.set(cv2.CAP_PROP_FPS, fps)
    return cap


class _Grabber(threading.Thread):
    """Reads a capture as fast as it delivers, keeping only the newest frame; wakes the loop on each."""

    def __init__(self, cap: Capture, wake: Callable[[], None]) -> None:
        super().__init__(name="webcam-grabber", daemon=True)
        self.cap, self.wake = cap, wake
        self.lock = threading.Lock()
        self.newest: np.ndarray | None = None
        self.failed = False
        self.running = True

    def run(self) -> None:
        while self.running:
            try:
                ok, bgr = self.cap.read()
            except Exception:  # a driver error is an unplugged camera too
                ok, bgr = False, None
            if not ok or bgr is None:
                self.failed = True
                self.wake()
                return
            with self.lock:
                self.newest = bgr
            self.wake()

    def take(self) -> np.ndarray | None:
        with self.lock:
            img, self.newest = self.newest, None
        return img


class WebcamCamera(Camera):
    """A live camera with reconnection. ``opener()`` gives a capture or None (tests inject fakes)."""

    def __init__(self, opener: Callable[[], Capture | None], clock: Any, log: Any, origin: float,
                 first: Capture | None = None) -> None:
        self.opener, self.clock, self.log, self.origin = opener, clock, log, origin
        self._cap = first
        self._grabber: _Grabber | None = None
        self._closed = False
        self.reconnects = 0

    async def images(self) -> AsyncIterator[CameraImage]:
        import cv2

        loop = asyncio.get_running_loop()
        wake = asyncio.Event()
        delay = BACKOFF[0]
        while not self._closed:
            cap, self._cap = self._cap, None
            if cap is None:
                cap = await self.clock.run_blocking(self.opener)
                if cap is None:
                    self.log.warning("camera_retry", in_s=delay)
                    await self.clock.sleep(delay)
                    delay = min(BACKOFF[1], delay * 2)
                    continue
                self.reconnects += 1
                self.log.info("camera_reconnected", reconnects=self.reconnects)
            delay = BACKOFF[0]
            g = self._grabber = _Grabber(cap, lambda: loop.call_soon_threadsafe(wake.set))
            g.start()
            try:
                while not self._closed:
                    await wake.wait()
                    wake.clear()
                    img = g.take()
                    if img is not None:
                        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                        yield CameraImage(self.clock.now() - self.origin, rgb)
                    if g.failed:
                        self.log.warning("camera_lost", retry_in_s=delay)
                        break
            finally:
                g.running = False
                await self.clock.run_blocking(g.join, 2.0)
                cap.release()
                self._grabber = None

    async def close(self) -> None:
        self._closed = True
        if self._grabber is not None:
            self._grabber.running = False
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class Stream(Protocol):
    """What we use of ``sounddevice.InputStream`` (tests inject a fake)."""

    def start(self) -> None: ...

    def close(self) -> None: ...


StreamFactory = Callable[[Callable[[np.ndarray], None], Callable[[], None]], Stream]


def sounddevice_stream(device: int | str | None, channels: int) -> StreamFactory:
    """A factory of PortAudio input streams delivering 320-sample int16 blocks at 16 kHz."""

    def make(on_block: Callable[[np.ndarray], None], on_end: Callable[[], None]) -> Stream:
        import sounddevice as sd

        def callback(indata: np.ndarray, frames: int, time: Any, status: Any) -> None:
            on_block(indata.copy())

        return sd.InputStream(samplerate=16000, blocksize=320, dtype="int16", channels=channels, device=device,
                              callback=callback, finished_callback=on_end)

    return make


class WebcamMicrophone(Microphone):
    """A live microphone with reconnection; block times count samples from the (re)start on the runtime clock."""

    def __init__(self, factory: StreamFactory, clock: Any, log: Any, origin: float, channels: int = 1) -> None:
        self.factory, self.clock, self.log, self.origin = factory, clock, log, origin
        self.channels = channels
        self._stream: Stream | None = None
        self._closed = False
        self.reconnects = 0

    async def blocks(self) -> AsyncIterator[AudioBlock]:
        loop = asyncio.get_running_loop()
        delay = BACKOFF[0]
        while not self._closed:
            q: asyncio.Queue[np.ndarray | None] = asyncio.Queue()
            try:
                stream = await self.clock.run_blocking(
                    self.factory,
                    lambda b: loop.call_soon_threadsafe(q.put_nowait, b),
                    lambda: loop.call_soon_threadsafe(q.put_nowait, None))
                await self.clock.run_blocking(stream.start)
            except Exception as e:  # PortAudio errors on a missing device
                self.log.warning("microphone_retry", error=str(e).splitlines()[0] if str(e) else type(e).__name__,
                                 in_s=delay)
                await self.clock.sleep(delay)
                delay = min(BACKOFF[1], delay * 2)
                continue
            self._stream = stream
            delay = BACKOFF[0]
            start, n = self.clock.now() - self.origin, 0
            try:
                while (block := await q.get()) is not None:
                    yield AudioBlock(start + n / 16000, block)
                    n += len(block)
            finally:
                self._stream = None
                await self.clock.run_blocking(stream.close)
            if not self._closed:
                self.reconnects += 1
                self.log.warning("microphone_lost", retry_in_s=delay)

    async def close(self) -> None:
        self._closed = True
        if self._stream is not None:
            self._stream.close()


@dataclass(frozen=True)
class WebcamConfig:
    camera: int = setting(0, min=0, max=63, help="OpenCV camera index")
    microphone: str = setting("default", help='PortAudio input: "default", a device index or name, or "none"')
    channels: int = setting(1, min=1, max=8, help="microphone channels (2 for sound localisation)")
    width: int = setting(640, min=16, max=7680)
    height: int = setting(480, min=16, max=4320)
    fps: float = setting(30.0, min=1.0, max=240.0)


class WebcamBackend(Backend):
    """``run --source webcam [--camera N]``."""

    name = "webcam"
    Config = WebcamConfig

    async def open(self, config: WebcamConfig, clock: Any, log: Any) -> Devices:
        cap = await clock.run_blocking(open_capture, config.camera, config.width, config.height, config.fps)
        if cap is None:
            raise ModuleError(f"webcam: camera {config.camera} cannot be opened; {devices_line()}")
        microphone = None
        if config.microphone != "none":
            mics = microphones()
            if not mics:
                cap.release()
                raise ModuleError(f"webcam: no microphone found (set [source.webcam] microphone = \"none\" to run "
                                  f"without sound); {devices_line()}")
            dev: int | str | None = None
            if config.microphone != "default":
                dev = int(config.microphone) if config.microphone.isdigit() else config.microphone
            factory = sounddevice_stream(dev, config.channels)
            try:  # open once now, so a device that cannot do 16 kHz x channels fails at start, not in a retry loop
                probe = await clock.run_blocking(factory, lambda b: None, lambda: None)
                await clock.run_blocking(probe.close)
            except Exception as e:
                cap.release()
                first = str(e).splitlines()[0] if str(e) else type(e).__name__
                raise ModuleError(f"webcam: microphone {config.microphone!r} cannot record 16 kHz with "
                                  f"{config.channels} channel(s) ({first}); {devices_line()}") from None
            microphone = WebcamMicrophone(factory, clock, log, clock.now(), config.channels)
        origin = clock.now()
        camera = WebcamCamera(lambda: open_capture(config.camera, config.width, config.height, config.fps),
                              clock, log, origin, first=cap)
        if microphone is not None:
            microphone.origin = origin
        return Devices(camera=camera, microphone=microphone, finite=False, extra={"name": f"camera {config.camera}"})
