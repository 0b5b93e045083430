"""A YARP-protocol server for the tests, written from YARP's documentation, not from our client.

It plays a YARP network on 127.0.0.1: the name server (text commands ``query``, ``register``, ``unregister`` after
``CONNECT name`` and ``d``; replies end with ``*** end of message``), output ports that accept connection requests
(``/reader`` over the text carrier) and then connect to the reader with the binary tcp carrier (protocol specifier,
sender name, header reply, index, blocks, acknowledgements), and input ports that log every byte they get over the
text carrier and answer RPC lines. Byte layouts follow the pages "Port and connection protocols", "Standard data
representation format", ImageNetworkHeader.h and Sound.cpp; it packs them with :mod:`struct` directly so that the
client's own encoder is not what the tests check against.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
from collections.abc import Callable, Iterator

import numpy as np

HOST = "127.0.0.1"
END = b"*** end of message\n"


def vocab(s: str) -> int:
    return int.from_bytes(s.encode().ljust(4, b"\0"), "little")


def image_blocks(rgb: np.ndarray, code: str = "rgb", quantum: int = 8) -> list[bytes]:
    """ImageNetworkHeader + the pixel rows, each padded to ``quantum`` bytes, as two blocks."""
    h, w, d = rgb.shape
    row = w * d
    pad = (-row) % quantum if quantum else 0
    if pad:
        data = np.zeros((h, row + pad), np.uint8)
        data[:, :row] = rgb.reshape(h, row)
        raw = data.tobytes()
    else:
        raw = np.ascontiguousarray(rgb).tobytes()
    header = struct.pack("<15i", 256, 4, 9, vocab("mat"), 9, vocab(code), 256 + 1, 5, d, len(raw), quantum, w, h,
                         12, len(raw))
    return [header, raw]


def sound_blocks(samples: np.ndarray, rate: int) -> list[bytes]:
    """Sound.cpp's SoundHeader then the int16 samples, one channel after another."""
    n, ch = samples.shape
    header = struct.pack("<12i", 256, 5, 1, n, 1, ch, 1, 2, 1, rate, 256 + 64, n * ch)
    return [header, np.ascontiguousarray(samples.T.astype("<i2")).tobytes()]


def vector_blocks(values: list[float]) -> list[bytes]:
    return [struct.pack("<ii", 256 + 10, len(values)) + struct.pack(f"<{len(values)}d", *values)]


