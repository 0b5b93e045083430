"""Media reading on the real test files: durations, rates, timelines, and one-line errors for bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from robot_runtime.errors import UserError
from robot_runtime.hardware.media import AudioStream, MediaError, load_audio, open_video, read_audio

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
CLIP = DATA / "video" / "face_recognition_short_hamilton_clip.mp4"
WAV44 = DATA / "audio" / "speechrecognition_english.wav"
WAV16 = DATA / "audio" / "pyannote_sample.wav"

needs_data = pytest.mark.skipif(not CLIP.exists(), reason=f"test data not found at {DATA}")


def one_line(e: pytest.ExceptionInfo[BaseException], name: str) -> str:
    msg = str(e.value)
    assert "\n" not in msg and name in msg, msg
    return msg


@needs_data
def test_44k_wav_resampled_to_16k_keeps_its_duration():
    a = read_audio(WAV44)
    assert a.source_rate == 44100 and a.rate == 16000
    assert a.samples.dtype == np.int16 and a.samples.shape[1] == 1
    assert a.duration == pytest.approx(2.74, abs=0.01)
    # The signal survives: the same energy envelope as the original, not silence or clipping noise.
    orig, rate = sf.read(str(WAV44), dtype="float32", always_2d=True)
    rms_in = float(np.sqrt(np.mean(orig**2)))
    rms_out = float(np.sqrt(np.mean((a.samples / 32767.0) ** 2)))
    assert rms_out == pytest.approx(rms_in, rel=0.05)


@needs_data
def test_16k_wav_is_returned_unchanged():
    x = load_audio(WAV16)
    raw, _ = sf.read(str(WAV16), dtype="int16", always_2d=True)
    assert np.array_equal(x, raw)


@needs_data
def test_video_audio_track_is_10_s_at_16k():
    a = read_audio(CLIP)
    assert a.rate == 16000 and a.source_rate == 44100
    assert a.duration == pytest.approx(10.0, abs=0.02)
    assert a.start == pytest.approx(0.0, abs=0.01)
    assert np.abs(a.samples).max() > 1000  # a man speaking, not silence


@needs_data
@pytest.mark.parametrize("chunk_s", [0.05, 0.5, 3.0])
def test_streamed_audio_is_the_whole_track_resampled_at_once(chunk_s: float):
    # The file source resamples chunk by chunk while it plays; whatever the chunk size, the samples are those of one
    # call on the whole track.
    import av

    from robot_runtime.hardware.media import _frame_to_float, resample, to_int16

    with av.open(str(CLIP)) as c:  # the track decoded here, then resampled in one call
        x = np.concatenate([_frame_to_float(f, 2) for f in c.decode(c.streams.audio[0])])
    whole = to_int16(resample(x, 44100))
    assert np.array_equal(read_audio(CLIP).samples, whole)
    stream = AudioStream(CLIP)
    chunks = list(stream.chunks(chunk_s))
    assert len(chunks) >= 10 / chunk_s / 2  # really in pieces
    streamed = np.concatenate(chunks)
    assert streamed.dtype == np.int16 and streamed.shape == whole.shape == (160125, 2)
    assert np.array_equal(streamed, whole)


@needs_data
def test_video_frames_on_the_file_timeline():
    v = open_video(CLIP)
    assert v.fps == pytest.approx(29.97, abs=0.01)
    assert v.size == (640, 360)
    times = []
    for t, img in v:
        assert img.shape == (360, 640, 3) and img.dtype == np.uint8
        times.append(t)
    # The clip's video track holds 275 frames; it starts 0.84 s after the audio (its presentation times say so),
    # and both end at 10 s.
    assert len(times) == v.frame_count == 275
    assert times[0] == pytest.approx(0.844, abs=0.005)
    assert times[-1] == pytest.approx(9.99, abs=0.02)
    assert np.allclose(np.diff(times), 1 / 29.97, atol=1e-3)


@needs_data
def test_video_reader_iterates_again_from_the_start():
    v = open_video(CLIP)
    first = next(iter(v))
    again = next(iter(v))
    assert first[0] == again[0] and np.array_equal(first[1], again[1])


def test_missing_file(tmp_path: Path):
    with pytest.raises(MediaError) as e:
        load_audio(tmp_path / "nope.wav")
    assert "no such file" in one_line(e, "nope.wav")
    with pytest.raises(MediaError) as e:
        open_video(tmp_path / "nope.mp4")
    one_line(e, "nope.mp4")


def test_text_file_named_wav(tmp_path: Path):
    p = tmp_path / "notes.wav"
    p.write_text("this is not audio\n" * 20)
    with pytest.raises(MediaError) as e:
        load_audio(p)
    assert "not a readable audio" in one_line(e, "notes.wav")


def test_zero_sample_audio(tmp_path: Path):
    p = tmp_path / "empty.wav"
    sf.write(str(p), np.zeros((0, 1), np.int16), 16000)
    with pytest.raises(MediaError) as e:
        load_audio(p)
    assert "0 samples" in one_line(e, "empty.wav")


def test_zero_byte_file(tmp_path: Path):
    p = tmp_path / "zero.flac"
    p.write_bytes(b"")
    with pytest.raises(MediaError) as e:
        load_audio(p)
    one_line(e, "zero.flac")


def test_wav_cut_short_is_truncated_audio_not_a_shorter_talk(tmp_path: Path):
    whole = tmp_path / "whole.wav"
    sf.write(whole, np.zeros((16000, 1), np.int16), 16000, subtype="PCM_16")  # 1 s: 32,000 data bytes
    cut = tmp_path / "cut.wav"
    cut.write_bytes(whole.read_bytes()[:20044])  # the 44-byte header and 20,000 of them
    assert read_audio(whole).duration == 1.0
    for read in (read_audio, AudioStream):
        with pytest.raises(MediaError, match=r"cut.wav: truncated audio: 20,000 of the 32,000 data bytes"):
            read(cut)


@needs_data
def test_truncated_video(tmp_path: Path):
    p = tmp_path / "cut.mp4"
    p.write_bytes(CLIP.read_bytes()[: CLIP.stat().st_size // 2])  # the index (moov) is at the end: lost
    with pytest.raises(MediaError) as e:
        open_video(p)
    one_line(e, "cut.mp4")


@needs_data
def test_video_truncated_mid_stream_fails_with_frame_count(tmp_path: Path):
    """A file whose index survives but whose data is cut: decoding stops with an error naming the file."""
    import av

    src, whole = av.open(str(CLIP)), tmp_path / "faststart.mp4"
    with av.open(str(whole), "w", options={"movflags": "faststart"}) as out:
        vs = src.streams.video[0]
        os_ = out.add_stream_from_template(vs)
        for pkt in src.demux(vs):
            if pkt.dts is not None:
                pkt.stream = os_
                out.mux(pkt)
    src.close()
    cut = tmp_path / "cut_mid.mp4"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    v = open_video(cut)
    with pytest.raises(MediaError) as e:
        for _ in v:
            pass
    assert "truncated" in one_line(e, "cut_mid.mp4")


def test_media_error_is_a_user_error():
    assert issubclass(MediaError, UserError)
    assert getattr(MediaError("x"), "user_error", False)
