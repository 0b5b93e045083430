"""The addressee module on a fake-clock runtime: 12.5 Hz sampling of the speaker, estimates every 10 frames and a
final one at the utterance end, explanations attached, the geometric fallback and clear failures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from robot_runtime.topics import (
    ESTIMATE, PERCEPTION, SPEAKER, UTTERANCE_ENDED, UTTERANCE_STARTED, Box, Perception, Person, Speaker,
    UtteranceEnded, UtteranceStarted,
)
from robot_runtime_plugins.addressee import plugin
from robot_runtime_plugins.addressee.checkpoint import save_checkpoint
from robot_runtime_plugins.addressee.models import build_named
from robot_runtime_plugins.addressee.online import estimate_full

FPS = 30.0


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(autouse=True)
def _no_packaged_checkpoint(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(plugin, "DEFAULT_CHECKPOINT", tmp_path / "absent_default.pt")


def head(yaw_deg: float, cx: float) -> np.ndarray:
    """Nose, eyes and ears of a head at image x ``cx`` turned ``yaw_deg`` towards the image's right."""
    j = np.zeros((18, 3), np.float32)
    for joint, a in {0: 0.0, 14: -30.0, 15: 30.0, 16: -90.0, 17: 90.0}.items():
        j[joint] = (cx + 0.08 * math.sin(math.radians(a + yaw_deg)), -0.5, 0.9)
    return j.ravel()


def person(track: int, yaw: float, cx: float, crop: np.ndarray | None) -> Person:
    px = (cx + 1) * 320
    return Person(track_id=track, box=Box(px - 30, 100, px + 30, 160), pose=head(yaw, cx), crop=crop)


async def utterance(h, frames: list[tuple[Person, ...]], end: float, uid: int = 1, speaker: int | None = None) -> None:  # noqa: ANN001
    """One utterance from 0 s: its start, optionally who speaks, a camera frame every 1/30 s, its end."""
    await h.publish(UTTERANCE_STARTED, UtteranceStarted(utterance_id=uid, onset=0.0))
    if speaker is not None:
        await h.publish(SPEAKER, Speaker(utterance_id=uid, track_id=speaker, reason="test"))
    for i, people in enumerate(frames):
        await h.publish(PERCEPTION, Perception(frame_index=i, frame_time=i / FPS, image_size=(640, 480), people=people))
    await h.publish(UTTERANCE_ENDED, UtteranceEnded(utterance_id=uid, onset=0.0, end=end))


async def test_geometric_samples_at_12_5_hz_and_estimates_every_10_frames(make_runtime) -> None:  # noqa: ANN001
    async with make_runtime([plugin], config={"addressee": {"estimator": "geometric"}}) as h:
        frames = [(person(1, 35.0, 0.0, None),) for _ in range(int(2.5 * FPS))]  # 2.5 s of video
        await utterance(h, frames, end=2.0)  # speech ended at 2.0 s; the rest is the trailing silence
        est = h.recorder.of(ESTIMATE)
    assert [(e.final, e.n_frames) for e in est] == [(False, 10), (False, 20), (False, 30), (True, 26)]  # slots 0, 0.08, ..., 2.0 s
    times = np.array(est[-1].frame_times)
    slots = 0.08 * np.arange(26)  # on the utterance's 80 ms grid: the first camera frame at or after each slot
    np.testing.assert_allclose(times, np.ceil(slots * FPS - 1e-6) / FPS, atol=1e-9)
    final = est[-1]
    assert final.estimator == "geometric" and final.label == "RIGHT" and final.utterance_id == 1
    assert final.explanation.sentence.startswith("The speaker's head is turned 35° to the robot's right")


async def test_speaker_track_is_followed_and_before_it_the_central_person(make_runtime) -> None:  # noqa: ANN001
    async with make_runtime([plugin], config={"addressee": {"estimator": "geometric", "block": 5}}) as h:
        frames = [(person(1, 35.0, 0.05, None), person(2, -35.0, 0.6, None)) for _ in range(int(1.0 * FPS))]
        await utterance(h, frames, end=10.0)  # no SPEAKER: track 1 is nearer the centre
        first = h.recorder.of(ESTIMATE)
        h.recorder.clear()
        await utterance(h, frames, end=10.0, uid=2, speaker=2)
        second = h.recorder.of(ESTIMATE)
    assert first[-1].final and first[-1].label == "RIGHT"
    assert second[-1].final and second[-1].label == "LEFT" and second[-1].n_frames == 13


