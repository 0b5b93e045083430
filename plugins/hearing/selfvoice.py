"""When the robot itself was speaking, so its own voice is neither detected as an utterance nor transcribed.

``voice.state`` messages are stamped with clock time, the same timeline as audio chunk starts; the intervals are
kept (a few dozen, bounded) rather than a single flag because audio is processed a little after it was captured, and
what matters is whether the robot was speaking *when the sound was made*. A short tail after the robot stops covers
the room's echo and the output latency of the speaker.
"""

from __future__ import annotations

from collections import deque


class OwnVoice:
    def __init__(self, tail_s: float = 0.3, keep: int = 64) -> None:
        self.tail_s = tail_s
        self._spans: deque[list[float | None]] = deque(maxlen=keep)  # [start, end or None while speaking]

    def update(self, speaking: bool, t: float) -> None:
        """A ``voice.state`` message: the robot started (``speaking``) or stopped at clock time ``t``."""
        open_ = bool(self._spans) and self._spans[-1][1] is None
        if speaking and not open_:
            self._spans.append([t, None])
        elif not speaking and open_:
            self._spans[-1][1] = t

    def overlaps(self, t0: float, t1: float) -> bool:
        """Was the robot speaking at any time in ``[t0, t1]`` (its tail included)?"""
        for start, end in self._spans:
            assert start is not None
            if start <= t1 and (end is None or end + self.tail_s >= t0):
                return True
        return False

    def active(self, t: float) -> bool:
        return self.overlaps(t, t)
