"""The controller's table (data, markdown), the corrections, and the controller alone on scripted events."""

from __future__ import annotations

import pytest

from robot_runtime.topics import (
    CONTROLLER, DECISION, ESTIMATE, LOOK_AT, UTTERANCE_ENDED, UTTERANCE_STARTED, Estimate, Explanation,
    UtteranceEnded, UtteranceStarted,
)
from robot_runtime_plugins.controller import plugin as controller_plugin
from robot_runtime_plugins.controller.corrections import after_explore, decide
from robot_runtime_plugins.controller.module import ControllerModule
from robot_runtime_plugins.controller.table import ACTIVE, TABLE, Event, State, markdown
from robot_runtime_plugins.memory.store import MemorySettings, Observation, SpatialMemory


def test_every_action_in_the_table_exists_and_every_state_is_reachable():
    for (_, _), tr in TABLE.items():
        if tr.action:
            assert hasattr(ControllerModule, f"_do_{tr.action}"), tr.action
    reached = {State.IDLE} | {tr.next for tr in TABLE.values()}
    assert reached == set(State)
    assert set(ACTIVE) == set(State)
    assert "addressee" in ACTIVE[State.ESTIMATING] and "speech" in ACTIVE[State.REPLYING]
    for s in State:  # an utterance start is handled in every state: nothing can get stuck
        assert (s, Event.UTTERANCE_STARTED) in TABLE


def test_markdown_lists_every_row():
    md = markdown()
    lines = md.splitlines()
    assert lines[0].startswith("| state | event | next state | action |")
    assert len(lines) == 2 + len(TABLE)
    assert "| deciding | decided_explore | exploring | explore |" in md


def memory(*people: tuple[int, float], speaker: int | None = None) -> SpatialMemory:
    m = SpatialMemory(MemorySettings())
    m.update(1.0, [Observation(t, az, 0.0, 1.0) for t, az in people], 0.0, 1.0)
    m.set_speaker(speaker)
    return m


def test_corrections():
    m = memory((1, 20.0), (2, -20.0), speaker=1)
    assert decide("ROBOT", 0.9, m, 1).action == "reply"
    v = decide("RIGHT", 0.7, m, 1)
    assert (v.addressee, v.action, v.target.track_id, v.corrected) == ("RIGHT", "turn", 2, False)
    assert "70 %" in v.reason
    v = decide("LEFT", 0.7, m, 1)  # nobody left of the speaker
    assert (v.estimated, v.addressee, v.action, v.corrected) == ("LEFT", "ROBOT", "explore", True)
    v = decide("LEFT", 0.7, m, 1, explore=False)
    assert (v.addressee, v.action, v.corrected) == ("ROBOT", "reply", True)
    assert after_explore("LEFT", m, 1).action == "reply"
    m2 = memory((1, 20.0), (3, 50.0), speaker=1)  # found someone after looking
    v = after_explore("LEFT", m2, 1)
    assert (v.addressee, v.action, v.target.track_id) == ("LEFT", "turn", 3)
    assert decide(None, None, m, 1).action == "none"
    assert decide(None, None, m, 1, no_estimate_action="reply").action == "reply"
    assert decide("LEFT", 0.7, None, 1).action == "turn"  # no memory: nothing to correct with


def est(uid: int, final: bool, probs=(0.1, 0.8, 0.1)) -> Estimate:
    return Estimate(utterance_id=uid, final=final, probs=probs, n_frames=10, estimator="scripted",
                    explanation=Explanation(sentence="s"))


async def test_controller_without_memory_or_actions(make_runtime):
    """Alone, the controller still decides (no corrections possible) and a turn times out to idle."""
    cfg = {"controller": {"act_timeout_s": 2.0}}
    async with make_runtime([controller_plugin], config=cfg) as h:
        await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=5, onset=0.0))
        await h.advance(0.8)
        await h.publish(ESTIMATE, est(5, False))
        await h.publish(ESTIMATE, est(4, False))  # another utterance's estimate: ignored
        await h.advance(0.5)
        await h.publish(UTTERANCE_ENDED, UtteranceEnded(utterance_id=5, onset=0.0, end=1.3))
        await h.publish(ESTIMATE, est(5, True))
        [d] = h.recorder.of(DECISION)
        assert (d.utterance_id, d.addressee, d.action) == (5, "LEFT", "turn")
        await h.publish(ESTIMATE, est(5, True))  # a duplicate final estimate: decided once only
        assert len(h.recorder.of(DECISION)) == 1
        assert h.module("controller").state is State.TURNING
        await h.advance(2.1)
        assert h.module("controller").state is State.IDLE
        assert [m.state for m in h.recorder.of(CONTROLLER)] == [
            "idle", "listening", "estimating", "deciding", "turning", "idle"]
        assert h.recorder.of(LOOK_AT) == []  # nobody to look at: no speaker, no memory


async def test_bad_config_value_is_refused():
    from robot_runtime.config import ConfigError
    from robot_runtime.testing import running

    with pytest.raises(ConfigError, match="no_estimate"):
        async with running([controller_plugin], config={"controller": {"no_estimate": "dance"}}):
            pass


def test_controller_table_command_prints_the_markdown(capsys):
    import argparse

    [cmd] = controller_plugin.robot_runtime_commands()
    assert cmd.name == "controller-table"
    assert cmd.run(argparse.Namespace()) == 0
    assert capsys.readouterr().out.strip() == markdown()
