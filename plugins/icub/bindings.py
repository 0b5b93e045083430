"""``transport = "yarp"``: the same devices over the official YARP Python bindings (``import yarp``).

For labs that already have the bindings (conda's robotology channel or a source build). NOT TESTED in this
repository: the bindings are not installable from PyPI, so neither CI nor the test suite can import them. The
device classes (face mapping, gaze sign, speech polling) are the ones the pure-Python transport uses and tests;
only the ports underneath differ: blocking YARP calls run on worker threads through the runtime clock.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import numpy as np

from robot_runtime.hardware.interfaces import Camera, CameraImage, Devices
from robot_runtime.module import ModuleError

from .bottle import from_text
from .devices import ICubFace, ICubHead, ICubVoice


def _import_yarp() -> Any:
    try:
        import yarp  # type: ignore[import-not-found]
    except ImportError as e:
        raise ModuleError(f"[source.icub] transport = 'yarp' needs the official YARP Python bindings ({e}); "
                          "install them from conda (robotology) or use transport = 'python'") from None
    return yarp


class BindingsCommands:
    """The :class:`~.text_port.TextPort` interface (ordered queue, never dropping) over a ``yarp.Port``."""

    def __init__(self, yarp: Any, target: str, me: str, clock: Any, log: Any) -> None:
        self.yarp, self.target, self.me, self.clock, self.log = yarp, target, me, clock, log
        self.port = yarp.Port()
        self.queue: asyncio.Queue[tuple[str, bool, asyncio.Future[Any]]] = asyncio.Queue()
        self._task: asyncio.Task[None] | None = None
        self._idle = asyncio.Event()
        self._idle.set()
        self._pending = 0

    async def open(self) -> None:
        if not self.port.open(self.me) or not self.yarp.Network.connect(self.me, self.target):
            raise ModuleError(f"[source.icub] cannot connect {self.me} to YARP port {self.target}")
        self._task = asyncio.get_running_loop().create_task(self._run())

    def send(self, values: Any, *, reply: bool = True) -> asyncio.Future[Any]:
        from .bottle import to_text

        text = values if isinstance(values, str) else to_text(values)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending += 1
        self._idle.clear()
        self.queue.put_nowait((text, reply, fut))
        return fut

    async def call(self, values: Any) -> Any:
        return await self.send(values, reply=True)

    def _write(self, text: str, reply: bool) -> str | None:
        cmd = self.yarp.Bottle()
        cmd.fromString(text)
        if not reply:
            self.port.write(cmd)
            return None
        answer = self.yarp.Bottle()
        self.port.write(cmd, answer)
        return str(answer.toString())

    async def _run(self) -> None:
        while True:
            text, reply, fut = await self.queue.get()
            delay = 0.25
            while True:
                try:
                    answer = await self.clock.run_blocking(self._write, text, reply)
                    break
                except Exception as e:  # the bindings raise little; keep the command and retry
                    self.log.warning("yarp_connection_lost", port=self.target, error=str(e), retry_in_s=delay)
                    await self.clock.sleep(delay)
                    delay = min(delay * 2, 8.0)
                    self.yarp.Network.connect(self.me, self.target)
            if not fut.done():
                fut.set_result(from_text(answer) if answer is not None else None)
            self._pending -= 1
            if self._pending == 0:
                self._idle.set()

    async def flush(self) -> None:
        await self._idle.wait()

    async def close(self, flush_timeout: float = 2.0) -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._idle.wait(), flush_timeout)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self.port.close()


class BindingsCamera(Camera):
    def __init__(self, yarp: Any, source: str, me: str, clock: Any) -> None:
        self.yarp, self.clock, self.t0 = yarp, clock, clock.now()
        self.port = yarp.BufferedPortImageRgb()  # keeps the newest image, like our InputPort
        if not self.port.open(me) or not yarp.Network.connect(source, me):
            raise ModuleError(f"[source.icub] cannot connect YARP port {source} to {me}")

    def _read(self) -> np.ndarray | None:
        img = self.port.read(True)
        if img is None:
            return None
        w, h = img.width(), img.height()
        out = np.empty((h, w, 3), np.uint8)
        view = self.yarp.ImageRgb()
        view.resize(w, h)
        view.setExternal(out.data, w, h)
        view.copy(img)
        return out

    async def images(self) -> AsyncIterator[CameraImage]:
        while True:
            arr = await asyncio.to_thread(self._read)  # a live wait, not work: the fake clock need not hold
            if arr is None:
                return
            yield CameraImage(self.clock.now() - self.t0, arr)

    async def close(self) -> None:
        self.port.interrupt()
        self.port.close()


class BindingsHead(ICubHead):
    def __init__(self, yarp: Any, rpc: BindingsCommands, angles_port: str, me: str, **kw: Any) -> None:
        super().__init__(rpc, None, **kw)  # type: ignore[arg-type]
        self.angles_in = None
        self._state: tuple[float, float] | None = None
        if angles_port:
            self.angles_in = yarp.BufferedPortVector()
            if not self.angles_in.open(me) or not yarp.Network.connect(angles_port, me):
                raise ModuleError(f"[source.icub] cannot connect YARP port {angles_port} to {me}")

    def orientation(self) -> tuple[float, float]:
        if self.angles_in is not None:
            v = self.angles_in.read(False)
            if v is not None and v.size() >= 2:
                self._state = (-float(v.get(0)), float(v.get(1)))
        return self._state if self._state is not None else self._last_cmd

    async def close(self) -> None:
        await super().close()
        if self.angles_in is not None:
            self.angles_in.close()


async def open_with_bindings(c: Any, clock: Any, log: Any) -> Devices:
    yarp = _import_yarp()
    yarp.Network.init()
    if hasattr(yarp.Network, "setNameServerContact") and hasattr(yarp, "Contact"):
        with contextlib.suppress(Exception):
            yarp.Network.setNameServerContact(yarp.Contact(c.nameserver_host, c.nameserver_port))
    if not yarp.Network.checkNetwork(c.timeout_s):
        raise ModuleError(f"[source.icub] YARP name server not reachable at {c.nameserver_host}:{c.nameserver_port}")
    for name in (c.camera_port, c.gaze_rpc, c.head_state_port, c.face_port, c.speech_port, c.speech_rpc):
        if name and not yarp.Network.exists(name):
            raise ModuleError(f"[source.icub] YARP port {name} is not registered with the name server")
    me = c.local_prefix.rstrip("/")

    async def commands(target: str, suffix: str) -> BindingsCommands:
        port = BindingsCommands(yarp, target, f"{me}/{suffix}", clock, log)
        await port.open()
        return port

    devices = Devices(finite=False, camera_on_head=True, extra={"yarp_transport": "bindings"})
    if c.camera_port:
        devices.camera = BindingsCamera(yarp, c.camera_port, f"{me}/cam:i", clock)
    if c.audio_port:
        log.warning("icub_bindings_no_audio", reason="the bindings transport reads no microphone; use transport=python")
    if c.gaze_rpc:
        devices.head = BindingsHead(yarp, await commands(c.gaze_rpc, "gaze:rpc"), c.head_state_port,
                                    f"{me}/angles:i", vergence=c.gaze_vergence_deg, camera=c.camera_side,
                                    fov=(c.fov_h_deg, c.fov_v_deg))
    if c.face_port:
        leds = {"green": c.led_green, "red": c.led_red, "white": c.led_white, "off": c.led_off}
        devices.face = ICubFace(await commands(c.face_port, "face:o"), leds)  # type: ignore[arg-type]
    if c.speech_port:
        rpc = await commands(c.speech_rpc, "speech:rpc") if c.speech_rpc else None
        devices.voice = ICubVoice(await commands(c.speech_port, "speech:o"), rpc, clock)  # type: ignore[arg-type]
    return devices
