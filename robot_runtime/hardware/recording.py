"""Recording a session (``run --record DIR``) and playing it back (``run --source replay DIR``).

A recording is a folder that other tools can open:

* ``video.mp4`` - H.264 in *fragmented* MP4 (a fragment per second), so a crash or SIGKILL leaves every complete
  fragment playable; frames are encoded on a writer thread, never on the event loop;
* ``audio.wav`` - 16 kHz int16 PCM; the header is patched and the file flushed after every block, so it is a valid
  WAV at any moment;
* ``frames.csv`` - ``index,time`` per encoded frame, and ``audio.csv`` - ``sample,time`` where each run of contiguous
  audio starts (a live microphone can have gaps); times are seconds from the session's first sensor message, written
  exactly (``repr``), so a replay republishes the very same times;
* ``messages.jsonl`` - every bus message as a JSON line with its clock time (:func:`robot_runtime.events.to_json_line`);
* ``session.json`` - the format version and the clock time the recorded times are relative to.

Replay feeds only the sensors (``camera.frame``, ``audio.chunk``) back through the same topics; the pipeline
recomputes everything else, so a recording is also a regression test of the pipeline. ``messages.jsonl`` is what the
original run concluded, for comparison.
"""

from __future__ import annotations

import csv
import json
import math
import queue
import threading
import wave
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..bus import Message, Topic
from ..config import setting
from ..events import to_json_line
from ..module import ModuleError
from ..topics import AUDIO, FRAME, AudioChunk, Frame
from .file_source import FileCamera, FileMicrophone
from .interfaces import Backend, Devices
from .media import MediaError, VideoReader, read_audio

FORMAT = 1
VIDEO, AUDIO_FILE, FRAMES, AUDIO_INDEX, MESSAGES, SESSION = (
    "video.mp4", "audio.wav", "frames.csv", "audio.csv", "messages.jsonl", "session.json")


class _VideoWriter(threading.Thread):
    """Encodes frames from a queue into fragmented MP4; writes ``frames.csv`` for each frame it encoded."""

    def __init__(self, folder: Path, fps: float = 25.0) -> None:
        super().__init__(name="recorder-video", daemon=True)
        self.folder, self.fps = folder, fps
        self.q: queue.Queue[tuple[int, float, np.ndarray] | None] = queue.Queue(maxsize=64)
        self.error: str = ""
        self.frames = 0

    def run(self) -> None:
        import av

        container = stream = None
        last_pts = -1
        index = open(self.folder / FRAMES, "w", encoding="utf-8", buffering=1)
        index.write("index,time\n")
        try:
            while (item := self.q.get()) is not None:
                i, t, image = item
                h, w = image.shape[0] // 2 * 2, image.shape[1] // 2 * 2  # yuv420p needs even sizes
                if container is None:
                    container = av.open(str(self.folder / VIDEO), "w", format="mp4", options={
                        "movflags": "frag_keyframe+empty_moov+default_base_moof", "flush_packets": "1"})
                    stream = container.add_stream("libx264", rate=round(self.fps))
                    stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                    stream.options = {"preset": "veryfast", "g": str(max(1, round(self.fps))), "crf": "23"}
                    stream.codec_context.time_base = Fraction(1, 90000)
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image[:h, :w]), format="rgb24")
                pts = max(int(round(t * 90000)), last_pts + 1)  # strictly rising, as the muxer requires
                frame.pts, frame.time_base, last_pts = pts, Fraction(1, 90000), pts
                for packet in stream.encode(frame):
                    container.mux(packet)
                index.write(f"{i},{t!r}\n")
                self.frames += 1
        except Exception as e:  # a recording must never take the run down; say why it stopped
            self.error = f"{type(e).__name__}: {e}"
            while self.q.get() is not None:  # keep draining so the event loop never blocks on a dead writer
                pass
        finally:
            if container is not None:
                try:
                    for packet in stream.encode(None):
                        container.mux(packet)
                finally:
                    container.close()
            index.close()


