"""The hardware module and the file source on the fake clock: one timeline, determinism, actuators, bad input."""

from __future__ import annotations

import asyncio
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile as sf

from robot_runtime.clock import FakeClock
from robot_runtime.hardware.file_source import FileBackend, FileConfig
from robot_runtime.hardware.virtual import VirtualHead, VirtualVoice, estimate_speech_s
from robot_runtime.module import ModuleError
from robot_runtime.testing import running
from robot_runtime.topics import (
    AUDIO, FACE, FRAME, HEAD_STATE, LOOK_AT, SAY, SOURCE_ENDED, VOICE_STATE, FaceExpression, LookAt, Say,
)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
CLIP = DATA / "video" / "face_recognition_short_hamilton_clip.mp4"
WAV44 = DATA / "audio" / "speechrecognition_english.wav"
needs_data = pytest.mark.skipif(not CLIP.exists(), reason=f"test data not found at {DATA}")
SENSORS = (FRAME.name, AUDIO.name, SOURCE_ENDED.name)


def file_config(video: Path | str = "", audio: Path | str = "", **extra: Any) -> dict[str, Any]:
    table = {"video": str(video), "audio": str(audio), **extra}
    return {"runtime": {"source": "file"}, "source": {"file": table}, "hardware": {"tts": "off"}}


async def play(h: Any, timeout: float = 60.0) -> None:
    """Run the fake clock until the source ends and the runtime is asked to stop."""
    driver = h.clock.auto()
    try:
        await asyncio.wait_for(h.runtime.wait(), timeout)
    finally:
        driver.cancel()


def timeline(h: Any) -> list[tuple[str, float, Any]]:
    """(topic, publish time, identity) of every sensor message, in publish order."""
    out = []
    for name, m in h.recorder.messages:
        if name == FRAME.name:
            out.append((name, m.t, (m.index, m.frame_time)))
        elif name == AUDIO.name:
            out.append((name, m.t, (m.start, m.samples.tobytes())))
        elif name == SOURCE_ENDED.name:
            out.append((name, m.t, m.reason))
    return out


@needs_data
async def test_clip_plays_as_one_timeline():
    async with running(config=file_config(CLIP), core=True) as h:
        await play(h)
        frames, chunks = h.recorder.of(FRAME), h.recorder.of(AUDIO)
        assert len(frames) == 275
        assert [f.index for f in frames] == list(range(275))
        assert frames[0].image.shape == (360, 640, 3)
        assert all(c.samples.shape == (320, 2) and c.samples.dtype == np.int16 and c.rate == 16000 for c in chunks)
        assert sum(len(c.samples) for c in chunks) / 16000 == pytest.approx(10.0, abs=0.03)
        # One timeline: every item is published when the clock reaches its source time, in time order.
        seq = [(m.frame_time if n == FRAME.name else m.start, m.t) for n, m in h.recorder.messages
               if n in (FRAME.name, AUDIO.name)]
        assert all(src == pytest.approx(t) for src, t in seq)
        assert [t for _, t in seq] == sorted(t for _, t in seq)
        assert frames[0].frame_time == pytest.approx(0.844, abs=0.005)  # the video track starts after the audio
        assert h.recorder.topics().index(SOURCE_ENDED.name) > h.recorder.topics().index(FRAME.name)
        assert h.recorder.of(SOURCE_ENDED)[0].reason == f"end of {CLIP.name}"
        assert h.runtime.stop_reason == f"end of {CLIP.name}"
        linger = h.runtime.config.runtime.end_linger_s  # the runtime lets pending decisions complete
        assert h.clock.now() == pytest.approx(10.0 + linger, abs=0.03)
        assert len(h.recorder.of(HEAD_STATE)) == pytest.approx(20 * (10 + linger), abs=3)  # 20 Hz while running


@needs_data
async def test_fake_clock_runs_are_identical():
    runs = []
    for _ in range(2):
        async with running(config=file_config(CLIP), core=True) as h:
            await play(h)
            runs.append(timeline(h))
    assert len(runs[0]) == 275 + 501 + 1
    assert runs[0] == runs[1]


