"""Supervision and lifecycle: a crashing module is restarted, the others keep their cadence, shutdown drains."""

from dataclasses import dataclass

import pytest

from robot_runtime import Message, Module, ModuleError, Topic, latest, reliable, setting
from robot_runtime.hookspec import hookimpl
from robot_runtime.testing import plugin
from robot_runtime.topics import MODULE_STATUS


@dataclass(frozen=True)
class Tick(Message):
    n: int


TICKS = Topic("test.ticks", Tick, reliable())
POKE = Topic("test.poke", Tick, reliable())


class Metronome(Module):
    """Publishes at 12.5 Hz."""

    name = "metronome"
    publishes = (TICKS,)

    async def start(self) -> None:
        self.n = 0
        self.ctx.every(0.08, self.tick)

    async def tick(self, t: float) -> None:
        self.n += 1
        await self.ctx.publish(TICKS, Tick(self.n))


class Fragile(Module):
    """Raises on every poke; counts its starts on the class so restarts are visible."""

    name = "fragile"
    subscribes = (POKE,)
    starts = 0

    async def start(self) -> None:
        type(self).starts += 1
        self.ctx.subscribe(POKE, self.on_poke)

    async def on_poke(self, msg: Tick) -> None:
        raise RuntimeError(f"bad poke {msg.n}")


class Sink(Module):
    """Collects reliable ticks slowly, to check that shutdown drains them."""

    name = "sink"
    got: list[int] = []

    async def start(self) -> None:
        type(self).got = []
        self.ctx.subscribe(TICKS, self.on_tick)

    async def on_tick(self, msg: Tick) -> None:
        await self.ctx.clock.sleep(0.001)
        self.got.append(msg.n)


async def test_crashing_module_is_restarted_with_backoff_and_others_keep_their_cadence(make_runtime, logs):
    Fragile.starts = 0
    async with make_runtime([plugin(Metronome, Fragile)]) as h:
        await h.publish(POKE, Tick(1))
        assert h.status("fragile") == "crashed"
        crash = next(r for r in logs if r["event"] == "module_crashed")
        assert (crash["module"], crash["topic"], crash["error"]) == ("fragile", "test.poke", "RuntimeError: bad poke 1")
        await h.advance(0.6)  # first backoff is 0.5 s
        assert h.status("fragile") == "running" and Fragile.starts == 2
        await h.advance(10.0 - 0.6)
        ticks = h.recorder.of(TICKS)
        assert len(ticks) == 126  # t = 0, 0.08, ..., 10.0: the crash did not disturb the metronome
        statuses = [(m.module, m.status) for m in h.recorder.of(MODULE_STATUS)]
        assert ("fragile", "restarting") in statuses and statuses.count(("fragile", "started")) == 2
        assert "bad poke 1" in h.runtime.runners["fragile"].last_error


async def test_module_crashing_too_often_is_stopped_not_the_runtime(make_runtime):
    Fragile.starts = 0
    cfg = {"runtime": {"max_restarts": 2, "restart_window_s": 60.0}}
    async with make_runtime([plugin(Metronome, Fragile)], config=cfg) as h:
        for i in range(3):
            await h.publish(POKE, Tick(i))
            await h.advance(5.0)
        assert h.status("fragile") == "failed"
        assert Fragile.starts == 3
        assert ("fragile", "failed") in [(m.module, m.status) for m in h.recorder.of(MODULE_STATUS)]
        assert h.status("metronome") == "running"
        n = len(h.recorder.of(TICKS))
        await h.advance(1.0)
        assert len(h.recorder.of(TICKS)) == n + 12 or len(h.recorder.of(TICKS)) == n + 13


class SourceMetronome(Metronome):
    name = "source_metronome"
    is_source = True


class FragileSource(Fragile):
    name = "fragile_source"
    is_source = True


async def test_the_last_source_failing_for_good_ends_the_run_with_exit_code_2(make_runtime):
    """Without a source nothing more can happen; on a fake clock the other timers would tick forever."""
    FragileSource.starts = 0
    cfg = {"runtime": {"max_restarts": 1, "restart_window_s": 60.0}}
    async with make_runtime([plugin(Metronome, FragileSource)], config=cfg) as h:
        await h.publish(POKE, Tick(1))
        await h.advance(5.0)
        assert h.status("fragile_source") == "running" and not h.runtime._stop.is_set()  # restarted once
        await h.publish(POKE, Tick(2))
        await h.advance(5.0)
        assert h.status("fragile_source") == "failed"
        assert h.runtime._stop.is_set() and h.runtime.exit_code == 2
        assert "fragile_source failed after 2 crashes: RuntimeError: bad poke 2" in h.runtime.fatal_error


async def test_shutdown_stops_sources_first_then_delivers_every_reliable_message(make_runtime):
    async with make_runtime([plugin(SourceMetronome, Sink)]) as h:
        await h.advance(2.0)
        h.clock.auto()  # the sink sleeps on the clock while draining
    published = len(h.recorder.of(TICKS))
    assert published >= 26
    assert Sink.got == list(range(1, published + 1))


class NeedsWeights(Module):
    name = "needs_weights"

    async def start(self) -> None:
        raise ModuleError("no weights at /nowhere.pt: run `tools/get_weights.sh`")


