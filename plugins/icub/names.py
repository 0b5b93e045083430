"""The YARP name server client (YARP docs, "YARP without YARP": talking to the name server).

The name server is a port like any other, on TCP 10000 by default. We speak the text carrier to it: ``CONNECT
<name>\\n``, then ``d\\n`` and one command line (``query /port``, ``register /port tcp HOST PORT``, ``unregister
/port``); the reply is lines of text ending with ``*** end of message``. One short connection per command, as the
YARP tools themselves do, so a restarted name server needs no reconnection logic.
"""

from __future__ import annotations

import asyncio
import re
from dataclasses import dataclass

END = "*** end of message"
_REG = re.compile(r"registration name (\S+) ip (\S+) port (\d+) type (\S+)")


class YarpError(Exception):
    """A YARP failure worded for the user: one line naming the port or server."""


@dataclass(frozen=True)
class Contact:
    name: str
    host: str
    port: int
    carrier: str = "tcp"


class NameClient:
    def __init__(self, host: str = "127.0.0.1", port: int = 10000, timeout: float = 2.0, me: str = "/robot_runtime"):
        self.host, self.port, self.timeout, self.me = host, port, timeout, me
        self.local_host = ""  # our address as the name server sees it, learnt on the first command

    @property
    def where(self) -> str:
        return f"{self.host}:{self.port}"

    async def command(self, line: str) -> list[str]:
        """Send one name-server command; the reply lines without the final ``*** end of message``."""
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection(self.host, self.port), self.timeout)
        except (OSError, TimeoutError) as e:
            raise YarpError(f"YARP name server not reachable at {self.where} ({e.__class__.__name__}): "
                            "start `yarp server` there or set nameserver_host/nameserver_port") from None
        try:
            self.local_host = self.local_host or writer.get_extra_info("sockname")[0]
            writer.write(f"CONNECT {self.me}\nd\n{line}\n".encode())
            await writer.drain()
            lines: list[str] = []
            while True:
                raw = await asyncio.wait_for(reader.readline(), self.timeout)
                if not raw:
                    raise YarpError(f"YARP name server at {self.where} closed the connection before replying to "
                                    f"{line.split()[0]!r}")
                text = raw.decode("utf-8", "replace").rstrip("\r\n")
                if text.startswith("Welcome ") and not lines:
                    continue
                if text.strip() == END:
                    return lines
                lines.append(text)
        except TimeoutError:
            raise YarpError(f"YARP name server at {self.where} did not answer {line.split()[0]!r} "
                            f"within {self.timeout} s") from None
        finally:
            writer.close()

    async def query(self, name: str) -> Contact | None:
        for text in await self.command(f"query {name}"):
            m = _REG.search(text)
            if m and m.group(1) == name:
                return Contact(m.group(1), m.group(2), int(m.group(3)), m.group(4))
        return None

    async def register(self, name: str, host: str, port: int, carrier: str = "tcp") -> Contact:
        for text in await self.command(f"register {name} {carrier} {host} {port}"):
            m = _REG.search(text)
            if m and m.group(1) == name:
                return Contact(m.group(1), m.group(2), int(m.group(3)), m.group(4))
        raise YarpError(f"YARP name server at {self.where} refused to register {name}")

    async def unregister(self, name: str) -> None:
        await self.command(f"unregister {name}")
