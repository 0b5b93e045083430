"""What leaves this runtime: filled on the event loop without waiting, emptied by one sender thread.

The loop side (:meth:`Outbox.offer`, called from a bus tap) only appends to a deque and signals a condition, so
it never waits on the network. Lossy topics (``latest``, ``drop_oldest(n)``) keep the newest ``n`` messages per
topic; older ones are dropped and counted. Reliable topics go in one FIFO, never dropped: the bridge holds their
publishers back instead, through :meth:`wait_for_room` (see ``Bridge._gate``). The sender thread always sends the
pending message with the lowest bus sequence number, so everything that is sent leaves in publish order, across
topics (a receiver sees ``utterance.ended`` after the estimates published before it).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from robot_runtime.bus import Message, Topic


@dataclass
class TopicCounters:
    queued: int = 0
    sent: int = 0
    dropped: int = 0  # replaced by a newer message before it could be sent (lossy topics), or backlog overflow
    failed: int = 0  # could not be encoded or sent


class Outbox:
    """Per-topic lossy slots plus one reliable FIFO, drained in sequence order by :meth:`run` on a thread."""

    def __init__(self, send: Callable[[Topic[Any], Message], None], high_water: int = 1000,
                 on_error: Callable[[Topic[Any], Message | None, BaseException], None] | None = None,
                 on_room: Callable[[], None] | None = None, on_idle: Callable[[], None] | None = None) -> None:
        self._send = send
        self._on_idle = on_idle or (lambda: None)
        self.last_seq: dict[str, int] = {}  # per topic: seq of the last message sent
        self._on_error = on_error or (lambda topic, msg, err: None)
        self._on_room = on_room or (lambda: None)
        self._cond = threading.Condition()
        self._reliable: deque[tuple[Topic[Any], Message]] = deque()
        self._lossy: dict[str, deque[tuple[Topic[Any], Message]]] = {}
        self.high_water = high_water
        self._full = False  # above the high-water mark; on_room is called when it drains to half
        self.counters: dict[str, TopicCounters] = {}
        self._closing = False
        self._busy = False
        self._thread: threading.Thread | None = None

    # -- loop side ------------------------------------------------------------------------------------------------
    def offer(self, topic: Topic[Any], msg: Message) -> None:
        """Queue ``msg`` for sending; never blocks beyond a short lock."""
        c = self.counters.setdefault(topic.name, TopicCounters())
        with self._cond:
            c.queued += 1
            if topic.policy.kind == "reliable":
                self._reliable.append((topic, msg))
                if len(self._reliable) >= self.high_water:
                    self._full = True
            else:
                slot = self._lossy.get(topic.name)
                if slot is None:
                    slot = self._lossy[topic.name] = deque()
                if len(slot) >= topic.policy.size:
                    slot.popleft()
                    c.dropped += 1
                slot.append((topic, msg))
            self._cond.notify()

    def has_room(self) -> bool:
        """Below the high-water mark of queued reliable messages (publishers may go on)."""
        return len(self._reliable) < self.high_water

    def pending(self) -> int:
        with self._cond:
            return len(self._reliable) + sum(len(s) for s in self._lossy.values()) + self._busy

    def sent_so_far(self) -> dict[str, int] | None:
        """Per topic, the seq of the last message sent; None while something is still queued or being sent."""
        with self._cond:
            if self._busy or self._reliable or any(self._lossy.values()):
                return None
            return dict(self.last_seq)

    # -- thread side ----------------------------------------------------------------------------------------------
    def _next(self) -> tuple[Topic[Any], Message] | None:
        """The pending message with the lowest sequence number (call with the lock held)."""
        best: deque[tuple[Topic[Any], Message]] | None = self._reliable or None
        for slot in self._lossy.values():
            if slot and (best is None or slot[0][1].seq < best[0][1].seq):
                best = slot
        return best.popleft() if best is not None else None

    def run(self) -> None:
        """The sender loop; returns once :meth:`close` was called and everything queued was sent."""
        while True:
            with self._cond:
                item = self._next()
                while item is None:
                    if self._busy:
                        self._busy = False
                        self._on_idle()
                    if self._closing:
                        self._cond.notify_all()
                        return
                    self._cond.wait()
                    item = self._next()
                self._busy = True
                if self._full and len(self._reliable) <= self.high_water // 2:
                    self._full = False
                    self._on_room()
            topic, msg = item
            try:
                self._send(topic, msg)
                self.counters[topic.name].sent += 1
                self.last_seq[topic.name] = msg.seq
            except Exception as e:  # one bad message must not stop the bridge
                self.counters[topic.name].failed += 1
                self._on_error(topic, msg, e)

    def start(self, name: str = "bridge-sender") -> None:
        self._thread = threading.Thread(target=self.run, name=name, daemon=True)
        self._thread.start()

    def close(self, timeout: float = 1.0) -> bool:
        """Stop after sending what is queued, waiting at most ``timeout`` seconds. True if all was sent."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def discard(self) -> int:
        """Drop whatever is still queued (after a close that timed out). Returns how many."""
        with self._cond:
            n = len(self._reliable) + sum(len(s) for s in self._lossy.values())
            self._reliable.clear()
            self._lossy.clear()
            self._cond.notify_all()
        self._on_room()
        return n