async def test_module_error_at_start_disables_that_module_only(make_runtime):
    async with make_runtime([plugin(Metronome, NeedsWeights)]) as h:
        assert h.status("needs_weights") == "failed"
        assert "no weights" in h.runtime.runners["needs_weights"].last_error
        await h.advance(0.5)
        assert h.status("metronome") == "running" and len(h.recorder.of(TICKS)) == 7


class BrokenInit(Module):
    name = "broken_init"

    def __init__(self, *args: object) -> None:
        raise RuntimeError("boom in __init__")


async def test_a_module_failing_in_its_constructor_is_supervised_and_named(make_runtime, logs):
    async with make_runtime([plugin(Metronome, BrokenInit)]) as h:
        assert h.status("broken_init") != "running"
        await h.advance(0.5)
        assert h.status("metronome") == "running" and len(h.recorder.of(TICKS)) == 7
    crashed = [r for r in logs if r["event"] == "module_crashed"]
    assert crashed and crashed[0]["module"] == "broken_init" and "boom in __init__" in crashed[0]["error"]


@dataclass(frozen=True)
class GainConfig:
    gain: float = setting(1.0, min=0.0, max=10.0)


class Gain(Module):
    name = "gain"
    Config = GainConfig


async def test_module_gets_its_validated_config_table(make_runtime):
    async with make_runtime([plugin(Gain)], config={"gain": {"gain": 2}}) as h:
        assert h.module("gain").config == GainConfig(gain=2.0)


async def test_config_errors_name_the_key(make_runtime):
    from robot_runtime.config import ConfigError

    with pytest.raises(ConfigError, match=r"\[gain\] unknown key 'gian' \(did you mean 'gain'\?\)"):
        async with make_runtime([plugin(Gain)], config={"gain": {"gian": 2}}):
            pass
    with pytest.raises(ConfigError, match=r"\[gain\] gain must be <= 10.0"):
        async with make_runtime([plugin(Gain)], config={"gain": {"gain": 11}}):
            pass
    with pytest.raises(ConfigError, match=r"\[gain\] gain must be float, got 'x'"):
        async with make_runtime([plugin(Gain)], config={"gain": {"gain": "x"}}):
            pass
    with pytest.raises(ConfigError, match=r"\[gian\] belongs to no loaded plugin"):
        async with make_runtime([plugin(Gain)], config={"gian": {"gain": 1}}):
            pass


async def test_unknown_plugin_name_is_a_clear_error(make_runtime):
    from robot_runtime.plugins import PluginError

    with pytest.raises(PluginError, match="unknown plugin 'no_such_plugin'"):
        async with make_runtime(["no_such_plugin"]):
            pass


class NeedsAMissingPackage:
    """A plugin whose hook imports its library lazily, as the built-in plugins do, and the library is absent."""

    name = "lazy"

    @staticmethod
    @hookimpl
    def robot_runtime_modules() -> list[type]:
        import robot_runtime_no_such_package  # noqa: F401

        return []


class RaisesInItsHook(NeedsAMissingPackage):
    @staticmethod
    @hookimpl
    def robot_runtime_modules() -> list[type]:
        raise ValueError("bad table")


@pytest.mark.parametrize("broken, message", [
    (NeedsAMissingPackage, "plugin 'lazy' needs the package 'robot_runtime_no_such_package', which is not installed"),
    (RaisesInItsHook, "plugin 'lazy' failed in robot_runtime_modules: ValueError: bad table"),
])
async def test_a_plugin_failing_in_its_hook_is_named(make_runtime, broken, message):
    from robot_runtime.plugins import PluginError

    with pytest.raises(PluginError) as e:
        async with make_runtime([broken]):
            pass
    assert str(e.value).startswith(message)


async def test_a_test_plugin_can_define_topics_no_module_publishes(make_runtime):
    lossy = Topic("test.lossy", Tick, latest())
    async with make_runtime([plugin(Metronome)]) as h:
        assert "test.lossy" not in h.runtime.bus.topics
    async with make_runtime([plugin(Metronome, topics=[lossy])]) as h:
        assert h.runtime.bus.topics["test.lossy"] is lossy  # known to the bus, with its policy, before any use


async def test_run_with_a_duration_stops_on_clock_time_and_says_why(make_runtime, logs):
    async with make_runtime([plugin(SourceMetronome)], start=False) as h:
        h.clock.auto()
        assert await h.runtime.run(duration=2.0, handle_signals=False) == 0
        assert h.clock.now() == pytest.approx(2.0)
        assert 24 <= len(h.recorder.of(TICKS)) <= 26  # 12.5 Hz for 2 s of clock time
        assert h.runtime.stop_reason == "2 s of clock time passed"
    assert [r["reason"] for r in logs if r["event"] == "stop_requested"] == ["2 s of clock time passed"]


@pytest.fixture
def warning_level_logging():
    """What an earlier in-process CLI call leaves behind: logging configured at warning level."""
    import structlog

    from robot_runtime import log as logsetup

    saved = structlog.get_config()
    logsetup.configure("warning")
    yield
    structlog.configure(**saved)


def test_the_logs_fixture_sees_info_records_whatever_level_was_configured_before(warning_level_logging, logs):
    import structlog

    structlog.get_logger("test").info("an_info_record", n=1)
    assert [(r["event"], r["log_level"]) for r in logs] == [("an_info_record", "info")]
