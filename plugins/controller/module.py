"""The ``controller`` module: runs the transition table of :mod:`.table` on bus events.

It turns the head to the speaker, publishes its state and the modules working in it (for the dashboard), and at
the end of each utterance a :class:`~robot_runtime.topics.Decision` (after the final estimate, or after
``decision_timeout_s`` of clock time without one), with the spatial memory's corrections. Replies and turns are
carried out by the ``speech`` and ``actions`` modules; the controller watches them complete (the voice going quiet,
the head arriving).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

from robot_runtime.config import setting
from robot_runtime.module import Module
from robot_runtime.topics import (
    CONTROLLER, DECISION, ESTIMATE, HEAD_STATE, LOOK_AT, MEMORY, SAY, SPEAKER, UTTERANCE_ENDED, UTTERANCE_STARTED,
    VOICE_STATE, ControllerState, Decision, Estimate, HeadState, LookAt, MemoryState, Say, Speaker, UtteranceEnded,
    UtteranceStarted, VoiceState,
)

from .corrections import Verdict, after_explore, decide
from .table import ACTING, ACTIVE, TABLE, Event, State


@dataclass(frozen=True)
class ControllerConfig:
    decision_timeout_s: float = setting(1.0, min=0.0, help="decide this long after the utterance end without a final estimate")
    look_at_speaker: bool = setting(True, help="turn the head to the speaker when the speaker is known")
    correct_with_memory: bool = setting(True, help="check LEFT/RIGHT estimates against the spatial memory")
    explore: bool = setting(True, help="look where a LEFT/RIGHT estimate points when nobody is remembered there")
    explore_offset_deg: float = setting(40.0, min=0.0, max=180.0, help="how far beside the speaker to look")
    explore_look_s: float = setting(1.2, min=0.0, help="after the head arrives, watch this long before deciding")
    explore_timeout_s: float = setting(4.0, min=0.0, help="give up waiting for the head while exploring")
    act_timeout_s: float = setting(20.0, min=0.0, help="a reply or a turn that has not completed by then is over")
    arrive_tol_deg: float = setting(3.0, min=0.0, help="the head has arrived within this many degrees")
    no_estimate: str = setting("none", choices=("none", "reply"), help="what to do with an utterance without estimate")


@dataclass
class Utterance:
    uid: int
    speaker: int | None = None
    last: Estimate | None = None
    final: Estimate | None = None
    ended: bool = False
    decided: bool = False
    verdict: Verdict | None = None


@dataclass
class _Reply:
    text: str | None = None
    speaking: bool = False


class ControllerModule(Module):
    name = "controller"
    Config = ControllerConfig
    publishes = (CONTROLLER, DECISION, LOOK_AT)
    subscribes = (UTTERANCE_STARTED, UTTERANCE_ENDED, SPEAKER, ESTIMATE, VOICE_STATE, HEAD_STATE, LOOK_AT, SAY, MEMORY)

    async def start(self) -> None:
        self.state = State.IDLE
        self.utterances: dict[int, Utterance] = {}
        self.current: int | None = None
        self._lock = asyncio.Lock()
        self._timers: dict[str, tuple[int, asyncio.Task[Any]]] = {}
        self._gen = 0
        self._target: float | None = None  # azimuth the head was last told to look at, while acting
        self._head: tuple[float, float] | None = None
        self._pending_look: int | None = None  # speaker track not in memory yet
        self._reply = _Reply()
        self._explore_uid: int | None = None
        c = self.ctx
        c.subscribe(UTTERANCE_STARTED, self._on_started)
        c.subscribe(UTTERANCE_ENDED, self._on_ended)
        c.subscribe(SPEAKER, self._on_speaker)
        c.subscribe(ESTIMATE, self._on_estimate)
        c.subscribe(VOICE_STATE, self._on_voice)
        c.subscribe(HEAD_STATE, self._on_head)
        c.subscribe(LOOK_AT, self._on_look)
        c.subscribe(SAY, self._on_say)
        c.subscribe(MEMORY, self._on_memory)
        await self._publish_state()

    # -- the machine -------------------------------------------------------------------------------------------------
    async def fire(self, event: Event, **data: Any) -> None:
        async with self._lock:
            await self._fire(event, data)

    async def _fire(self, event: Event, data: dict[str, Any]) -> None:
        """Apply one row of the table (the lock is held; actions may fire follow-up events)."""
        tr = TABLE.get((self.state, event))
        if tr is None:
            self.ctx.log.debug("controller_ignored", state=str(self.state), trigger=str(event))
            return
        prev, self.state = self.state, tr.next
        if prev is not tr.next:
            self.ctx.log.info("controller_state", previous=str(prev), state=str(tr.next), trigger=str(event))
            self._left(prev)
            self._entered(tr.next)
            await self._publish_state()
        if tr.action:
            await getattr(self, f"_do_{tr.action}")(data)

    def _left(self, state: State) -> None:
        if state in ACTING:
            self._cancel("act")
            self._cancel("explore")
            self._target = None

    def _entered(self, state: State) -> None:
        if state in ACTING:
            self._target = None  # only a gaze command given from now on counts for arrival
            timeout = self.config.explore_timeout_s if state is State.EXPLORING else self.config.act_timeout_s
            self._after("act", timeout, Event.ACT_TIMEOUT)
        if state is State.REPLYING:
            self._reply = _Reply()

    def active_modules(self) -> tuple[str, ...]:
        """The modules working in this state (:data:`ACTIVE`), keeping those this run has loaded."""
        names = ACTIVE[self.state]
        runners = getattr(self.ctx.service("runtime"), "runners", None)
        return tuple(n for n in names if n in runners) if runners else names

    async def _publish_state(self) -> None:
        await self.ctx.publish(CONTROLLER, ControllerState(state=str(self.state), active_modules=self.active_modules()))

    # -- timers on the clock ---------------------------------------------------------------------------------------
    def _after(self, key: str, delay: float, event: Event, **data: Any) -> None:
        self._cancel(key)
        self._gen += 1
        gen = self._gen

        async def timer() -> None:
            await self.ctx.clock.sleep(delay)
            if self._timers.get(key, (None,))[0] == gen:
                del self._timers[key]
                await self.fire(event, **data)

        self._timers[key] = (gen, self.ctx.spawn(timer(), name=f"controller:{key}"))

    def _cancel(self, key: str) -> None:
        entry = self._timers.pop(key, None)
        if entry is not None and entry[1] is not asyncio.current_task():
            entry[1].cancel()

    # -- inputs ----------------------------------------------------------------------------------------------------
    def _utt(self, uid: int) -> Utterance:
        u = self.utterances.get(uid)
        if u is None:
            u = self.utterances[uid] = Utterance(uid)
            for old in sorted(self.utterances)[:-16]:  # keep the recent ones only
                del self.utterances[old]
        return u

    async def _on_started(self, msg: UtteranceStarted) -> None:
        self._utt(msg.utterance_id)
        await self.fire(Event.UTTERANCE_STARTED, uid=msg.utterance_id)

    async def _on_ended(self, msg: UtteranceEnded) -> None:
        self._utt(msg.utterance_id).ended = True
        if msg.utterance_id == self.current:
            await self.fire(Event.UTTERANCE_ENDED, uid=msg.utterance_id)

    async def _on_speaker(self, msg: Speaker) -> None:
        self._utt(msg.utterance_id).speaker = msg.track_id
        if msg.utterance_id == self.current:
            await self.fire(Event.SPEAKER, uid=msg.utterance_id, track=msg.track_id)

    async def _on_estimate(self, msg: Estimate) -> None:
        u = self._utt(msg.utterance_id)
        if u.decided or msg.utterance_id != self.current:
            return
        if msg.final:
            u.final = msg
            await self.fire(Event.FINAL_ESTIMATE, uid=msg.utterance_id)
        else:
            u.last = msg
            await self.fire(Event.ESTIMATE, uid=msg.utterance_id)

    async def _on_say(self, msg: Say) -> None:
        if msg.kind == "reply" and self.state is State.REPLYING:
            self._reply.text = msg.text

    async def _on_voice(self, msg: VoiceState) -> None:
        r = self._reply
        if self.state is not State.REPLYING or r.text is None:
            return
        if msg.speaking and (not msg.text or msg.text == r.text):
            r.speaking = True
        elif not msg.speaking and r.speaking:
            await self.fire(Event.REPLY_DONE)

    async def _on_look(self, msg: LookAt) -> None:
        if self.state in ACTING:
            self._target = msg.azimuth

    async def _on_head(self, msg: HeadState) -> None:
        self._head = (msg.azimuth, msg.elevation)
        if self._target is not None and abs(msg.azimuth - self._target) <= self.config.arrive_tol_deg:
            self._target = None
            await self.fire(Event.HEAD_ARRIVED)

    async def _on_memory(self, msg: MemoryState) -> None:
        tid = self._pending_look
        if tid is None or self.state in ACTING:
            return
        for p in msg.people:
            if p.track_id == tid:
                self._pending_look = None
                await self.ctx.publish(LOOK_AT, LookAt(azimuth=p.azimuth, elevation=p.elevation,
                                                       reason=f"speaker {tid}"))
                return

    # -- actions (named in the table) --------------------------------------------------------------------------------
    def _memory(self) -> Any:
        return self.ctx.service("memory") if self.config.correct_with_memory else None

    async def _do_begin(self, data: dict[str, Any]) -> None:
        self.current = data["uid"]
        self._pending_look = None
        self._cancel("decision")
        sp = self._utt(self.current).speaker
        if sp is not None:  # the speaker was known before the start event was handled
            await self._do_look_at_speaker({"uid": self.current, "track": sp})

    async def _do_look_at_speaker(self, data: dict[str, Any]) -> None:
        tid = data.get("track")
        if not self.config.look_at_speaker or tid is None:
            return
        mem = self.ctx.service("memory")
        p = mem.where(tid) if mem is not None else None
        if p is None:
            self._pending_look = tid  # look as soon as the memory knows where they are
            self.ctx.log.info("speaker_not_in_memory_yet", track=tid)
            return
        await self.ctx.publish(LOOK_AT, LookAt(azimuth=p.azimuth, elevation=p.elevation, reason=f"speaker {tid}"))

    async def _do_await_final(self, data: dict[str, Any]) -> None:
        self._after("decision", self.config.decision_timeout_s, Event.DECISION_TIMEOUT, uid=data["uid"])

    async def _do_decide(self, data: dict[str, Any], follow: bool = True) -> None:
        u = self._utt(data["uid"])
        if u.decided:
            return
        self._cancel("decision")
        est = u.final or u.last
        v = decide(None if est is None else est.label, None if est is None else est.confidence, self._memory(),
                   u.speaker, explore=self.config.explore, no_estimate_action=self.config.no_estimate)
        if est is not None and u.final is None:
            v = Verdict(v.estimated, v.addressee, v.action, v.corrected,
                        v.reason + f" (no final estimate within {self.config.decision_timeout_s:g} s: used the last one)",
                        v.target)
        await self._publish_decision(u, v)
        if follow:
            await self._fire(Event(f"decided_{v.action}"), {"uid": u.uid})

    async def _do_decide_then_begin(self, data: dict[str, Any]) -> None:
        if self.current is not None:
            await self._do_decide({"uid": self.current}, follow=False)
        await self._do_begin(data)

    async def _do_explore(self, data: dict[str, Any]) -> None:
        u = self._utt(data["uid"])
        assert u.verdict is not None
        sign = 1.0 if u.verdict.estimated == "LEFT" else -1.0
        mem = self.ctx.service("memory")
        sp = mem.where(u.speaker) if (mem is not None and u.speaker is not None) else None
        base = sp.azimuth if sp is not None else (self._head[0] if self._head else 0.0)
        az = base + sign * self.config.explore_offset_deg
        await self.ctx.publish(LOOK_AT, LookAt(azimuth=az, elevation=0.0,
                                               reason=f"explore {u.verdict.estimated.lower()}"))
        self._target = az
        self._explore_uid = u.uid

    async def _do_look_around(self, data: dict[str, Any]) -> None:
        self._after("explore", self.config.explore_look_s, Event.EXPLORE_DONE)

    async def _do_decide_after_explore(self, data: dict[str, Any]) -> None:
        assert self._explore_uid is not None
        u = self._utt(self._explore_uid)
        assert u.verdict is not None
        v = after_explore(u.verdict.estimated, self.ctx.service("memory"), u.speaker)
        await self._publish_decision(u, v)
        if v.action == "reply":  # look back at the speaker to answer them
            await self._do_look_at_speaker({"uid": u.uid, "track": u.speaker})
        await self._fire(Event(f"decided_{v.action}"), {"uid": u.uid})

    async def _publish_decision(self, u: Utterance, v: Verdict) -> None:
        u.decided, u.verdict = True, v
        log = self.ctx.log.warning if v.corrected else self.ctx.log.info
        log("decision_corrected" if v.corrected else "decision", utterance=u.uid, estimated=v.estimated,
            addressee=v.addressee, action=v.action, reason=v.reason,
            target=None if v.target is None else v.target.track_id)
        await self.ctx.publish(DECISION, Decision(utterance_id=u.uid, estimated=v.estimated, addressee=v.addressee,
                                                  action=v.action, corrected=v.corrected, reason=v.reason))  # type: ignore[arg-type]