class Recorder:
    """A bus tap writing a session folder (see the module docstring). ``close()`` finishes the files."""

    def __init__(self, folder: str | Path, fps: float = 25.0) -> None:
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ModuleError(f"--record {folder}: cannot create the folder ({e.strerror})") from None
        if (self.folder / SESSION).exists() or (self.folder / MESSAGES).exists():
            raise ModuleError(f"--record {folder}: already holds a recording; choose a new folder")
        if any(self.folder.iterdir()):  # its files would be overwritten (video.mp4, audio.wav: maybe the input)
            raise ModuleError(f"--record {folder}: the folder is not empty; choose a new or empty folder")
        self._messages: IO[str] | None = open(self.folder / MESSAGES, "w", encoding="utf-8", buffering=1)
        self._video = _VideoWriter(self.folder, fps)
        self._video.start()
        self._wav: wave.Wave_write | None = None
        self._wav_file: IO[bytes] | None = None
        self._audio_index: IO[str] | None = None
        self.origin: float | None = None
        self._samples = 0
        self._next_start: float | None = None
        self.closed = False

    def _begin(self, t: float) -> None:
        self.origin = t
        (self.folder / SESSION).write_text(json.dumps({"format": FORMAT, "origin": t}) + "\n", encoding="utf-8")

    def __call__(self, topic: Topic[Any], msg: Message) -> None:
        if self.closed:
            return
        assert self._messages is not None
        self._messages.write(to_json_line(topic, msg) + "\n")
        if topic.name == FRAME.name and isinstance(msg, Frame):
            if self.origin is None:
                self._begin(msg.frame_time)
            assert self.origin is not None
            self._video.q.put((msg.index, msg.frame_time - self.origin, msg.image))
        elif topic.name == AUDIO.name and isinstance(msg, AudioChunk):
            if self.origin is None:
                self._begin(msg.start)
            self._audio(msg)

    def _audio(self, msg: AudioChunk) -> None:
        assert self.origin is not None
        samples = np.ascontiguousarray(msg.samples, dtype=np.int16)
        if self._wav is None:
            self._wav_file = open(self.folder / AUDIO_FILE, "wb")
            self._wav = wave.open(self._wav_file, "wb")
            self._wav.setnchannels(samples.shape[1] if samples.ndim == 2 else 1)
            self._wav.setsampwidth(2)
            self._wav.setframerate(msg.rate)
            self._audio_index = open(self.folder / AUDIO_INDEX, "w", encoding="utf-8", buffering=1)
            self._audio_index.write("sample,time\n")
        assert self._audio_index is not None and self._wav_file is not None
        if self._next_start is None or abs(msg.start - self._next_start) > 0.5 / msg.rate:
            self._audio_index.write(f"{self._samples},{msg.start - self.origin!r}\n")
        self._wav.writeframes(samples.tobytes())  # patches the header each time: always a valid WAV
        self._wav_file.flush()
        self._samples += len(samples)
        self._next_start = msg.start + len(samples) / msg.rate

    def close(self) -> None:
        """Finish the video (encoder flush), the WAV and the logs. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self._video.q.put(None)
        self._video.join(timeout=30)
        if self._wav is not None:
            self._wav.close()
        for f in (self._wav_file, self._audio_index, self._messages):
            if f is not None and not f.closed:
                f.close()

    @property
    def error(self) -> str:
        return self._video.error


def read_index(path: Path, cols: tuple[str, str]) -> list[tuple[int, float]]:
    """Rows of a recording's index CSV. Only a last line cut short by a crash is skipped: a bad row before it would
    silently drop everything after it, so it is an error naming the line."""
    try:
        rows = list(csv.reader(path.read_text(encoding="utf-8").splitlines()))
    except UnicodeDecodeError:
        raise ModuleError(f"{path}: not a recording index (not UTF-8 text)") from None
    if not rows or rows[0] != list(cols):
        raise ModuleError(f"{path}: not a recording index (expected the header {','.join(cols)})")
    out = []
    for n, row in enumerate(rows[1:], start=2):
        try:
            index, t = int(row[0]), float(row[1])
            if len(row) != 2 or index < 0 or not math.isfinite(t):
                raise ValueError
        except (IndexError, ValueError):
            if n == len(rows):
                break
            raise ModuleError(f"{path} line {n}: expected {','.join(cols)}, got {','.join(row)!r}") from None
        out.append((index, t))
    return out


def session_origin(folder: Path) -> float:
    """The clock time a recording's times are relative to, from its ``session.json``, checked (damaged, another
    format, or none: a one-line error naming it)."""
    path = folder / SESSION
    if not path.exists():
        raise ModuleError(f"{folder}: not a recording (no {SESSION}); make one with `run --record DIR`")
    try:
        session = json.loads(path.read_text(encoding="utf-8"))
        fmt, origin = session["format"], float(session["origin"])
        if not math.isfinite(origin):
            raise ValueError
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError, KeyError, ValueError):
        raise ModuleError(f"{path}: damaged (expected a JSON object with a format and a finite origin)") from None
    if fmt != FORMAT:
        raise ModuleError(f"{path}: recording format {fmt!r} is not one this version reads ({FORMAT})")
    return origin


@dataclass(frozen=True)
class ReplayConfig:
    dir: str = setting("", help="a folder written by `run --record DIR`")


class ReplayBackend(Backend):
    """``run --source replay DIR``: the recorded sensors, on their recorded times, as a finite source."""

    name = "replay"
    Config = ReplayConfig

    async def open(self, config: ReplayConfig, clock: Any, log: Any) -> Devices:
        folder = Path(config.dir) if config.dir else None
        if folder is None:
            raise ModuleError("[source.replay] needs a recording folder: run --source replay DIR")
        if not folder.is_dir():
            raise ModuleError(f"{folder}: {'not a folder' if folder.exists() else 'no such recording folder'}")
        session_origin(folder)
        camera = microphone = None
        try:
            if (folder / VIDEO).exists() and (folder / FRAMES).exists():
                frames = read_index(folder / FRAMES, ("index", "time"))
                if frames:
                    camera = FileCamera(VideoReader(folder / VIDEO, strict=False), clock, times=[t for _, t in frames])
            if (folder / AUDIO_FILE).exists() and (folder / AUDIO_INDEX).exists():
                segments = read_index(folder / AUDIO_INDEX, ("sample", "time"))
                audio = read_audio(folder / AUDIO_FILE)
                segments = [(s, t) for s, t in segments if s < len(audio.samples)]
                if segments:
                    microphone = FileMicrophone(audio.samples, segments=segments)
        except MediaError as e:
            raise ModuleError(str(e)) from None
        if camera is None and microphone is None:
            raise ModuleError(f"{folder}: the recording holds no frames and no audio")
        log.info("replay_source", dir=str(folder), frames=len(camera.times or []) if camera else 0,
                 audio_s=round(len(microphone.samples) / 16000, 2) if microphone else 0.0)
        return Devices(camera=camera, microphone=microphone, finite=True, extra={"name": f"recording {folder.name}"})
