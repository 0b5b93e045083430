"""Embodied explanation on the face, gaze for turns, and the verbal explanation."""

from __future__ import annotations

import pytest

from robot_runtime.topics import (
    DECISION, ESTIMATE, FACE, HEAD_STATE, LOOK_AT, SAY, VOICE_STATE, Decision, Estimate, Explanation, HeadState,
    VoiceState,
)
from robot_runtime_plugins.actions import plugin as actions_plugin
from robot_runtime_plugins.actions.expression import Mood, face

SENTENCE = "Based on the end of the utterance, the addressee is on the left (85 %)."


def est(uid: int, probs, final: bool = False) -> Estimate:
    return Estimate(utterance_id=uid, final=final, probs=probs, n_frames=10, estimator="scripted",
                    explanation=Explanation(sentence=SENTENCE, cue="end"))


def test_face_rules():
    assert face(Mood("LEFT", 0.85)) == face(Mood("LEFT", 0.81))
    f = face(Mood("LEFT", 0.85))
    assert (f.mouth, f.eyebrows, f.led) == ("happy", "left", "white")
    f = face(Mood("RIGHT", 0.8))  # "over 80 %": exactly 0.8 is not happy
    assert (f.mouth, f.eyebrows, f.led) == ("neutral", "right", "white")
    f = face(Mood("ROBOT", 0.95))
    assert (f.mouth, f.eyebrows, f.led) == ("happy", "neutral", "red")
    f = face(Mood("ROBOT", 0.95, speaking=True))
    assert f.led == "green"
    assert face(Mood()).led == "white" and face(Mood()).mouth == "neutral"


async def test_face_follows_estimates_and_the_voice(make_runtime):
    async with make_runtime([actions_plugin]) as h:
        await h.publish(ESTIMATE, est(1, (0.1, 0.85, 0.05)))
        await h.publish(ESTIMATE, est(1, (0.6, 0.3, 0.1)))
        await h.publish(VOICE_STATE, VoiceState(speaking=True, text="hi"))
        await h.publish(VOICE_STATE, VoiceState(speaking=False))
        faces = [(f.mouth, f.eyebrows, f.led) for f in h.recorder.of(FACE)]
    assert faces == [("happy", "left", "white"), ("neutral", "neutral", "red"),
                     ("neutral", "neutral", "green"), ("neutral", "neutral", "white")]


async def test_turn_without_memory_looks_beside_the_current_gaze(make_runtime):
    async with make_runtime([actions_plugin]) as h:
        await h.publish(HEAD_STATE, HeadState(azimuth=10.0, elevation=5.0))
        await h.publish(DECISION, Decision(utterance_id=1, estimated="RIGHT", addressee="RIGHT", action="turn"))
        [look] = h.recorder.of(LOOK_AT)
    assert look.azimuth == pytest.approx(-20.0) and look.elevation == pytest.approx(5.0)
    assert "not in memory" in look.reason


@pytest.mark.parametrize("mode,expected", [
    ("off", []),
    ("corrections", ["Based on the end of the utterance, the addressee is on the left (85 %). "
                     "I looked to my left and nobody is there, so you were talking to me."]),
    ("always", [SENTENCE, "Based on the end of the utterance, the addressee is on the left (85 %). "
                          "I looked to my left and nobody is there, so you were talking to me."]),
])
async def test_verbal_explanation(make_runtime, mode, expected):
    async with make_runtime([actions_plugin], config={"actions": {"explain_verbally": mode}}) as h:
        await h.publish(ESTIMATE, est(1, (0.1, 0.85, 0.05), final=True))
        await h.publish(DECISION, Decision(utterance_id=1, estimated="LEFT", addressee="LEFT", action="turn"))
        await h.publish(ESTIMATE, est(2, (0.1, 0.85, 0.05), final=True))
        await h.publish(DECISION, Decision(utterance_id=2, estimated="LEFT", addressee="ROBOT", action="explore",
                                           corrected=True, reason="looking"))  # nothing said while exploring
        await h.publish(DECISION, Decision(
            utterance_id=2, estimated="LEFT", addressee="ROBOT", action="reply", corrected=True,
            reason="I looked to my left and nobody is there, so you were talking to me."))
        says = h.recorder.of(SAY)
        last_face = h.recorder.of(FACE)[-1]
    assert [s.text for s in says] == expected
    assert all(s.kind == "explanation" for s in says)
    # a corrected decision shows the robot as addressee, without the overruled estimate's confidence
    assert (last_face.led, last_face.mouth, last_face.eyebrows) == ("red", "neutral", "neutral")
