"""Clocks: the only source of time in the runtime.

Modules never read :mod:`time` or call :func:`asyncio.sleep`; they ask their clock. That is what lets the whole
runtime run on a :class:`FakeClock` in tests and on recordings faster than real time, with the same messages in the
same order on every run.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import threading
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from typing import Protocol, TypeVar

T = TypeVar("T")

Gate = Callable[[float | None], Awaitable[float | None]]
"""Asked by :meth:`FakeClock.auto`'s driver before each jump, with the local next due time (None: no timers).
Returns the time to move to (at most that due time; it may be earlier), or None to settle and ask again. The
lockstep clock of a split deployment is such a gate: time moves only when every process is idle."""


class Clock(Protocol):
    """What every clock offers. Times are seconds as floats, on the clock's own timeline."""

    def now(self) -> float: ...

    async def sleep(self, dt: float) -> None: ...

    async def sleep_until(self, t: float) -> None: ...

    def every(self, period: float, *, start: float | None = None) -> AsyncIterator[float]: ...

    async def run_blocking(self, fn: Callable[..., T], *args: object) -> T: ...

    def hold(self) -> contextlib.AbstractAsyncContextManager[None]: ...


class _ClockBase:
    """`every` and `sleep` written once on top of `now` and `sleep_until`."""

    def now(self) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    async def sleep_until(self, t: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    async def sleep(self, dt: float) -> None:
        await self.sleep_until(self.now() + max(0.0, dt))

    async def every(self, period: float, *, start: float | None = None) -> AsyncIterator[float]:
        """Yield the due time of each tick, at ``start + k * period``.

        Ticks are scheduled on an absolute grid, so a slow consumer does not make the cadence drift; a consumer that
        falls more than a period behind skips the missed ticks rather than bursting to catch up.
        """
        if period <= 0:
            raise ValueError(f"period must be positive, got {period}")
        origin = self.now() if start is None else start
        k = 0
        while True:
            due = origin + k * period  # computed, not accumulated: no drift over long runs
            await self.sleep_until(due)
            yield due
            k += 1
            behind = self.now() - (origin + k * period)
            if behind >= period:  # fell behind by whole periods: skip them
                k += int(behind // period)

    async def run_blocking(self, fn: Callable[..., T], *args: object) -> T:
        """Run blocking work (inference, file reads) on a worker thread so the loop stays responsive."""
        return await asyncio.to_thread(fn, *args)

    @contextlib.asynccontextmanager
    async def hold(self) -> AsyncIterator[None]:
        """Mark a wait on the outside world; only a fake clock needs to know (it must not jump meanwhile)."""
        yield


class RealClock(_ClockBase):
    """Wall-clock time: the event loop's monotonic clock, starting at 0 when created."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._origin = 0.0

    def _bind(self) -> asyncio.AbstractEventLoop:
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            self._loop, self._origin = loop, loop.time()
        return loop

    def now(self) -> float:
        try:
            loop = self._bind()
        except RuntimeError:  # no loop yet: time has not started
            return 0.0
        return loop.time() - self._origin

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - self.now()))


class FakeClock(_ClockBase):
    """A clock that moves only when told, for tests and faster-than-real-time replays.

    Two ways to move it:

    * ``await clock.advance(dt)``: run every timer due within ``dt``, in time order, letting the tasks they wake run
      before the next one fires.
    * ``clock.auto()``: a background driver that, whenever every task is idle, jumps straight to the next due timer.
      A 60 s scenario then takes as long as its computation, not 60 s.

    Work handed to :meth:`run_blocking` holds the clock still until it is done, so results do not depend on how fast
    the worker thread happens to be.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._timers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self._holds = 0
        self._changed: asyncio.Event | None = None
        self._driver: asyncio.Task[None] | None = None
        self._settling: set[asyncio.Task[object] | None] = set()
        self.gate: Gate | None = None

    def now(self) -> float:
        return self._now

    def _poke(self) -> None:
        if self._changed is not None:
            self._changed.set()

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)  # still a yield point, like a real sleep(0)
            return
        driver = self._driver  # its loop, when it runs: no getpid() per sleep (see _drive)
        loop = driver.get_loop() if driver is not None and not driver.done() else asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        heapq.heappush(self._timers, (t, next(self._order), fut))
        self._poke()
        await fut

    async def run_blocking(self, fn: Callable[..., T], *args: object) -> T:
        self._holds += 1
        try:
            return await asyncio.to_thread(fn, *args)
        finally:
            self._holds -= 1
            self._poke()

    @contextlib.asynccontextmanager
    async def hold(self) -> AsyncIterator[None]:
        """Keep time still while waiting on the outside world (a socket, a server); see :meth:`run_blocking`."""
        self._holds += 1
        try:
            yield
        finally:
            self._holds -= 1
            self._poke()

    def next_due(self) -> float | None:
        self._drop_cancelled()
        return self._timers[0][0] if self._timers else None

    def _drop_cancelled(self) -> None:
        while self._timers and self._timers[0][2].done():
            heapq.heappop(self._timers)

    def _fire_next(self) -> None:
        t, _, fut = heapq.heappop(self._timers)
        self._now = max(self._now, t)
        fut.set_result(None)

    def _move_to(self, t: float) -> None:
        """Move time toward ``t`` but never past the next timer: if that is due by ``t``, it fires, at its own time
        (ties wake one per settle)."""
        due = self.next_due()
        if due is not None and due <= t:
            self._fire_next()
        else:
            self._now = max(self._now, t)

    async def settle(self) -> None:
        """Let every runnable task run until the loop has nothing left to do at the current time.

        Several tasks may settle at once (a test and a simulated camera both advancing): each one's own wake-up
        sits in the run queue, so only work scheduled by *other* tasks counts as "not idle yet".
        """
        await self._settle(asyncio.get_running_loop(), asyncio.current_task())

    async def _settle(self, loop: asyncio.AbstractEventLoop, me: asyncio.Task[object] | None) -> None:
        self._settling.add(me)
        try:
            while True:
                await asyncio.sleep(0)
                if self._holds:
                    await self._wait_change()  # released holds poke
                elif not self._others_ready(loop):
                    return
        finally:
            self._settling.discard(me)

    def _others_ready(self, loop: asyncio.AbstractEventLoop) -> bool:
        ready = getattr(loop, "_ready", None)  # CPython's run queue
        if ready is None:  # another loop implementation: a few yields is the best we can do
            return False
        for handle in list(ready):  # one C call under the GIL: other threads append to it (call_soon_threadsafe)
            owner = getattr(getattr(handle, "_callback", None), "__self__", None)
            if owner not in self._settling:
                return True
        return False

    async def _wait_change(self, timeout: float | None = None) -> None:
        if self._changed is None:
            self._changed = asyncio.Event()
        self._changed.clear()
        try:
            await asyncio.wait_for(self._changed.wait(), timeout)
        except TimeoutError:
            pass

    async def advance(self, dt: float) -> None:
        """Move time forward by ``dt``, firing due timers in order."""
        end = self._now + dt
        await self.settle()
        while (due := self.next_due()) is not None and due <= end:
            self._fire_next()
            await self.settle()
        self._now = end
        await self.settle()

    async def run_until(self, t: float) -> None:
        await self.advance(max(0.0, t - self._now))

    def auto(self) -> asyncio.Task[None]:
        """Start jumping to the next timer whenever everything is idle. Returns the driver task."""
        if self._driver is None or self._driver.done():
            self._driver = asyncio.get_running_loop().create_task(self._drive(), name="fake-clock-driver")
        return self._driver

    async def _drive(self) -> None:
        # the loop and task once: asyncio.get_running_loop() costs a getpid() system call on Python < 3.12
        loop, me = asyncio.get_running_loop(), asyncio.current_task()
        while True:
            await self._settle(loop, me)
            due = self.next_due()
            if self.gate is not None:
                t = await self.gate(due)
                if t is not None:
                    self._move_to(t)
                continue
            if due is None:
                await self._wait_change()
                continue
            self._fire_next()


async def wait_for(clock: Clock, aw: Awaitable[T], timeout: float) -> T:
    """`asyncio.wait_for` on the given clock's time, so timeouts also run fast on a fake clock."""
    task = asyncio.ensure_future(aw)
    timer = asyncio.ensure_future(clock.sleep(timeout))
    try:
        done, _ = await asyncio.wait({task, timer}, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            return task.result()
        task.cancel()
        raise TimeoutError(f"timed out after {timeout} s")
    finally:
        timer.cancel()


async def iterate_blocking(clock: Clock, items: Iterator[T], depth: int = 8, name: str = "iterate") -> AsyncIterator[T]:
    """Items of a blocking iterator (a decoder), produced ahead on a thread of its own, at most ``depth`` ahead.

    The thread works while the loop publishes, so decoding and the pipeline overlap. When the consumer runs dry it
    waits for half of ``depth`` (or the end), so a decoder slower than the pipeline costs one wake-up per batch, not
    per item. The clock is held only during that wait, so a fake clock gives the same items at the same times
    however fast the thread is. An exception in the iterator is raised here, in order. Closing early (``aclose()``,
    or ``contextlib.aclosing`` around a loop that may break) stops the thread at its next item and waits until the
    thread has closed the iterator, so what the iterator reads (a file, a container) is closed by the thread that
    uses it and no longer in use when ``aclose()`` returns.
    """
    loop = asyncio.get_running_loop()
    buf: deque[tuple[int, object]] = deque()  # (kind, value): 0 item, 1 end, 2 error; deque ops are thread-safe
    batch = max(1, depth // 2)
    room = threading.Semaphore(depth)
    stop = threading.Event()
    finished = loop.create_future()
    waiter: asyncio.Future[None] | None = None
    ended = False
    want = 1  # the first item as soon as it exists, then batches

    def enough() -> bool:
        return ended or len(buf) >= want

    def wake() -> None:
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def done() -> None:
        wake()
        if not finished.done():
            finished.set_result(None)

    def produce() -> None:
        nonlocal ended
        entry: tuple[int, object] = (1, None)
        try:
            for x in items:
                room.acquire()
                if stop.is_set():
                    break
                buf.append((0, x))
                if waiter is not None and len(buf) >= want:  # the consumer re-checks after setting `waiter`
                    loop.call_soon_threadsafe(wake)
        except BaseException as e:  # handed to the consumer, raised there
            entry = (2, e)
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()
            buf.append(entry)
            ended = True
            with contextlib.suppress(RuntimeError):  # the loop is gone: nobody is waiting
                loop.call_soon_threadsafe(done)

    threading.Thread(target=produce, name=f"{name}-prefetch", daemon=True).start()
    try:
        while True:
            if not buf:
                async with clock.hold():
                    while not enough():
                        waiter = loop.create_future()
                        try:
                            if not enough():  # no wake-up lost between the check above and setting `waiter`
                                await waiter
                        finally:
                            waiter = None
                want = batch
            kind, value = buf.popleft()
            if kind == 1:
                return
            if kind == 2:
                raise value  # type: ignore[misc]
            room.release()
            yield value  # type: ignore[misc]
    finally:
        stop.set()
        room.release()  # a producer waiting for room sees `stop` and ends
        async with clock.hold():
            await finished
