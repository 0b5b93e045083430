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
                 publish_nowait: Callable[[Topic[Any], Message], Any], high_water: int = 1000) -> None:
        self._loop = loop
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
    def put(self, topic: Topic[Any], msg: Message) -> None:
        with self._lock:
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
            if not self._items:
                self._wake_pending = False
                return None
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
                if topic.policy.kind == "reliable":
                    await self._publish(topic, msg)
                else:
                    self._publish_nowait(topic, msg)
                self.delivered[topic.name] = self.delivered.get(topic.name, 0) + 1

    def wait_for_room(self, timeout: float) -> bool:
        """On the network thread: block while the reliable backlog is over the high-water mark (at most
        ``timeout`` seconds; the caller loops, checking whether it is shutting down). True if there is room."""
        return self._room.wait(timeout)

    def pending(self) -> int:
        with self._lock:
            return len(self._items)
