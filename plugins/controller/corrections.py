"""From an estimate and the spatial memory to a decision, with the paper's corrections (REFERENCE section 7).

* ``ROBOT`` -> reply.
* ``LEFT`` / ``RIGHT`` with someone remembered (seen now or earlier) on that side of the speaker -> turn to them.
* ``LEFT`` / ``RIGHT`` with nobody remembered there -> the robot was most likely the addressee (corrected), but it
  first looks there (``explore``); after looking, someone found there -> turn to them (the estimate stood), nobody ->
  reply (the correction stands).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from robot_runtime.topics import Remembered

SIDE_WORDS = {"LEFT": "on my left", "RIGHT": "on my right"}
LOOK_WORDS = {"LEFT": "to my left", "RIGHT": "to my right"}


@dataclass(frozen=True)
class Verdict:
    estimated: str  # the estimator's label, "NONE" without any estimate
    addressee: str  # after correction: ROBOT, LEFT, RIGHT or NONE
    action: str  # reply | turn | explore | none
    corrected: bool = False
    reason: str = ""
    target: Remembered | None = None  # the person to turn to


def _pct(confidence: float | None) -> str:
    return "" if confidence is None else f" ({round(100 * confidence)} %)"


def decide(label: str | None, confidence: float | None, memory: Any, speaker_track: int | None, *,
           explore: bool = True, no_estimate_action: str = "none") -> Verdict:
    """The decision at the end of an utterance. ``memory`` is a SpatialMemory or None (no correction possible)."""
    if label is None:
        if no_estimate_action == "reply":
            return Verdict("NONE", "ROBOT", "reply", False, "no addressee estimate: replying anyway")
        return Verdict("NONE", "NONE", "none", False, "no addressee estimate for this utterance")
    if label == "ROBOT":
        return Verdict(label, "ROBOT", "reply", False, f"the estimate says I was addressed{_pct(confidence)}")
    where = SIDE_WORDS[label]
    if memory is None:
        return Verdict(label, label, "turn", False, f"the estimate says {where}{_pct(confidence)}; no memory to check")
    found = memory.toward(label, speaker_track)
    if found:
        return Verdict(label, label, "turn", False,
                       f"the estimate says {where}{_pct(confidence)} and person {found[0].track_id} is there",
                       target=found[0])
    if explore:
        return Verdict(label, "ROBOT", "explore", True,
                       f"the estimate says {where}{_pct(confidence)} but I remember nobody there: "
                       f"I was probably addressed; looking there to check")
    return Verdict(label, "ROBOT", "reply", True,
                   f"Nobody is {where}, so I think you were talking to me.")


def after_explore(label: str, memory: Any, speaker_track: int | None) -> Verdict:
    """The decision after looking where the estimate pointed."""
    where = LOOK_WORDS[label]
    found = memory.toward(label, speaker_track) if memory is not None else []
    if found:
        return Verdict(label, label, "turn", False,
                       f"I looked {where} and found person {found[0].track_id}", target=found[0])
    return Verdict(label, "ROBOT", "reply", True, f"I looked {where} and nobody is there, so you were talking to me.")
