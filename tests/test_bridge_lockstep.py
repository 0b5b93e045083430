"""The lockstep clock: two runtimes bridged over loopback Zenoh run on one logical fake clock, and scripted modules
whose outputs depend on timing give exactly what the same modules give in one runtime on one fake clock.

Each runtime runs in its own thread with its own event loop, as ``run_app`` runs it for ``run --fast`` (a fake clock
driven by ``FakeClock.auto``); two auto-driven fake clocks cannot share one loop (each would count the other's
settling as work). Every wait is bounded; a stuck run is stopped and fails the test.
"""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

import pytest
import structlog

from robot_runtime import Message, Module, Topic, reliable, setting
from robot_runtime.app import build_runtime, run_app
from robot_runtime.testing import Recorder, plugin, runtime_config
from robot_runtime.topics import SOURCE_ENDED, SourceEnded

pytest.importorskip("zenoh")

from robot_runtime_plugins.bridge.lockstep import Command  # noqa: E402

BRIDGE = "robot_runtime_plugins.bridge.plugin"


@dataclass(frozen=True)
class Ping(Message):
    n: int


@dataclass(frozen=True)
class Pong(Message):
    n: int
    got: float  # the echo's clock time when the ping arrived


@dataclass(frozen=True)
class Tally(Message):
    count: int  # pings the echo had received at that tick


PING = Topic("test.ping", Ping, reliable())
PONG = Topic("test.pong", Pong, reliable())
TALLY = Topic("test.tally", Tally, reliable())


@dataclass(frozen=True)
class TalkerConfig:
    count: int = setting(12, min=0)


class Talker(Module):
    """The finite source: ``count`` pings, one every 0.1 s, then the end of the source."""

    name = "talker"
    Config = TalkerConfig
    publishes = (PING, SOURCE_ENDED)

    async def start(self) -> None:
        self.n = 0
        self.ctx.every(0.1, self.tick)

    async def tick(self, t: float) -> None:
        if self.n < self.config.count:
            await self.ctx.publish(PING, Ping(self.n))
        elif self.n == self.config.count:
            await self.ctx.publish(SOURCE_ENDED, SourceEnded("talker done"))
        self.n += 1


class Listener(Module):
    """Answers some pongs at once with another ping: a chain across the bridge within one clock time."""

    name = "listener"
    subscribes = (PONG,)
    publishes = (PING,)

    async def start(self) -> None:
        self.ctx.subscribe(PONG, self.on_pong)

    async def on_pong(self, m: Pong) -> None:
        if m.n < 100 and m.n % 4 == 0:
            await self.ctx.publish(PING, Ping(100 + m.n))


class Echo(Module):
    """Replies after a delay that depends on the ping, and counts pings on a timer of its own."""

    name = "echo"
    subscribes = (PING,)
    publishes = (PONG, TALLY)

    async def start(self) -> None:
        self.count = 0
        self.ctx.subscribe(PING, self.on_ping)
        self.ctx.spawn(self.tally())

    def on_ping(self, m: Ping) -> None:
        self.count += 1
        self.ctx.spawn(self.reply(m.n, self.ctx.clock.now()))

    async def reply(self, n: int, got: float) -> None:
        await self.ctx.clock.sleep(0.03 * (n % 3))
        await self.ctx.publish(PONG, Pong(n, got))

    async def tally(self) -> None:
        await self.ctx.clock.sleep(0.005)
        async for _ in self.ctx.clock.every(0.07):
            await self.ctx.publish(TALLY, Tally(self.count))


def scripted(*modules: type) -> plugin:
    """A plugin offering some of the modules above, and the test topics."""
    return plugin(*modules, topics=[PING, PONG, TALLY])


