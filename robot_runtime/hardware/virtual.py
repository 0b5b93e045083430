"""Virtual actuators for machines without a robot: a head that turns at a bounded speed, a face that remembers its
expression, and a voice that speaks through espeak-ng when it is installed (and otherwise only logs).

They keep state on the runtime clock, so spatial memory and gaze logic behave the same on a fake clock as in real
time: a head told to look 60 degrees left at 120 deg/s reports being there 0.5 s of clock time later.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from .interfaces import Face, Head, Voice


class VirtualHead(Head):
    """Orientation moves in a straight line (in azimuth/elevation) toward the target at ``speed`` deg/s.

    The position is computed from the clock when asked, so it needs no timer and is exact on a fake clock.
    """

    def __init__(self, clock: Any, speed: float = 120.0, azimuth_limit: float = 90.0, elevation_limit: float = 40.0,
                 fov: tuple[float, float] = (60.0, 45.0)) -> None:
        if speed <= 0:
            raise ValueError(f"head speed must be positive, got {speed}")
        self.clock, self.speed = clock, float(speed)
        self.limits = (float(azimuth_limit), float(elevation_limit))
        self._fov = fov
        self._from = (0.0, 0.0)
        self._to = (0.0, 0.0)
        self._since = clock.now()

    async def look(self, azimuth: float, elevation: float) -> None:
        here = self.orientation()
        az = max(-self.limits[0], min(self.limits[0], float(azimuth)))
        el = max(-self.limits[1], min(self.limits[1], float(elevation)))
        self._from, self._to, self._since = here, (az, el), self.clock.now()

    def orientation(self) -> tuple[float, float]:
        (a0, e0), (a1, e1) = self._from, self._to
        dist = math.hypot(a1 - a0, e1 - e0)
        if dist == 0.0:
            return self._to
        done = min(1.0, self.speed * max(0.0, self.clock.now() - self._since) / dist)
        return (a0 + (a1 - a0) * done, e0 + (e1 - e0) * done)

    @property
    def target(self) -> tuple[float, float]:
        return self._to

    def field_of_view(self) -> tuple[float, float]:
        return self._fov


class VirtualFace(Face):
    """Logs each expression and keeps the last one (the dashboard and tests read ``state``)."""

    def __init__(self, log: Any) -> None:
        self.log = log
        self.state: tuple[str, str, str] = ("neutral", "neutral", "white")

    async def express(self, mouth: str, eyebrows: str, led: str) -> None:
        self.state = (mouth, eyebrows, led)
        self.log.info("face", mouth=mouth, eyebrows=eyebrows, led=led)


def estimate_speech_s(text: str, chars_per_s: float = 14.0) -> float:
    """How long speaking ``text`` takes at a conversational pace (about 160 words per minute)."""
    return 0.3 + len(text.strip()) / chars_per_s if text.strip() else 0.0


def _has_output_device() -> bool:
    try:
        import sounddevice as sd

        return any(d.get("max_output_channels", 0) > 0 for d in sd.query_devices())
    except Exception:  # no PortAudio, no devices: nothing to play on
        return False


class VirtualVoice(Voice):
    """Speaks with espeak-ng when present: synthesises to a WAV (its length is the speaking time) and plays it when
    an output device exists. Without espeak-ng (or with ``tts="off"``) it logs the text and "speaks" for a time
    estimated from the text length. Either way ``speaking`` is true for that long on the runtime clock."""

    def __init__(self, clock: Any, log: Any, tts: str = "auto", voice: str = "en", play: bool = True) -> None:
        self.clock, self.log = clock, log
        exe = shutil.which("espeak-ng") if tts in ("auto", "espeak-ng") else None
        if tts == "espeak-ng" and exe is None:
            from ..module import ModuleError

            raise ModuleError("voice: tts = 'espeak-ng' but espeak-ng is not installed (apt-get install espeak-ng)")
        self.espeak = exe
        self.voice = voice
        self.play = play and exe is not None and _has_output_device()
        self._speaking = False
        self.said: list[str] = []

    @property
    def speaking(self) -> bool:
        return self._speaking

    def _synthesise(self, text: str) -> tuple[float, Any, int] | None:
        """(duration, samples, rate) of espeak-ng's rendering, or None if it failed."""
        import soundfile as sf

        assert self.espeak is not None
        with tempfile.TemporaryDirectory() as tmp:
            wav = Path(tmp) / "say.wav"
            r = subprocess.run([self.espeak, "-v", self.voice, "-w", str(wav), text], capture_output=True, timeout=30)
            if r.returncode != 0 or not wav.exists():
                return None
            data, rate = sf.read(str(wav), dtype="int16")
        return len(data) / rate, data, rate

    async def say(self, text: str) -> None:
        self.said.append(text)
        duration = estimate_speech_s(text)
        audio = None
        if self.espeak is not None:
            got = await self.clock.run_blocking(self._synthesise, text)
            if got is not None:
                duration, data, rate = got
                audio = (data, rate)
        self.log.info("say", text=text, duration_s=round(duration, 2), engine="espeak-ng" if audio else "log")
        self._speaking = True
        try:
            if audio is not None and self.play:
                import sounddevice as sd

                await self.clock.run_blocking(sd.play, *audio)
            await self.clock.sleep(duration)
        finally:
            self._speaking = False
