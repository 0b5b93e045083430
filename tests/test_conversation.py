"""Whole conversations on a fake clock: memory + controller + actions + speech, in a small simulated world.

The world is a test module: people stand at fixed robot-centric azimuths, the head turns toward LOOK_AT commands at
150 deg/s, every 80 ms it publishes the head state and a PERCEPTION of the people inside the camera's 60 deg field of
view (their face boxes placed with the same pinhole model the memory inverts), and it "speaks" SAY texts for 1 s.
Utterances, speakers, estimates and transcripts are scripted.
"""

from __future__ import annotations

import math

import pytest
import structlog

from robot_runtime import hookimpl
from robot_runtime.module import Module
from robot_runtime.topics import (
    CONTROLLER, DECISION, ESTIMATE, FACE, HEAD_STATE, LOOK_AT, MEMORY, PERCEPTION, SAY, SPEAKER, TRANSCRIPT,
    UTTERANCE_ENDED, UTTERANCE_STARTED, VOICE_STATE, Box, Estimate, Explanation, HeadState, LookAt, Perception,
    Person, Say, Speaker, Transcript, UtteranceEnded, UtteranceStarted, VoiceState,
)
from robot_runtime_plugins.actions import plugin as actions_plugin
from robot_runtime_plugins.controller import plugin as controller_plugin
from robot_runtime_plugins.memory import plugin as memory_plugin
from robot_runtime_plugins.speech import plugin as speech_plugin

W, H, HFOV = 640, 480, 60.0
F = (W / 2) / math.tan(math.radians(HFOV / 2))


class World(Module):
    name = "world"
    publishes = (HEAD_STATE, PERCEPTION, VOICE_STATE)
    subscribes = (LOOK_AT, SAY)
    people: dict[int, float] = {}  # set by each test before starting

    async def start(self) -> None:
        self.head = 0.0
        self.target = 0.0
        self.k = 0
        self.people = dict(type(self).people)
        self.ctx.subscribe(LOOK_AT, self._on_look)
        self.ctx.subscribe(SAY, self._on_say)
        self.ctx.every(0.08, self._tick)

    def _on_look(self, msg: LookAt) -> None:
        self.target = msg.azimuth

    async def _on_say(self, msg: Say) -> None:
        await self.ctx.publish(VOICE_STATE, VoiceState(speaking=True, text=msg.text))
        await self.ctx.clock.sleep(1.0)
        await self.ctx.publish(VOICE_STATE, VoiceState(speaking=False))

    async def _tick(self, t: float) -> None:
        step = 150.0 * 0.08
        self.head += max(-step, min(step, self.target - self.head))
        await self.ctx.publish(HEAD_STATE, HeadState(azimuth=self.head, elevation=0.0, camera_azimuth=self.head))
        seen = []
        for tid, az in self.people.items():
            rel = az - self.head
            if abs(rel) < HFOV / 2 - 1:
                x = W / 2 - F * math.tan(math.radians(rel))
                seen.append(Person(track_id=tid, box=Box(x - 25, 200, x + 25, 250)))
        self.k += 1
        await self.ctx.publish(PERCEPTION, Perception(frame_index=self.k, frame_time=t, image_size=(W, H),
                                                      people=tuple(seen)))


class world_plugin:
    @staticmethod
    @hookimpl
    def robot_runtime_modules() -> list[type]:
        return [World]


PLUGINS = [world_plugin, memory_plugin, controller_plugin, actions_plugin, speech_plugin]
P = {"ROBOT": (0.9, 0.05, 0.05), "LEFT": (0.1, 0.85, 0.05), "RIGHT": (0.1, 0.05, 0.85)}


def estimate(uid: int, label: str, final: bool, n: int = 10, probs: tuple | None = None) -> Estimate:
    probs = probs or P[label]
    return Estimate(utterance_id=uid, final=final, probs=probs, n_frames=n, estimator="scripted",
                    explanation=Explanation(sentence=f"Based on the end of the utterance, the addressee is {label}."))


async def utterance(h, uid: int, speaker: int | None, labels: list[str], final: str | None, text: str = "hello"):
    """Start, speaker, one estimate every 0.8 s, end, then the final estimate and the transcript."""
    await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=uid, onset=h.clock.now()))
    onset = h.clock.now()
    await h.advance(0.2)
    await h.publish(SPEAKER, Speaker(utterance_id=uid, track_id=speaker, reason="scripted"))
    for lab in labels:
        await h.advance(0.8)
        await h.publish(ESTIMATE, estimate(uid, lab, final=False))
    await h.advance(0.3)
    await h.publish(UTTERANCE_ENDED, UtteranceEnded(utterance_id=uid, onset=onset, end=h.clock.now()))
    if final is not None:
        await h.publish(ESTIMATE, estimate(uid, final, final=True, n=10 * len(labels) + 3))
    await h.publish(TRANSCRIPT, Transcript(utterance_id=uid, onset=onset, end=h.clock.now(), text=text))


