"""Sound direction from two microphones: GCC-PHAT time difference of arrival, binned left / front / right.

The paper's robot had an operator tell it where the sound came from; with two channels (the iCub's ears, a stereo
webcam) the delay between them says which side the speaker is on. GCC-PHAT whitens the cross-spectrum so the
correlation peak is sharp even in reverberant rooms; it is averaged over the frames of the utterance with the most
energy (speech, not the pauses), then interpolated to a fraction of a sample.

Convention: a positive delay means the left channel (column 0) hears the sound first, i.e. it comes from the robot's
left; azimuth is positive to the left, as everywhere in the runtime.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_runtime import Module, ModuleError, setting
from robot_runtime import topics as T
from robot_runtime.clock import wait_for

from .history import AudioHistory

SPEED_OF_SOUND = 343.0  # m/s, at 20 degrees C


@dataclass(frozen=True)
class Tdoa:
    delay_samples: float  # positive: left first
    peak: float  # height of the whitened correlation peak, 0..1: how clear the estimate is


def gcc_phat(left: np.ndarray, right: np.ndarray, max_delay: float, rate: int = 16000,
             band: tuple[float, float] = (100.0, 4000.0), frame: int = 1024, interp: int = 16,
             keep: float = 0.5) -> Tdoa:
    """Delay of ``right`` behind ``left`` in samples (positive: left first), searched within ``+-max_delay``.

    The signal is cut into half-overlapping Hann frames of ``frame`` samples; the ``keep`` fraction with the most
    energy contributes its PHAT-weighted cross-spectrum to the average. Only the ``band`` (Hz) counts: whitening
    gives every frequency the same weight, and bins where there is no speech (above 4 kHz on telephone audio,
    mains hum below 100 Hz) would only add the microphones' independent noise.
    """
    n = min(len(left), len(right))
    if n < 64:
        raise ValueError(f"need at least 64 samples for a delay estimate, got {n}")
    if not 0 <= band[0] < band[1]:
        raise ValueError(f"empty frequency band {band}")
    left = left[:n].astype(np.float64)
    right = right[:n].astype(np.float64)
    frame = min(frame, 1 << (n.bit_length() - 1))
    hop = frame // 2
    starts = np.arange(0, n - frame + 1, hop)
    idx = starts[:, None] + np.arange(frame)[None, :]
    win = np.hanning(frame)
    fl, fr = left[idx] * win, right[idx] * win
    energy = (fl**2 + fr**2).sum(axis=1)
    k = max(1, int(math.ceil(keep * len(starts))))
    best = np.argsort(energy)[-k:]
    nfft = 2 * frame  # zero-padding: linear, not circular, correlation
    L = np.fft.rfft(fl[best], nfft)
    R = np.fft.rfft(fr[best], nfft)
    cross = R * np.conj(L)
    cross /= np.abs(cross) + 1e-12
    freqs = np.fft.rfftfreq(nfft, 1.0 / rate)
    cross[:, (freqs < band[0]) | (freqs > band[1])] = 0.0
    in_band = max(1, int(((freqs >= band[0]) & (freqs <= band[1])).sum()))
    cc = np.fft.irfft(cross.mean(axis=0), nfft * interp) * (nfft * interp / (2 * in_band))  # upsampled, peak <= 1
    m = int(math.ceil(max_delay * interp))
    window = np.concatenate([cc[-m:], cc[: m + 1]]) if m else cc[:1]  # lags -m .. +m
    i = int(np.argmax(window))
    shift = 0.0
    if 0 < i < len(window) - 1:  # parabolic refinement between the upsampled points
        a, b, c = window[i - 1], window[i], window[i + 1]
        d = a - 2 * b + c
        shift = 0.5 * (a - c) / d if d != 0 else 0.0
    return Tdoa(delay_samples=(i - m + shift) / interp, peak=float(window[i]))


def max_delay_samples(mic_distance_m: float, rate: int) -> float:
    """The largest physically possible delay: sound arriving along the axis through both microphones."""
    return mic_distance_m / SPEED_OF_SOUND * rate


def azimuth_deg(delay: float, max_delay: float) -> float:
    """Far-field angle from the delay, degrees, positive to the left."""
    return math.degrees(math.asin(max(-1.0, min(1.0, delay / max_delay))))


def side_of(azimuth: float, front_deg: float) -> T.Side:
    if azimuth > front_deg:
        return "left"
    if azimuth < -front_deg:
        return "right"
    return "front"


@dataclass(frozen=True)
class DirectionConfig:
    mic_distance_m: float = setting(0.14, min=0.01, max=2.0, help="distance between the two microphones")
    max_delay_samples: float = setting(0.0, min=0.0, max=200.0,
                                       help="search range; 0: from mic_distance_m and the speed of sound")
    band_low_hz: float = setting(100.0, min=0.0, max=24000.0, help="lowest frequency used for the delay")
    band_high_hz: float = setting(4000.0, min=100.0, max=24000.0, help="highest frequency used (speech band)")
    front_deg: float = setting(20.0, min=0.0, max=90.0, help="|azimuth| up to this is 'front'")
    early_s: float = setting(0.5, min=0.0, max=10.0,
                             help="publish a first estimate this long after the onset; 0: only at the end")
    max_utterance_s: float = setting(20.0, min=1.0, max=120.0, help="longer utterances use their last part")


class SoundDirectionModule(Module):
    """Publishes ``sound.direction`` for each utterance: an early estimate after ``early_s`` of speech (if the
    utterance lasts that long) and the final one at ``utterance.ended``; the last one per utterance id counts."""

    name = "sound_direction"
    Config = DirectionConfig
    publishes = (T.SOUND_DIRECTION,)
    subscribes = (T.AUDIO, T.UTTERANCE_STARTED, T.UTTERANCE_ENDED)

    async def start(self) -> None:
        c: DirectionConfig = self.config
        if c.band_low_hz >= c.band_high_hz:
            raise ModuleError(f"[sound_direction] band_low_hz ({c.band_low_hz}) must be below band_high_hz "
                              f"({c.band_high_hz})")
        self.history = AudioHistory(c.max_utterance_s + 5.0)
        self._mono_logged = False
        self._done: set[int] = set()  # utterances whose final estimate is out
        self.ctx.subscribe(T.AUDIO, self.on_audio)
        self.ctx.subscribe(T.UTTERANCE_STARTED, self.on_started)
        self.ctx.subscribe(T.UTTERANCE_ENDED, self.on_ended)

    async def on_audio(self, chunk: T.AudioChunk) -> None:
        if self.history.rate != chunk.rate:
            self.history = AudioHistory(self.history.max_s, chunk.rate)
        channels = chunk.samples.shape[1] if chunk.samples.ndim == 2 else 1
        if channels < 2:
            if not self._mono_logged:
                self.ctx.log.warning("sound_direction_off", reason="the microphone has one channel: no direction")
                self._mono_logged = True
            return
        self.history.append(chunk.start, chunk.samples)

    async def _wait(self, t: float) -> bool:
        """Wait for the audio up to ``t``; False if it does not come (source ended, mono input)."""
        if self.history.channels < 2:
            return False
        try:
            await wait_for(self.ctx.clock, self.history.until(t), 2.0)
        except TimeoutError:
            return self.history.end > 0
        return True

    async def on_started(self, msg: T.UtteranceStarted) -> None:
        c: DirectionConfig = self.config
        if c.early_s <= 0 or not await self._wait(msg.onset + c.early_s):
            return
        await self._estimate(msg.utterance_id, msg.onset, msg.onset + c.early_s, final=False)

    async def on_ended(self, msg: T.UtteranceEnded) -> None:
        if await self._wait(msg.end):
            self._done.add(msg.utterance_id)
            t0 = max(msg.onset, msg.end - self.config.max_utterance_s)
            await self._estimate(msg.utterance_id, t0, msg.end, final=True)
        if len(self._done) > 64:
            self._done = {i for i in self._done if i > msg.utterance_id - 16}

    async def _estimate(self, utterance_id: int, t0: float, t1: float, final: bool) -> None:
        c: DirectionConfig = self.config
        x = self.history.extract(t0, t1)
        if len(x) < 64 or x.shape[1] < 2 or (not final and utterance_id in self._done):
            return
        limit = c.max_delay_samples or max_delay_samples(c.mic_distance_m, self.history.rate)
        band = (c.band_low_hz, c.band_high_hz)
        # ~35 ms for 20 s of audio: off the loop
        tdoa = await self.ctx.run_blocking(gcc_phat, x[:, 0], x[:, 1], limit, self.history.rate, band)
        if not final and utterance_id in self._done:
            return  # the final estimate overtook this early one
        az = azimuth_deg(tdoa.delay_samples, limit)
        side = side_of(az, c.front_deg)
        self.ctx.log.debug("sound_direction", utterance_id=utterance_id, delay=round(tdoa.delay_samples, 2),
                           azimuth=round(az, 1), side=side, peak=round(tdoa.peak, 3))
        await self.ctx.publish(T.SOUND_DIRECTION, T.SoundDirection(utterance_id, tdoa.delay_samples, az, side))
