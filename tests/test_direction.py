"""Sound direction: GCC-PHAT on a real recording delayed on one channel, and the sound_direction module."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_runtime import topics as T
from robot_runtime.testing import plugin
from robot_runtime_plugins.hearing.direction import (
    SoundDirectionModule,
    azimuth_deg,
    gcc_phat,
    max_delay_samples,
    side_of,
)
from robot_runtime_plugins.hearing.framing import audio_chunks
from robot_runtime_plugins.hearing.vad import VadModule

AUDIO = Path(__file__).resolve().parents[1].parent / "shared" / "testdata" / "audio"
pytestmark = pytest.mark.skipif(not AUDIO.is_dir(), reason=f"test data not found at {AUDIO}")

RATE = 16000
LIMIT = max_delay_samples(0.14, RATE)  # the default: 14 cm between the ears, about 6.5 samples


def speech(t0: float = 6.6, t1: float = 30.0) -> np.ndarray:
    from robot_runtime.hardware.media import load_audio

    return load_audio(AUDIO / "pyannote_sample.wav")[int(t0 * RATE) : int(t1 * RATE), 0].astype(np.float64)


def stereo(x: np.ndarray, delay: int, snr_db: float = 20.0, seed: int = 0) -> np.ndarray:
    """Two channels of one recording, the right one ``delay`` samples behind the left (negative: ahead), each
    with its own microphone noise."""
    pad = abs(delay)
    y = np.concatenate([np.zeros(pad), x, np.zeros(pad)])
    left = y[pad : pad + len(x)]
    right = y[pad - delay : pad - delay + len(x)]
    rng = np.random.default_rng(seed)
    sigma = np.sqrt(np.mean(x**2)) * 10 ** (-snr_db / 20)
    out = np.stack([left + rng.normal(0, sigma, len(x)), right + rng.normal(0, sigma, len(x))], axis=1)
    return np.clip(out, -32768, 32767).astype(np.int16)


@pytest.mark.parametrize("delay", [-6, -4, -2, -1, 0, 1, 2, 4, 6])
def test_gcc_phat_finds_the_delay_within_one_sample(delay: int) -> None:
    x = stereo(speech(6.6, 12.0), delay)
    tdoa = gcc_phat(x[:, 0], x[:, 1], LIMIT)
    print(f"true delay {delay:+d}, estimated {tdoa.delay_samples:+.2f} samples (peak {tdoa.peak:.2f})")
    assert abs(tdoa.delay_samples - delay) <= 1.0
    assert tdoa.peak > 0.1


@pytest.mark.parametrize(("delay", "side"), [(5, "left"), (0, "front"), (-5, "right")])
def test_delays_are_binned_left_front_right(delay: int, side: str) -> None:
    x = stereo(speech(6.6, 9.0), delay)
    tdoa = gcc_phat(x[:, 0], x[:, 1], LIMIT)
    az = azimuth_deg(tdoa.delay_samples, LIMIT)
    assert side_of(az, front_deg=20.0) == side
    assert (az > 0) == (delay > 0) or delay == 0  # positive: left channel first = the robot's left


def test_the_front_band_is_configurable() -> None:
    assert side_of(15.0, 20.0) == "front" and side_of(15.0, 10.0) == "left" and side_of(-15.0, 10.0) == "right"
    assert azimuth_deg(LIMIT, LIMIT) == pytest.approx(90.0) and azimuth_deg(2 * LIMIT, LIMIT) == pytest.approx(90.0)


def test_half_a_second_is_enough() -> None:
    x = stereo(speech(6.7, 7.2), 3)  # the first "Hello?"
    assert abs(gcc_phat(x[:, 0], x[:, 1], LIMIT).delay_samples - 3) <= 1.0


def test_too_little_audio_is_an_error() -> None:
    with pytest.raises(ValueError, match="64 samples"):
        gcc_phat(np.zeros(10), np.zeros(10), LIMIT)


async def _run(make_runtime, x: np.ndarray, config: dict | None = None):
    async with make_runtime([plugin(VadModule, SoundDirectionModule)], config=config or {}) as h:
        for chunk in audio_chunks(x):
            await h.bus.publish(T.AUDIO, chunk)
        await h.settle()
        await h.publish(T.SOURCE_ENDED, T.SourceEnded())
        return h.recorder.of(T.SOUND_DIRECTION), h.recorder.of(T.UTTERANCE_ENDED), h


@pytest.mark.parametrize(("delay", "side"), [(4, "left"), (0, "front"), (-4, "right")])
async def test_module_publishes_an_early_and_a_final_direction_per_utterance(make_runtime, delay, side) -> None:
    x = stereo(speech(0.0, 12.0), delay)
    directions, ended, _ = await _run(make_runtime, x, {"vad": {"silence_s": 0.3}})
    assert len(ended) >= 2
    for e in ended:
        mine = [d for d in directions if d.utterance_id == e.utterance_id]
        assert 1 <= len(mine) <= 2  # an early estimate (if the utterance lasted 0.5 s) and the final one
        assert all(d.side == side and abs(d.delay_samples - delay) <= 1.0 for d in mine), mine
    assert len(directions) > len(ended)  # early estimates came too


async def test_module_with_one_channel_publishes_nothing_and_says_so_once(make_runtime, logs) -> None:
    x = speech(0.0, 9.0).astype(np.int16)
    directions, ended, _ = await _run(make_runtime, x)
    assert ended and directions == []
    assert [r["event"] for r in logs].count("sound_direction_off") == 1


def test_a_real_stereo_recording_of_a_man_facing_the_microphone_is_front() -> None:
    from robot_runtime.hardware.media import read_audio

    clip = AUDIO.parent / "video" / "face_recognition_short_hamilton_clip.mp4"
    x = read_audio(clip).samples  # the clip's own two-channel AAC track, at 16 kHz
    assert x.shape[1] == 2
    tdoa = gcc_phat(x[:, 0], x[:, 1], LIMIT)
    assert abs(tdoa.delay_samples) < 0.5 and side_of(azimuth_deg(tdoa.delay_samples, LIMIT), 20.0) == "front"
    right_late = np.stack([x[4:, 0], x[:-4, 1]], axis=1)  # his voice now reaches the left channel 4 samples early
    tdoa = gcc_phat(right_late[:, 0], right_late[:, 1], LIMIT)
    assert abs(tdoa.delay_samples - 4) <= 1.0 and side_of(azimuth_deg(tdoa.delay_samples, LIMIT), 20.0) == "left"