def states(h) -> list[str]:
    out: list[str] = []
    for m in h.recorder.of(CONTROLLER):
        if not out or out[-1] != m.state:
            out.append(m.state)
    return out


async def start_world(make_runtime, people: dict[int, float], config: dict | None = None):
    World.people = people
    return make_runtime(PLUGINS, config=config or {})


async def test_turns_to_speaker_and_replies_when_addressed(make_runtime):
    async with await start_world(make_runtime, {1: 20.0, 2: -20.0}) as h:
        await h.advance(1.0)  # the memory sees both people
        await utterance(h, 1, speaker=1, labels=["ROBOT", "ROBOT"], final="ROBOT", text="where is the bakery")
        await h.advance(3.0)
        looks = h.recorder.of(LOOK_AT)
        assert looks[0].reason == "speaker 1" and looks[0].azimuth == pytest.approx(20.0, abs=0.5)
        head = h.recorder.of(HEAD_STATE)[-1].azimuth
        assert head == pytest.approx(20.0, abs=0.5)
        [d] = h.recorder.of(DECISION)
        assert (d.estimated, d.addressee, d.action, d.corrected) == ("ROBOT", "ROBOT", "reply", False)
        [say] = h.recorder.of(SAY)
        assert (say.kind, say.text, say.utterance_id) == ("reply", "I heard you say: where is the bakery", 1)
        assert states(h) == ["idle", "listening", "estimating", "deciding", "replying", "idle"]
        active = {m.state: m.active_modules for m in h.recorder.of(CONTROLLER)}
        assert active["estimating"] == ("memory", "controller")  # of ACTIVE's list, the modules this run has
        assert active["replying"] == ("controller", "speech", "actions")
        # the face: happy (90 %) and red (addressed) at the decision, green while speaking, then white
        faces = h.recorder.of(FACE)
        at_decision = [f for f in faces if f.seq < say.seq][-1]
        assert (at_decision.mouth, at_decision.eyebrows, at_decision.led) == ("happy", "neutral", "red")
        assert [(f.led, f.mouth) for f in faces if f.seq > say.seq] == [("green", "happy"), ("white", "neutral")]
        roles = {p.track_id: p.role for p in h.recorder.of(MEMORY)[-1].people}
        assert roles == {1: "speaker", 2: "listener"}


async def test_turns_to_the_addressee_otherwise(make_runtime):
    async with await start_world(make_runtime, {1: 20.0, 2: -20.0}) as h:
        await h.advance(1.0)
        await utterance(h, 1, speaker=1, labels=["RIGHT"], final="RIGHT")
        await h.advance(3.0)
        [d] = h.recorder.of(DECISION)
        assert (d.addressee, d.action, d.corrected) == ("RIGHT", "turn", False)
        last = h.recorder.of(LOOK_AT)[-1]
        assert last.reason == "addressee 2" and last.azimuth == pytest.approx(-20.0, abs=0.5)
        assert h.recorder.of(HEAD_STATE)[-1].azimuth == pytest.approx(-20.0, abs=0.5)
        assert h.recorder.of(SAY) == []  # not addressed: no reply
        assert states(h)[-3:] == ["deciding", "turning", "idle"]
        roles = {p.track_id: p.role for p in h.recorder.of(MEMORY)[-1].people}
        assert roles == {1: "speaker", 2: "addressee"}
        shown = [f for f in h.recorder.of(FACE) if f.seq < last.seq][-1]
        assert (shown.eyebrows, shown.led, shown.mouth) == ("right", "white", "happy")


