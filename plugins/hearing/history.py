"""A bounded rolling buffer of recent audio, addressed by source time.

Sound direction and speech-to-text both need the audio of an utterance once it has ended, i.e. from its onset up to
``silence_s`` ago. Keeping the last ``max_s`` seconds of chunks (and nothing older) bounds the memory whatever the
length of the conversation; an utterance longer than that is cut to its last ``max_s`` seconds.
"""

from __future__ import annotations

import asyncio
from collections import deque

import numpy as np


class AudioHistory:
    def __init__(self, max_s: float, rate: int = 16000) -> None:
        self.max_s = max_s
        self.rate = rate
        self._chunks: deque[tuple[float, np.ndarray]] = deque()  # (start, (n, channels) int16)
        self._samples = 0
        self._grew: asyncio.Event | None = None

    @property
    def start(self) -> float:
        return self._chunks[0][0] if self._chunks else 0.0

    @property
    def end(self) -> float:
        """Time just after the newest sample (0 when empty)."""
        if not self._chunks:
            return 0.0
        t, x = self._chunks[-1]
        return t + len(x) / self.rate

    @property
    def channels(self) -> int:
        return int(self._chunks[-1][1].shape[1]) if self._chunks else 0

    def append(self, start: float, samples: np.ndarray) -> None:
        x = samples.reshape(len(samples), -1)
        if self._chunks and x.shape[1] != self._chunks[-1][1].shape[1]:
            self.clear()  # the device changed: older audio cannot be joined to the new
        self._chunks.append((start, x))
        self._samples += len(x)
        limit = int(self.max_s * self.rate)
        while self._samples - len(self._chunks[0][1]) >= limit:
            self._samples -= len(self._chunks.popleft()[1])
        if self._grew is not None:
            self._grew.set()

    def clear(self) -> None:
        self._chunks.clear()
        self._samples = 0

    def extract(self, t0: float, t1: float) -> np.ndarray:
        """Samples ``(n, channels)`` from ``t0`` to ``t1``, as far as the buffer still holds them."""
        parts = []
        for start, x in self._chunks:
            end = start + len(x) / self.rate
            if end <= t0 or start >= t1:
                continue
            i0 = max(0, int(round((t0 - start) * self.rate)))
            i1 = min(len(x), int(round((t1 - start) * self.rate)))
            if i1 > i0:
                parts.append(x[i0:i1])
        if not parts:
            return np.zeros((0, max(1, self.channels)), np.int16)
        return np.concatenate(parts)

    async def until(self, t: float) -> None:
        """Return once the buffer holds audio up to time ``t`` (wrap in a clock timeout: audio may stop)."""
        if self._grew is None:
            self._grew = asyncio.Event()
        while self.end < t - 0.5 / self.rate:
            self._grew.clear()
            await self._grew.wait()
