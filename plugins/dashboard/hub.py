"""Fan-out to the connected pages without ever letting a slow one hold anything up.

Each page is a :class:`Client` with latest-only *slots* (one per kind of view: the newest camera frame replaces an
unsent older one) and a bounded *log* queue, drained by the page's own writer task. Bus handlers only call
:meth:`Hub.publish` / :meth:`Hub.log`, which never await: a socket that stops reading blocks its writer task and
nothing else, and its backlog is at most one message per slot plus ``log_size`` log lines.

The hub also keeps the newest message of every slot and the last ``log_size`` log lines, so a page that connects,
or reconnects after a network hiccup, starts from the current picture.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

Send = Callable[[str], Awaitable[None]]


@dataclass
class ClientStats:
    sent: int = 0
    replaced: int = 0  # slot messages overwritten before they were sent (frames dropped for a slow page)
    log_dropped: int = 0


class Client:
    """One connected page: pending messages and the task writing them to its socket."""

    def __init__(self, send: Send, log_size: int, name: str = "") -> None:
        self.name = name
        self._send = send
        self._slots: dict[str, str] = {}
        self._log: deque[str] = deque()
        self._log_size = log_size
        self._wake = asyncio.Event()
        self.stats = ClientStats()
        self.closed = False

    @property
    def pending(self) -> int:
        return len(self._slots) + len(self._log)

    def put(self, slot: str, text: str) -> None:
        if slot in self._slots:
            self.stats.replaced += 1
            del self._slots[slot]  # re-insert so the slot order follows recency
        self._slots[slot] = text
        self._wake.set()

    def put_log(self, text: str) -> None:
        if len(self._log) >= self._log_size:
            self._log.popleft()
            self.stats.log_dropped += 1
        self._log.append(text)
        self._wake.set()

    async def run(self) -> None:
        """Write pending messages until the socket fails or the client is closed. Log lines go first, in order."""
        try:
            while not self.closed:
                await self._wake.wait()
                self._wake.clear()
                while self._log or self._slots:
                    if self._log:
                        text = self._log.popleft()
                    else:
                        slot = next(iter(self._slots))
                        text = self._slots.pop(slot)
                    await self._send(text)
                    self.stats.sent += 1
        except (ConnectionError, RuntimeError):
            pass  # aiohttp raises ConnectionResetError / RuntimeError on a closed socket: this page is gone
        finally:
            self.closed = True

    def close(self) -> None:
        self.closed = True
        self._slots.clear()
        self._log.clear()
        self._wake.set()


class Hub:
    """The current state of every view, and the pages watching it."""

    def __init__(self, log_size: int = 200) -> None:
        self.log_size = log_size
        self.state: dict[str, str] = {}
        self.history: deque[str] = deque(maxlen=log_size)
        self.clients: set[Client] = set()

    def publish(self, slot: str, text: str) -> None:
        """Set a view's newest message and offer it to every page (replacing any unsent one)."""
        self.state[slot] = text
        for c in self.clients:
            c.put(slot, text)

    def log(self, text: str) -> None:
        """Append a line to the running log of every page."""
        self.history.append(text)
        for c in self.clients:
            c.put_log(text)

    def attach(self, send: Send, name: str = "") -> Client:
        """A new page: it gets the log so far, then the newest message of every view."""
        c = Client(send, self.log_size, name)
        for text in self.history:
            c.put_log(text)
        for slot, text in self.state.items():
            c.put(slot, text)
        self.clients.add(c)
        return c

    def detach(self, c: Client) -> None:
        self.clients.discard(c)
        c.close()
