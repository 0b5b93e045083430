"""Spatial memory: image position + head azimuth -> robot-centric azimuth, bins, roles, forgetting, 2 Hz updates."""

from __future__ import annotations

import pytest

from robot_runtime.topics import (
    DECISION, HEAD_STATE, MEMORY, PERCEPTION, SPEAKER, Box, Decision, HeadState, Perception, Person,
    Speaker,
)
from robot_runtime_plugins.memory import plugin as memory_plugin
from robot_runtime_plugins.memory.geometry import image_to_angles, side_of
from robot_runtime_plugins.memory.store import MemorySettings, Observation, SpatialMemory

W, H = 640, 480


def person(tid: int, x: float, y: float = 240.0) -> Person:
    return Person(track_id=tid, box=Box(x - 20, y - 20, x + 20, y + 20))


def frame(t: float, *people: Person, index: int = 0) -> Perception:
    return Perception(frame_index=index, frame_time=t, image_size=(W, H), people=tuple(people))


def test_image_left_of_centre_is_positive_azimuth():
    assert image_to_angles(W / 2, H / 2, (W, H), 60.0) == pytest.approx((0.0, 0.0))
    az, el = image_to_angles(0.0, 0.0, (W, H), 60.0, camera=(10.0, 0.0))  # top-left corner
    assert az == pytest.approx(40.0)  # head 10 + half the field of view
    assert el > 0  # up
    az, _ = image_to_angles(W, H / 2, (W, H), 60.0)
    assert az == pytest.approx(-30.0)
    assert [side_of(a, (-15.0, 15.0)) for a in (20.0, 15.0, 0.0, -15.0, -15.1)] == [
        "left", "front", "front", "front", "right"]


def test_queries_by_any_property():
    m = SpatialMemory(MemorySettings())
    m.update(1.0, [Observation(1, 30.0, 0.0, 1.0), Observation(2, 0.0, 0.0, 1.0), Observation(3, -25.0, 0.0, 1.0)],
             head_azimuth=0.0, last_frame=1.0)
    m.set_speaker(2)
    m.set_addressee(1)
    assert [p.track_id for p in m.people()] == [1, 2, 3]  # robot's left to right
    assert [p.track_id for p in m.people(side="left")] == [1]
    assert [p.track_id for p in m.people(role="listener")] == [3]
    assert m.speaker().track_id == 2 and m.where(2).role == "speaker"
    assert m.addressee().track_id == 1
    assert m.where(99) is None
    assert [p.track_id for p in m.toward("LEFT")] == [1]  # left of the speaker
    assert [p.track_id for p in m.toward("RIGHT")] == [3]
    assert m.toward("ROBOT") == []
    m.set_speaker(1)  # now the leftmost person speaks: nobody is to their left
    assert m.toward("LEFT") == []
    assert [p.track_id for p in m.toward("RIGHT")] == [2, 3]  # nearest to the speaker first


def test_retracked_person_replaces_the_lost_id():
    m = SpatialMemory(MemorySettings(merge_deg=8.0))
    m.update(1.0, [Observation(1, 20.0, 0.0, 1.0)], 0.0, 1.0)
    m.set_speaker(1)
    m.update(1.5, [Observation(5, 23.0, 0.0, 1.5)], 0.0, 1.5)  # SORT gave the same person a new id
    assert [p.track_id for p in m.people()] == [5]
    assert m.speaker().track_id == 5
    assert ("merged", 5, 1) in m.drain_events()


async def test_memory_updates_at_2_hz_exactly(make_runtime):
    async with make_runtime([memory_plugin]) as h:
        t0 = h.clock.now()
        await h.advance(10.0)
        times = [m.t - t0 for m in h.recorder.of(MEMORY)]
    assert len([t for t in times if 0 < t <= 10.0]) == 20
    assert all(abs(t * 2 - round(t * 2)) < 1e-9 for t in times)  # on the 0.5 s grid


