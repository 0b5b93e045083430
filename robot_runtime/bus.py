"""The event bus: typed topics, one bounded queue per subscriber, a delivery policy per topic.

A message is a frozen dataclass deriving from :class:`Message`. Publishing stamps it with the clock time ``t`` and a
bus-wide sequence number ``seq`` (the only time a message is ever changed) and puts it on every subscriber's queue.
Each topic declares what happens when a subscriber falls behind:

* :func:`latest` keeps only the newest message (video frames: an old frame is worth nothing);
* :func:`drop_oldest` keeps the newest ``n``;
* :func:`reliable` never drops: the publisher waits for room (control events, actions, audio).

So a slow subscriber never grows memory without bound, and on lossy topics it never slows the publisher down.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import time
from inspect import isawaitable
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from .clock import Clock

M = TypeVar("M", bound="Message")
Handler = Callable[[Any], Awaitable[None] | None]


@dataclass(frozen=True)
class Message:
    """Base of every bus message. ``t`` (clock seconds) and ``seq`` are set by the bus at publish time."""

    t: float = field(default=0.0, kw_only=True, compare=False)
    seq: int = field(default=0, kw_only=True, compare=False)


@dataclass(frozen=True)
class Policy:
    """How a subscriber's queue behaves when full. Build with :func:`latest`, :func:`drop_oldest`, :func:`reliable`."""

    kind: str
    size: int

    def __str__(self) -> str:
        return "latest" if self.kind == "latest" else f"{self.kind}({self.size})"


def latest() -> Policy:
    return Policy("latest", 1)


def drop_oldest(n: int) -> Policy:
    if n < 1:
        raise ValueError("drop_oldest needs n >= 1")
    return Policy("drop_oldest", n)


def reliable(n: int = 1024) -> Policy:
    """Never drop; ``n`` bounds the queue, beyond which the publisher waits."""
    if n < 1:
        raise ValueError("reliable needs n >= 1")
    return Policy("reliable", n)


@dataclass(frozen=True)
class Topic(Generic[M]):
    """A named, typed channel. Define topics once, at module level, and import them where used."""

    name: str
    type: type[M]
    policy: Policy = field(default_factory=reliable)
    doc: str = ""

    def __str__(self) -> str:
        return self.name


@dataclass
class SubscriberStats:
    delivered: int = 0
    dropped: int = 0
    handler_s: float = 0.0
    handler_max_s: float = 0.0


class Subscription:
    """One subscriber's queue on one topic, drained by its own task."""

    def __init__(self, topic: Topic[Any], handler: Handler, owner: str) -> None:
        self.topic, self.handler, self.owner = topic, handler, owner
        self.policy = topic.policy
        self.queue: deque[Message] = deque()
        self.stats = SubscriberStats()
        self._waiter: asyncio.Future[None] | None = None  # the consumer, waiting for a message
        self._room: asyncio.Event | None = None  # reliable publishers waiting for space
        self._loop: asyncio.AbstractEventLoop | None = None  # the consumer's, taken at its first wait
        self.closed = False
        self.busy = False  # the handler is running a message

    @property
    def depth(self) -> int:
        return len(self.queue)

    def _wake(self) -> None:
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def offer(self, msg: Message) -> bool:
        """Enqueue without waiting; False if a reliable queue is full (the caller then waits)."""
        q = self.queue
        if len(q) >= self.policy.size:
            if self.policy.kind == "reliable":
                return False
            q.popleft()
            self.stats.dropped += 1
        q.append(msg)
        self._wake()
        return True

    async def put(self, msg: Message) -> None:
        while not self.offer(msg):
            if self.closed:
                return
            if self._room is None:
                self._room = asyncio.Event()
            self._room.clear()
            await self._room.wait()

    async def get(self) -> Message:
        while not self.queue:
            if self._loop is None:  # once: asyncio.get_running_loop() costs a getpid() system call on Python < 3.12
                self._loop = asyncio.get_running_loop()
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        msg = self.queue.popleft()
        if self._room is not None:
            self._room.set()
        return msg

    def close(self) -> None:
        self.closed = True
        if self._room is not None:
            self._room.set()
        if self._waiter is not None and not self._waiter.done():
            self._waiter.cancel()

    async def run(self) -> None:
        """Deliver queued messages to the handler, one at a time, timing each call."""
        handler, stats = self.handler, self.stats
        perf = time.perf_counter  # handler timing is a measurement of the machine, not runtime time
        while True:
            msg = await self.get()
            self.busy = True
            t0 = perf()
            try:
                r = handler(msg)
                if r is not None and isawaitable(r):
                    await r
            finally:
                self.busy = False
                dt = perf() - t0
                stats.delivered += 1
                stats.handler_s += dt
                if dt > stats.handler_max_s:
                    stats.handler_max_s = dt


