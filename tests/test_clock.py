"""The clocks: fake time moves only when told, jumps when idle, and ticks on a fixed grid."""

import asyncio
import time

import pytest

from robot_runtime.clock import FakeClock, RealClock, wait_for


async def test_fake_clock_only_moves_when_told():
    clock = FakeClock()
    woke: list[float] = []

    async def sleeper():
        await clock.sleep(5.0)
        woke.append(clock.now())

    task = asyncio.ensure_future(sleeper())
    await clock.advance(4.9)
    assert woke == [] and clock.now() == pytest.approx(4.9)
    await clock.advance(0.2)
    assert woke == [5.0]
    assert clock.now() == pytest.approx(5.1)
    await task


async def test_timers_fire_in_time_order_then_insertion_order():
    clock = FakeClock()
    order: list[str] = []

    async def at(t: float, name: str):
        await clock.sleep_until(t)
        order.append(name)

    tasks = [asyncio.ensure_future(at(t, n)) for t, n in [(3, "c"), (1, "a"), (2, "b1"), (2, "b2")]]
    await clock.advance(10)
    assert order == ["a", "b1", "b2", "c"]
    await asyncio.gather(*tasks)


async def test_sixty_seconds_of_three_periodic_publishers_in_under_a_second():
    clock = FakeClock()
    counts = {12.5: 0, 2.0: 0, 50.0: 0}

    async def ticker(hz: float):
        async for t in clock.every(1 / hz):
            if t >= 60.0 - 1e-9:
                return
            counts[hz] += 1

    wall = time.perf_counter()
    driver = clock.auto()
    await asyncio.gather(*(ticker(hz) for hz in counts))
    driver.cancel()
    elapsed = time.perf_counter() - wall
    assert counts == {12.5: 750, 2.0: 120, 50.0: 3000}
    assert elapsed < 1.0, f"60 s of fake time took {elapsed:.2f} s of wall time"


async def test_every_skips_missed_ticks_instead_of_bursting():
    clock = FakeClock()
    ticks: list[float] = []

    async def slow():
        async for t in clock.every(1.0):
            ticks.append(t)
            if len(ticks) == 1:
                await clock.sleep(3.5)  # a consumer that falls 3 periods behind
            if len(ticks) == 3:
                return

    await asyncio.gather(slow(), clock.advance(10))
    # ticks 1 and 2 are skipped; the most recent missed one (3) fires once, late, then the grid resumes
    assert ticks == [0.0, 3.0, 4.0]


async def test_run_blocking_holds_fake_time_until_the_thread_is_done():
    clock = FakeClock()
    driver = clock.auto()
    seen: list[float] = []

    def work():
        time.sleep(0.05)  # real work on a worker thread; fake time must not run ahead meanwhile
        return 42

    async def timer():
        await clock.sleep(100)
        seen.append(clock.now())

    t = asyncio.ensure_future(timer())
    assert await clock.run_blocking(work) == 42
    assert seen == [] or seen == [100.0]
    start_ok = clock.now()
    await t
    driver.cancel()
    assert start_ok == 0.0


async def test_wait_for_times_out_on_clock_time():
    clock = FakeClock()
    driver = clock.auto()
    with pytest.raises(TimeoutError):
        await wait_for(clock, asyncio.Event().wait(), 30.0)
    assert clock.now() == pytest.approx(30.0)
    driver.cancel()


async def test_real_clock_starts_at_zero_and_sleeps():
    clock = RealClock()
    t0 = clock.now()
    await clock.sleep(0.01)
    assert 0.0 <= t0 < 0.05 and clock.now() >= t0 + 0.009


async def test_two_tasks_can_settle_and_advance_at_once():
    """A test and a simulated sensor both driving the fake clock must not wait on each other forever."""
    clock = FakeClock()
    ticks = 0

    async def camera():
        nonlocal ticks
        while True:
            ticks += 1
            await clock.advance(0.08)

    task = asyncio.ensure_future(camera())
    for _ in range(20):
        await asyncio.wait_for(clock.settle(), timeout=2.0)
    task.cancel()
    assert ticks >= 1


async def test_a_gate_decides_when_and_where_the_fake_clock_moves():
    """The lockstep hook: the driver asks the gate before each jump; None means ask again, a time may be earlier
    than the local timer (another process's timer), never later."""
    clock = FakeClock()
    asked: list[float | None] = []
    answers = iter([None, 0.5, 2.0, 7.0])
    out_of_answers = asyncio.Event()

    async def gate(due):
        asked.append(due)
        try:
            return next(answers)
        except StopIteration:
            out_of_answers.set()
            await asyncio.Event().wait()  # the gate blocks: time stands still

    clock.gate = gate
    woke = []

    async def sleeper():
        await clock.sleep_until(2.0)
        woke.append(clock.now())
        await clock.sleep_until(5.0)
        woke.append(clock.now())

    task = asyncio.ensure_future(sleeper())
    driver = clock.auto()
    await asyncio.wait_for(out_of_answers.wait(), 5)  # wall-clock bound only; the test never waits on it
    driver.cancel()
    task.cancel()
    # asked at 2.0 (None: again), 2.0 (-> 0.5, nothing fires), 2.0 (-> 2.0 fires), 5.0 (-> 7.0 clamped to 5.0),
    # then None (no timers left)
    assert asked == [2.0, 2.0, 2.0, 5.0, None]
    assert woke == [2.0, 5.0]
    assert clock.now() == 5.0


async def test_iterate_blocking_prefetches_in_order_and_holds_the_clock_only_while_waiting():
    """A slow blocking producer on its own thread: items arrive in order, an error arrives where it happened, and
    the fake clock does not move while the consumer waits (so the result never depends on the thread's speed)."""
    import threading

    from robot_runtime.clock import iterate_blocking

    clock = FakeClock()
    gate = threading.Event()
    threads: set[str] = set()

    def items():
        threads.add(threading.current_thread().name)
        yield 1
        gate.wait(5)  # wall-clock bound only: released below, once the consumer waits with time held
        yield 2
        raise ValueError("broken at 3")

    seen, times = [], []
    driver = clock.auto()
    heartbeat = asyncio.ensure_future(clock.sleep(1.0))  # a timer the driver would jump to if the clock were not held

    async def consume():
        async for x in iterate_blocking(clock, items(), depth=1, name="t"):
            seen.append(x)
            times.append(clock.now())
            if x == 1:
                asyncio.get_running_loop().call_later(0.05, gate.set)  # wall-clock: the producer stalls 50 ms

    with pytest.raises(ValueError, match="broken at 3"):
        await consume()
    driver.cancel()
    heartbeat.cancel()
    assert seen == [1, 2] and times == [0.0, 0.0]
    assert threads == {"t-prefetch"}


async def test_iterate_blocking_closes_the_iterator_on_its_thread_when_left_early():
    import threading

    from robot_runtime.clock import iterate_blocking

    closed_on: list[str] = []

    def items():
        try:
            for i in range(1000):
                yield i
        finally:
            closed_on.append(threading.current_thread().name)

    import contextlib

    got = []
    async with contextlib.aclosing(iterate_blocking(FakeClock(), items(), depth=4, name="early")) as it:
        async for x in it:
            got.append(x)
            if x == 2:
                break
    assert got == [0, 1, 2]
    assert closed_on == ["early-prefetch"]  # already closed when the loop is left, and by the producer thread