async def test_no_checkpoint_falls_back_to_geometric(make_runtime) -> None:  # noqa: ANN001
    async with make_runtime([plugin], config={"addressee": {"estimator": "xae"}}) as h:
        assert h.status("addressee") == "running"
        assert h.module("addressee").estimator_name == "geometric"


async def test_the_default_is_geometric_and_a_checkpoint_given_to_it_is_reported_unused(make_runtime, logs,  # noqa: ANN001
                                                                                         tmp_path: Path) -> None:
    path = save_checkpoint(build_named("xae").eval(), tmp_path / "xae.pt")
    async with make_runtime([plugin]) as h:  # no [addressee] table at all: the code's defaults, as config.toml's
        assert h.module("addressee").estimator_name == "geometric"
    assert not [r for r in logs if r["event"] == "checkpoint_ignored"]
    async with make_runtime([plugin], config={"addressee": {"checkpoint": str(path)}}) as h:
        assert h.module("addressee").estimator_name == "geometric"
    assert [r["checkpoint"] for r in logs if r["event"] == "checkpoint_ignored"] == [str(path)]


async def test_xae_from_a_checkpoint_publishes_its_explanations(make_runtime, tmp_path: Path) -> None:  # noqa: ANN001
    torch.manual_seed(0)
    model = build_named("xae").eval()
    path = save_checkpoint(model, tmp_path / "xae.pt")
    rng = np.random.default_rng(0)
    crops = rng.integers(0, 256, (45, 50, 50, 3), dtype=np.uint8)
    frames = [(person(7, 0.0, 0.0, crops[i]),) for i in range(45)]
    config = {"addressee": {"estimator": "xae", "checkpoint": str(path)}}
    async with make_runtime([plugin], config=config) as h:
        assert h.module("addressee").estimator_name == "xae"
        await utterance(h, frames, end=1.2)
        est = h.recorder.of(ESTIMATE)
    assert [(e.final, e.n_frames) for e in est] == [(False, 10), (True, 16)]
    final = est[-1]
    used = [round(t * FPS) for t in final.frame_times]
    poses = np.stack([frames[i][0].pose for i in used])
    np.testing.assert_allclose(final.probs, estimate_full(model, crops[used], poses)["probs"], atol=1e-5)
    x = final.explanation
    assert x.saliency.shape == (50, 50) and x.modality_weights.shape == (16, 2) and x.frame_weights.shape == (16,)
    assert x.frame_weights.sum() == pytest.approx(1.0, abs=1e-5)
    assert np.array_equal(x.crop, crops[used[int(np.argmax(x.frame_weights))]])
    assert x.cue in (None, "beginning", "middle", "end")
    assert x.sentence.endswith(f"({round(100 * max(final.probs))} %).")


async def test_checkpoint_of_another_variant_fails_the_module_with_one_line(make_runtime, tmp_path: Path) -> None:  # noqa: ANN001
    path = save_checkpoint(build_named("iae"), tmp_path / "iae.pt")
    async with make_runtime([plugin], config={"addressee": {"estimator": "xae", "checkpoint": str(path)}}) as h:
        assert h.status("addressee") == "failed"
        error = h.runtime.runners["addressee"].last_error
    assert "variant face=cnn, fusion=concat, temporal=gru but config asks face=vit" in error and "\n" not in error


async def test_missing_checkpoint_file_fails_the_module(make_runtime, tmp_path: Path) -> None:  # noqa: ANN001
    config = {"addressee": {"estimator": "xae", "checkpoint": str(tmp_path / "nope.pt")}}
    async with make_runtime([plugin], config=config) as h:
        assert h.status("addressee") == "failed"
        assert "nope.pt not found" in h.runtime.runners["addressee"].last_error
