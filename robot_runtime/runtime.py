"""The runtime: one event loop, one bus, the loaded modules, and the supervisor that keeps them running.

Lifecycle of a run: load plugins -> validate config -> start modules (sources last, so every subscriber is ready
before the first frame) -> run until a source ends, ``request_stop`` or a signal -> stop sources -> drain reliable
queues -> stop the other modules (they flush) -> cancel what is left.

A crash in a module (an exception in a handler or task) is logged with the module name and the message; the module
is stopped and rebuilt after a backoff on the runtime clock, doubling with each crash. After ``max_restarts`` crashes
within ``restart_window_s`` it is stopped for good and reported on ``runtime.module`` - the runtime keeps going,
unless it was the last source: then the run ends with exit code 2.
"""

from __future__ import annotations

import asyncio
import signal
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import structlog

from . import log as logsetup
from .bus import Bus
from .clock import Clock, RealClock
from .config import Config
from .module import Context, Module, ModuleError
from .plugins import PluginSet
from .topics import MODULE_STATUS, SOURCE_ENDED, STANDARD_TOPICS, ModuleStatus


@dataclass
class ModuleRunner:
    """One module's supervision state."""

    name: str
    cls: type[Module]
    config: Any
    instance: Module | None = None
    ctx: Context | None = None
    status: str = "new"
    crashes: deque[float] = field(default_factory=deque)
    restarts: int = 0
    last_error: str = ""


