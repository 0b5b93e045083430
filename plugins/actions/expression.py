"""The embodied explanation (paper section 3.2): what the face shows for an estimate and the robot's role.

* mouth: happy when the estimate's confidence is over the threshold (80 %), neutral otherwise;
* eyebrows: toward the estimated side for LEFT / RIGHT, neutral for ROBOT;
* LED: the robot's conversational role, with the spatial memory's colours: green while it speaks, red while it is
  the addressee, white otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot_runtime.topics import FaceExpression

EYEBROWS = {"LEFT": "left", "RIGHT": "right"}


@dataclass(frozen=True)
class Mood:
    """What the face reflects; :func:`face` turns it into a FaceExpression."""

    label: str | None = None  # the addressee the robot currently believes in
    confidence: float | None = None
    speaking: bool = False


def led_for(speaking: bool, addressed: bool) -> str:
    if speaking:
        return "green"
    return "red" if addressed else "white"


def face(mood: Mood, happy_above: float = 0.8) -> FaceExpression:
    happy = mood.confidence is not None and mood.confidence > happy_above
    return FaceExpression(
        mouth="happy" if happy else "neutral",
        eyebrows=EYEBROWS.get(mood.label or "", "neutral"),  # type: ignore[arg-type]
        led=led_for(mood.speaking, mood.label == "ROBOT"),  # type: ignore[arg-type]
    )
