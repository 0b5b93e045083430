"""A YARP input port of our own, receiving a stream over the binary ``tcp`` carrier.

How it connects (YARP docs, "Port and connection protocols" and "YARP without YARP"): we listen on a TCP socket,
register it with the name server (``register /robot_runtime/icub/cam:i tcp HOST PORT``) and ask the source port, over
the text carrier, to add an output to it (the port command ``/robot_runtime/icub/cam:i``). The source then connects to
us as it would to any YARP reader and sends, per connection:

* the 8-byte protocol specifier ``Y A 0x64|0xE4 0x1E 0 0 R P`` (tcp without/with acknowledgements), the sender's name
  as a little-endian int32 length and the name with its NUL; we answer ``Y A <port lo> <port hi> 0 0 R P``;
* per message: ``Y A 0x0A 0 0 0 R P``, the 10-byte index ``LEN 1 FF x8``, ``LEN`` int32 block lengths, an int32 reply
  length, then the blocks; with acknowledgements we answer ``Y A 0 0 0 0 R P``.

The blocks start with a port command (``00 00 00 00 ~ d 00 01``, or ``len ~ 00 00 01`` followed by ``"d <envelope>"``
and a NUL) and then the data: a binary Bottle. Messages are kept newest-only (a camera: old frames are dropped, as a
YARP BufferedPort does) or all in order up to a bound (audio). If the stream stops, the connection is requested again
with exponential backoff on the runtime clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections import deque
from dataclasses import dataclass
from typing import Any

from .names import NameClient, YarpError

TCP_SPECIFIERS = {bytes([0x59, 0x41, 0x64, 0x1E, 0, 0, 0x52, 0x50]): False,  # tcp, no acks
                  bytes([0x59, 0x41, 0xE4, 0x1E, 0, 0, 0x52, 0x50]): True}  # tcp, with acks
INDEX_HEADER = bytes([0x59, 0x41, 0x0A, 0, 0, 0, 0x52, 0x50])
ACK = bytes([0x59, 0x41, 0, 0, 0, 0, 0x52, 0x50])


@dataclass(frozen=True, eq=False)
class Received:
    payload: memoryview  # the data after the port command: a binary Bottle
    time: float  # runtime clock time of arrival
    envelope: str = ""  # e.g. "17 1700000000.123" (sequence number and time stamp of the sender)


class InputPort:
    def __init__(self, names: NameClient, name: str, source: str, clock: Any, log: Any, *, keep: str = "latest",
                 max_queue: int = 500, host: str = "", connect_timeout: float = 3.0,
                 backoff: tuple[float, float] = (0.25, 8.0)) -> None:
        if keep not in ("latest", "all"):
            raise ValueError("keep is 'latest' or 'all'")
        self.names, self.name, self.source, self.clock, self.log = names, name, source, clock, log
        self.keep, self.host, self.connect_timeout, self.backoff = keep, host, connect_timeout, backoff
        self.messages: deque[Received] = deque(maxlen=1 if keep == "latest" else max_queue)
        self.received = 0
        self.dropped = 0
        self.reconnects = 0
        self.latest: Received | None = None
        self._arrived = asyncio.Event()
        self._connected = asyncio.Event()
        self._lost = asyncio.Event()
        self._server: asyncio.Server | None = None
        self._conns: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[Any]] = set()
        self._closing = False

    # -- lifecycle ----------------------------------------------------------------------------------------------------
    async def open(self) -> None:
        """Listen, register, and have ``source`` connect to us. Raises :class:`YarpError` naming what is missing."""
        if await self.names.query(self.source) is None:
            raise YarpError(f"YARP port {self.source} is not registered with the name server at {self.names.where}: "
                            "start the module that provides it, or change its name in [source.icub]")
        # All IPv4 interfaces (with host=None asyncio would add an IPv6 socket on another port number); ``host`` is
        # only what we register, so it may be an address the robot sees us by (NAT) rather than a local one.
        self._server = await asyncio.start_server(self._serve, host="0.0.0.0", port=0, limit=1 << 24)
        await self._request()
        self._spawn(self._supervise())

    async def _request(self) -> None:
        """(Re)register our port and ask the source to connect to it; wait until it has."""
        port = self._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        if not self.names.local_host:
            await self.names.query(self.source)  # learns our address as the name server sees it
        host = self.host or self.names.local_host or "127.0.0.1"
        await self.names.register(self.name, host, port, "tcp")
        contact = await self.names.query(self.source)
        if contact is None:
            raise YarpError(f"YARP port {self.source} is no longer registered with the name server")
        self._connected.clear()
        loop = asyncio.get_running_loop()
        cmd = loop.create_task(port_command(contact.host, contact.port, self.name, self.name, self.connect_timeout))
        conn = loop.create_task(self._connected.wait())
        try:
            end = loop.time() + self.connect_timeout  # wall-clock: a network connect timeout
            pending = {cmd, conn}
            while conn in pending and loop.time() < end:  # wall-clock: as above
                done, pending = await asyncio.wait(pending, timeout=end - loop.time(),  # wall-clock: as above
                                                   return_when=asyncio.FIRST_COMPLETED)
                if cmd in done and cmd.exception() is not None:
                    e = cmd.exception()
                    raise YarpError(f"YARP port {self.source} at {contact.host}:{contact.port} refused the "
                                    f"connection request ({e.__class__.__name__})")
            if not conn.done():
                raise YarpError(f"YARP port {self.source} did not connect to {self.name} at {host}:{port} within "
                                f"{self.connect_timeout} s: is this machine reachable from the robot's network? "
                                "(set local_host in [source.icub])")
        finally:
            for t in (cmd, conn):
                if not t.done():
                    t.cancel()

    async def _supervise(self) -> None:
        while not self._closing:
            await self._lost.wait()
            self._lost.clear()
            if self._closing or self._conns:
                continue
            delay = self.backoff[0]
            self.log.warning("yarp_connection_lost", port=self.source, to=self.name, retry_in_s=delay)
            while not self._closing and not self._conns:
                await self.clock.sleep(delay)
                try:
                    await self._request()
                    self.reconnects += 1
                    self.log.info("yarp_reconnected", port=self.source, to=self.name)
                    break
                except (YarpError, OSError) as e:
                    delay = min(delay * 2, self.backoff[1])
                    self.log.warning("yarp_reconnect_failed", port=self.source, error=str(e), retry_in_s=delay)

    async def close(self) -> None:
        self._closing = True
        self._lost.set()
        with contextlib.suppress(YarpError, OSError, TimeoutError):
            contact = await self.names.query(self.source)
            if contact is not None:
                await port_command(contact.host, contact.port, self.name, "!" + self.name, 0.5)
        with contextlib.suppress(YarpError, OSError):
            await self.names.unregister(self.name)
        for w in list(self._conns):
            w.close()
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        self._arrived.set()

    def _spawn(self, coro: Any) -> None:
        t = asyncio.get_running_loop().create_task(coro, name=f"yarp<-{self.source}")
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)

    # -- consuming ----------------------------------------------------------------------------------------------------
    async def next(self) -> Received:
        """The next message: for ``keep='latest'`` the newest one not yet returned (older ones are dropped)."""
        while not self.messages:
            if self._closing:
                raise EOFError(f"{self.name} is closed")
            self._arrived.clear()
            await self._arrived.wait()
        return self.messages.popleft()

    # -- the tcp carrier -----------------------------------------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
        self._conns.add(writer)
        sender = "?"
        try:
            spec = await reader.readexactly(8)
            if spec not in TCP_SPECIFIERS:
                self.log.warning("yarp_unsupported_carrier", port=self.name, header=spec.hex())
                return
            acks = TCP_SPECIFIERS[spec]
            (n,) = struct.unpack("<i", await reader.readexactly(4))
            sender = (await reader.readexactly(n)).rstrip(b"\0").decode("utf-8", "replace")
            port = writer.get_extra_info("sockname")[1]
            writer.write(b"YA" + struct.pack("<H", port & 0xFFFF) + b"\0\0RP")
            await writer.drain()
            self._connected.set()
            self.log.info("yarp_connected", port=self.name, sender=sender, acks=acks)
            while True:
                payload = await self._read_message(reader)
                if acks:
                    writer.write(ACK)
                if not self._deliver(payload):
                    break
        except (asyncio.IncompleteReadError, ConnectionError, OSError) as e:
            if not self._closing:
                self.log.warning("yarp_stream_ended", port=self.name, sender=sender, error=e.__class__.__name__)
        except YarpError as e:
            self.log.warning("yarp_protocol_error", port=self.name, sender=sender, error=str(e))
        except asyncio.CancelledError:  # closing: asyncio's server callback must not see a cancelled task
            pass
        finally:
            self._conns.discard(writer)
            writer.close()
            if task is not None:
                self._tasks.discard(task)
            self._lost.set()

    async def _read_message(self, reader: asyncio.StreamReader) -> memoryview:
        head = await reader.readexactly(8)
        if head != INDEX_HEADER:
            raise YarpError(f"expected the tcp index header {INDEX_HEADER.hex()}, got {head.hex()}")
        index = await reader.readexactly(10)
        blocks = index[0]
        lengths = struct.unpack(f"<{blocks}i", await reader.readexactly(4 * blocks)) if blocks else ()
        await reader.readexactly(4)  # reply length asked for
        total = sum(lengths)
        if total < 0 or total > (1 << 28):
            raise YarpError(f"implausible message size {total}")
        return memoryview(await reader.readexactly(total))

    def _deliver(self, data: memoryview) -> bool:
        """Strip the port command; keep data messages. False when the sender asked to close."""
        if len(data) < 8 or data[4] != ord("~"):
            raise YarpError("message does not start with a YARP port command")
        ch = chr(data[5])
        off, envelope = 8, ""
        if ch == "\0":
            (n,) = struct.unpack_from("<i", data, 0)
            text = bytes(data[8:8 + n]).rstrip(b"\0").decode("utf-8", "replace")
            off += n
            ch, envelope = (text[:1] or "\0"), text[2:]
        if ch == "q":
            return False
        if ch not in "dD":
            return True  # another port command (e.g. administrative): nothing for the owner
        msg = Received(data[off:], self.clock.now(), envelope)
        if len(self.messages) == self.messages.maxlen:
            self.dropped += 1
            if self.keep == "all" and self.dropped % 100 == 1:  # audio: dropping is a fault worth a warning
                self.log.warning("yarp_queue_full", port=self.name, dropped=self.dropped, bound=self.messages.maxlen)
        self.messages.append(msg)
        self.latest = msg
        self.received += 1
        self._arrived.set()
        return True


async def port_command(host: str, port: int, me: str, command: str, timeout: float) -> str:
    """Send one port command (``/target`` to connect, ``!/target`` to disconnect) over the text carrier."""
    reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout)
    try:
        writer.write(f"CONNECT {me}\n{command}\n".encode())
        await writer.drain()
        reply = ""
        with contextlib.suppress(TimeoutError, ConnectionError):
            while True:  # the "Welcome" line, then the port's answer (e.g. "Added connection ...")
                raw = await asyncio.wait_for(reader.readline(), timeout)
                if not raw:
                    break
                line = raw.decode("utf-8", "replace").strip()
                if not line.startswith("Welcome "):
                    reply = line
                    break
        writer.write(b"q\n")
        return reply
    finally:
        writer.close()
