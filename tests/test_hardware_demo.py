"""The built-in demo scene: small, what its ground truth says, playable, and seen by real detectors."""

from __future__ import annotations

import numpy as np
import pytest

from robot_runtime.hardware.demo import SCENE_AUDIO, SCENE_DIR, SCENE_VIDEO, scene_truth
from robot_runtime.hardware.media import open_video, read_audio
from robot_runtime.testing import running
from robot_runtime.topics import AUDIO, FRAME, SOURCE_ENDED

from test_hardware import play


def test_scene_is_small_and_complete():
    files = {p.name: p.stat().st_size for p in SCENE_DIR.iterdir() if p.is_file()}
    assert {"scene.mp4", "scene.wav", "scene.csv"} <= set(files)
    assert sum(files.values()) < 3_000_000


def test_ground_truth_is_what_the_brief_asks():
    utts = scene_truth()
    assert len(utts) >= 3
    assert {u.addressee for u in utts} == {"ROBOT", "LEFT", "RIGHT"}
    for u in utts:
        assert 1.5 <= u.end - u.start <= 3.0
    for a, b in zip(utts, utts[1:]):
        assert b.start - a.end > 2.0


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
        expected = {"left": 1, "centre": 0, "right": -1}[u.speaker]
        assert np.sign(lead) == expected, (u.speaker, lead)


async def test_demo_source_plays_the_scene_and_ends():
    async with running(config={"runtime": {"source": "demo"}, "hardware": {"tts": "off"}}, core=True) as h:
        await play(h)
        frames = h.recorder.of(FRAME)
        assert len(frames) == 275 and frames[0].image.shape == (480, 640, 3)
        assert frames[1].frame_time - frames[0].frame_time == pytest.approx(0.08)  # 12.5 fps, the paper's rate
        assert sum(len(c.samples) for c in h.recorder.of(AUDIO)) / 16000 == pytest.approx(22.0, abs=0.02)
        assert h.recorder.of(SOURCE_ENDED)[0].reason == "end of the demo scene"


def test_mediapipe_sees_three_faces_and_a_pose():
    mp = pytest.importorskip("mediapipe")
    fd = mp.solutions.face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.5)
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1)
    checked = 0
    for i, (_, img) in enumerate(open_video(SCENE_VIDEO)):
        if i % 60:
            continue
        faces = fd.process(img).detections or []
        assert len(faces) == 3, f"frame {i}: {len(faces)} faces"
        xs = sorted(d.location_data.relative_bounding_box.xmin for d in faces)
        assert xs[0] < 0.33 < xs[1] < 0.66 < xs[2]  # one person left, one centre, one right
        assert pose.process(img).pose_landmarks is not None
        checked += 1
    assert checked == 5