Tap = Callable[[Topic[Any], Message], None]


class Bus:
    """Publish/subscribe inside one asyncio loop."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._seq = itertools.count(1)
        self._topics: dict[str, Topic[Any]] = {}
        self._subs: dict[str, list[Subscription]] = {}
        self._taps: list[Tap] = []
        self.published: dict[str, int] = {}

    # -- topics ---------------------------------------------------------------------------------------------------
    def register(self, topic: Topic[Any]) -> Topic[Any]:
        """Declare a topic. Registering the same name twice must give the same type and policy."""
        known = self._topics.get(topic.name)
        if known is None:
            self._topics[topic.name] = topic
            self._subs.setdefault(topic.name, [])
            self.published.setdefault(topic.name, 0)
        elif known.type is not topic.type or known.policy != topic.policy:
            raise ValueError(
                f"topic {topic.name!r} registered twice with different definitions: "
                f"{known.type.__name__}/{known.policy} and {topic.type.__name__}/{topic.policy}"
            )
        return topic

    @property
    def topics(self) -> dict[str, Topic[Any]]:
        return dict(self._topics)

    # -- publish / subscribe ------------------------------------------------------------------------------------
    def _stamp(self, topic: Topic[Any], msg: Message) -> list[Subscription]:
        if not isinstance(msg, topic.type):
            raise TypeError(f"topic {topic.name!r} carries {topic.type.__name__}, got {type(msg).__name__}")
        if topic.name not in self._topics:
            self.register(topic)
        object.__setattr__(msg, "t", self.clock.now())  # stamped once, before anyone else can see it
        object.__setattr__(msg, "seq", next(self._seq))
        self.published[topic.name] += 1
        for tap in self._taps:
            tap(topic, msg)
        return self._subs[topic.name]

    async def publish(self, topic: Topic[M], msg: M) -> M:
        """Stamp and deliver. Waits only when a ``reliable`` subscriber's queue is full."""
        for sub in self._stamp(topic, msg):
            if not sub.offer(msg):
                await sub.put(msg)
        return msg

    def publish_nowait(self, topic: Topic[M], msg: M) -> M:
        """Publish from synchronous code. Lossy topics only: a reliable topic must be able to wait."""
        if topic.policy.kind == "reliable":
            raise TypeError(f"topic {topic.name!r} is reliable: use `await publish(...)`")
        for sub in self._stamp(topic, msg):
            sub.offer(msg)
        return msg

    def subscribe(self, topic: Topic[Any], handler: Handler, owner: str = "") -> Subscription:
        """Create a queue for ``handler``; the caller runs :meth:`Subscription.run` (the runtime does this)."""
        self.register(topic)
        sub = Subscription(topic, handler, owner)
        self._subs[topic.name].append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        subs = self._subs.get(sub.topic.name, [])
        if sub in subs:
            subs.remove(sub)
        sub.close()

    def tap(self, fn: Tap) -> Callable[[], None]:
        """Call ``fn`` synchronously on every published message (event logs, recorders). Returns an undo."""
        self._taps.append(fn)
        return lambda: self._taps.remove(fn) if fn in self._taps else None

    # -- introspection ------------------------------------------------------------------------------------------
    def pending_reliable(self) -> int:
        return sum(len(s.queue) + s.busy for subs in self._subs.values() for s in subs if s.policy.kind == "reliable")

    def stats(self) -> dict[str, dict[str, Any]]:
        """Counters per topic and per subscriber, for logs, the dashboard and benchmarks."""
        out: dict[str, dict[str, Any]] = {}
        for name, topic in self._topics.items():
            out[name] = {
                "policy": str(topic.policy),
                "published": self.published.get(name, 0),
                "subscribers": {
                    s.owner or f"sub{i}": {
                        **dataclasses.asdict(s.stats),
                        "depth": s.depth,
                    }
                    for i, s in enumerate(self._subs.get(name, []))
                },
            }
        return out