class Runtime:
    def __init__(self, config: Config, plugins: PluginSet, clock: Clock | None = None) -> None:
        self.config = config
        self.plugins = plugins
        self.clock: Clock = clock or RealClock()
        logsetup.bind_clock(self.clock)
        self.bus = Bus(self.clock)
        self.services: dict[str, Any] = {"runtime": self}
        self.log = structlog.get_logger("robot_runtime").bind(plugin="runtime")
        for t in STANDARD_TOPICS:
            self.bus.register(t)
        for t in plugins.topics.values():
            self.bus.register(t)
        self.runners: dict[str, ModuleRunner] = {
            name: ModuleRunner(name, cls, config.sections.get(name) or cls.Config())
            for name, cls in plugins.modules.items()
        }
        self._stop = asyncio.Event()
        self.stop_reason = ""
        self._background: set[asyncio.Task[Any]] = set()
        self._drain_s = config.runtime.shutdown_timeout_s
        self.exit_code = 0
        self.fatal_error: str | None = None
        self.bus.tap(self._watch_source_end)

    def logger(self, name: str) -> Any:
        return structlog.get_logger(name).bind(plugin=name)

    # -- module lifecycle ----------------------------------------------------------------------------------------------
    async def _start(self, r: ModuleRunner) -> bool:
        r.ctx = Context(self, r.name)
        try:
            r.instance = r.cls(r.ctx, r.config)  # a plugin's __init__ may fail too: supervised like start()
            await r.instance.start()
        except ModuleError as e:  # a clear, expected failure: one line, no traceback, module off
            r.status, r.last_error = "failed", str(e)
            self.log.error("module_unavailable", module=r.name, error=str(e))
            await self._teardown(r)
            await self._status(r, "failed", str(e))
            return False
        except Exception as e:
            self.module_crashed(r.name, e)
            return False
        r.status = "running"
        await self._status(r, "started")
        return True

    async def _teardown(self, r: ModuleRunner) -> None:
        ctx, inst = r.ctx, r.instance
        if ctx is None:
            return
        for sub in ctx.subscriptions:
            self.bus.unsubscribe(sub)
        current = asyncio.current_task()
        tasks = [t for t in ctx.tasks if t is not current]
        for t in tasks:
            t.cancel()
        if tasks:
            await asyncio.gather(*tasks, return_exceptions=True)
        if inst is not None:
            try:
                await inst.stop()
            except Exception as e:
                self.log.warning("module_stop_failed", module=r.name, error=f"{type(e).__name__}: {e}")
        r.ctx = r.instance = None

    async def _status(self, r: ModuleRunner, status: str, error: str = "") -> None:
        if MODULE_STATUS.name in self.bus.topics:
            await self.bus.publish(MODULE_STATUS, ModuleStatus(r.name, status, error, {"restarts": r.restarts}))  # type: ignore[arg-type]

    def module_crashed(self, name: str, exc: BaseException, topic: str | None = None) -> None:
        """Called by a module's context when one of its tasks raised (``topic``: in that topic's handler)."""
        r = self.runners.get(name)
        if r is None or r.status in ("crashed", "failed", "stopped", "stopping"):
            return
        r.status = "crashed"
        r.last_error = f"{type(exc).__name__}: {exc}"
        self.log.error("module_crashed", module=name, error=r.last_error, exc_info=exc,
                       **({"topic": topic} if topic else {}))
        self._spawn_background(self._restart(r), f"restart:{name}")

    async def _restart(self, r: ModuleRunner) -> None:
        await self._teardown(r)
        s = self.config.runtime
        now = self.clock.now()
        r.crashes.append(now)
        while r.crashes and now - r.crashes[0] > s.restart_window_s:
            r.crashes.popleft()
        if len(r.crashes) > s.max_restarts or self._stop.is_set():
            r.status = "failed"
            self.log.error("module_failed", module=r.name, crashes=len(r.crashes), error=r.last_error)
            await self._status(r, "failed", r.last_error)
            if r.cls.is_source and not any(x.cls.is_source and x.status == "running" for x in self.runners.values()):
                # nothing left to perceive: end the run (exit 2) rather than idle, or tick forever on a fake clock
                self.fail(r.name, f"source module {r.name} failed after {len(r.crashes)} crashes: {r.last_error}")
            return
        delay = min(10.0, s.restart_backoff_s * 2 ** (len(r.crashes) - 1))
        await self._status(r, "restarting", r.last_error)
        self.log.warning("module_restarting", module=r.name, in_s=delay, crashes=len(r.crashes))
        await self.clock.sleep(delay)
        if self._stop.is_set():
            return
        r.restarts += 1
        await self._start(r)

    # -- running -----------------------------------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Stop now (a signal, the user): reliable queues get ``shutdown_timeout_s`` to drain."""
        if not self._stop.is_set():
            self.stop_reason = reason
            self.log.info("stop_requested", reason=reason)
            self._stop.set()

    def fail(self, module: str, error: str) -> None:
        """A module says the run cannot go on (its source is missing or broken): stop with exit code 2."""
        if self.fatal_error is None:
            self.fatal_error = error
            self.exit_code = 2
            self.log.error("run_failed", module=module, error=error)
        self.request_stop(f"{module} failed")

    def _watch_source_end(self, topic: Any, msg: Any) -> None:
        if topic.name == SOURCE_ENDED.name and not self._stop.is_set():
            self._spawn_background(self._finish(msg.reason), "finish")

    async def _finish(self, reason: str) -> None:
        """A finite source ran out: let pending timers fire (decisions after the last utterance), then stop,
        giving queued work (a last transcription, a final estimate) ``end_drain_s`` to complete."""
        await self.clock.sleep(self.config.runtime.end_linger_s)
        self._drain_s = self.config.runtime.end_drain_s
        self.request_stop(reason)

    def _spawn_background(self, coro: Any, name: str) -> None:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    async def start(self) -> None:
        order = sorted(self.runners.values(), key=lambda r: r.cls.is_source)  # sources last
        for r in order:
            await self._start(r)

    async def wait(self, timeout: float | None = None) -> None:
        """Until something asks to stop (or ``timeout`` seconds of clock time pass)."""
        if timeout is None:
            await self._stop.wait()
            return
        sleeper = asyncio.ensure_future(self.clock.sleep(timeout))
        stopper = asyncio.ensure_future(self._stop.wait())
        await asyncio.wait({sleeper, stopper}, return_when=asyncio.FIRST_COMPLETED)
        sleeper.cancel()
        stopper.cancel()
        if not self._stop.is_set():
            self.request_stop(f"{timeout:g} s of clock time passed")  # so the log says why the run ended

    async def drain(self, timeout_s: float) -> bool:
        """Wait until no reliable message is queued or being handled; ``timeout_s`` is wall time (a shutdown promise)."""
        deadline = time.monotonic() + timeout_s  # wall-clock: shutdown must end within 2 s of real time
        while self.bus.pending_reliable():
            if time.monotonic() > deadline:  # wall-clock: as above
                self.log.warning("drain_timeout", pending=self.bus.pending_reliable())
                return False
            await asyncio.sleep(0.001)  # wall-clock: polling the queues, not waiting for clock time
        return True

    async def shutdown(self) -> None:
        self._stop.set()
        sources = [r for r in self.runners.values() if r.cls.is_source]
        others = [r for r in self.runners.values() if not r.cls.is_source]
        for r in sources:
            r.status = "stopping"
            await self._teardown(r)
        await self.drain(self._drain_s)
        for r in reversed(others):
            r.status = "stopping"
            await self._teardown(r)
        for t in list(self._background):
            t.cancel()
        for r in self.runners.values():
            r.status = "stopped" if r.status == "stopping" else r.status

    async def run(self, duration: float | None = None, handle_signals: bool = True) -> int:
        """Start, wait for a stop (source end, signal, ``duration``), shut down. Returns the exit code."""
        loop = asyncio.get_running_loop()
        installed: list[int] = []
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.add_signal_handler(sig, self.request_stop, signal.Signals(sig).name)
                    installed.append(sig)
                except (NotImplementedError, RuntimeError, ValueError):
                    pass
        try:
            await self.start()
            await self.wait(duration)
        finally:
            await self.shutdown()
            for sig in installed:
                loop.remove_signal_handler(sig)
        return self.exit_code