async def test_left_with_nobody_on_the_left_becomes_robot_with_a_logged_correction(make_runtime):
    # the speaker is the leftmost person: nobody is to their left, in view or remembered
    with structlog.testing.capture_logs() as logs:
        async with await start_world(make_runtime, {1: 20.0, 2: -20.0},
                                     {"actions": {"explain_verbally": "corrections"}}) as h:
            await h.advance(1.0)
            await utterance(h, 1, speaker=1, labels=["LEFT"], final="LEFT", text="can you help me")
            await h.advance(5.0)
            first, second = h.recorder.of(DECISION)
            assert (first.estimated, first.addressee, first.action, first.corrected) == (
                "LEFT", "ROBOT", "explore", True)
            assert "nobody" in first.reason
            assert (second.addressee, second.action, second.corrected) == ("ROBOT", "reply", True)
            assert "nobody is there" in second.reason
            reasons = [m.reason for m in h.recorder.of(LOOK_AT)]
            assert reasons == ["speaker 1", "explore left", "speaker 1"]  # looked left, then back to answer
            says = h.recorder.of(SAY)
            assert [s.kind for s in says] == ["explanation", "reply"]
            assert "nobody is there" in says[0].text and says[1].text == "I heard you say: can you help me"
            assert states(h)[-5:] == ["deciding", "exploring", "deciding", "replying", "idle"]
    corrected = [e for e in logs if e["event"] == "decision_corrected"]
    assert len(corrected) == 2 and corrected[0]["estimated"] == "LEFT" and corrected[1]["addressee"] == "ROBOT"


async def test_left_with_nobody_remembered_looks_left_and_finds_someone(make_runtime):
    # person 3 stands at +55 deg: outside the camera's view while the robot faces the speaker at 0 deg
    async with await start_world(make_runtime, {1: 0.0, 3: 55.0}) as h:
        await h.advance(1.0)
        mem = h.runtime.services["memory"]
        assert mem.where(3) is None
        await utterance(h, 1, speaker=1, labels=["LEFT", "LEFT"], final="LEFT")
        await h.advance(5.0)
        first, second = h.recorder.of(DECISION)
        assert (first.action, first.addressee, first.corrected) == ("explore", "ROBOT", True)
        explore = [m for m in h.recorder.of(LOOK_AT) if m.reason.startswith("explore")]
        assert explore and explore[0].azimuth == pytest.approx(40.0)  # 40 deg left of the speaker
        p3 = mem.where(3)
        assert p3 is not None and p3.side == "left" and p3.azimuth == pytest.approx(55.0, abs=0.5)
        assert (second.addressee, second.action, second.corrected) == ("LEFT", "turn", False)
        assert "found person 3" in second.reason
        last = h.recorder.of(LOOK_AT)[-1]
        assert last.reason == "addressee 3" and last.azimuth == pytest.approx(55.0, abs=0.5)
        assert h.recorder.of(SAY) == []
        assert mem.addressee().track_id == 3


async def test_a_person_remembered_out_of_view_is_not_corrected_away(make_runtime):
    # person 2 was seen on the right, then the head turned left: remembered, not seen -> turn, no correction
    async with await start_world(make_runtime, {1: 40.0, 2: -20.0}) as h:
        await h.advance(1.0)
        await utterance(h, 1, speaker=1, labels=["RIGHT"], final="RIGHT")
        await h.advance(3.0)
        [d] = h.recorder.of(DECISION)
        assert (d.addressee, d.action, d.corrected) == ("RIGHT", "turn", False)


async def test_decision_times_out_without_a_final_estimate(make_runtime):
    async with await start_world(make_runtime, {1: 0.0, 2: -25.0}, {"controller": {"decision_timeout_s": 0.5}}) as h:
        await h.advance(1.0)
        await utterance(h, 1, speaker=1, labels=["RIGHT"], final=None)
        ended = h.recorder.of(UTTERANCE_ENDED)[0].t
        await h.advance(0.4)
        assert h.recorder.of(DECISION) == []
        await h.advance(0.2)
        [d] = h.recorder.of(DECISION)
        assert d.t == pytest.approx(ended + 0.5)
        assert (d.estimated, d.action) == ("RIGHT", "turn") and "used the last one" in d.reason
        # an utterance with no estimate at all: decided "none" after the timeout, back to idle
        await h.advance(3.0)
        await utterance(h, 2, speaker=None, labels=[], final=None)
        await h.advance(1.0)
        d2 = h.recorder.of(DECISION)[-1]
        assert (d2.utterance_id, d2.estimated, d2.action) == (2, "NONE", "none")
        assert states(h)[-1] == "idle"


async def test_a_new_utterance_interrupts_and_the_pending_one_is_still_decided(make_runtime):
    async with await start_world(make_runtime, {1: 0.0, 2: -25.0}, {"controller": {"decision_timeout_s": 5.0}}) as h:
        await h.advance(1.0)
        await utterance(h, 1, speaker=1, labels=["RIGHT"], final=None)
        await h.advance(0.5)
        await utterance(h, 2, speaker=2, labels=["ROBOT"], final="ROBOT", text="hi robot")
        await h.advance(3.0)
        ds = h.recorder.of(DECISION)
        assert [(d.utterance_id, d.action) for d in ds] == [(1, "turn"), (2, "reply")]
        assert [s.text for s in h.recorder.of(SAY)] == ["I heard you say: hi robot"]