class FakeYarp:
    """The name server plus named ports, all on loopback."""

    def __init__(self) -> None:
        self.registry: dict[str, tuple[str, int, str]] = {}
        self.ports: dict[str, FakePort] = {}
        self.name_log: list[str] = []
        self._server: asyncio.Server | None = None
        self.port = 0

    async def start(self) -> FakeYarp:
        self._server = await asyncio.start_server(self._serve_names, HOST, 0)
        self.port = self._server.sockets[0].getsockname()[1]
        self.registry["/root"] = (HOST, self.port, "tcp")
        return self

    async def stop(self) -> None:
        for p in list(self.ports.values()):
            await p.stop()
        if self._server is not None:
            self._server.close()

    async def _serve_names(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await reader.readexactly(8)
            if head != b"CONNECT ":
                return
            name = (await reader.readline()).decode().strip()
            writer.write(f"Welcome {name}\n".encode())
            while True:
                line = (await reader.readline()).decode().strip()
                if line in ("", "q"):
                    return
                if line in ("d", "do"):
                    cmd = (await reader.readline()).decode().strip()
                    self.name_log.append(cmd)
                    writer.write(self._answer(cmd.split()))
                    await writer.drain()
        except (asyncio.IncompleteReadError, ConnectionError, asyncio.CancelledError):
            pass
        finally:
            writer.close()

    def _answer(self, words: list[str]) -> bytes:
        def reg(n: str) -> bytes:
            h, p, c = self.registry[n]
            return f"registration name {n} ip {h} port {p} type {c}\n".encode()

        if words[:1] == ["query"] and len(words) == 2:
            return (reg(words[1]) if words[1] in self.registry else b"") + END
        if words[:1] == ["register"] and len(words) == 5:
            _, n, carrier, h, p = words
            self.registry[n] = (h, int(p), carrier)
            return reg(n) + END
        if words[:1] == ["unregister"] and len(words) == 2:
            self.registry.pop(words[1], None)
            return f"registration name {words[1]} ip none port none type none\n".encode() + END
        return b"unknown command\n" + END

    async def add_output(self, name: str, acks: bool = True) -> FakeOutput:
        port = FakeOutput(self, name, acks)
        await port.start()
        return port

    async def add_input(self, name: str, reply: Callable[[str], str] | None = None) -> FakeInput:
        port = FakeInput(self, name, reply)
        await port.start()
        return port


class FakePort:
    def __init__(self, net: FakeYarp, name: str) -> None:
        self.net, self.name = net, name
        self._server: asyncio.Server | None = None
        self.port = 0
        self._conns: set[asyncio.StreamWriter] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._accept, HOST, 0)
        self.port = self._server.sockets[0].getsockname()[1]
        self.net.registry[self.name] = (HOST, self.port, "tcp")
        self.net.ports[self.name] = self

    async def stop(self) -> None:
        """The module providing the port quits: its socket closes and it leaves the name server."""
        self.net.registry.pop(self.name, None)
        self.net.ports.pop(self.name, None)
        if self._server is not None:
            self._server.close()
        for w in list(self._conns):
            w.close()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._conns.add(writer)
        try:
            head = await reader.readexactly(8)
            if head != b"CONNECT ":
                return
            sender = (await reader.readline()).decode().strip()
            writer.write(f"Welcome {sender}\n".encode())
            await self.talk(sender, head + sender.encode() + b"\n", reader, writer)
        except (asyncio.IncompleteReadError, ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._conns.discard(writer)
            writer.close()

    async def talk(self, sender: str, raw: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        raise NotImplementedError


class FakeOutput(FakePort):
    """A streaming output port (camera, microphone, angles:o): connects to readers on request, binary tcp carrier."""

    def __init__(self, net: FakeYarp, name: str, acks: bool) -> None:
        super().__init__(net, name)
        self.acks = acks
        self.readers: dict[str, tuple[asyncio.StreamReader, asyncio.StreamWriter]] = {}
        self.commands: list[str] = []
        self.sent = 0

    async def talk(self, sender: str, raw: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        while True:
            line = (await reader.readline()).decode().strip()
            if line in ("", "q"):
                return
            self.commands.append(line)
            if line.startswith("/"):
                ok = await self._connect_to(line)
                writer.write((f"Added connection from {self.name} to {line}\n" if ok
                              else f"Do not know how to connect to {line}\n").encode())
            elif line.startswith("!/"):
                r = self.readers.pop(line[1:], None)
                if r is not None:
                    r[1].close()
                writer.write(f"Removed connection from {self.name} to {line[1:]}\n".encode())
            await writer.drain()

    async def _connect_to(self, target: str) -> bool:
        if target not in self.net.registry:
            return False
        host, port, _ = self.net.registry[target]
        r, w = await asyncio.open_connection(host, port)
        name = self.name.encode() + b"\0"
        w.write(bytes([0x59, 0x41, 0xE4 if self.acks else 0x64, 0x1E, 0, 0, 0x52, 0x50]))
        w.write(struct.pack("<i", len(name)) + name)
        await w.drain()
        reply = await r.readexactly(8)
        if reply[:2] != b"YA" or reply[6:] != b"RP":
            w.close()
            return False
        self.readers[target] = (r, w)
        return True

    async def write(self, blocks: list[bytes], envelope: str | None = None) -> int:
        """Send one message to every connected reader; returns how many got it."""
        if envelope is None:
            cmd = [bytes([0, 0, 0, 0, ord("~"), ord("d"), 0, 1])]
        else:
            text = ("d " + envelope).encode() + b"\0"
            cmd = [struct.pack("<i", len(text)) + bytes([ord("~"), 0, 0, 1]), text]
        parts = cmd + blocks
        msg = (bytes([0x59, 0x41, 0x0A, 0, 0, 0, 0x52, 0x50]) + bytes([len(parts), 1]) + b"\xff" * 8
               + struct.pack(f"<{len(parts)}i", *(len(p) for p in parts)) + struct.pack("<i", 0))
        n = 0
        for target, (r, w) in list(self.readers.items()):
            try:
                w.write(msg)
                for p in parts:
                    w.write(p)
                await w.drain()
                if self.acks:
                    ack = await r.readexactly(8)
                    (extra,) = struct.unpack("<i", ack[2:6])
                    if extra:
                        await r.readexactly(extra)
                n += 1
            except (ConnectionError, asyncio.IncompleteReadError):
                self.readers.pop(target, None)
        self.sent += 1
        return n

    async def stop(self) -> None:
        self.drop_readers()
        await super().stop()

    def drop_readers(self) -> None:
        """Cut every stream, as a network failure would (the port stays registered)."""
        for _, w in self.readers.values():
            w.close()
        self.readers.clear()


class FakeInput(FakePort):
    """An input or RPC port (face, gaze, speech): records the exact bytes of every text-carrier connection."""

    def __init__(self, net: FakeYarp, name: str, reply: Callable[[str], str] | None) -> None:
        super().__init__(net, name)
        self.reply = reply
        self.raw: list[bytearray] = []  # one per connection, everything received, header included
        self.lines: list[str] = []  # the data lines, in arrival order
        self.times: list[float] = []  # when each line arrived (event loop time)
        self.got = asyncio.Event()

    async def talk(self, sender: str, raw: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        log = bytearray(raw)
        self.raw.append(log)
        while True:
            line = await reader.readline()
            if not line:
                return
            log += line
            word = line.decode().strip()
            if word == "q":
                return
            if word in ("d", "do"):
                data = await reader.readline()
                log += data
                text = data.decode().rstrip("\n")
                self.lines.append(text)
                self.times.append(asyncio.get_running_loop().time())
                self.got.set()
                if word == "d" and self.reply is not None:
                    writer.write(self.reply(text).encode() + b"\n")
                    await writer.drain()

    async def wait_lines(self, n: int, timeout: float = 2.0) -> list[str]:
        async def until() -> None:
            while len(self.lines) < n:
                self.got.clear()
                await self.got.wait()

        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(until(), timeout)
        return list(self.lines)


class ScenePlayer:
    """A recorded scene played through a robot's camera and microphone ports in real time, as the robot would stream
    its surroundings: each frame at its presentation time (one already overtaken by the next is skipped, as a live
    camera does), the sound in packets of ``packet_s`` sent as each is complete (never skipped, late ones catch up).
    After the scene the camera keeps showing its last frame and the microphone the room's sound, until :meth:`stop`.

    ``waits`` are scene times (in silences) where the people wait for the robot: there the scene holds, still
    streaming its current view and the room's sound, until ``ready(i)`` (i: the index of the wait) is true or
    ``max_wait_s`` passed. A wait lasts a whole number of sound packets, so every later sound sample is ``waited[i]`` seconds late
    on the receiver's sample-count timeline, exactly.

    Frames and sound are decoded with :mod:`robot_runtime.hardware.media`; what goes over the wire is packed here by
    :func:`image_blocks` and :func:`sound_blocks`.
    """

    def __init__(self, camera: FakeOutput, microphone: FakeOutput, video: str, audio: str, *, packet_s: float = 0.05,
                 waits: tuple[float, ...] = (), ready: Callable[[int], bool] = lambda i: True,
                 max_wait_s: float = 60.0) -> None:
        self.camera, self.microphone, self.video, self.audio, self.packet_s = camera, microphone, video, audio, packet_s
        self.waits, self.ready, self.max_wait_s = tuple(sorted(waits)), ready, max_wait_s
        self.waited: list[float] = []  # seconds each wait lasted, so far
        self.t0 = 0.0  # event loop time of the scene's time 0
        self.frames_sent = 0
        self.frames_skipped = 0
        self.packets_sent = 0
        self.audio_late_s = 0.0  # the most a sound packet went out after it was complete
        self.duration = 0.0
        self.played = asyncio.Event()  # the whole scene went out (holding since)
        self._tasks: list[asyncio.Task[None]] = []
        self._stopping = False
        self._done = 0

    def delay_at(self, t: float) -> float:
        """How much later than in the recording scene time ``t`` is played (the waits before it)."""
        return sum(w for g, w in zip(self.waits, self.waited, strict=False) if g <= t)

    async def start(self) -> float:
        from robot_runtime.hardware.media import VideoReader, read_audio

        sound = read_audio(self.audio)
        self._sound, self._rate = sound.samples, sound.rate
        self.duration = len(sound.samples) / sound.rate
        reader = VideoReader(self.video, threads=False)  # the cores are the runtime's
        loop = asyncio.get_running_loop()
        self.t0 = loop.time() + 0.2  # time to decode the first frame before it is due
        self._tasks = [loop.create_task(self._play_video(reader)), loop.create_task(self._play_audio())]
        return self.t0

    async def stop(self) -> None:
        self._stopping = True
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await t

    def _finished_one(self) -> None:
        self._done += 1
        if self._done == 2:
            self.played.set()

    async def _until(self, t: float) -> None:
        """Sleep until loop time t0 + t."""
        delay = self.t0 + t - asyncio.get_running_loop().time()
        if delay > 0:
            await asyncio.sleep(delay)

    async def _play_video(self, reader: object) -> None:
        loop = asyncio.get_running_loop()
        frames = iter(reader)  # type: ignore[call-overload]
        nxt = await asyncio.to_thread(next, frames, None)
        last, period, shown = None, 0.08, 0.0  # shown: when the last frame went out, on the played timeline
        while nxt is not None:
            (t, rgb), nxt = nxt, await asyncio.to_thread(next, frames, None)
            if nxt is not None:
                period = nxt[0] - t
            while last is not None and len(self.waited) < sum(g <= t for g in self.waits):
                shown += period  # a wait before this frame is under way: keep showing the current view
                await self._until(shown)
                await self.camera.write(image_blocks(last))
            due = t + self.delay_at(t)
            await self._until(due)
            if nxt is not None and loop.time() > self.t0 + nxt[0] + self.delay_at(nxt[0]):
                self.frames_skipped += 1  # the next frame is due already: this one is stale
                continue
            await self.camera.write(image_blocks(rgb))
            self.frames_sent += 1
            last, shown = rgb, due
        self._finished_one()
        while not self._stopping and last is not None:  # a live camera goes on: the scene's last view
            shown += period
            await self._until(shown)
            await self.camera.write(image_blocks(last))

    def _room_tone(self, at: int, n: int) -> Iterator[np.ndarray]:
        """Packets looping the second of sound before sample ``at``: a wait (or the time after the scene) sounds like
        the room, not like digital silence, whose end would be a jump in level a voice detector takes for speech."""
        length = max(n, min(at, self._rate) // n * n)
        room = self._sound[at - length:at] if at >= length else np.zeros((n, self._sound.shape[1]), np.int16)
        while True:
            for i in range(0, len(room), n):
                yield room[i:i + n]

    async def _play_audio(self) -> None:
        loop = asyncio.get_running_loop()
        n = max(1, int(round(self._rate * self.packet_s)))
        samples, done, extra = self._sound, 0, 0  # scene samples sent, samples inserted by waits
        # each wait starts at the first packet boundary at or after its scene time
        starts = [int(math.ceil(g * self._rate / n)) * n for g in self.waits]
        after: Iterator[np.ndarray] | None = None
        while not self._stopping:  # after the scene: the room, as a live microphone goes on
            i = len(self.waited)
            if i < len(starts) and done >= starts[i]:
                began, held, room = loop.time(), 0, self._room_tone(done, n)
                while not self.ready(i) and loop.time() - began < self.max_wait_s and not self._stopping:
                    await self._send(next(room), (done + extra + held + n) / self._rate)
                    held += n
                extra += held
                self.waited.append(held / self._rate)
                continue
            if done < len(samples):
                chunk = samples[done:done + n]
            else:
                after = after or self._room_tone(len(samples), n)
                chunk = next(after)
            await self._send(chunk, (done + extra + len(chunk)) / self._rate)
            if done < len(samples) <= done + len(chunk):
                self._finished_one()
            done += len(chunk)

    async def _send(self, chunk: np.ndarray, due: float) -> None:
        """One sound packet, once its last sample is recorded (``due`` on the played timeline)."""
        await self._until(due)
        self.audio_late_s = max(self.audio_late_s, asyncio.get_running_loop().time() - (self.t0 + due))
        await self.microphone.write(sound_blocks(chunk, self._rate))
        self.packets_sent += 1
