"""Two runtimes in one process, bridged over Zenoh on loopback (peer mode, no router): what one publishes the other
receives, in order, once; peers coming and going are reported; incompatible peers are refused once.

Plus the two queues either side of Zenoh, tested without a network: what a slow link drops and what it keeps.
"""

import asyncio
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
import structlog

from robot_runtime import Message, Module, Topic, drop_oldest, latest, reliable
from robot_runtime import topics as T
from robot_runtime.testing import plugin, running

pytest.importorskip("zenoh")

from robot_runtime_plugins.bridge.inbox import Inbox  # noqa: E402
from robot_runtime_plugins.bridge.outbox import Outbox  # noqa: E402
from robot_runtime_plugins.bridge.topics import PEER  # noqa: E402

BRIDGE = "robot_runtime_plugins.bridge.plugin"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bridge(name, port, *, listen=False, publish=(), subscribe=(), **extra):
    ep = [f"tcp/127.0.0.1:{port}"]
    return {"runtime": {"source": "remote"}, "bridge": {"name": name, "namespace": f"test{port}", "publish": list(publish),
                       "subscribe": list(subscribe), "listen": ep if listen else [], "connect": [] if listen else ep,
                       "peer_timeout_s": 1.0, **extra}}


async def until(pred, timeout=10.0, what="condition"):
    """Wait on the network, in real time: a bounded poll (the runtimes' own clocks are fake)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.01)


async def linked(a, b):
    """Both bridges see each other (the subscriptions are declared before the tokens)."""
    await until(lambda: a.module("bridge").peers and b.module("bridge").peers, what="the peers to link")


async def test_reliable_messages_cross_in_order_across_topics():
    port = free_port()
    topics = ("utterance.started", "addressee.estimate", "utterance.ended", "decision")
    async with running([BRIDGE], bridge("a", port, listen=True, publish=topics)) as a, \
            running([BRIDGE], bridge("b", port, subscribe=topics)) as b:
        await linked(a, b)
        expl = T.Explanation("left", "end", saliency=np.random.default_rng(1).random((50, 50)))
        for i in range(1, 101):
            await a.publish(T.UTTERANCE_STARTED, T.UtteranceStarted(i, float(i)))
            await a.publish(T.ESTIMATE, T.Estimate(i, True, (0.1, 0.8, 0.1), 10, "xae", expl))
            await a.publish(T.UTTERANCE_ENDED, T.UtteranceEnded(i, float(i), i + 0.5))
            await a.publish(T.DECISION, T.Decision(i, "LEFT", "LEFT", "reply", reason=f"#{i}"))
        await until(lambda: len(b.recorder.of(T.DECISION)) == 100, what="100 decisions")
        sent = [(n, m.utterance_id) for n, m in a.recorder.messages if n in topics]
        got = [(n, m.utterance_id) for n, m in b.recorder.messages if n in topics]
        assert got == sent  # every message, once, in publish order across the four topics
        est = b.recorder.of(T.ESTIMATE)[-1]
        assert est.probs == (0.1, 0.8, 0.1) and np.array_equal(est.explanation.saliency, expl.saliency)
        assert [d.reason for d in b.recorder.of(T.DECISION)][:3] == ["#1", "#2", "#3"]
        assert b.recorder.of(T.DECISION)[0].seq > 0  # stamped by b's own bus


async def test_frames_cross_raw_and_as_jpeg():
    img = np.zeros((480, 640, 3), np.uint8)
    img[:, :320] = (200, 30, 10)
    for jpeg in (0, 80):
        port = free_port()
        async with running([BRIDGE], bridge("a", port, listen=True, publish=["camera.frame"], jpeg_quality=jpeg)) as a, \
                running([BRIDGE], bridge("b", port, subscribe=["camera.frame"])) as b:
            await linked(a, b)
            await a.publish(T.FRAME, T.Frame(5, 0.2, img))
            await until(lambda: b.recorder.of(T.FRAME), what="a frame")
            f = b.recorder.of(T.FRAME)[0]
            assert f.index == 5 and f.image.shape == img.shape
            assert np.abs(f.image.astype(int) - img).max() <= (0 if jpeg == 0 else 40)


async def test_a_message_never_comes_back():
    port = free_port()
    both = ["voice.say"]
    async with running([BRIDGE], bridge("a", port, listen=True, publish=both, subscribe=both)) as a, \
            running([BRIDGE], bridge("b", port, publish=both, subscribe=both)) as b:
        await linked(a, b)
        await a.publish(T.SAY, T.Say("from a"))
        await b.publish(T.SAY, T.Say("from b"))
        await until(lambda: len(a.recorder.of(T.SAY)) == 2 and len(b.recorder.of(T.SAY)) == 2, what="both says")
        await asyncio.sleep(0.3)  # an echo, if there were one, would have arrived by now
        assert sorted(m.text for m in a.recorder.of(T.SAY)) == ["from a", "from b"]
        assert sorted(m.text for m in b.recorder.of(T.SAY)) == ["from a", "from b"]
        assert a.module("bridge").outbox.counters["voice.say"].sent == 1


async def test_peers_joining_leaving_and_rejoining_are_reported():
    port = free_port()
    async with running([BRIDGE], bridge("a", port, listen=True, publish=["decision"])) as a:
        async with running([BRIDGE], bridge("b", port, subscribe=["decision"])) as b:
            await linked(a, b)
            await until(lambda: a.recorder.of(PEER), what="b joining")
        await until(lambda: len(a.recorder.of(PEER)) == 2, what="b lost")
        await a.publish(T.DECISION, T.Decision(1, "ROBOT", "ROBOT", "reply"))  # a keeps running without peers
        async with running([BRIDGE], bridge("b", port, subscribe=["decision"])) as b:
            await until(lambda: len(a.recorder.of(PEER)) == 3, what="b rejoining")
            await a.publish(T.DECISION, T.Decision(2, "ROBOT", "ROBOT", "reply"))
            await until(lambda: b.recorder.of(T.DECISION), what="a decision after the rejoin")
            assert [d.utterance_id for d in b.recorder.of(T.DECISION)] == [2]
            assert [(p.peer_id, p.status) for p in a.recorder.of(PEER)] == [("b", "joined"), ("b", "lost"),
                                                                          ("b", "joined")]
        assert a.status("bridge") == "running"


@dataclass(frozen=True)
class Ping(Message):
    n: int


@dataclass(frozen=True)
class NewPing(Message):
    n: int
    note: str = ""


NewPing.__name__ = "Ping"  # the same message in a later version of a plugin, with one more field
PING = Topic("test.ping", Ping, reliable())
NEW_PING = Topic("test.ping", NewPing, reliable())


class Pinger(Module):
    name = "pinger"
    publishes = (PING,)


class NewPinger(Module):
    name = "pinger"
    subscribes = (NEW_PING,)


async def test_an_incompatible_peer_is_refused_once_per_topic():
    port = free_port()
    async with running([BRIDGE, plugin(Pinger)], bridge("a", port, listen=True, publish=["test.ping"])) as a, \
            running([BRIDGE, plugin(NewPinger)], bridge("b", port, subscribe=["test.ping"])) as b:
        await linked(a, b)
        with structlog.testing.capture_logs() as logs:
            for i in range(3):
                await a.publish(PING, Ping(i))
            await until(lambda: b.module("bridge").refused, what="the refusal")
            await asyncio.sleep(0.2)
        refusals = [r for r in logs if r["event"] == "bridge_refused"]
        assert len(refusals) == 1
        assert refusals[0]["peer"] == "a" and refusals[0]["topic"] == "test.ping"
        assert "other fields" in refusals[0]["reason"]
        assert b.recorder.of(NEW_PING) == []


async def test_config_mistakes_are_one_line_failures():
    port = free_port()
    async with running([BRIDGE], bridge("a", port, listen=True, publish=["decisoin"])) as a:
        assert a.status("bridge") == "failed"
        assert "unknown topic 'decisoin'" in a.runtime.runners["bridge"].last_error
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        async with running([BRIDGE], bridge("a", busy, listen=True)) as a:
            err = a.runtime.runners["bridge"].last_error
            assert a.status("bridge") == "failed"
            assert f"cannot listen on tcp/127.0.0.1:{busy}: Address already in use" in err
            assert "\n" not in err and ".rs:" not in err


# -- the queues either side of Zenoh, without a network ------------------------------------------------------------
FRAMES = Topic("test.frames", Ping, latest())
RECENT = Topic("test.recent", Ping, drop_oldest(3))
CONTROL = Topic("test.control", Ping, reliable())


def stamped(n: int) -> Ping:
    m = Ping(n)
    object.__setattr__(m, "seq", n)
    return m


def test_outbox_keeps_every_reliable_message_and_only_the_newest_frames_of_a_stalled_link():
    gate, sent = threading.Event(), []

    def send(topic, msg):
        gate.wait(5)
        sent.append((topic.name, msg.n))

    box = Outbox(send)
    box.start()
    box.offer(CONTROL, stamped(1))  # taken by the sender thread, which then blocks on the gate
    deadline = time.monotonic() + 5
    while box.pending() != 1 or box._reliable:
        assert time.monotonic() < deadline
        time.sleep(0.001)
    for n in range(2, 102):  # while the link is stalled: 100 frames, 50 control messages interleaved
        box.offer(FRAMES if n % 2 else CONTROL, stamped(n))
    gate.set()
    assert box.close(5)
    frames = [n for name, n in sent if name == "test.frames"]
    control = [n for name, n in sent if name == "test.control"]
    assert control == [1, *range(2, 102, 2)]
    assert frames == [101]  # the newest frame only
    assert [n for _, n in sent] == sorted(n for _, n in sent)  # sent in publish order
    assert box.counters["test.frames"].dropped == 49


def test_outbox_signals_room_once_a_backlog_drains_to_half():
    gate, rooms = threading.Event(), []
    box = Outbox(lambda t, m: gate.wait(5), high_water=16, on_room=lambda: rooms.append(box.pending()))
    for n in range(20):  # no sender thread yet: everything stays queued
        box.offer(CONTROL, stamped(n))
    assert not box.has_room() and box.pending() == 20 and box.counters["test.control"].dropped == 0
    box.start()
    gate.set()
    assert box.close(5)
    assert len(rooms) == 1 and rooms[0] <= 9  # called once, at half the high-water mark
    assert box.has_room() and box.counters["test.control"].sent == 20


async def test_inbox_delivers_in_order_and_skips_overtaken_frames():
    loop = asyncio.get_running_loop()
    published = []

    async def publish(topic, msg):
        published.append((topic.name, msg.n))

    inbox = Inbox(loop, publish, lambda topic, msg: published.append((topic.name, msg.n)))

    def network():  # a burst arriving while the loop is busy
        for n in range(30):
            inbox.put(CONTROL if n % 3 == 0 else FRAMES if n % 3 == 1 else RECENT, Ping(n))

    t = threading.Thread(target=network)
    t.start()
    t.join()
    task = asyncio.ensure_future(inbox.drain())
    await until(lambda: inbox.pending() == 0, what="the drain")
    await asyncio.sleep(0.01)
    task.cancel()
    assert [n for name, n in published if name == "test.control"] == list(range(0, 30, 3))
    assert [n for name, n in published if name == "test.frames"] == [28]
    assert [n for name, n in published if name == "test.recent"] == [23, 26, 29]
    assert [n for _, n in published] == sorted(n for _, n in published)
    assert inbox.dropped == {"test.frames": 9, "test.recent": 7}


FLOOD = Topic("test.flood", Ping, reliable(8))


class Flooder(Module):
    name = "flooder"
    publishes = (FLOOD,)


async def test_a_reliable_flood_is_held_back_not_dropped():
    """Publishing far faster than the link: publishers wait once the outbox passes its high-water mark."""
    port = free_port()
    async with running([BRIDGE, plugin(Flooder)],
                       bridge("a", port, listen=True, publish=["test.flood"], reliable_high_water=32)) as a, \
            running([BRIDGE, plugin(Flooder)], bridge("b", port, subscribe=["test.flood"])) as b:
        await linked(a, b)
        outbox = a.module("bridge").outbox
        worst = 0
        for n in range(3000):
            await a.bus.publish(FLOOD, Ping(n))  # not a.publish: no settling, as fast as the loop goes
            worst = max(worst, len(outbox._reliable))
        await until(lambda: len(b.recorder.of(FLOOD)) == 3000, what="3000 messages")
        assert [m.n for m in b.recorder.of(FLOOD)] == list(range(3000))
        assert worst <= 32 + 8 + 1  # high water + the gate's queue + the one being handled
        assert outbox.counters["test.flood"].dropped == 0


async def test_a_restarted_bridge_reopens_its_port_and_relinks():
    port = free_port()
    async with running([BRIDGE], bridge("a", port, listen=True, publish=["decision"])) as a, \
            running([BRIDGE], bridge("b", port, subscribe=["decision"])) as b:
        await linked(a, b)
        first = a.module("bridge")
        a.runtime.module_crashed("bridge", RuntimeError("simulated crash"))
        await a.advance(1.0)  # the restart backoff, on a's fake clock
        await until(lambda: a.module("bridge") not in (None, first) and a.status("bridge") == "running",
                    what="the restart")
        await until(lambda: a.module("bridge").peers, what="the relink")
        await a.publish(T.DECISION, T.Decision(7, "ROBOT", "ROBOT", "reply"))
        await until(lambda: b.recorder.of(T.DECISION), what="a decision after the restart")
        assert b.recorder.of(T.DECISION)[0].utterance_id == 7


class SlowSink(Module):
    """A consumer slower than the link: 1 ms a message."""

    name = "flooder"
    subscribes = (FLOOD,)

    async def start(self) -> None:
        self.got: list[int] = []
        self.ctx.subscribe(FLOOD, self.on)

    async def on(self, m: Ping) -> None:
        await asyncio.sleep(0.001)  # wall-clock: stands for work the loop cannot skip
        self.got.append(m.n)


async def test_a_slow_receiver_holds_the_sender_back_end_to_end():
    port = free_port()
    async with running([BRIDGE, plugin(Flooder)],
                       bridge("a", port, listen=True, publish=["test.flood"], reliable_high_water=32)) as a, \
            running([BRIDGE, plugin(SlowSink)], bridge("b", port, subscribe=["test.flood"],
                                                       reliable_high_water=32)) as b:
        await linked(a, b)
        inbox = b.module("bridge").inbox
        worst = 0

        async def watch() -> None:
            nonlocal worst
            while True:
                worst = max(worst, inbox.pending())
                await asyncio.sleep(0.002)

        watcher = asyncio.ensure_future(watch())
        for n in range(1500):
            await a.bus.publish(FLOOD, Ping(n))
        await until(lambda: len(b.module("flooder").got) == 1500, timeout=30, what="1500 messages")
        watcher.cancel()
        assert b.module("flooder").got == list(range(1500))
        assert worst <= 32 + 2  # the receiving side's backlog stayed bounded: the sender was held back
        assert not [p for p in a.recorder.of(PEER) if p.status == "lost"]
