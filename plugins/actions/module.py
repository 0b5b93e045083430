"""The ``actions`` module: turns estimates and decisions into face, gaze and (optionally) words.

The ``hardware`` module executes the commands (LOOK_AT, FACE, SAY) on the Head, Face and Voice and reports the
voice as VOICE_STATE, which hearing uses to ignore the robot's own speech.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from robot_runtime.config import setting
from robot_runtime.module import Module
from robot_runtime.topics import (
    DECISION, ESTIMATE, FACE, HEAD_STATE, LOOK_AT, SAY, UTTERANCE_STARTED, VOICE_STATE, Decision, Estimate,
    FaceExpression, HeadState, LookAt, Say, UtteranceStarted, VoiceState,
)

from .expression import Mood, face


@dataclass(frozen=True)
class ActionsConfig:
    happy_above: float = setting(0.8, min=0.0, max=1.0, help="mouth happy when the estimate's confidence is over this")
    embodied: bool = setting(True, help="show estimates on the face (mouth, eyebrows, LED)")
    explain_verbally: str = setting(
        "off", choices=("off", "corrections", "always"),
        help="say the estimate's explanation at the end of utterances: never, only with corrections, or always")
    turn_fallback_deg: float = setting(
        30.0, min=0.0, max=180.0, help="without a remembered addressee, turn this far beside the current gaze")


class ActionsModule(Module):
    name = "actions"
    Config = ActionsConfig
    publishes = (FACE, LOOK_AT, SAY)
    subscribes = (ESTIMATE, DECISION, VOICE_STATE, HEAD_STATE, UTTERANCE_STARTED)

    async def start(self) -> None:
        self.mood = Mood()
        self._estimates: dict[int, Estimate] = {}  # the latest estimate per utterance
        self._head = (0.0, 0.0)
        self._shown: FaceExpression | None = None
        self.ctx.subscribe(ESTIMATE, self._on_estimate)
        self.ctx.subscribe(DECISION, self._on_decision)
        self.ctx.subscribe(VOICE_STATE, self._on_voice)
        self.ctx.subscribe(HEAD_STATE, self._on_head)
        self.ctx.subscribe(UTTERANCE_STARTED, self._on_started)

    async def _show(self) -> None:
        if not self.config.embodied:
            return
        expr = face(self.mood, self.config.happy_above)
        if expr != self._shown:  # only changes: the face is a state, not a stream
            self._shown = expr
            await self.ctx.publish(FACE, expr)

    def _on_head(self, msg: HeadState) -> None:
        self._head = (msg.azimuth, msg.elevation)

    async def _on_started(self, msg: UtteranceStarted) -> None:
        self.mood = replace(self.mood, label=None, confidence=None)  # a new utterance: no belief yet
        await self._show()

    async def _on_voice(self, msg: VoiceState) -> None:
        if msg.speaking != self.mood.speaking:
            # done speaking: the robot has answered, it is no longer the addressee of anything
            self.mood = replace(self.mood, speaking=True) if msg.speaking else Mood()
            await self._show()

    async def _on_estimate(self, msg: Estimate) -> None:
        self._estimates[msg.utterance_id] = msg
        for old in sorted(self._estimates)[:-16]:
            del self._estimates[old]
        self.mood = replace(self.mood, label=msg.label, confidence=msg.confidence)
        await self._show()

    async def _on_decision(self, msg: Decision) -> None:
        est = self._estimates.get(msg.utterance_id)
        conf = est.confidence if (est is not None and not msg.corrected) else None
        label = msg.addressee if msg.addressee in ("ROBOT", "LEFT", "RIGHT") else None
        self.mood = replace(self.mood, label=label, confidence=conf)
        await self._show()
        if msg.action == "turn":
            await self._turn(msg)
        if msg.action != "explore":
            await self._explain(msg, est)

    async def _turn(self, msg: Decision) -> None:
        mem = self.ctx.service("memory")
        found = mem.toward(msg.addressee) if mem is not None else []
        if found:
            p = found[0]
            cmd = LookAt(azimuth=p.azimuth, elevation=p.elevation, reason=f"addressee {p.track_id}")
        else:
            sign = 1.0 if msg.addressee == "LEFT" else -1.0
            cmd = LookAt(azimuth=self._head[0] + sign * self.config.turn_fallback_deg, elevation=self._head[1],
                         reason=f"addressee {msg.addressee.lower()} (not in memory)")
        self.ctx.log.info("turn_to_addressee", utterance=msg.utterance_id, azimuth=round(cmd.azimuth, 1),
                          reason=cmd.reason)
        await self.ctx.publish(LOOK_AT, cmd)

    async def _explain(self, msg: Decision, est: Estimate | None) -> None:
        mode = self.config.explain_verbally
        if mode == "off" or (mode == "corrections" and not msg.corrected):
            return
        parts = []
        if est is not None and est.explanation.sentence:
            parts.append(est.explanation.sentence)
        if msg.corrected:
            parts.append(msg.reason)
        if parts:
            await self.ctx.publish(SAY, Say(text=" ".join(parts), utterance_id=msg.utterance_id, kind="explanation"))
