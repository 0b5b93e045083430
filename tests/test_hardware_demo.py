"""The built-in demo scene: small, what its ground truth says, playable, and seen by real detectors."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_runtime.hardware.demo import SCENE_AUDIO, SCENE_DIR, scene_truth
from robot_runtime.hardware.media import read_audio
from robot_runtime.testing import running
from robot_runtime.topics import AUDIO, FRAME, SOURCE_ENDED

from test_hardware import play

TOOL = Path(__file__).resolve().parents[1] / "tools" / "make_demo_scene.py"


def scene_seconds() -> float:
    a = read_audio(SCENE_AUDIO)
    return len(a.samples) / a.rate


def test_scene_is_small_and_complete():
    files = {p.name: p.stat().st_size for p in SCENE_DIR.iterdir() if p.is_file()}
    assert {"scene.mp4", "scene.flac", "scene.csv"} <= set(files)
    assert sum(files.values()) < 3_000_000


def test_ground_truth_is_a_conversation_the_robot_can_follow():
    utts = scene_truth()
    assert len(utts) >= 3
    assert {u.addressee for u in utts} == {"ROBOT", "LEFT", "RIGHT"}
    assert {u.speaker for u in utts} == {"left", "right"}
    for u in utts:
        assert 1.5 <= u.end - u.start <= 3.0
    # After each utterance: 1.5 s of silence ends it, transcription takes 1-5 s, and an answer (given to ROBOT, and
    # to any utterance estimated ROBOT) about 3.5 s more; hearing ignores sound while the robot speaks.
    for a, b in zip(utts, utts[1:]):
        assert b.start - a.end >= (10.0 if a.addressee == "ROBOT" else 6.5), (a.text, b.start - a.end)
    assert utts[-1].addressee != "ROBOT"  # its answer would be cut off by the end of the scene
    assert scene_seconds() - utts[-1].end >= 4.5  # the last one is ended and transcribed before the scene ends
    assert scene_seconds() <= 35.0  # `robot-runtime run` (about 8 s to start) stays well under a minute


def test_audio_is_speech_exactly_where_the_truth_says():
    a = read_audio(SCENE_AUDIO)
    assert a.rate == 16000 and a.samples.shape[1] == 2
    x = a.samples.astype(np.float64).mean(axis=1)

    def rms(t0: float, t1: float) -> float:
        return float(np.sqrt(np.mean(x[int(t0 * 16000):int(t1 * 16000)] ** 2)))

    utts = scene_truth()
    for u in utts:
        assert rms(u.start, u.end) > 30 * rms(u.end + 0.3, u.end + 2.0)  # speech vs. the silence after it


def test_stereo_delay_points_at_the_speaker():
    a = read_audio(SCENE_AUDIO).samples.astype(np.float64)
    for u in scene_truth():
        seg = a[int(u.start * 16000):int(u.end * 16000)]
        left, right = seg[:, 0], seg[:, 1]
        lags = np.arange(-8, 9)
        corr = [np.dot(left[8:-8], np.roll(right, -k)[8:-8]) for k in lags]
        lead = int(lags[int(np.argmax(corr))])  # > 0: the right channel lags, the left hears it first
        expected = {"left": 1, "right": -1}[u.speaker]
        assert np.sign(lead) == expected, (u.speaker, lead)


async def test_demo_source_plays_the_scene_and_ends():
    async with running(config={"runtime": {"source": "demo"}, "hardware": {"tts": "off"}}, core=True) as h:
        await play(h)
        frames = h.recorder.of(FRAME)
        seconds = scene_seconds()
        assert len(frames) == round(seconds * 12.5) and frames[0].image.shape == (480, 640, 3)
        assert frames[1].frame_time - frames[0].frame_time == pytest.approx(0.08)  # 12.5 fps, the paper's rate
        assert sum(len(c.samples) for c in h.recorder.of(AUDIO)) / 16000 == pytest.approx(seconds, abs=0.02)
        assert h.recorder.of(SOURCE_ENDED)[0].reason == "end of the demo scene"


def load_tool():
    spec = importlib.util.spec_from_file_location("make_demo_scene", TOOL)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_demo_scene"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_vision_plugin_sees_each_speaker_turn_to_the_addressee():
    """The vision plugin's own pipeline (mediapipe faces and Pose, SORT) on the shipped video: every face in every
    frame, a pose on the speaker's track, and the geometric estimator's head yaw past its 20 degree threshold toward
    the addressee (positive: the robot's right), near 0 for ROBOT; the speaker's mouth moves more than the listener's."""
    pytest.importorskip("mediapipe")
    pytest.importorskip("robot_runtime_plugins.vision.pipeline")
    tool = load_tool()
    seen = tool.seen_by_vision(SCENE_DIR, every=2)
    assert [(s.speaker, s.addressee) for s in seen] == [(u.speaker, u.addressee) for u in scene_truth()]
    for s in seen:
        what = (s.speaker, s.addressee, s.frames, s.faces, s.posed, s.median_yaw)
        assert s.frames >= 5 and s.faces == s.frames, what
        assert s.posed >= 0.8 * s.frames, what
        yaw = s.median_yaw
        assert yaw is not None, what
        if s.addressee == "ROBOT":
            assert abs(yaw) < 12.0, what
        else:
            assert (yaw if s.addressee == "RIGHT" else -yaw) > 28.0, what
        assert s.mouth > s.other_mouth, (what, s.mouth, s.other_mouth)
