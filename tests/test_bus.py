"""The bus: delivery policies, counters, memory under a stalled subscriber, and the publisher never held up."""

import asyncio
import tracemalloc
from dataclasses import dataclass

import numpy as np
import pytest

from robot_runtime import FakeClock
from robot_runtime.bus import Bus, Message, Topic, drop_oldest, latest, reliable


@dataclass(frozen=True)
class Num(Message):
    n: int


@dataclass(frozen=True, eq=False)
class Img(Message):
    pixels: np.ndarray


def make_bus() -> Bus:
    return Bus(FakeClock(start=12.5))


async def test_publish_stamps_time_and_sequence_and_delivers_in_order():
    bus = make_bus()
    topic = Topic("nums", Num, reliable())
    got: list[Num] = []
    sub = bus.subscribe(topic, got.append, owner="t")
    runner = asyncio.ensure_future(sub.run())
    for i in range(5):
        await bus.publish(topic, Num(i))
    await asyncio.sleep(0)
    assert [m.n for m in got] == [0, 1, 2, 3, 4]
    assert [m.seq for m in got] == [1, 2, 3, 4, 5]
    assert all(m.t == 12.5 for m in got)
    runner.cancel()


async def test_wrong_message_type_is_refused():
    bus = make_bus()
    with pytest.raises(TypeError, match="nums"):
        await bus.publish(Topic("nums", Num), Img(np.zeros(1)))


async def test_latest_topic_with_stalled_subscriber_keeps_memory_flat_and_counts_drops():
    bus = make_bus()
    topic = Topic("frames", Img, latest())
    bus.subscribe(topic, lambda m: None, owner="stalled")  # never runs: a subscriber that is stuck
    frame = np.zeros((480, 640, 3), np.uint8)
    for _ in range(50):
        bus.publish_nowait(topic, Img(frame.copy()))
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    for _ in range(500):
        bus.publish_nowait(topic, Img(frame.copy()))
    after, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    stats = bus.stats()["frames"]["subscribers"]["stalled"]
    assert stats["depth"] == 1
    assert stats["dropped"] == 549
    assert after - before < 2 * frame.nbytes, f"memory grew by {after - before} bytes"


async def test_drop_oldest_keeps_the_newest_n():
    bus = make_bus()
    topic = Topic("recent", Num, drop_oldest(3))
    got: list[int] = []
    sub = bus.subscribe(topic, lambda m: got.append(m.n), owner="late")
    for i in range(10):
        bus.publish_nowait(topic, Num(i))
    runner = asyncio.ensure_future(sub.run())
    await asyncio.sleep(0)
    assert got == [7, 8, 9]
    assert sub.stats.dropped == 7
    runner.cancel()


async def test_reliable_topic_loses_nothing_and_makes_the_publisher_wait():
    bus = make_bus()
    topic = Topic("control", Num, reliable(4))
    got: list[int] = []

    async def slow(m: Num) -> None:
        for _ in range(3):
            await asyncio.sleep(0)
        got.append(m.n)

    sub = bus.subscribe(topic, slow, owner="slow")
    runner = asyncio.ensure_future(sub.run())
    max_depth = 0
    for i in range(200):
        await bus.publish(topic, Num(i))
        max_depth = max(max_depth, sub.depth)
    while sub.depth or sub.busy:
        await asyncio.sleep(0)
    assert got == list(range(200))
    assert max_depth <= 4 and sub.stats.dropped == 0
    assert bus.stats()["control"]["published"] == 200
    runner.cancel()


async def test_lossy_topic_never_slows_the_publisher():
    bus = make_bus()
    topic = Topic("frames", Num, latest())

    async def stuck(m: Num) -> None:
        await asyncio.Event().wait()

    sub = bus.subscribe(topic, stuck, owner="stuck")
    runner = asyncio.ensure_future(sub.run())
    for i in range(1000):
        await bus.publish(topic, Num(i))  # must not block even though the handler never returns
    assert sub.stats.dropped >= 998
    runner.cancel()


async def test_publish_nowait_refuses_reliable_topics():
    bus = make_bus()
    with pytest.raises(TypeError, match="reliable"):
        bus.publish_nowait(Topic("control", Num, reliable()), Num(1))


def test_a_topic_name_cannot_be_redefined():
    bus = make_bus()
    bus.register(Topic("x", Num, latest()))
    with pytest.raises(ValueError, match="registered twice"):
        bus.register(Topic("x", Num, reliable()))


async def test_counters_include_handler_time():
    bus = make_bus()
    topic = Topic("nums", Num)
    sub = bus.subscribe(topic, lambda m: sum(range(10000)), owner="h")
    runner = asyncio.ensure_future(sub.run())
    for i in range(3):
        await bus.publish(topic, Num(i))
    await asyncio.sleep(0)
    s = bus.stats()["nums"]
    assert s["published"] == 3 and s["subscribers"]["h"]["delivered"] == 3
    assert s["subscribers"]["h"]["handler_s"] > 0
    runner.cancel()
