"""The vision plugin's own topic: mouth opening per tracked face, which the standard Perception message lacks."""

from __future__ import annotations

from dataclasses import dataclass

from robot_runtime.bus import Message, Topic, drop_oldest


@dataclass(frozen=True)
class MouthOpening(Message):
    """Per track, how far the mouth is below the nose in eye distances (rises as the jaw opens)."""

    frame_index: int
    frame_time: float
    openings: tuple[tuple[int, float], ...]  # (track_id, opening) for the tracks whose landmarks were found


MOUTH = Topic("vision.mouth", MouthOpening, drop_oldest(64), "mouth opening per tracked face, for speaker selection")