class Side(threading.Thread):
    """One runtime as ``run --fast`` runs it, on a thread of its own; what its bus saw is in ``messages``."""

    def __init__(self, name: str, plugins: list[object], config: dict[str, Any]) -> None:
        super().__init__(name=f"runtime-{name}", daemon=True)
        self.plugins, self.config = plugins, config
        self.messages: list[tuple[str, Message]] = []
        self.code: int | None = None
        self.error: BaseException | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.rt: Any = None
        self.duration: float | None = None  # clock seconds, as run --duration
        self.rec: Recorder | None = None

    def run(self) -> None:
        async def main() -> None:
            self.loop = asyncio.get_running_loop()
            names = [p for p in self.plugins if isinstance(p, str)]
            objects = tuple(p for p in self.plugins if not isinstance(p, str))
            self.rt = build_runtime(runtime_config(names, self.config), extra=objects, core=False)
            rec = self.rec = Recorder(self.rt.bus)
            try:
                self.code = await run_app(self.rt, echo=False, duration=self.duration)
            finally:
                self.messages = list(rec.messages)

        try:
            asyncio.run(main())
        except BaseException as e:  # reported by the test
            self.error = e

    def stop(self) -> None:
        if self.loop is not None and self.rt is not None and not self.loop.is_closed():
            self.loop.call_soon_threadsafe(self.rt.request_stop, "test timeout")

    def live(self, topic: Topic[Any]) -> int:
        """How many messages of ``topic`` the running runtime's bus has seen so far."""
        return sum(1 for name, _ in list(self.rec.messages) if name == topic.name) if self.rec else 0

    def seen(self, topic: Topic[Any]) -> list[tuple[Message, float]]:
        """The messages of ``topic`` with their clock times (``t`` is not part of a message's equality)."""
        return [(m, m.t) for name, m in self.messages if name == topic.name]


def run_all(sides: list[Side], timeout: float = 60.0) -> None:
    for s in sides:
        s.start()
    for s in sides:
        s.join(timeout)
    stuck = [s.name for s in sides if s.is_alive()]
    for s in sides:
        s.stop()
    for s in sides:
        s.join(10)
    assert not stuck, f"{stuck} did not finish within {timeout} s"
    for s in sides:
        assert s.error is None, f"{s.name}: {type(s.error).__name__}: {s.error}"
        assert s.code == 0, s.name


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def split_pair(port: int, lead_clock: str = "leader", follow_clock: str = "follower") -> tuple[Side, Side]:
    ep = [f"tcp/127.0.0.1:{port}"]
    runtime = {"source": "remote", "end_linger_s": 0.5}
    common = {"namespace": f"lockstep{port}", "peer_timeout_s": 1.0}
    lead = Side("leader", [BRIDGE, scripted(Talker, Listener)], {
        "runtime": {**runtime, "plugins": [BRIDGE]},  # bridge first: its gate is on before any timer
        "bridge": {**common, "name": "lead", "listen": ep, "clock": lead_clock, "followers": ["follow"],
                   "publish": ["test.ping", "source.ended"], "subscribe": ["test.pong", "test.tally"]}})
    follow = Side("follower", [BRIDGE, scripted(Echo)], {
        "runtime": {**runtime, "plugins": [BRIDGE]},
        "bridge": {**common, "name": "follow", "connect": ep, "clock": follow_clock,
                   "publish": ["test.pong", "test.tally"], "subscribe": ["test.ping", "source.ended"]}})
    return lead, follow


def test_two_runtimes_in_lockstep_do_what_one_runtime_does():
    single = Side("single", [scripted(Talker, Listener, Echo)], {"runtime": {"end_linger_s": 0.5}})
    run_all([single])
    lead, follow = split_pair(free_port())
    run_all([follow, lead])

    pings, pongs, tallies = single.seen(PING), single.seen(PONG), single.seen(TALLY)
    assert len(pings) == len(pongs) == 12 + 3  # and the chained pings 100, 104, 108
    assert len({c.count for c, _ in tallies}) > 5  # the tally follows the pings: it depends on timing

    # each message, with its clock time, on the side that published it and on the side that received it
    assert lead.seen(PING) == pings
    assert follow.seen(PING) == pings
    assert follow.seen(PONG) == pongs
    assert lead.seen(PONG) == pongs
    assert follow.seen(TALLY) == tallies
    assert lead.seen(TALLY) == tallies
    # both stopped at the same clock time as the single runtime: the end linger after the source ended
    assert lead.rt.clock.now() == follow.rt.clock.now() == single.rt.clock.now()


