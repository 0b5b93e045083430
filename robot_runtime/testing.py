"""A testing kit for plugin authors, also a pytest plugin (installed as ``robot_runtime`` in ``pytest11``).

Fixtures:

* ``fake_clock`` - a :class:`~robot_runtime.clock.FakeClock` at 0;
* ``make_runtime`` - ``async with make_runtime([MyPlugin], config={...}) as h:`` starts a runtime on a fake clock
  with the given plugins (objects or names) and yields a :class:`Harness`;
* ``recorder`` - ``recorder(bus)`` collects everything published on a bus;
* ``logs`` - the structlog records emitted during the test, as dicts (``event``, ``plugin``, fields).

``async def`` tests run in a fresh event loop, no extra plugin needed. A typical test::

    async def test_greets(make_runtime):
        async with make_runtime([greeter]) as h:
            await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=1, onset=0.0))
            await h.advance(1.0)
            assert [m.text for m in h.recorder.of(GREETING)] == ["hello"]
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from typing import Any, TypeVar

import pytest
import structlog
import structlog.testing

from . import config as cfg
from .app import build_runtime
from .bus import Bus, Message, Topic
from .clock import FakeClock
from .hookspec import hookimpl
from .runtime import Runtime

M = TypeVar("M", bound=Message)


class Recorder:
    """Every message published on a bus, in order."""

    def __init__(self, bus: Bus) -> None:
        self.messages: list[tuple[str, Message]] = []
        self.close = bus.tap(lambda topic, msg: self.messages.append((topic.name, msg)))

    def of(self, topic: Topic[M]) -> list[M]:
        return [m for name, m in self.messages if name == topic.name]  # type: ignore[misc]

    def topics(self) -> list[str]:
        return [name for name, _ in self.messages]

    def clear(self) -> None:
        self.messages.clear()


class Harness:
    """A running runtime on a fake clock, with helpers to drive it."""

    def __init__(self, runtime: Runtime) -> None:
        self.runtime = runtime
        self.bus = runtime.bus
        assert isinstance(runtime.clock, FakeClock)
        self.clock: FakeClock = runtime.clock
        self.recorder = Recorder(runtime.bus)

    async def publish(self, topic: Topic[M], msg: M) -> M:
        """Publish and let every handler run before returning."""
        await self.bus.publish(topic, msg)
        await self.settle()
        return msg

    async def advance(self, dt: float) -> None:
        await self.clock.advance(dt)

    async def settle(self) -> None:
        await self.clock.settle()

    def module(self, name: str) -> Any:
        """The current instance of a module (it changes after a restart)."""
        return self.runtime.runners[name].instance

    def status(self, name: str) -> str:
        return self.runtime.runners[name].status


def runtime_config(plugin_names: Iterable[str] = (), data: dict[str, Any] | None = None,
                   overrides: Iterable[str] = ()) -> cfg.Config:
    """A config for tests: the given tables, with ``[runtime] plugins`` set to ``plugin_names``."""
    raw: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v) for k, v in (data or {}).items()}
    runtime = dict(raw.get("runtime", {}))
    runtime.setdefault("plugins", list(plugin_names))
    runtime["clock"] = "fake"
    runtime.setdefault("dashboard", "off")  # tests that want it pass the dashboard plugin or say "on"
    raw["runtime"] = runtime
    return cfg.load(data=raw, overrides=list(overrides))


class plugin:  # noqa: N801 - reads as a function at the call site: plugin(MyModule)
    """A plugin object offering the given module classes, and ``topics`` if its modules do not publish them all:
    ``make_runtime([plugin(Greeter)])``."""

    def __init__(self, *modules: type, name: str | None = None, topics: Iterable[Topic[Any]] = ()) -> None:
        self._modules = list(modules)
        self._topics = list(topics)
        self.name = name or "+".join(m.name for m in modules)

    @hookimpl
    def robot_runtime_modules(self) -> list[type]:
        return self._modules

    @hookimpl
    def robot_runtime_topics(self) -> list[Topic[Any]]:
        return self._topics


@contextlib.asynccontextmanager
async def running(plugins: Iterable[object | str] = (), config: dict[str, Any] | None = None,
                  core: bool = False, start: bool = True) -> AsyncIterator[Harness]:
    """Build and start a runtime on a fake clock; shut it down cleanly at the end.

    ``plugins`` mixes plugin objects (modules or instances with hookimpls) and names of installed plugins.
    ``core=True`` adds the ``hardware`` module and the built-in sources, as in a real run.
    """
    items = list(plugins)
    names = [p for p in items if isinstance(p, str)]
    objects = tuple(p for p in items if not isinstance(p, str))
    rt = build_runtime(runtime_config(names, config), extra=objects, core=core)
    h = Harness(rt)
    if start:
        await rt.start()
        await h.settle()
    try:
        yield h
    finally:
        await rt.shutdown()
        h.recorder.close()


# -- pytest plugin -------------------------------------------------------------------------------------------------
@pytest.fixture
def fake_clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def make_runtime() -> Callable[..., contextlib.AbstractAsyncContextManager[Harness]]:
    return running


@pytest.fixture
def recorder() -> Callable[[Bus], Recorder]:
    return Recorder


@pytest.fixture
def logs() -> Iterator[list[dict[str, Any]]]:
    # Every level: a test (or code under test) may have configured a level filter that would drop info records.
    saved = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG))
    try:
        with structlog.testing.capture_logs() as records:
            yield records
    finally:
        structlog.configure(**saved)


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> bool | None:
    """Run ``async def`` tests in a fresh event loop."""
    if not inspect.iscoroutinefunction(pyfuncitem.obj):
        return None
    names = pyfuncitem._fixtureinfo.argnames
    asyncio.run(pyfuncitem.obj(**{n: pyfuncitem.funcargs[n] for n in names}))
    return True
