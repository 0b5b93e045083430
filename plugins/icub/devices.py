"""The iCub's devices over YARP: cameras, microphones, gaze (iKinGazeCtrl), face (emotionInterface) and speech (iSpeak).

Each class implements one interface of :mod:`robot_runtime.hardware.interfaces` on top of an :class:`InputPort`
(streams) or a :class:`TextPort` (commands). The message formats, and the documents they follow, are in docs/icub.md.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator
from typing import Any

import numpy as np

from robot_runtime.hardware.interfaces import AudioBlock, Camera, CameraImage, Face, Head, Microphone, Voice

from .bottle import Vocab, quote
from .input_port import InputPort
from .text_port import TextPort
from .yarp_types import decode_image, decode_sound, decode_vector

RATE = 16000
BLOCK = 320  # 20 ms at 16 kHz


async def decoded(port: InputPort, decode: Any, event: str, owner: Any) -> AsyncIterator[tuple[float, Any]]:
    """(arrival time, value) for each message on ``port`` that decodes. A bad one is skipped, counted on
    ``owner.decode_errors`` and logged the first time only, so a broken stream cannot flood the log."""
    while True:
        try:
            msg = await port.next()
        except EOFError:
            return
        try:
            value = decode(msg.payload)
        except ValueError as e:
            owner.decode_errors += 1
            if owner.decode_errors == 1:
                port.log.warning(event, port=port.source, error=str(e))
            continue
        yield msg.time, value


class ICubCamera(Camera):
    """Newest frame first: frames that arrive while the consumer is busy are dropped, never queued."""

    def __init__(self, port: InputPort, t0: float) -> None:
        self.port, self.t0 = port, t0
        self.decode_errors = 0

    async def images(self) -> AsyncIterator[CameraImage]:
        # only the frames actually used are decoded: the port keeps the newest message, undecoded
        async for t, image in decoded(self.port, decode_image, "yarp_bad_image", self):
            yield CameraImage(t - self.t0, image)

    @property
    def dropped(self) -> int:
        return self.port.dropped

    async def close(self) -> None:
        await self.port.close()


class ICubMicrophone(Microphone):
    """Sound packets of any size and rate, re-cut into 20 ms blocks at 16 kHz; nothing is dropped below the bound."""

    def __init__(self, port: InputPort, channels: int, t0: float) -> None:
        self.port, self.channels, self.t0 = port, channels, t0
        self._pending = np.zeros((0, channels), np.int16)
        self._samples_out = 0
        self._start: float | None = None
        self._fir: tuple[int, np.ndarray, np.ndarray, int] | None = None
        self.decode_errors = 0

    def _to_16k(self, samples: np.ndarray, rate: int) -> np.ndarray:
        if samples.shape[1] != self.channels:  # take the first channels, or repeat a mono one
            idx = np.arange(self.channels) % samples.shape[1]
            samples = samples[:, idx]
        if rate == RATE:
            return samples
        from scipy import signal

        x = samples.astype(np.float64)
        if rate % RATE == 0:  # 32, 48, 96 kHz: a low-pass FIR that keeps its state across packets, then decimate
            k = rate // RATE
            if self._fir is None or self._fir[0] != rate:
                taps = signal.firwin(16 * k + 1, 0.9 / k)
                self._fir = (rate, taps, np.zeros((len(taps) - 1, self.channels)), 0)
            _, taps, zi, phase = self._fir
            y, zi = signal.lfilter(taps, 1.0, x, axis=0, zi=zi)
            out = y[phase::k]
            self._fir = (rate, taps, zi, (phase - len(x)) % k)
        else:  # other rates (44.1 kHz): polyphase per packet; packet edges are not continuous
            g = math.gcd(RATE, rate)
            out = signal.resample_poly(x, RATE // g, rate // g, axis=0)
        return np.clip(np.round(out), -32768, 32767).astype(np.int16)

    async def blocks(self) -> AsyncIterator[AudioBlock]:
        async for t, sound in decoded(self.port, decode_sound, "yarp_bad_sound", self):
            if self._start is None:
                self._start = t - self.t0
            self._pending = np.concatenate([self._pending, self._to_16k(sound.samples, sound.rate)])
            while len(self._pending) >= BLOCK:
                block, self._pending = self._pending[:BLOCK], self._pending[BLOCK:]
                yield AudioBlock(self._start + self._samples_out / RATE, np.ascontiguousarray(block))
                self._samples_out += BLOCK

    async def close(self) -> None:
        await self.port.close()


class ICubHead(Head):
    """iKinGazeCtrl: ``look ang (abs azi ele ver)`` on its RPC port; state from ``angles:o``.

    iKinGazeCtrl's azimuth is positive to the robot's right; ours is positive to the left, so the sign flips both ways.
    """

    def __init__(self, rpc: TextPort, angles: InputPort | None, *, vergence: float, camera: str,
                 fov: tuple[float, float]) -> None:
        self.rpc, self.angles, self.vergence, self.camera, self.fov = rpc, angles, vergence, camera, fov
        self._last_cmd = (0.0, 0.0)

    async def look(self, azimuth: float, elevation: float) -> None:
        self._last_cmd = (azimuth, elevation)
        self.rpc.send(["look", "ang", ["abs", -float(azimuth), float(elevation), float(self.vergence)]])

    async def look_at_pixel(self, u: float, v: float) -> None:
        """Gaze at an image point of the configured camera (``look mono (left u v ver V)``)."""
        self.rpc.send(["look", "mono", [self.camera, float(u), float(v), "ver", float(self.vergence)]])

    def orientation(self) -> tuple[float, float]:
        msg = self.angles.latest if self.angles is not None else None
        if msg is None:
            return self._last_cmd
        try:
            azi, ele = decode_vector(msg.payload)[:2]
        except (ValueError, IndexError):
            return self._last_cmd
        return (-float(azi), float(ele))

    def field_of_view(self) -> tuple[float, float]:
        return self.fov

    async def close(self) -> None:
        await self.rpc.close()
        if self.angles is not None:
            await self.angles.close()


MOUTH = {"happy": "hap", "neutral": "neu", "sad": "sad", "surprised": "sur"}
# (left eyebrow, right eyebrow): "sur" raises an eyebrow, so raising the one on a side points there.
EYEBROWS = {"neutral": ("neu", "neu"), "left": ("sur", "neu"), "right": ("neu", "sur"), "up": ("sur", "sur")}


class ICubFace(Face):
    """emotionInterface on ``/icub/face/emotions/in``: one ``set <part> <mood>`` per part that changes."""

    def __init__(self, port: TextPort, led_commands: dict[str, str]) -> None:
        self.port, self.led_commands = port, led_commands
        self._state: dict[str, str] = {}

    def commands(self, mouth: str, eyebrows: str, led: str) -> list[tuple[str, str]]:
        """(part, command) for each part whose state changes; parts not in a known state are always sent."""
        leb, reb = EYEBROWS.get(eyebrows, ("neu", "neu"))
        want = [("mou", f"set mou {MOUTH.get(mouth, 'neu')}"), ("leb", f"set leb {leb}"), ("reb", f"set reb {reb}")]
        if self.led_commands.get(led):
            want.append(("col", self.led_commands[led]))
        return [(part, cmd) for part, cmd in want if self._state.get(part) != cmd]

    async def express(self, mouth: str, eyebrows: str, led: str) -> None:
        for part, cmd in self.commands(mouth, eyebrows, led):
            self._state[part] = cmd
            self.port.send(cmd)

    async def close(self) -> None:
        await self.port.close()


class ICubVoice(Voice):
    """iSpeak: the text as a string Bottle to ``/iSpeak``; ``stat`` on ``/iSpeak/rpc`` until it answers quiet."""

    def __init__(self, port: TextPort, rpc: TextPort | None, clock: Any, *, poll_s: float = 0.1,
                 start_timeout_s: float = 2.0, max_s_per_char: float = 0.2) -> None:
        self.port, self.rpc, self.clock = port, rpc, clock
        self.poll_s, self.start_timeout_s, self.max_s_per_char = poll_s, start_timeout_s, max_s_per_char
        self._speaking = False

    @property
    def speaking(self) -> bool:
        return self._speaking

    async def _status(self) -> str:
        if self.rpc is None:
            return "quiet"
        reply = await self.rpc.call(["stat"])
        word = reply[0] if reply else ""
        return word.name if isinstance(word, Vocab) else str(word)

    async def say(self, text: str) -> None:
        self._speaking = True
        try:
            await self.port.send(quote(text), reply=False)
            if self.rpc is None:
                await self.clock.sleep(0.06 * len(text))  # no status port: a speaking-rate estimate
                return
            t0 = self.clock.now()
            started = False
            limit = 5.0 + self.max_s_per_char * len(text)
            while self.clock.now() - t0 < limit:
                status = await self._status()
                if status == "speaking":
                    started = True
                elif started or self.clock.now() - t0 > self.start_timeout_s:
                    return
                await self.clock.sleep(self.poll_s)
        finally:
            self._speaking = False

    async def close(self) -> None:
        await self.port.close()
        if self.rpc is not None:
            await self.rpc.close()
