"""The ``speaker`` module: which tracked person speaks the current utterance, and why.

Three cues, each scored in [0, 1] per person in view and combined with configurable weights:

* **mouth**: how much the mouth opening (``vision.mouth``) varies since the utterance began, relative to the person
  whose mouth moves most; talking moves the jaw, listening does not.
* **direction**: when the hearing plugin gives a sound direction, how close the person's azimuth is to it. Both are
  measured from the sensors' own axis (the microphones sit with the camera): azimuth positive to the **left**, so a
  person left of the image centre (``x < w/2``) is at ``atan((w/2 - x) / f)`` (:mod:`robot_runtime.geometry`).
* **centre**: nearness to the image centre, since the robot turns its gaze to the voice.

The choice is published on utterance start (with whatever is known then), again when the sound direction arrives,
and whenever it changes; a new choice must beat the current one by ``switch_margin`` so that noise does not make it
flicker.
"""

from __future__ import annotations

from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

from robot_runtime.config import setting
from robot_runtime.geometry import image_to_angles
from robot_runtime.module import Module
from robot_runtime.topics import (
    PERCEPTION, SOUND_DIRECTION, SPEAKER, UTTERANCE_ENDED, UTTERANCE_STARTED, Perception,
    SoundDirection, Speaker, UtteranceEnded, UtteranceStarted,
)

from .messages import MOUTH, MouthOpening


@dataclass(frozen=True)
class SpeakerConfig:
    mouth_weight: float = setting(0.5, min=0.0, help="weight of mouth motion")
    direction_weight: float = setting(0.3, min=0.0, help="weight of agreement with the sound direction")
    centre_weight: float = setting(0.2, min=0.0, help="weight of nearness to the image centre")
    min_mouth_motion: float = setting(
        0.015, min=0.0, help="mouth-opening spread (eye distances) below which nobody's mouth counts as moving")
    direction_tolerance_deg: float = setting(
        30.0, min=1.0, help="azimuth difference at which the direction cue falls to zero")
    hfov_deg: float = setting(60.0, min=1.0, max=179.0, help="camera horizontal field of view")
    switch_margin: float = setting(0.1, min=0.0, help="score lead a new choice needs over the current one")
    lookback_s: float = setting(0.3, min=0.0, help="mouth samples this long before the onset count too")


@dataclass(frozen=True)
class Cues:
    """One person's cue scores, each in [0, 1] (direction None when there is no sound direction)."""

    track_id: int
    mouth: float
    direction: float | None
    centre: float
    total: float


def azimuth_of(x: float, width: int, hfov_deg: float) -> float:
    """Azimuth of image column ``x`` from the camera's axis (degrees, positive left).

    The microphones sit with the camera (both on the robot's head, or both in a webcam), so the sound direction is
    compared in that shared frame; where the head points does not enter.
    """
    return image_to_angles(x, 0.0, (width, 1), hfov_deg)[0]


def score_people(
    frame: Perception, mouth_motion: dict[int, float], sound_azimuth: float | None, c: SpeakerConfig,
) -> list[Cues]:
    """The cues of everyone in ``frame``, best first."""
    w, _ = frame.image_size
    top = max((mouth_motion.get(p.track_id, 0.0) for p in frame.people), default=0.0)
    out = []
    for p in frame.people:
        cx, _ = p.box.center
        mouth = mouth_motion.get(p.track_id, 0.0) / top if top >= c.min_mouth_motion else 0.0
        centre = max(0.0, 1.0 - abs(cx - w / 2.0) / (w / 2.0))
        direction = None
        total = c.mouth_weight * mouth + c.centre_weight * centre
        if sound_azimuth is not None:
            diff = abs(azimuth_of(cx, w, c.hfov_deg) - sound_azimuth)
            direction = max(0.0, 1.0 - diff / c.direction_tolerance_deg)
            total += c.direction_weight * direction
        out.append(Cues(p.track_id, mouth, direction, centre, total))
    return sorted(out, key=lambda q: -q.total)


