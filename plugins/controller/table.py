"""The controller's states, events and transition table, as data (the README shows :func:`markdown`).

A row ``(state, event) -> (next state, action)`` says what the controller does when ``event`` happens in ``state``;
an event with no row in the current state is ignored (and logged at debug level). Actions are method names of
:class:`~robot_runtime_plugins.controller.module.ControllerModule` (``_do_<action>``); an action may fire a
follow-up event (``decide`` fires ``decided_reply`` / ``decided_turn`` / ``decided_explore`` / ``decided_none``).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class State(str, Enum):
    IDLE = "idle"
    LISTENING = "listening"  # an utterance is under way, no estimate yet
    ESTIMATING = "estimating"  # estimates are arriving every 0.8 s
    DECIDING = "deciding"  # the utterance ended: waiting for the final estimate (or the timeout)
    REPLYING = "replying"  # acting: the robot was addressed and answers
    TURNING = "turning"  # acting: the head turns to the addressee
    EXPLORING = "exploring"  # acting: nobody remembered where the estimate points: look there

    def __str__(self) -> str:
        return self.value


ACTING = (State.REPLYING, State.TURNING, State.EXPLORING)


class Event(str, Enum):
    UTTERANCE_STARTED = "utterance_started"
    SPEAKER = "speaker"
    ESTIMATE = "estimate"
    UTTERANCE_ENDED = "utterance_ended"
    FINAL_ESTIMATE = "final_estimate"
    DECISION_TIMEOUT = "decision_timeout"
    DECIDED_REPLY = "decided_reply"
    DECIDED_TURN = "decided_turn"
    DECIDED_EXPLORE = "decided_explore"
    DECIDED_NONE = "decided_none"
    HEAD_ARRIVED = "head_arrived"
    EXPLORE_DONE = "explore_done"
    REPLY_DONE = "reply_done"
    ACT_TIMEOUT = "act_timeout"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class Transition:
    next: State
    action: str | None = None
    why: str = ""


S, E = State, Event
TABLE: dict[tuple[State, Event], Transition] = {
    (S.IDLE, E.UTTERANCE_STARTED): Transition(S.LISTENING, "begin", "someone starts speaking"),
    (S.IDLE, E.SPEAKER): Transition(S.IDLE, "look_at_speaker", "turn the head to the speaker"),
    (S.LISTENING, E.SPEAKER): Transition(S.LISTENING, "look_at_speaker", "turn the head to the speaker"),
    (S.LISTENING, E.ESTIMATE): Transition(S.ESTIMATING, None, "the first 10 frames are in"),
    (S.LISTENING, E.UTTERANCE_ENDED): Transition(S.DECIDING, "await_final", "wait for the final estimate"),
    (S.LISTENING, E.FINAL_ESTIMATE): Transition(S.DECIDING, "decide", "final estimate before the end event"),
    (S.ESTIMATING, E.SPEAKER): Transition(S.ESTIMATING, "look_at_speaker", "turn the head to the speaker"),
    (S.ESTIMATING, E.ESTIMATE): Transition(S.ESTIMATING, None, "one more estimate"),
    (S.ESTIMATING, E.UTTERANCE_ENDED): Transition(S.DECIDING, "await_final", "wait for the final estimate"),
    (S.ESTIMATING, E.FINAL_ESTIMATE): Transition(S.DECIDING, "decide", "final estimate before the end event"),
    (S.DECIDING, E.SPEAKER): Transition(S.DECIDING, "look_at_speaker", "late speaker: still look at them"),
    (S.DECIDING, E.FINAL_ESTIMATE): Transition(S.DECIDING, "decide", "decide from the final estimate"),
    (S.DECIDING, E.DECISION_TIMEOUT): Transition(S.DECIDING, "decide", "no final estimate in time"),
    (S.DECIDING, E.DECIDED_REPLY): Transition(S.REPLYING, None, "the robot was addressed"),
    (S.DECIDING, E.DECIDED_TURN): Transition(S.TURNING, None, "someone else was addressed"),
    (S.DECIDING, E.DECIDED_EXPLORE): Transition(S.EXPLORING, "explore", "nobody remembered there: look"),
    (S.DECIDING, E.DECIDED_NONE): Transition(S.IDLE, None, "nothing to act on"),
    (S.DECIDING, E.UTTERANCE_STARTED): Transition(S.LISTENING, "decide_then_begin", "the next utterance began"),
    (S.LISTENING, E.UTTERANCE_STARTED): Transition(S.LISTENING, "decide_then_begin", "a start without an end"),
    (S.ESTIMATING, E.UTTERANCE_STARTED): Transition(S.LISTENING, "decide_then_begin", "a start without an end"),
    (S.EXPLORING, E.HEAD_ARRIVED): Transition(S.EXPLORING, "look_around", "the head is there: watch a moment"),
    (S.EXPLORING, E.EXPLORE_DONE): Transition(S.DECIDING, "decide_after_explore", "decide from what was found"),
    (S.EXPLORING, E.ACT_TIMEOUT): Transition(S.DECIDING, "decide_after_explore", "the head never got there"),
    (S.REPLYING, E.REPLY_DONE): Transition(S.IDLE, None, "the robot finished speaking"),
    (S.TURNING, E.HEAD_ARRIVED): Transition(S.IDLE, None, "the head faces the addressee"),
}
for _s in ACTING:
    TABLE[(_s, E.UTTERANCE_STARTED)] = Transition(S.LISTENING, "begin", "a new utterance interrupts")
    if _s is not S.EXPLORING:
        TABLE[(_s, E.ACT_TIMEOUT)] = Transition(S.IDLE, None, "the action did not complete in time")
        TABLE[(_s, E.SPEAKER)] = Transition(_s, "look_at_speaker", "turn the head to the speaker")

# The modules working in each state: the dashboard's architecture view lights them up.
ACTIVE: dict[State, tuple[str, ...]] = {
    S.IDLE: ("hardware", "vad", "perception", "memory"),
    S.LISTENING: ("hardware", "vad", "sound_direction", "perception", "speaker", "memory", "controller"),
    S.ESTIMATING: ("hardware", "vad", "sound_direction", "perception", "speaker", "addressee", "memory", "controller"),
    S.DECIDING: ("addressee", "stt", "memory", "controller"),
    S.REPLYING: ("controller", "speech", "actions", "hardware"),
    S.TURNING: ("controller", "actions", "hardware"),
    S.EXPLORING: ("controller", "actions", "hardware", "perception", "memory"),
}


def markdown(table: dict[tuple[State, Event], Transition] = TABLE) -> str:
    """The table as a markdown table, in state order, for the README."""
    order = list(State)
    rows = sorted(table.items(), key=lambda kv: (order.index(kv[0][0]), list(Event).index(kv[0][1])))
    lines = ["| state | event | next state | action | why |", "|---|---|---|---|---|"]
    for (s, e), tr in rows:
        lines.append(f"| {s} | {e} | {tr.next} | {tr.action or '-'} | {tr.why} |")
    return "\n".join(lines)