def test_without_the_lockstep_the_follower_runs_on_its_own_time():
    """The same pair with clock = "off": each fake clock jumps on its own, as fast as it can, so the two runs do
    not meet (this is what the lockstep is for; it also shows that the test above can fail)."""
    lead, follow = split_pair(free_port(), "off", "off")
    follow.duration = 3.0  # its own clock: it would never see the leader's end
    run_all([follow, lead])
    single = Side("single", [scripted(Talker, Listener, Echo)], {"runtime": {"end_linger_s": 0.5}})
    run_all([single])
    assert follow.seen(TALLY) != single.seen(TALLY)
    assert follow.seen(PING) != single.seen(PING)


async def test_the_lockstep_needs_the_fake_clock():
    from robot_runtime import config as cfg

    config = cfg.load(data={"runtime": {"plugins": [BRIDGE], "source": "remote", "dashboard": "off"},
                            "bridge": {"clock": "leader", "namespace": "lockstepcheck"}})
    rt = build_runtime(config, core=False)
    await rt.start()
    try:
        err = rt.runners["bridge"].last_error
        assert rt.runners["bridge"].status == "failed"
        assert err.startswith('[bridge] clock = "leader" shares one fake clock across runtimes: run with --fast')
        assert "\n" not in err
    finally:
        await rt.shutdown()


def wait_until(pred: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.01)


def test_a_lost_follower_leaves_the_leader_going_and_a_lost_leader_stops_its_follower(logs):
    lead, follow = split_pair(free_port())
    lead.config["talker"] = {"count": 1000}  # 100 s of clock time: far longer than the test lets it run
    follow.start()
    lead.start()
    try:
        wait_until(lambda: follow.live(PING) >= 20, 30, "pings reaching the follower")
        follow.stop()  # the follower ends its run; the leader goes on alone
        follow.join(20)
        assert not follow.is_alive() and follow.error is None and follow.code == 0
        at_loss = lead.live(PING)
        wait_until(lambda: lead.live(PING) > at_loss + 50, 30, "the leader to keep going")
        assert [r["follower"] for r in logs if r["event"] == "bridge_lockstep_follower_lost"] == ["follow"]

        lead2, follow2 = split_pair(free_port())
        lead2.config["talker"] = {"count": 1000}
        follow2.start()
        lead2.start()
        try:
            wait_until(lambda: follow2.live(PING) >= 20, 30, "pings reaching the second follower")
            lead2.stop()  # now the leader ends: its follower cannot go on alone and stops cleanly
            follow2.join(20)
            assert not follow2.is_alive() and follow2.error is None and follow2.code == 0
            assert follow2.rt.stop_reason == "the lockstep leader lead was lost"
        finally:
            for s in (lead2, follow2):
                s.stop()
                s.join(20)
    finally:
        for s in (lead, follow):
            s.stop()
            s.join(20)
    assert not lead.is_alive() and lead.code == 0


def test_a_follower_joining_late_catches_up_and_then_keeps_the_leaders_time():
    lead, follow = split_pair(free_port())
    lead.config["bridge"]["followers"] = []  # the leader does not wait: its clock runs alone at first
    lead.config["talker"] = {"count": 100_000}
    lead.start()
    try:
        wait_until(lambda: lead.live(PING) >= 200, 30, "the leader running alone")
        follow.start()
        wait_until(lambda: follow.live(PING) >= 50, 30, "pings reaching the late follower")
        lead.stop()
        lead.join(20)
        follow.join(20)
    finally:
        for s in (lead, follow):
            s.stop()
            s.join(20)
    assert lead.code == 0 and follow.code == 0 and follow.error is None
    sent = {m.n: t for m, t in lead.seen(PING)}
    got = follow.seen(PING)
    assert got[0][0].n >= 200  # it missed what came before it
    print("late follower's pings (n, t there, t here):", [(m.n, sent[m.n], t) for m, t in got][:6])
    # those sent while it was joining are published once it is in, at the leader's time then; from the first ping
    # sent after it joined on, it keeps the leader's clock, to the bit
    first = next(i for i, (m, t) in enumerate(got) if t == sent[m.n])
    assert len(got) - first >= 25 and all(t > sent[m.n] for m, t in got[:first])
    assert all(t == sent[m.n] for m, t in got[first:])
    tallies = [t for _, t in follow.seen(TALLY)]
    assert tallies[0] > 20.0  # its modules (after the bridge) started once it had joined: on the leader's time


