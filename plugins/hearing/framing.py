"""Cutting a stream of audio chunks into fixed-length frames with their times.

webrtcvad accepts only 10, 20 or 30 ms frames at 8, 16, 32 or 48 kHz, while microphones deliver chunks of any size.
:class:`Framer` re-blocks chunks into exact frames and keeps each frame's time on the chunk timeline, so every
downstream time (utterance onset, end) is a source time, never a wall-clock reading.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from robot_runtime.topics import AudioChunk

VAD_RATES = (8000, 16000, 32000, 48000)
VAD_FRAME_MS = (10, 20, 30)


class FramingError(ValueError):
    """A rate or frame length webrtcvad cannot take."""


def frame_length(rate: int, frame_ms: int) -> int:
    """Samples per frame, checking that webrtcvad accepts the combination."""
    if rate not in VAD_RATES:
        raise FramingError(f"sample rate {rate} Hz is not one webrtcvad takes ({', '.join(map(str, VAD_RATES))})")
    if frame_ms not in VAD_FRAME_MS:
        raise FramingError(f"frame length {frame_ms} ms is not one webrtcvad takes (10, 20 or 30)")
    return rate * frame_ms // 1000


def to_mono(samples: np.ndarray) -> np.ndarray:
    """(n,) or (n, channels) int16 -> (n,) int16; channels are averaged (VAD does not care about direction)."""
    if samples.ndim == 1:
        return samples.astype(np.int16, copy=False)
    if samples.shape[1] == 1:
        return samples[:, 0].astype(np.int16, copy=False)
    return samples.astype(np.int32).mean(axis=1).astype(np.int16)


class Framer:
    """Re-blocks chunks into frames of ``frame_ms``; each frame comes with the time of its first sample.

    A chunk whose start does not follow the previous one (a gap or a jump of more than half a frame) drops the
    partial frame and restarts the grid at the new chunk, so times never drift across a dropout.
    """

    def __init__(self, rate: int = 16000, frame_ms: int = 20) -> None:
        self.rate = rate
        self.frame_ms = frame_ms
        self.n = frame_length(rate, frame_ms)
        self._buf = np.zeros(0, dtype=np.int16)
        self._origin = 0.0  # start of the current grid; times are origin + samples / rate, so they do not drift
        self._pos = 0  # samples from the origin to _buf[0]
        self._next: float | None = None  # where the next chunk is expected to start

    def push(self, start: float, samples: np.ndarray) -> Iterator[tuple[float, np.ndarray]]:
        """Add a chunk (mono or multi-channel int16, first sample at ``start``) and yield every complete frame."""
        samples = to_mono(samples)
        if self._next is None or abs(start - self._next) > 0.5 * self.n / self.rate:
            self._buf, self._origin, self._pos = samples.copy(), start, 0
        else:
            self._buf = np.concatenate([self._buf, samples])
        self._next = self._origin + (self._pos + len(self._buf)) / self.rate
        n, k = self.n, len(self._buf) // self.n
        for i in range(k):
            yield self._origin + (self._pos + i * n) / self.rate, self._buf[i * n : (i + 1) * n]
        if k:
            self._buf = self._buf[k * n :].copy()
            self._pos += k * n


def iter_frames(
    samples: np.ndarray, rate: int = 16000, frame_ms: int = 20, start: float = 0.0
) -> Iterator[tuple[float, np.ndarray]]:
    """Frames of a whole recording, through the same :class:`Framer` the live module uses (the tail is dropped)."""
    yield from Framer(rate, frame_ms).push(start, samples)


def audio_chunks(samples: np.ndarray, rate: int = 16000, start: float = 0.0, block: int = 320) -> Iterator[AudioChunk]:
    """A recording as the ``audio.chunk`` messages a microphone would deliver (tests, benchmarks, tools)."""
    x = samples.reshape(len(samples), -1)
    for i in range(0, len(x) - block + 1, block):
        yield AudioChunk(start=start + i / rate, samples=x[i : i + block], rate=rate)
