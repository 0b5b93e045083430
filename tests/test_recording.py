"""Recording and replay: playable files, the same messages on replay, and a recording that survives SIGKILL."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from robot_runtime.clock import FakeClock
from robot_runtime.events import read_events
from robot_runtime.hardware.media import open_video
from robot_runtime.hardware.recording import Recorder, ReplayBackend, ReplayConfig
from robot_runtime.module import ModuleError
from robot_runtime.testing import running
from robot_runtime.topics import AUDIO, FRAME, SOURCE_ENDED

from test_hardware import CLIP, file_config, needs_data, play, timeline


async def record_clip(folder: Path) -> list:
    async with running(config=file_config(CLIP), core=True, start=False) as h:
        rec = Recorder(folder)  # tapped before the start, as `run --record` does: the first message is recorded too
        undo = h.bus.tap(rec)
        await h.runtime.start()
        await play(h)
        undo()
        rec.close()
        assert rec.error == ""
        return timeline(h)


@needs_data
async def test_recording_is_playable_by_other_tools(tmp_path: Path):
    import cv2

    original = await record_clip(tmp_path / "rec")
    rec = tmp_path / "rec"
    cap = cv2.VideoCapture(str(rec / "video.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 275
    audio, rate = sf.read(str(rec / "audio.wav"), dtype="int16", always_2d=True)
    assert rate == 16000 and audio.shape[1] == 2
    assert len(audio) / rate == pytest.approx(10.0, abs=0.03)
    events = read_events(rec / "messages.jsonl")
    topics = [e["topic"] for e in events]
    assert topics.count(FRAME.name) == 275 and topics.count(AUDIO.name) == 501
    assert SOURCE_ENDED.name in topics and "head.state" in topics  # every bus message, not only sensors
    assert all(isinstance(e["t"], float) for e in events)
    assert json.loads((rec / "session.json").read_text())["format"] == 1
    assert len(original) == 777


@needs_data
async def test_replay_gives_the_same_messages(tmp_path: Path):
    original = await record_clip(tmp_path / "rec")
    config = {"runtime": {"source": "replay"}, "source": {"replay": {"dir": str(tmp_path / "rec")}},
              "hardware": {"tts": "off"}}
    async with running(config=config, core=True) as h:
        await play(h)
        replayed = timeline(h)
        frames = h.recorder.of(FRAME)
    strip = [(n, t, ident) for n, t, ident in original if n != SOURCE_ENDED.name]
    again = [(n, t, ident) for n, t, ident in replayed if n != SOURCE_ENDED.name]
    assert [n for n, _, _ in again] == [n for n, _, _ in strip]  # same topics in the same order
    assert again == strip  # same frame indices and times, same audio bytes and start times, same publish times
    assert replayed[-1][0] == SOURCE_ENDED.name
    # The images went through H.264: close to the original frames, not identical.
    first = next(iter(open_video(CLIP)))[1].astype(float)
    assert np.abs(frames[0].image.astype(float) - first).mean() < 6.0


async def test_replay_of_a_missing_or_foreign_folder(tmp_path: Path):
    with pytest.raises(ModuleError, match="no such recording folder"):
        await ReplayBackend().open(ReplayConfig(dir=str(tmp_path / "nope")), FakeClock(), None)
    (tmp_path / "other").mkdir()
    with pytest.raises(ModuleError, match="not a recording"):
        await ReplayBackend().open(ReplayConfig(dir=str(tmp_path / "other")), FakeClock(), None)


async def test_replay_names_a_damaged_session_or_index_and_skips_only_a_cut_off_last_row(tmp_path: Path):
    folder = tmp_path / "rec"
    folder.mkdir()

    async def open_it() -> None:
        await ReplayBackend().open(ReplayConfig(dir=str(folder)), FakeClock(), None)

    for text in ('{"format": 1, "orig', "[1]", '{"format": 1, "origin": "x"}'):
        (folder / "session.json").write_text(text)
        with pytest.raises(ModuleError, match="session.json: damaged"):
            await open_it()
    (folder / "session.json").write_text('{"format": 99, "origin": 0.0}')
    with pytest.raises(ModuleError, match="recording format 99 is not one this version reads"):
        await open_it()
    (folder / "session.json").write_text('{"format": 1, "origin": 0.0}')
    (folder / "video.mp4").write_bytes(b"")  # never opened: the index is read first
    (folder / "frames.csv").write_text("index,time\n0,0.0\ngarbage,row\n2,0.08\n")
    with pytest.raises(ModuleError, match=r"frames.csv line 3: expected index,time, got 'garbage,row'"):
        await open_it()
    (folder / "frames.csv").write_text("idx;t\n0;0.0\n")
    with pytest.raises(ModuleError, match="frames.csv: not a recording index"):
        await open_it()
    (folder / "frames.csv").write_text("index,time\n0,0.0\n1,")  # killed mid-row: that row is skipped
    with pytest.raises(ModuleError, match="video.mp4: empty file"):  # so it went on to the (empty) video
        await open_it()
    file = tmp_path / "file.txt"
    file.write_text("x")
    with pytest.raises(ModuleError, match="file.txt: not a folder"):
        await ReplayBackend().open(ReplayConfig(dir=str(file)), FakeClock(), None)


def test_recorder_refuses_to_overwrite(tmp_path: Path):
    Recorder(tmp_path).close()
    with pytest.raises(ModuleError, match="already holds a recording"):
        Recorder(tmp_path)


def test_recorder_refuses_a_folder_holding_other_files(tmp_path: Path):
    (tmp_path / "video.mp4").write_bytes(b"someone's video")
    with pytest.raises(ModuleError, match="the folder is not empty"):
        Recorder(tmp_path)
    assert (tmp_path / "video.mp4").read_bytes() == b"someone's video"


def test_read_events_skips_only_a_last_line_cut_short(tmp_path: Path):
    from robot_runtime.errors import UserError

    good = '{"topic": "a", "t": 0.1, "seq": 1, "payload": {}}\n'
    log = tmp_path / "messages.jsonl"
    log.write_text(good * 2 + '{"topic": "a", "t"')  # killed mid-write
    assert len(read_events(log)) == 2
    for text, message in [(good + "{oops\n" + good, r"messages.jsonl line 2: not a JSON line"),
                          (good + "[1, 2]\n", r"messages.jsonl line 2: not an event"),
                          ('{"topic": "x"}\n' + good, r"messages.jsonl line 1: not an event")]:
        log.write_text(text)
        with pytest.raises(UserError, match=message):
            read_events(log)
    log.write_bytes(b"\xad\xff junk")
    with pytest.raises(UserError, match="not an events log"):
        read_events(log)


WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from robot_runtime.bus import Bus
    from robot_runtime.clock import FakeClock
    from robot_runtime.hardware.recording import Recorder
    from robot_runtime.topics import AUDIO, FRAME, AudioChunk, Frame

    bus, rec = Bus(FakeClock()), Recorder(sys.argv[1])
    bus.tap(rec)
    rng = np.random.default_rng(0)
    for i in range(100000):  # 25 fps video and 20 ms audio until killed
        t = i * 0.04
        bus.publish_nowait(FRAME, Frame(index=i, frame_time=t, image=rng.integers(0, 255, (240, 320, 3), np.uint8)))
        for k in range(2):
            rec(AUDIO, AudioChunk(start=t + k * 0.02, samples=np.full((320, 1), i % 1000, np.int16)))
        print(i, flush=True)
""")


