"""Sound detection: webrtcvad through the project's framing, the segmenter on a real conversation, the vad module."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_runtime import topics as T
from robot_runtime.testing import plugin
from robot_runtime_plugins.hearing.framing import Framer, FramingError, audio_chunks, iter_frames
from robot_runtime_plugins.hearing.segmenter import Segmenter, SegmenterSettings, Started, segment, vad_flags
from robot_runtime_plugins.hearing.vad import VadModule

AUDIO = Path(__file__).resolve().parents[1].parent / "shared" / "testdata" / "audio"
needs_data = pytest.mark.skipif(not AUDIO.is_dir(), reason=f"test data not found at {AUDIO}")

UPSTREAM_FLAGS = {  # MANIFEST.md: py-webrtcvad's own expectations, 30 ms frames at 8 kHz
    0: "011110111111111111111111111100",
    1: "011110111111111111111111111100",
    2: "000000111111111111111111110000",
    3: "000000111111111111111100000000",
}


def pyannote() -> np.ndarray:
    from robot_runtime.hardware.media import load_audio

    return load_audio(AUDIO / "pyannote_sample.wav")[:, 0]


def rttm_turns() -> list[tuple[float, float]]:
    turns = []
    for line in (AUDIO / "pyannote_sample.rttm").read_text().splitlines():
        f = line.split()
        turns.append((float(f[3]), float(f[3]) + float(f[4])))
    return turns


# -- framing -----------------------------------------------------------------------------------------------------------
@needs_data
@pytest.mark.parametrize("mode", [0, 1, 2, 3])
def test_webrtcvad_reproduces_upstream_flags_through_our_framing(mode: int) -> None:
    raw = np.fromfile(AUDIO / "webrtcvad_test-audio.raw", dtype="<i2")
    flags = "".join("1" if f else "0" for f in vad_flags(raw, rate=8000, frame_ms=30, mode=mode))
    assert flags == UPSTREAM_FLAGS[mode]


def test_framer_reblocks_any_chunk_size_and_keeps_source_times() -> None:
    x = np.arange(1000, dtype=np.int16)
    fr = Framer(16000, 20)
    out = []
    for i in range(0, 1000, 70):  # 70-sample chunks: frames straddle chunks
        out += list(fr.push(5.0 + i / 16000, x[i : i + 70]))
    assert [round(t, 6) for t, _ in out] == [5.0, 5.02, 5.04]
    assert np.array_equal(np.concatenate([f for _, f in out]), x[:960])


def test_framer_restarts_its_grid_after_a_gap() -> None:
    fr = Framer(16000, 20)
    assert list(fr.push(0.0, np.zeros(100, np.int16))) == []
    out = list(fr.push(1.0, np.ones(320, np.int16)))  # 1 s later: the 100 old samples must not be glued on
    assert len(out) == 1 and out[0][0] == 1.0 and out[0][1].min() == 1


def test_framer_refuses_what_webrtcvad_cannot_take() -> None:
    with pytest.raises(FramingError, match="44100 Hz"):
        Framer(44100, 20)
    with pytest.raises(FramingError, match="25 ms"):
        Framer(16000, 25)


def test_iter_frames_averages_stereo() -> None:
    x = np.stack([np.full(320, 100, np.int16), np.full(320, 300, np.int16)], axis=1)
    [(t, f)] = list(iter_frames(x))
    assert t == 0.0 and f.dtype == np.int16 and (f == 200).all()


# -- segmenter on the real conversation --------------------------------------------------------------------------------
@needs_data
def test_first_utterance_starts_at_the_first_word_and_nothing_before() -> None:
    x = pyannote()
    seg = Segmenter()
    events = [(t, st.event) for t, f in iter_frames(x) if (st := seg.feed(t, f)).event is not None]
    started = [(t, e) for t, e in events if isinstance(e, Started)]
    assert started, "no utterance detected"
    reported_at, first = started[0]
    assert abs(first.onset - 6.69) <= 0.2, first.onset
    assert reported_at >= 6.5 and all(t >= 6.5 for t, _ in events)  # the click at 2.4 s is ignored


@needs_data
def test_every_labelled_turn_is_inside_a_detected_utterance_and_short_pauses_do_not_split() -> None:
    utterances = segment(pyannote(), 16000, SegmenterSettings(silence_s=1.5))
    print("utterances (1.5 s):", [(round(u.onset, 2), round(u.end, 2)) for u in utterances])
    tol = 0.2  # the same tolerance as the onset: human labels start a little before the first voiced frame
    for a, b in rttm_turns():
        assert any(u.onset - tol <= a and b <= u.end + tol for u in utterances), (a, b)
    # every pause between labelled turns is under 1.5 s, so the whole conversation is one utterance
    assert len(utterances) == 1


@needs_data
def test_a_shorter_silence_buffer_finds_more_utterances() -> None:
    x = pyannote()
    long_ = segment(x, 16000, SegmenterSettings(silence_s=1.5))
    short = segment(x, 16000, SegmenterSettings(silence_s=0.3))
    print("utterances (0.3 s):", [(round(u.onset, 2), round(u.end, 2)) for u in short])
    assert len(short) > len(long_)
    for u, v in zip(short, short[1:]):
        assert v.onset - u.end >= 0.3  # they really are separated by the buffer
    for a, b in rttm_turns():  # and still cover the speech
        assert any(u.onset - 0.2 <= a <= u.end + 0.2 for u in short), (a, b)


@needs_data
def test_min_speech_is_what_ignores_the_click() -> None:
    x = pyannote()[: int(6.5 * 16000)]  # silence and a 0.24 s click at 2.4 s
    assert segment(x, 16000, SegmenterSettings(min_speech_s=0.3)) == []
    [click] = segment(x, 16000, SegmenterSettings(min_speech_s=0.1))
    assert 2.3 < click.onset < 2.5 and click.end - click.onset < 0.3


@needs_data
def test_noise_floor_follows_the_room() -> None:
    x = pyannote().astype(np.float64)
    rng = np.random.default_rng(0)
    for level_db in (-70.0, -50.0):
        noise = rng.normal(0.0, 32768 * 10 ** (level_db / 20), len(x))
        y = np.clip(x + noise, -32768, 32767).astype(np.int16)
        seg = Segmenter()
        floors = [seg.feed(t, f).flag.floor_db for t, f in iter_frames(y[: 6 * 16000])]
        measured = 10 * np.log10(np.mean((y[3 * 16000 : 6 * 16000] / 32768.0) ** 2))
        assert abs(floors[-1] - measured) < 3.0, (level_db, floors[-1], measured)
        first = segment(y, 16000)[0]
        assert abs(first.onset - 6.69) <= 0.2 or level_db == -50.0 and abs(first.onset - 6.69) <= 1.0


@needs_data
def test_a_steady_noise_that_fools_webrtcvad_is_absorbed_quickly() -> None:
    x = pyannote().astype(np.float64)
    t = np.arange(len(x)) / 16000
    buzz = sum(np.sin(2 * np.pi * 150 * k * t) / k for k in range(1, 15))
    buzz *= 32768 * 10 ** (-35 / 20) / np.sqrt(np.mean(buzz**2))
    buzz[(t < 2.0) | (t > 5.5)] = 0.0  # a motor running from 2 s to 5.5 s, 35 dB above the room
    y = np.clip(x + buzz, -32768, 32767).astype(np.int16)
    seg = Segmenter()
    voiced = [seg.feed(a, f).flag.voiced for a, f in iter_frames(y)]
    assert np.mean(voiced[100:275]) > 0.9  # webrtcvad alone calls the motor speech
    utterances = segment(y, 16000)
    before = [u for u in utterances if u.onset < 6.0]
    assert all(u.end - u.onset < 1.5 for u in before), before  # at most a short false start ...
    assert any(abs(u.onset - 6.69) <= 0.2 for u in utterances)  # ... and the conversation is not swallowed


def test_own_voice_does_not_start_an_utterance() -> None:
    rng = np.random.default_rng(1)
    seg = Segmenter(SegmenterSettings(min_speech_s=0.0))
    frame = (rng.normal(0, 3000, 320)).astype(np.int16)
    quiet = np.zeros(320, np.int16)
    assert seg.feed(0.0, quiet).event is None
    # webrtcvad must call this frame speech for the test to mean anything
    steps = [seg.feed(0.02 * i, frame, own_voice=True) for i in range(1, 20)]
    assert any(s.flag.voiced for s in steps) and not any(s.flag.speech or s.event for s in steps)


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="mode"):
        SegmenterSettings(mode=4)
    with pytest.raises(ValueError, match="silence_s"):
        SegmenterSettings(silence_s=0)


# -- the vad module on the bus -----------------------------------------------------------------------------------------
@needs_data
async def test_vad_module_publishes_flags_and_utterances_on_the_source_timeline(make_runtime) -> None:
    x = pyannote()[: 12 * 16000]
    async with make_runtime([plugin(VadModule)], config={"vad": {"silence_s": 0.3}}) as h:
        for chunk in audio_chunks(x, start=100.0):  # the source timeline starts at 100 s
            await h.bus.publish(T.AUDIO, chunk)
        await h.settle()
        await h.publish(T.SOURCE_ENDED, T.SourceEnded())
        flags = h.recorder.of(T.VAD)
        started = h.recorder.of(T.UTTERANCE_STARTED)
        ended = h.recorder.of(T.UTTERANCE_ENDED)
    assert len(flags) == 600 and flags[0].frame_time == 100.0 and abs(flags[1].frame_time - 100.02) < 1e-9
    assert [f.frame_time for f in flags if f.speech and f.frame_time > 106.0][0] == started[0].onset
    assert abs(started[0].onset - 106.69) <= 0.2
    assert [s.utterance_id for s in started] == [e.utterance_id for e in ended] == list(range(1, len(started) + 1))
    assert len(started) >= 2
    assert all(e.onset == s.onset and e.end > e.onset for s, e in zip(started, ended))
    assert ended[-1].end <= 112.0  # the last one was closed at the end of the source, at its last speech


@needs_data
async def test_vad_module_ignores_the_robots_own_voice(make_runtime) -> None:
    x = pyannote()[: 12 * 16000]
    async with make_runtime([plugin(VadModule)], config={"vad": {"silence_s": 0.3}}) as h:
        for chunk in audio_chunks(x):
            await h.clock.run_until(chunk.start)  # live: chunks arrive as time passes
            if chunk.start == 6.0:
                await h.publish(T.VOICE_STATE, T.VoiceState(speaking=True, text="hello"))
            if chunk.start == 9.0:
                await h.publish(T.VOICE_STATE, T.VoiceState(speaking=False))
            await h.bus.publish(T.AUDIO, chunk)
        await h.settle()
        started = h.recorder.of(T.UTTERANCE_STARTED)
    assert started and all(s.onset >= 9.3 for s in started), [s.onset for s in started]
