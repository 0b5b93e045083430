"""Commands and RPC to a YARP input port over the text carrier (YARP docs, "Port and connection protocols").

The connection starts with ``CONNECT <our name>\\n``; each message is ``d\\n`` (reply wanted) or ``do\\n`` (data only)
followed by the Bottle as one line of text, and the port owner's reply comes back as one line. Commands go through
one queue and one writer task, so they arrive in the order they were given and none is dropped: if the connection
breaks, the command that failed is kept, the port is looked up again and reconnected with exponential backoff on the
runtime clock, and the queue resumes where it stopped.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from typing import Any

from .bottle import from_text, to_text
from .names import NameClient, YarpError

REFUSALS = ("nack", "fail", "err", "error")  # replies that mean the command was not carried out


@dataclass
class _Command:
    text: str
    reply: bool
    done: asyncio.Future[list[Any] | None] = field(repr=False)


class TextPort:
    def __init__(self, names: NameClient, target: str, me: str, clock: Any, log: Any, *, reply_timeout: float = 2.0,
                 backoff: tuple[float, float] = (0.25, 8.0), replies_optional: bool = False) -> None:
        self.names, self.target, self.me, self.clock, self.log = names, target, me, clock, log
        self.reply_timeout = reply_timeout
        # For ports whose replies only confirm (face, gaze): after one missing reply, stop waiting for replies
        # and send data-only, so a port that never answers costs one timeout, not one per command.
        self.replies_optional = replies_optional
        self.one_way = False
        self.backoff = backoff
        self.queue: asyncio.Queue[_Command] = asyncio.Queue()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task[None] | None = None
        self.sent = 0
        self.reconnects = 0
        self.replies_missing = 0
        self._pending = 0
        self._idle = asyncio.Event()
        self._idle.set()
        self._welcomed = False

    async def open(self) -> None:
        """Connect now: a missing port or name server is a :class:`YarpError` naming it."""
        await self._connect()
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"yarp->{self.target}")

    async def _connect(self) -> None:
        contact = await self.names.query(self.target)
        if contact is None:
            raise YarpError(f"YARP port {self.target} is not registered with the name server at {self.names.where}: "
                            "start the module that provides it, or change its name in [source.icub]")
        try:
            self._reader, self._writer = await asyncio.wait_for(
                asyncio.open_connection(contact.host, contact.port), self.reply_timeout)
        except (OSError, TimeoutError) as e:
            raise YarpError(f"YARP port {self.target} is registered at {contact.host}:{contact.port} but does not "
                            f"accept connections ({e.__class__.__name__})") from None
        self._writer.write(f"CONNECT {self.me}\n".encode())
        await self._writer.drain()
        self._welcomed = False

    def send(self, values: list[Any] | tuple[Any, ...] | str, *,
             reply: bool = True) -> asyncio.Future[list[Any] | None]:
        """Queue one Bottle (values, or text already in Bottle form). The future gets the parsed reply (or None)."""
        text = values if isinstance(values, str) else to_text(values)
        if "\n" in text:
            raise ValueError("a text-carrier command is one line")
        fut: asyncio.Future[list[Any] | None] = asyncio.get_running_loop().create_future()
        self._pending += 1
        self._idle.clear()
        self.queue.put_nowait(_Command(text, reply, fut))
        return fut

    async def call(self, values: list[Any] | tuple[Any, ...] | str) -> list[Any] | None:
        return await self.send(values, reply=True)

    async def _run(self) -> None:
        while True:
            cmd = await self.queue.get()
            delay = self.backoff[0]
            while True:
                try:
                    result = await self._exchange(cmd)
                    break
                except (OSError, ConnectionError, asyncio.IncompleteReadError, YarpError) as e:
                    self._close_socket()
                    self.log.warning("yarp_connection_lost", port=self.target, error=str(e) or e.__class__.__name__,
                                     retry_in_s=delay)
                    await self.clock.sleep(delay)
                    delay = min(delay * 2, self.backoff[1])
                    with contextlib.suppress(YarpError, OSError):
                        await self._connect()
                        self.reconnects += 1
                        self.log.info("yarp_reconnected", port=self.target)
            if result and str(result[0]).strip("[]\"") in REFUSALS:
                self.log.warning("yarp_command_refused", port=self.target, command=cmd.text, reply=str(result[0]))
            if not cmd.done.done():
                cmd.done.set_result(result)
            self._pending -= 1
            if self._pending == 0:
                self._idle.set()

    async def _exchange(self, cmd: _Command) -> list[Any] | None:
        if self._writer is None or self._reader is None:
            raise YarpError(f"not connected to {self.target}")
        reply = cmd.reply and not self.one_way
        self._writer.write(("d\n" if reply else "do\n").encode() + cmd.text.encode() + b"\n")
        await self._writer.drain()
        self.sent += 1
        if not reply:
            return None
        async with self.clock.hold():  # a fake clock must not jump while the robot answers
            while True:
                try:
                    raw = await asyncio.wait_for(self._reader.readline(), self.reply_timeout)
                except TimeoutError:
                    self.replies_missing += 1
                    self.one_way = self.replies_optional
                    self.log.warning("yarp_no_reply", port=self.target, command=cmd.text, timeout_s=self.reply_timeout,
                                     data_only_from_now=self.one_way)
                    return None
                if not raw:
                    raise ConnectionError(f"{self.target} closed the connection")
                line = raw.decode("utf-8", "replace").rstrip("\r\n")
                if not self._welcomed and line.startswith("Welcome "):
                    self._welcomed = True
                    continue
                return from_text(line)

    def _close_socket(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._reader = self._writer = None

    async def flush(self) -> None:
        """Wait until every queued command has been sent (and answered)."""
        await self._idle.wait()

    async def close(self, flush_timeout: float = 2.0) -> None:
        """Send what is queued (waiting at most ``flush_timeout`` s of real time: the robot may be gone), then close."""
        if self._task is not None and not self._task.done():
            try:
                await asyncio.wait_for(self._idle.wait(), flush_timeout)
            except TimeoutError:
                self.log.warning("yarp_unsent_commands", port=self.target, count=self._pending)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._writer is not None:
            with contextlib.suppress(OSError, RuntimeError):
                self._writer.write(b"q\n")
            self._close_socket()