@needs_data
async def test_video_with_separate_audio_file():
    async with running(config=file_config(CLIP, WAV44), core=True) as h:
        await play(h)
        chunks = h.recorder.of(AUDIO)
        assert chunks[0].samples.shape == (320, 1)  # the WAV's one channel, not the clip's two
        assert len(chunks) == int(np.ceil(2.745 * 16000 / 320))
        assert len(h.recorder.of(FRAME)) == 275  # the video still plays to its end


@needs_data
async def test_audio_alone_and_mono_mixdown():
    async with running(config=file_config("", WAV44), core=True) as h:
        await play(h)
        assert not h.recorder.of(FRAME)
        chunks = h.recorder.of(AUDIO)
        assert [c.start for c in chunks] == pytest.approx([i * 0.02 for i in range(len(chunks))])
        linger = h.runtime.config.runtime.end_linger_s
        assert h.clock.now() == pytest.approx((len(chunks) - 1) * 0.02 + linger)  # the last block starts at 2.74 s
    async with running(config=file_config(CLIP, mono=True), core=True) as h:
        await play(h)
        assert h.recorder.of(AUDIO)[0].samples.shape == (320, 1)


async def _open_error(tmp_path: Path, **paths: Any) -> str:
    with pytest.raises(ModuleError) as e:
        await FileBackend().open(FileConfig(**paths), FakeClock(), _Log())
    msg = str(e.value)
    assert "\n" not in msg
    return msg


class _Log:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def _add(self, event: str, **kw: Any) -> None:
        self.events.append((event, kw))

    info = warning = error = debug = _add


async def test_bad_files_give_one_line_errors(tmp_path: Path):
    assert "nope.mp4" in await _open_error(tmp_path, video=str(tmp_path / "nope.mp4"))
    text = tmp_path / "speech.wav"
    text.write_text("not audio at all\n" * 10)
    assert "speech.wav" in await _open_error(tmp_path, audio=str(text))
    empty = tmp_path / "empty.wav"
    sf.write(str(empty), np.zeros((0, 1), np.int16), 16000)
    assert "0 samples" in await _open_error(tmp_path, audio=str(empty))
    assert "needs a video or an audio" in await _open_error(tmp_path)


@needs_data
async def test_truncated_video_fails_at_start(tmp_path: Path):
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(CLIP.read_bytes()[:200_000])
    assert "cut.mp4" in await _open_error(tmp_path, video=str(cut))


async def test_missing_file_fails_the_hardware_module(tmp_path: Path):
    async with running(config=file_config(tmp_path / "gone.mp4"), core=True) as h:
        r = h.runtime.runners["hardware"]
        assert r.status == "failed"
        assert "gone.mp4" in r.last_error and "no such file" in r.last_error


# -- actuators ------------------------------------------------------------------------------------------------------
async def test_virtual_head_turns_at_bounded_speed():
    clock = FakeClock()
    head = VirtualHead(clock, speed=120.0)
    await head.look(60.0, 0.0)
    assert head.orientation() == (0.0, 0.0)
    await clock.advance(0.25)
    assert head.orientation()[0] == pytest.approx(30.0)
    await clock.advance(0.5)
    assert head.orientation() == pytest.approx((60.0, 0.0))
    await head.look(-200.0, 100.0)  # beyond the joint limits: clamped
    await clock.advance(10.0)
    assert head.orientation() == pytest.approx((-90.0, 40.0))


async def test_module_executes_look_face_and_say(tmp_path: Path):
    wav = tmp_path / "quiet.wav"
    sf.write(str(wav), np.zeros((16000 * 30, 1), np.int16), 16000)
    async with running(config=file_config("", wav), core=True) as h:
        await h.publish(LOOK_AT, LookAt(azimuth=30.0, reason="test"))
        await h.advance(0.5)
        assert h.recorder.of(HEAD_STATE)[-1].azimuth == pytest.approx(30.0)
        mid = [s.azimuth for s in h.recorder.of(HEAD_STATE) if 0 < s.azimuth < 30]
        assert mid, "the head reports intermediate positions while turning"
        await h.publish(FACE, FaceExpression(mouth="happy", eyebrows="left", led="green"))
        assert h.module("hardware").devices.face.state == ("happy", "left", "green")
        text = "Hello, I think you were talking to me."
        await h.publish(SAY, Say(text=text))
        await h.advance(0.1)
        assert [v.speaking for v in h.recorder.of(VOICE_STATE)] == [True]
        await h.advance(estimate_speech_s(text))
        states = h.recorder.of(VOICE_STATE)
        assert [v.speaking for v in states] == [True, False]
        assert states[1].t - states[0].t == pytest.approx(estimate_speech_s(text), abs=0.01)


@pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng not installed")
async def test_voice_with_espeak_speaks_for_the_rendered_duration():
    clock, log = FakeClock(), _Log()
    voice = VirtualVoice(clock, log, tts="espeak-ng", play=False)
    task = asyncio.ensure_future(voice.say("one two three"))
    await clock.settle()
    assert voice.speaking
    event, info = log.events[-1]
    assert event == "say" and info["engine"] == "espeak-ng" and 0.5 < info["duration_s"] < 3.0
    await clock.advance(info["duration_s"] + 0.01)
    assert task.done() and not voice.speaking


def backend_plugin(source: str, devices: Any) -> Any:
    """A plugin whose one backend, ``[runtime] source``, opens ``devices()``: a third party's backend."""
    import dataclasses

    from robot_runtime import hookimpl
    from robot_runtime.hardware.interfaces import Backend

    @dataclasses.dataclass(frozen=True)
    class NoConfig:
        pass

    class OneBackend(Backend):
        name = source
        Config = NoConfig

        async def open(self, config: Any, clock: Any, log: Any) -> Any:
            return devices()

    class OnePlugin:
        name = source

        @hookimpl
        def robot_runtime_backends(self) -> list[type]:
            return [OneBackend]

    return OnePlugin()


class _Ticks:
    """A plugin backend's microphone written as a plain async-iterator class (no ``aclose``): three blocks."""

    def __init__(self) -> None:
        self.k = 0

    def __aiter__(self) -> _Ticks:
        return self

    async def __anext__(self) -> Any:
        from robot_runtime.hardware.interfaces import AudioBlock

        if self.k == 3:
            raise StopAsyncIteration
        self.k += 1
        return AudioBlock((self.k - 1) * 0.02, np.full((320, 1), self.k, np.int16))


async def test_a_plugin_backend_with_its_own_iterator_class_plays_to_the_end():
    from robot_runtime.hardware.interfaces import Devices, Microphone

    class Mic(Microphone):
        channels = 1

        def blocks(self) -> Any:
            return _Ticks()

    plugin = backend_plugin("ticks", lambda: Devices(microphone=Mic(), finite=True, extra={"name": "ticks"}))
    async with running([plugin], config={"runtime": {"source": "ticks"}, "hardware": {"tts": "off"}},
                       core=True) as h:
        await play(h)
        assert [int(m.samples[0, 0]) for m in h.recorder.of(AUDIO)] == [1, 2, 3]
        assert [m.reason for m in h.recorder.of(SOURCE_ENDED)] == ["end of ticks"]
        assert h.runtime.exit_code == 0


async def test_a_plugin_backend_named_like_a_built_in_one_is_a_clear_error():
    from robot_runtime.plugins import PluginError, load

    with pytest.raises(PluginError, match="source 'webcam' is provided by both 'core' and 'webcam'"):
        load([], extra=[backend_plugin("webcam", lambda: None)])


async def test_a_run_stopped_before_the_first_items_closes_every_stream():
    # The timeline asks every stream for its first item at once; stopped meanwhile, each stream still gets closed.
    from robot_runtime.hardware.interfaces import Camera, Devices, Microphone

    closed: list[str] = []
    never = asyncio.Event()

    async def stalled(name: str) -> Any:
        try:
            await never.wait()
            yield None
        finally:
            closed.append(name)

    class Mic(Microphone):
        channels = 1

        def blocks(self) -> Any:
            return stalled("microphone")

    class Cam(Camera):
        def images(self) -> Any:
            return stalled("camera")

    plugin = backend_plugin("stall", lambda: Devices(camera=Cam(), microphone=Mic(), finite=True,
                                                     extra={"name": "stall"}))
    async with running([plugin], config={"runtime": {"source": "stall"}, "hardware": {"tts": "off"}},
                       core=True) as h:
        await h.settle()
        assert closed == []
    assert sorted(closed) == ["camera", "microphone"]
