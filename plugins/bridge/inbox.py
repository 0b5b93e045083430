"""What arrives from other runtimes: filled on Zenoh's network thread, published by one task on the event loop.

Zenoh calls back on its own thread. :meth:`Inbox.put` appends to a deque there and wakes the loop with
``call_soon_threadsafe`` (once per burst, not once per message); :meth:`Inbox.drain`, a task on the loop, publishes
in arrival order: ``await bus.publish`` for reliable topics (so their back-pressure applies, in order), and
``publish_nowait`` for lossy ones. A lossy message that a newer one of the same topic has overtaken while both
waited is dropped (``latest``: anything but the newest; ``drop_oldest(n)``: all but the newest ``n``), so a busy
loop falls behind on frames by at most one, not by a growing queue.

Reliable messages are never dropped. When more than ``high_water`` of them wait for the loop, :meth:`wait_for_room`
(called by the bridge on Zenoh's thread) blocks that thread until half have been published; Zenoh then stops
reading from the peer, TCP fills, and the peer's sender blocks in turn (``CongestionControl.BLOCK``) - end-to-end
back-pressure, down to the publisher on the other side.

On the lockstep clock (``lockstep.py``) the inbox *holds* what arrives (:attr:`Inbox.hold`) until the leader says
that every runtime is idle and nothing is on the way; :meth:`Inbox.release` then lets the drain publish exactly what
had arrived. Each arrival from a peer is tagged with its sender and the sender's bus ``seq``, and
:meth:`Inbox.arrivals` says, per sender and topic, the last one that arrived: that is how the leader knows that
nothing is in flight.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any

from robot_runtime.bus import Message, Topic


class Inbox:
    def __init__(self, loop: asyncio.AbstractEventLoop,
                 publish: Callable[[Topic[Any], Message], Awaitable[Any]],
                 publish_nowait: Callable[[Topic[Any], Message], Any], high_water: int = 1000,
                 on_wake: Callable[[], None] | None = None, hold: bool = False) -> None:
        self._loop = loop
        self.hold = hold  # lockstep: what arrives waits for release()
        self._released = 0  # with hold: items at the front that the drain may publish
        self._publishing = False
        self._on_wake = on_wake or (lambda: None)
        self._arrivals: dict[tuple[str, str], int] = {}  # (sender, topic) -> seq of the last arrival
        self.high_water = high_water
        self._reliable = 0  # reliable messages queued
        self._room = threading.Event()
        self._room.set()
        self._publish, self._publish_nowait = publish, publish_nowait
        self._items: deque[list[Any]] = deque()  # [topic, msg, generation]; msg None once superseded
        self._arrived: dict[str, int] = {}  # per lossy topic: messages put so far (the generation counter)
        self._last: dict[str, list[Any]] = {}  # per latest topic: the newest item still queued
        self._lock = threading.Lock()
        self._wake_pending = False
        self._event = asyncio.Event()
        self.delivered: dict[str, int] = {}
        self.dropped: dict[str, int] = {}

    # -- network thread ---------------------------------------------------------------------------------------------
    def put(self, topic: Topic[Any], msg: Message, tag: tuple[str, int] | None = None) -> None:
        """Queue ``msg``; ``tag`` is (sender, sender's seq) for a message from a peer."""
        with self._lock:
            if tag is not None:
                self._arrivals[(tag[0], topic.name)] = tag[1]
            item: list[Any] = [topic, msg, 0]
            if topic.policy.kind == "reliable":
                self._reliable += 1
                if self._reliable >= self.high_water:
                    self._room.clear()
            else:
                gen = self._arrived.get(topic.name, 0) + 1
                self._arrived[topic.name] = item[2] = gen
                if topic.policy.kind == "latest":
                    prev = self._last.get(topic.name)
                    if prev is not None:
                        prev[1] = None  # superseded: free the old frame now, not when the loop gets to it
                    self._last[topic.name] = item
            self._items.append(item)
            wake = not self._wake_pending
            self._wake_pending = True
        if wake:
            try:
                self._loop.call_soon_threadsafe(self._event.set)
            except RuntimeError:  # the loop is closed: the runtime is gone
                pass

    # -- loop -------------------------------------------------------------------------------------------------------
    def _pop(self) -> list[Any] | None:
        with self._lock:
            if not self._items or (self.hold and self._released == 0):
                self._wake_pending = False
                return None
            if self.hold:
                self._released -= 1
            item = self._items.popleft()
            topic = item[0]
            if topic.policy.kind == "reliable":
                self._reliable -= 1
                if self._reliable <= self.high_water // 2:
                    self._room.set()
            if self._last.get(topic.name) is item:
                del self._last[topic.name]
            if topic.policy.kind != "reliable" and item[1] is not None:
                if item[2] <= self._arrived[topic.name] - topic.policy.size:
                    item[1] = None
            return item

    async def drain(self) -> None:
        """Publish arrivals forever (a supervised task of the bridge module)."""
        while True:
            await self._event.wait()
            self._event.clear()
            while (item := self._pop()) is not None:
                topic, msg = item[0], item[1]
                if msg is None:
                    self.dropped[topic.name] = self.dropped.get(topic.name, 0) + 1
                    continue
                self._publishing = True
                try:
                    if topic.policy.kind == "reliable":
                        await self._publish(topic, msg)
                    else:
                        self._publish_nowait(topic, msg)
                finally:
                    self._publishing = False
                self.delivered[topic.name] = self.delivered.get(topic.name, 0) + 1
            self._on_wake()

    def wait_for_room(self, timeout: float) -> bool:
        """On the network thread: block while the reliable backlog is over the high-water mark (at most
        ``timeout`` seconds; the caller loops, checking whether it is shutting down). True if there is room."""
        return self._room.wait(timeout)

    def pending(self) -> int:
        with self._lock:
            return len(self._items)

    # -- lockstep ---------------------------------------------------------------------------------------------------
    def release(self) -> None:
        """Let the drain publish everything that has arrived so far (and nothing that arrives later)."""
        with self._lock:
            self._released = len(self._items)
        self._event.set()

    def arrivals(self) -> tuple[dict[str, dict[str, int]], int] | None:
        """Per sender and topic, the seq of the last arrival, and how many arrivals are held; None while released
        messages are still being published (the loop is not idle yet)."""
        with self._lock:
            if self._publishing or (self.hold and self._released) or (not self.hold and self._items):
                return None
            out: dict[str, dict[str, int]] = {}
            for (sender, topic), seq in self._arrivals.items():
                out.setdefault(sender, {})[topic] = seq
            return out, len(self._items)

    def forget(self, sender: str) -> None:
        """A peer is gone: a process that comes back under its name starts its sequence numbers afresh."""
        with self._lock:
            for key in [k for k in self._arrivals if k[0] == sender]:
                del self._arrivals[key]