def explain(best: Cues, n_people: int, side: str | None) -> str:
    """A short reason naming the cues that decided."""
    if n_people == 1:
        parts = ["the only person in view"]
    else:
        parts = []
        if best.mouth >= 0.999:
            parts.append("mouth moving most")
        if best.direction is not None and best.direction > 0.5:
            parts.append(f"where the sound came from ({side})" if side else "where the sound came from")
        if best.centre > 0.5 and not parts:
            parts.append("nearest the image centre")
        if not parts:
            parts.append("best combined score")
    return "; ".join(parts) + f" (mouth {best.mouth:.2f}, direction " + (
        "n/a" if best.direction is None else f"{best.direction:.2f}") + f", centre {best.centre:.2f})"


class SpeakerModule(Module):
    name = "speaker"
    Config = SpeakerConfig
    publishes = (SPEAKER,)
    subscribes = (UTTERANCE_STARTED, UTTERANCE_ENDED, SOUND_DIRECTION, PERCEPTION, MOUTH)

    async def start(self) -> None:
        self.utterance: UtteranceStarted | None = None
        self.sound: SoundDirection | None = None
        self.frame: Perception | None = None
        self.current: Speaker | None = None
        self._current_total = 0.0
        self._mouth: dict[int, deque[tuple[float, float]]] = defaultdict(lambda: deque(maxlen=250))
        for topic, handler in (
            (UTTERANCE_STARTED, self.on_start), (UTTERANCE_ENDED, self.on_end), (SOUND_DIRECTION, self.on_sound),
            (PERCEPTION, self.on_perception), (MOUTH, self.on_mouth),
        ):
            self.ctx.subscribe(topic, handler)

    # -- inputs -------------------------------------------------------------------------------------------------
    async def on_mouth(self, msg: MouthOpening) -> None:
        for tid, opening in msg.openings:
            self._mouth[tid].append((msg.frame_time, opening))
        stale = [tid for tid, q in self._mouth.items() if q and q[-1][0] < msg.frame_time - 30.0]
        for tid in stale:  # tracks long gone: ids are never reused
            del self._mouth[tid]

    async def on_start(self, msg: UtteranceStarted) -> None:
        self.utterance, self.sound, self.current = msg, None, None
        await self.decide(force=True)

    async def on_end(self, msg: UtteranceEnded) -> None:
        if self.utterance is not None and msg.utterance_id == self.utterance.utterance_id:
            self.utterance = None

    async def on_sound(self, msg: SoundDirection) -> None:
        if self.utterance is not None and msg.utterance_id == self.utterance.utterance_id:
            self.sound = msg
            await self.decide(force=True)  # a new cue: say the choice again, with the reason it now has

    async def on_perception(self, msg: Perception) -> None:
        self.frame = msg
        if self.utterance is not None:
            await self.decide()

    # -- decision -----------------------------------------------------------------------------------------------
    def mouth_motion(self) -> dict[int, float]:
        """Spread (standard deviation) of each track's mouth opening since the utterance began."""
        assert self.utterance is not None
        since = self.utterance.onset - self.config.lookback_s
        out = {}
        for tid, samples in self._mouth.items():
            values = [v for t, v in samples if t >= since]
            if len(values) >= 3:
                out[tid] = float(np.std(values))
        return out

    async def decide(self, force: bool = False) -> None:
        if self.utterance is None:
            return
        uid = self.utterance.utterance_id
        frame = self.frame
        if frame is None or not frame.people:
            if force:
                await self._publish(Speaker(uid, None, "nobody in view"), 0.0)
            return
        sound_az = self.sound.azimuth if self.sound is not None else None
        ranked = score_people(frame, self.mouth_motion(), sound_az, self.config)
        best = ranked[0]
        cur = self.current
        if not force and cur is not None and cur.track_id == best.track_id:
            self._current_total = best.total
            return
        if not force and cur is not None and cur.track_id is not None:
            cur_total = next((q.total for q in ranked if q.track_id == cur.track_id), None)
            if cur_total is not None and best.total < cur_total + self.config.switch_margin:
                self._current_total = cur_total
                return
        side = self.sound.side if self.sound is not None else None
        await self._publish(Speaker(uid, best.track_id, explain(best, len(ranked), side)), best.total)

    async def _publish(self, msg: Speaker, total: float) -> None:
        self.current, self._current_total = msg, total
        self.ctx.log.info("speaker", utterance=msg.utterance_id, track=msg.track_id, reason=msg.reason)
        await self.ctx.publish(SPEAKER, msg)
