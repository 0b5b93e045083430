"""Sound detection: webrtcvad gated by an energy threshold that follows the room's noise floor.

webrtcvad alone fires on clicks, breaths and line noise well below the level of speech; an energy test alone fires
on any loud noise. A frame counts as speech only when both agree: webrtcvad says voice, and its energy is at least
``margin_db`` above the current noise floor (and above ``min_energy_db``). The floor is tracked on the frames
webrtcvad calls non-speech, falls quickly when the room gets quieter and, during voiced frames, may only creep up
(``floor_rise_db_s``), except when the energy has stayed within a few dB for half a second: speech never
does (syllables), a fan or a motor that fools webrtcvad does, and is absorbed into the floor within about a second.

Speech frames are grouped into utterances: bursts closer than :data:`CANDIDATE_GAP_S` add up, an utterance starts
once ``min_speech_s`` of speech has accumulated (clicks are ignored) with its onset at the first speech frame, and it
ends once ``silence_s`` of silence follows the last speech frame. The class is pure and clock-free: it is fed
``(time, frame)`` pairs and returns what happened, so the same code serves the live module, the CLI and the tests.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import webrtcvad
from robot_runtime import setting

from .framing import frame_length, iter_frames

CANDIDATE_GAP_S = 0.5  # speech bursts closer than this (or than silence_s, if shorter) count together
STEADY_S, STEADY_DB = 0.5, 4.0  # energy varying less than this over this long is not speech
FLOOR_FALL_S, FLOOR_FOLLOW_S = 0.06, 0.4  # time constants of the floor: when the room gets quieter, in background
_EPS = 1e-10  # -100 dBFS for digital silence


@dataclass(frozen=True)
class SegmenterSettings:
    """The sound-detection settings (also the ``[vad]`` config table, through :class:`~.vad.VadConfig`)."""

    mode: int = setting(2, min=0, max=3, help="webrtcvad aggressiveness, 0 (least) to 3 (most)")
    margin_db: float = setting(10.0, min=0.0, max=60.0, help="speech must be this many dB above the noise floor")
    min_energy_db: float = setting(-70.0, min=-100.0, max=0.0, help="and above this absolute level, dBFS")
    floor_rise_db_s: float = setting(1.0, min=0.0, max=60.0, help="how fast the noise floor may rise during voice")
    silence_s: float = setting(1.5, min=0.02, max=30.0, help="silence that ends an utterance (the paper: 1.5 s)")
    min_speech_s: float = setting(0.3, min=0.0, max=10.0, help="speech shorter than this is a click, not an utterance")

    def __post_init__(self) -> None:
        if self.mode not in (0, 1, 2, 3):
            raise ValueError(f"webrtcvad mode must be 0, 1, 2 or 3, got {self.mode}")
        if self.silence_s <= 0:
            raise ValueError(f"silence_s must be positive, got {self.silence_s}")
        if self.min_speech_s < 0:
            raise ValueError(f"min_speech_s must be >= 0, got {self.min_speech_s}")


@dataclass(frozen=True)
class Flag:
    """The decision for one frame."""

    time: float
    speech: bool  # webrtcvad and the energy test agree, and it is not the robot's own voice
    voiced: bool  # webrtcvad alone
    energy_db: float  # dBFS
    floor_db: float


@dataclass(frozen=True)
class Started:
    onset: float


@dataclass(frozen=True)
class Ended:
    onset: float
    end: float


@dataclass(frozen=True)
class Step:
    flag: Flag
    event: Started | Ended | None = None


def energy_db(frame: np.ndarray) -> float:
    """Mean power of an int16 frame in dB relative to full scale (-100 for digital silence)."""
    x = frame.astype(np.float64)
    return 10.0 * math.log10(float(np.dot(x, x)) / (len(x) * 32768.0**2) + _EPS)


class Segmenter:
    """Feed ``(time, frame)`` of mono int16 frames, in order; get a :class:`Step` back for each."""

    def __init__(self, settings: SegmenterSettings | None = None, rate: int = 16000, frame_ms: int = 20) -> None:
        self.settings = s = settings or SegmenterSettings()
        self.rate, self.frame_ms = rate, frame_ms
        self.n = frame_length(rate, frame_ms)
        self.dt = self.n / rate
        self._vad = webrtcvad.Vad(s.mode)
        self._gap = min(CANDIDATE_GAP_S, s.silence_s)
        self.floor_db: float | None = None
        self._recent: deque[float] = deque(maxlen=max(2, round(STEADY_S / self.dt)))
        self._fall = 1.0 - math.exp(-self.dt / FLOOR_FALL_S)
        self._follow = 1.0 - math.exp(-self.dt / FLOOR_FOLLOW_S)
        self._onset: float | None = None  # first speech frame of the candidate or utterance
        self._speech_s = 0.0  # speech accumulated by the candidate
        self._last_end = 0.0  # end of the last speech frame
        self.in_utterance = False

    def _steady(self) -> bool:
        """The last half second varied by less than STEADY_DB: a fan or a motor, not syllables."""
        r = self._recent
        return len(r) == r.maxlen and max(r) - min(r) < STEADY_DB

    def _update_floor(self, e: float, voiced: bool) -> float:
        self._recent.append(e)
        f = self.floor_db
        if f is None:
            f = e
        elif e < f:
            f += self._fall * (e - f)  # the room got quieter: follow within a few frames
        elif not voiced or self._steady():
            f += self._follow * (e - f)  # background, or a noise too steady to be speech
        else:
            f = min(e, f + self.settings.floor_rise_db_s * self.dt)  # voiced: only creep up
        self.floor_db = f
        return f

    def feed(self, time: float, frame: np.ndarray, own_voice: bool = False) -> Step:
        """One frame. ``own_voice``: the robot is speaking now, so this sound must not start or extend an utterance."""
        if len(frame) != self.n:
            raise ValueError(f"frame has {len(frame)} samples, expected {self.n}")
        s = self.settings
        e = energy_db(frame)
        voiced = self._vad.is_speech(frame.tobytes(), self.rate)
        floor = self._update_floor(e, voiced)
        speech = voiced and e >= floor + s.margin_db and e >= s.min_energy_db and not own_voice
        flag = Flag(time, speech, voiced, e, floor)
        end = time + self.dt
        event: Started | Ended | None = None
        if speech:
            if self._onset is None or (not self.in_utterance and time - self._last_end > self._gap):
                self._onset, self._speech_s = time, 0.0  # a new candidate
            self._speech_s += self.dt
            self._last_end = end
            if not self.in_utterance and self._speech_s >= s.min_speech_s - 1e-9:
                self.in_utterance = True
                event = Started(self._onset)
        elif self.in_utterance and end - self._last_end >= s.silence_s - 1e-9:
            event = Ended(self._onset, self._last_end)  # type: ignore[arg-type]
            self._reset()
        elif self._onset is not None and not self.in_utterance and end - self._last_end > self._gap:
            self._reset()  # too short: a click, a breath
        return Step(flag, event)

    def flush(self) -> Ended | None:
        """End of input: close the open utterance at its last speech frame, drop a pending candidate."""
        ended = Ended(self._onset, self._last_end) if self.in_utterance and self._onset is not None else None
        self._reset()
        return ended

    def _reset(self) -> None:
        self._onset, self._speech_s, self.in_utterance = None, 0.0, False


def segment(
    samples: np.ndarray, rate: int = 16000, settings: SegmenterSettings | None = None, frame_ms: int = 20
) -> list[Ended]:
    """Utterances (onset, end) of a whole recording: what ``robot-runtime vad`` prints."""
    seg = Segmenter(settings, rate, frame_ms)
    out = [st.event for t, f in iter_frames(samples, rate, frame_ms) if isinstance((st := seg.feed(t, f)).event, Ended)]
    last = seg.flush()
    return [e for e in out if e is not None] + ([last] if last else [])


def vad_flags(samples: np.ndarray, rate: int, frame_ms: int, mode: int) -> Iterator[bool]:
    """webrtcvad's own decision per frame, through the project's framing (checks it against upstream's flags)."""
    vad = webrtcvad.Vad(mode)
    for _, frame in iter_frames(samples, rate, frame_ms):
        yield vad.is_speech(frame.tobytes(), rate)
