"""The ``perception`` and ``speaker`` modules inside a runtime on a fake clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_runtime.config import ConfigError
from robot_runtime.testing import plugin
from robot_runtime.topics import (
    FRAME, PERCEPTION, SOUND_DIRECTION, SPEAKER, UTTERANCE_STARTED, Box, Frame, Perception, Person, SoundDirection,
    UtteranceStarted,
)
from robot_runtime_plugins.vision import plugin as vision_plugin
from robot_runtime_plugins.vision.messages import MOUTH, MouthOpening
from robot_runtime_plugins.vision.perception import PerceptionModule
from robot_runtime_plugins.vision.speaker import SpeakerModule, azimuth_of

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
ASTRONAUT = DATA / "images" / "skimage_astronaut.png"
needs_data = pytest.mark.skipif(not ASTRONAUT.exists(), reason=f"test data not found at {DATA}")


def astronaut_640x480() -> np.ndarray:
    cv2 = pytest.importorskip("cv2")
    img = cv2.cvtColor(cv2.imread(str(ASTRONAUT)), cv2.COLOR_BGR2RGB)
    canvas = np.zeros((480, 640, 3), np.uint8)
    canvas[:, 80:560] = cv2.resize(img, (480, 480), interpolation=cv2.INTER_AREA)
    return canvas


# -- perception ----------------------------------------------------------------------------------------------------
@needs_data
async def test_perception_tracks_the_astronaut_at_the_target_rate(make_runtime):
    pytest.importorskip("mediapipe")
    image = astronaut_640x480()
    async with make_runtime([plugin(PerceptionModule)], config={"perception": {"rate_hz": 12.5}}) as h:
        for i in range(8):  # a 25 fps camera
            await h.publish(FRAME, Frame(index=i, frame_time=h.clock.now(), image=image))
            await h.advance(0.04)
        seen = h.recorder.of(PERCEPTION)
        assert [m.frame_index for m in seen] == [0, 2, 4, 6]  # every other frame: 12.5 Hz
        for m in seen:
            assert m.image_size == (640, 480) and len(m.faces) == 1 and len(m.poses) == 1
            (person,) = m.people
            assert person.track_id == 1
            assert person.pose is not None and person.pose.shape == (54,)
            assert person.crop is not None and person.crop.shape == (50, 50, 3)
            nose = person.pose[:2]
            x = (nose[0] + 1) / 2 * 639
            y = (nose[1] + 1) / 2 * 479
            assert person.box.x1 <= x <= person.box.x2 and person.box.y1 <= y <= person.box.y2
        mouths = h.recorder.of(MOUTH)
        assert len(mouths) == 4 and all(m.openings and m.openings[0][0] == 1 for m in mouths)


async def test_perception_with_yolo_and_no_weights_fails_at_start_with_a_clear_message(make_runtime):
    async with make_runtime([plugin(PerceptionModule)], config={"perception": {"detector": "yolo"}}) as h:
        assert h.status("perception") == "failed"
        error = h.runtime.runners["perception"].last_error
        assert "yolo_face_weights" in error and "releases" in error and "\n" not in error


async def test_perception_config_is_validated(make_runtime):
    with pytest.raises(ConfigError, match="detector"):
        async with make_runtime([plugin(PerceptionModule)], config={"perception": {"detector": "dlib"}}):
            pass


def test_the_plugin_offers_modules_commands_and_the_mouth_topic():
    assert {m.name for m in vision_plugin.robot_runtime_modules()} == {"perception", "speaker"}
    assert {c.name for c in vision_plugin.robot_runtime_commands()} == {"perceive", "track-mot"}
    assert vision_plugin.robot_runtime_topics() == [MOUTH]


# -- speaker -------------------------------------------------------------------------------------------------------
W, H = 640, 480


def frame_with(*people: tuple[int, float], index: int = 0, t: float = 0.0) -> Perception:
    """People as (track_id, face centre x)."""
    persons = tuple(Person(tid, Box(x - 30, 100, x + 30, 170, 0.9)) for tid, x in people)
    return Perception(frame_index=index, frame_time=t, image_size=(W, H), faces=tuple(p.box for p in persons),
                      people=persons)


def test_image_left_is_robot_left():
    assert azimuth_of(100, W, 60.0) > 0 > azimuth_of(540, W, 60.0)
    assert azimuth_of(320, W, 60.0) == pytest.approx(0.0)
    assert azimuth_of(0, W, 60.0) == pytest.approx(30.0)


async def test_speaker_is_the_person_whose_mouth_moves(make_runtime):
    async with make_runtime([plugin(SpeakerModule)]) as h:
        await h.publish(PERCEPTION, frame_with((1, 200), (2, 440)))
        await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=7, onset=h.clock.now()))
        first = h.recorder.of(SPEAKER)
        assert len(first) == 1 and first[0].utterance_id == 7 and first[0].track_id in (1, 2)
        for k in range(10):
            t = h.clock.now()
            await h.publish(MOUTH, MouthOpening(k, t, ((1, 0.45), (2, 0.4 if k % 2 else 0.6))))
            await h.publish(PERCEPTION, frame_with((1, 200), (2, 440), index=k, t=t))
            await h.advance(0.08)
        said = h.recorder.of(SPEAKER)
        assert said[-1].track_id == 2 and "mouth moving most" in said[-1].reason
        assert all(a.track_id != b.track_id for a, b in zip(said, said[1:]))  # published only on a change


@pytest.mark.parametrize(("azimuth", "side", "expected"), [(25.0, "left", 1), (-25.0, "right", 2)])
async def test_speaker_follows_the_sound_direction(make_runtime, azimuth, side, expected):
    async with make_runtime([plugin(SpeakerModule)]) as h:
        # track 1 is left of the image centre (robot's left), track 2 right; both equally far from the centre
        await h.publish(PERCEPTION, frame_with((1, 100), (2, 540)))
        await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=1, onset=0.0))
        await h.publish(SOUND_DIRECTION, SoundDirection(utterance_id=1, delay_samples=0.0, azimuth=azimuth,
                                                        side=side))
        last = h.recorder.of(SPEAKER)[-1]
        assert last.track_id == expected and "sound" in last.reason and side in last.reason


async def test_speaker_prefers_the_centre_without_other_cues_and_says_when_nobody_is_seen(make_runtime):
    async with make_runtime([plugin(SpeakerModule)]) as h:
        await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=1, onset=0.0))
        (nobody,) = h.recorder.of(SPEAKER)
        assert nobody.track_id is None and nobody.reason == "nobody in view"
        await h.publish(PERCEPTION, frame_with((4, 90), (5, 330)))
        last = h.recorder.of(SPEAKER)[-1]
        assert last.track_id == 5 and "centre" in last.reason