async def test_azimuth_from_head_and_image_and_forgetting(make_runtime):
    async with make_runtime([memory_plugin], config={"memory": {"forget_s": 5.0, "vanish_s": 3.0}}) as h:
        await h.publish(HEAD_STATE, HeadState(azimuth=30.0, elevation=0.0, camera_azimuth=30.0))
        await h.advance(0.1)
        await h.publish(PERCEPTION, frame(h.clock.now(), person(7, W / 2), person(8, W)))
        await h.advance(0.5)
        mem = h.runtime.services["memory"]
        p7, p8 = mem.where(7), mem.where(8)
        assert p7.azimuth == pytest.approx(30.0) and p7.side == "left" and p7.in_view
        assert p8.azimuth == pytest.approx(0.0) and p8.side == "front"
        assert h.recorder.of(MEMORY)[-1].people == (p7, p8)
        # the head turns away (to the right) and keeps seeing nothing: both are out of view but remembered ...
        await h.publish(HEAD_STATE, HeadState(azimuth=-60.0, elevation=0.0, camera_azimuth=-60.0))
        for k in range(1, 40):  # frames keep coming, with nobody in them
            await h.publish(PERCEPTION, frame(h.clock.now(), index=k))
            await h.advance(0.08)
        assert {p.track_id for p in mem.people(in_view=False)} == {7, 8}
        await h.advance(2.5)  # ... until forget_s = 5 s have passed without seeing them
        assert len(mem) == 0
        assert h.recorder.of(MEMORY)[-1].people == ()


async def test_a_fixed_camera_keeps_people_where_they_are_when_the_head_turns(make_runtime):
    """A webcam or a file does not turn with the (virtual) head: image positions map through the camera's own axis."""
    async with make_runtime([memory_plugin]) as h:
        await h.publish(HEAD_STATE, HeadState(azimuth=40.0, elevation=0.0))  # camera_azimuth stays 0
        await h.advance(0.1)
        await h.publish(PERCEPTION, frame(h.clock.now(), person(7, W / 2)))
        await h.advance(0.5)
        assert h.runtime.services["memory"].where(7).azimuth == pytest.approx(0.0)


async def test_person_vanishes_when_the_camera_looks_there_and_sees_nobody(make_runtime):
    async with make_runtime([memory_plugin], config={"memory": {"forget_s": 60.0, "vanish_s": 2.0}}) as h:
        await h.publish(PERCEPTION, frame(h.clock.now(), person(3, 100)))
        await h.advance(0.5)
        mem = h.runtime.services["memory"]
        assert mem.where(3) is not None
        for k in range(1, 50):  # the camera still looks at the same place: the person has left
            await h.publish(PERCEPTION, frame(h.clock.now(), index=k))
            await h.advance(0.08)
        assert mem.where(3) is None


async def test_looking_back_at_someone_remembered_does_not_forget_them_at_once(make_runtime):
    cfg = {"memory": {"forget_s": 60.0, "vanish_s": 2.0}}
    async with make_runtime([memory_plugin], config=cfg) as h:
        await h.publish(PERCEPTION, frame(h.clock.now(), person(3, W / 2)))  # at 0 deg
        await h.advance(0.5)
        await h.publish(HEAD_STATE, HeadState(azimuth=-60.0, elevation=0.0, camera_azimuth=-60.0))  # look away for 10 s
        for k in range(1, 125):
            await h.publish(PERCEPTION, frame(h.clock.now(), index=k))
            await h.advance(0.08)
        mem = h.runtime.services["memory"]
        assert mem.where(3) is not None and not mem.where(3).in_view
        await h.publish(HEAD_STATE, HeadState(azimuth=0.0, elevation=0.0, camera_azimuth=0.0))  # look back: nobody there any more
        for k in range(125, 125 + 20):  # 1.6 s of empty frames: not yet
            await h.publish(PERCEPTION, frame(h.clock.now(), index=k))
            await h.advance(0.08)
        assert mem.where(3) is not None
        for k in range(145, 145 + 15):  # past vanish_s = 2 s of looking there: gone
            await h.publish(PERCEPTION, frame(h.clock.now(), index=k))
            await h.advance(0.08)
        assert mem.where(3) is None


async def test_roles_from_speaker_and_decision(make_runtime):
    async with make_runtime([memory_plugin]) as h:
        await h.publish(PERCEPTION, frame(h.clock.now(), person(1, 100), person(2, 320), person(3, 540)))
        await h.advance(0.5)
        await h.publish(SPEAKER, Speaker(utterance_id=1, track_id=2, reason="test"))
        await h.publish(DECISION, Decision(utterance_id=1, estimated="RIGHT", addressee="RIGHT", action="turn"))
        await h.advance(0.5)
        roles = {p.track_id: p.role for p in h.recorder.of(MEMORY)[-1].people}
        assert roles == {1: "listener", 2: "speaker", 3: "addressee"}


async def test_bad_bin_edges_fail_with_a_clear_message(make_runtime):
    async with make_runtime([memory_plugin], config={"memory": {"bin_edges_deg": [10.0, -10.0]}}) as h:
        assert h.status("memory") == "failed"
        assert "bin_edges_deg" in h.runtime.runners["memory"].last_error