def test_recording_survives_sigkill(tmp_path: Path):
    folder = tmp_path / "crashed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:  # wait until the writer thread has encoded a few fragments
            if int(line) >= 120 and (folder / "frames.csv").exists() and \
                    len((folder / "frames.csv").read_text().splitlines()) > 80:
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    audio, rate = sf.read(str(folder / "audio.wav"), dtype="int16", always_2d=True)  # a valid header
    assert rate == 16000 and len(audio) >= 2 * 120 * 320
    assert audio[0, 0] == 0 and audio[320 * 2 * 50, 0] == 50  # the blocks are in order
    frames = sum(1 for _ in open_video(folder / "video.mp4"))  # complete fragments play
    assert frames >= 25
    events = read_events(folder / "messages.jsonl")
    assert len(events) >= 120


@needs_data
async def test_replay_of_a_crashed_recording(tmp_path: Path):
    folder = tmp_path / "crashed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if int(line) >= 80 and (folder / "frames.csv").exists() and \
                    len((folder / "frames.csv").read_text().splitlines()) > 60:
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    config = {"runtime": {"source": "replay"}, "source": {"replay": {"dir": str(folder)}}, "hardware": {"tts": "off"}}
    async with running(config=config, core=True) as h:
        await play(h)
        frames = h.recorder.of(FRAME)
        assert len(frames) >= 25
        assert [f.frame_time for f in frames] == pytest.approx([i * 0.04 for i in range(len(frames))])
        assert h.recorder.of(AUDIO)