# -- the protocol alone, without Zenoh ------------------------------------------------------------------------------
class FakeNode:
    """A leader's side of the bridge: its own report, and what it sends."""

    def __init__(self, report: Any) -> None:
        self.report, self.commands, self.released = report, [], 0

    def snapshot(self, epoch: int, due: float | None) -> Any:
        return dataclasses.replace(self.report, epoch=epoch, due=due)

    def release(self) -> None:
        self.released += 1

    def send_report(self, r: Any) -> None:  # pragma: no cover - a leader does not report
        raise AssertionError("a leader does not report")

    def send_command(self, c: Any) -> None:
        self.commands.append(c)


async def test_the_leader_moves_time_only_when_nothing_is_in_flight_or_held():
    from robot_runtime_plugins.bridge.lockstep import Lockstep, Report

    node = FakeNode(Report("L", "l1", 0, None, sent={"x": 5}, sub=("y",)))
    lock = Lockstep("leader", "L", node, structlog.get_logger(), lambda: 0.25, followers=("F",), resend_s=0.01)

    def follower(epoch: int, due: float | None, got: int | None, held: int = 0) -> Report:
        return Report("F", "f1", epoch, due, {}, ("x",), {"L": {"x": got}} if got else {}, held)

    assert await lock.gate(1.0) is None  # F is not there yet: time stands still
    lock.on_report(follower(-1, None, None))
    assert node.commands[-1] == Command("L", 0, "sync", 0.25, ("F",))  # take it in: catch up with my clock
    assert await lock.gate(1.0) is None  # its report is not for this epoch yet
    lock.on_report(follower(0, 2.0, None))  # what was sent before it joined (seq 5) is not waited for
    assert await lock.gate(1.0) == 1.0
    assert node.commands[-1] == Command("L", 1, "go", 1.0, ("F",))

    node.report = dataclasses.replace(node.report, sent={"x": 6})  # the leader sent x #6 at 1.0
    lock.on_report(follower(1, 2.0, 5))  # not there yet: in flight
    n = len(node.commands)
    assert await lock.gate(3.0) is None
    assert all(c.epoch == 1 for c in node.commands[n:])  # at most a resend of the last command
    lock.on_report(follower(1, 2.0, 6, held=1))  # arrived, held: everyone delivers, at 1.0
    assert await lock.gate(3.0) is None
    assert node.commands[-1] == Command("L", 2, "deliver", None, ("F",)) and node.released == 1
    lock.on_report(follower(2, 1.5, 6))  # its handler set a timer at 1.5
    assert await lock.gate(3.0) == 1.5
    lock.peer_lost("F")  # the leader goes on alone
    assert await lock.gate(3.0) == 3.0 and node.commands[-1].to == ()


async def test_a_silent_follower_holds_the_clock_and_the_leader_says_so(logs):
    """Alive but not reporting (stuck, or busy for long): time must not move, and the log must say who it waits for."""
    from robot_runtime_plugins.bridge.lockstep import Lockstep, Report

    node = FakeNode(Report("L", "l1", 0, None))
    lock = Lockstep("leader", "L", node, structlog.get_logger(), lambda: 0.0, followers=("F",), timeout_s=0.05,
                    resend_s=0.01)
    lock.on_report(Report("F", "f1", -1, None))
    lock.on_report(Report("F", "f1", 0, 1.0))
    assert await lock.gate(1.0) == 1.0  # epoch 1 now; F never reports for it
    for _ in range(20):  # 20 resends of 10 ms: 0.2 s of wall time, four times timeout_s
        assert await lock.gate(2.0) is None
    waiting = [r for r in logs if r["event"] == "bridge_lockstep_follower_silent"]
    assert waiting and waiting[0]["followers"] == ["F"]
    assert len(waiting) < 20  # once per timeout_s, not once per round
