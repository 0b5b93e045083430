"""What a plugin's module is, and the context the runtime hands it.

A module is a class with a name, a config dataclass, the topics it publishes and subscribes to, and ``start`` /
``stop``. The runtime builds one instance per run (and a fresh one after each crash), passing a :class:`Context`
that is the module's whole window on the world: clock, bus, timers, worker threads, services and its logger.
"""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

from .bus import Handler, Message, Subscription, Topic
from .clock import Clock
from .errors import UserError

if TYPE_CHECKING:  # pragma: no cover
    from .runtime import Runtime

M = TypeVar("M", bound=Message)
T = TypeVar("T")


@dataclass(frozen=True)
class NoConfig:
    """For modules without settings."""


class Module:
    """Base class of every module. Subclasses set the class attributes and override ``start``/``stop``.

    ``start`` subscribes, starts timers and returns quickly; long-running work goes in :meth:`Context.spawn` or
    :meth:`Context.every`, which the runtime supervises. ``stop`` releases resources and flushes outputs.
    """

    name: ClassVar[str] = ""
    Config: ClassVar[type] = NoConfig
    publishes: ClassVar[tuple[Topic[Any], ...]] = ()
    subscribes: ClassVar[tuple[Topic[Any], ...]] = ()
    is_source: ClassVar[bool] = False  # sources stop first at shutdown, so queues can drain behind them

    def __init__(self, ctx: Context, config: Any) -> None:
        self.ctx = ctx
        self.config = config

    async def start(self) -> None:
        """Subscribe and start timers. Raise :class:`ModuleError` for a clear failure at start."""

    async def stop(self) -> None:
        """Release resources and flush. Called on shutdown and before a restart after a crash."""


class ModuleError(UserError):
    """A failure the user can act on (missing weights, missing device). Logged as one line, without a traceback."""


class Context:
    """A module's handle on the runtime. Every task started through it is supervised."""

    def __init__(self, runtime: Runtime, name: str) -> None:
        self._rt = runtime
        self.name = name
        self.clock: Clock = runtime.clock
        self.log = runtime.logger(name)
        self.tasks: set[asyncio.Task[Any]] = set()
        self.subscriptions: list[Subscription] = []

    # -- bus ------------------------------------------------------------------------------------------------------
    async def publish(self, topic: Topic[M], msg: M) -> M:
        return await self._rt.bus.publish(topic, msg)

    def publish_nowait(self, topic: Topic[M], msg: M) -> M:
        return self._rt.bus.publish_nowait(topic, msg)

    def subscribe(self, topic: Topic[M], handler: Callable[[M], Awaitable[None] | None]) -> Subscription:
        """Call ``handler`` for each message of ``topic``, from this module's own queue."""
        h: Handler = handler
        sub = self._rt.bus.subscribe(topic, h, owner=self.name)
        self.subscriptions.append(sub)
        self.spawn(sub.run(), name=f"{self.name}<-{topic.name}")
        return sub

    # -- tasks ------------------------------------------------------------------------------------------------------
    def spawn(self, coro: Coroutine[Any, Any, Any], name: str | None = None) -> asyncio.Task[Any]:
        """Run a coroutine under supervision: if it raises, the module is restarted."""
        task = asyncio.get_running_loop().create_task(coro, name=name or f"{self.name}:task")
        self.tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def every(self, period: float, fn: Callable[[float], Awaitable[None] | None], name: str | None = None) -> None:
        """Call ``fn(t)`` every ``period`` seconds of clock time, on a fixed grid."""

        async def tick() -> None:
            async for t in self.clock.every(period):
                r = fn(t)
                if r is not None and inspect.isawaitable(r):
                    await r

        self.spawn(tick(), name=name or f"{self.name}:every({period})")

    async def run_blocking(self, fn: Callable[..., T], *args: Any) -> T:
        """Run CPU-heavy or blocking work on a worker thread; the loop keeps serving other modules."""
        return await self.clock.run_blocking(fn, *args)

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self.tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            where = task.get_name()  # "<module><-<topic>" for a subscription's handler
            topic = where.partition("<-")[2] or None
            self._rt.module_crashed(self.name, task.exception(), topic=topic)

    # -- services ------------------------------------------------------------------------------------------------
    def provide(self, name: str, service: object) -> None:
        """Offer an object to other modules (spatial memory offers its queries this way)."""
        self._rt.services[name] = service

    def service(self, name: str) -> Any:
        """An object another module provided, or None if that module is not running."""
        return self._rt.services.get(name)

    # -- runtime ---------------------------------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Ask the runtime to shut down cleanly (a finite source ran out, the user asked)."""
        self._rt.request_stop(reason)

    def modules(self) -> dict[str, type[Module]]:
        """The module classes of this run, by name (their topics draw the architecture view)."""
        return dict(self._rt.plugins.modules)

    @property
    def hooks(self) -> Any:
        """The plugins' hook relay, to collect contributions such as dashboard panels."""
        return self._rt.plugins.hook

    def fail_run(self, error: str) -> None:
        """End the whole run with exit code 2 and this one-line error (a source that cannot be opened or read)."""
        self._rt.fail(self.name, error)

    @property
    def runtime_config(self) -> Any:
        """The ``[runtime]`` table, read-only (source name, paths)."""
        return self._rt.config.runtime

    def config_of(self, section: str) -> Any:
        """Another section's validated config (a source backend reads ``[source.<name>]``)."""
        return self._rt.config.section(section)
