"""The ``file`` source: a video with its own audio track, a video plus a separate audio file, or audio alone.

Items carry times on the file's timeline (the container start is 0), so the hardware module can merge audio and
video into one stream and sleep on the runtime clock until each is due. How fast it plays is decided by the clock,
not here: in real time on the real clock, as fast as the pipeline allows on the fake one (``run --fast``), where every
run gives the same messages in the same order.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import iterate_blocking
from ..config import setting
from ..module import ModuleError
from .interfaces import AudioBlock, Backend, Camera, CameraImage, Devices, Microphone
from .media import RATE, AudioStream, MediaError, NoAudioTrack, VideoReader

BLOCK = 320  # 20 ms at 16 kHz
AHEAD = 8  # frames decoded ahead of the pipeline (8 VGA frames: 7 MB)
AUDIO_AHEAD = 4  # audio chunks (half a second each) decoded ahead


def audio_blocks(samples: np.ndarray, start: float = 0.0, offset: int = 0, rate: int = RATE,
                 block: int = BLOCK) -> Iterator[AudioBlock]:
    """Consecutive blocks of ``block`` samples; the last one is padded with silence to full length.

    ``samples`` begins ``offset`` samples after ``start``; each time is computed the same way, ``start + k / rate``
    with ``k`` counted from ``start``, so the same audio always gets bit-identical times (a replay relies on it).
    """
    n = len(samples)
    for i in range(0, n, block):
        chunk = samples[i:i + block]
        if len(chunk) < block:
            chunk = np.concatenate([chunk, np.zeros((block - len(chunk), samples.shape[1]), samples.dtype)])
        yield AudioBlock(start + (offset + i) / rate, np.ascontiguousarray(chunk))


class FileCamera(Camera):
    """Frames of a video file, decoded ahead on a thread while the pipeline works (see ``iterate_blocking``)."""

    def __init__(self, reader: VideoReader, clock: Any, times: list[float] | None = None) -> None:
        self.reader, self.clock = reader, clock
        self.times = times  # replace the file's frame times (replay keeps the recorded ones exactly)

    async def images(self) -> AsyncIterator[CameraImage]:
        frames = iterate_blocking(self.clock, iter(self.reader), AHEAD, name="video")
        try:
            i = 0
            async for t, image in frames:
                if self.times is not None:
                    if i >= len(self.times):
                        return
                    t = self.times[i]
                yield CameraImage(t, image)
                i += 1
        finally:
            await frames.aclose()  # stops the decoder thread now, not at garbage collection


class FileMicrophone(Microphone):
    """Audio held in memory (a recording's WAV), handed out in 20 ms blocks; ``segments`` restores its gaps."""

    def __init__(self, samples: np.ndarray, start: float = 0.0,
                 segments: list[tuple[int, float]] | None = None) -> None:
        self.samples, self.start = samples, start
        self.channels = int(samples.shape[1])
        self.segments = segments  # (first sample, time): where a recording had gaps in its audio

    async def blocks(self) -> AsyncIterator[AudioBlock]:
        if not self.segments:
            for b in audio_blocks(self.samples, self.start):
                yield b
            return
        bounds = [s for s, _ in self.segments[1:]] + [len(self.samples)]
        for (first, t), end in zip(self.segments, bounds, strict=True):
            for b in audio_blocks(self.samples[first:end], t):
                yield b


@dataclass(frozen=True)
class FileConfig:
    video: str = setting("", help="video file (any format FFmpeg reads); its audio track is used unless `audio` is set")
    audio: str = setting("", help="audio file (WAV, FLAC, ...): alone, or instead of the video's own track")
    mono: bool = setting(False, help="mix the audio down to one channel (default: keep the file's channels)")


class StreamMicrophone(Microphone):
    """A file's audio, decoded ahead on a thread (half a second a chunk) and cut into 20 ms blocks."""

    def __init__(self, stream: AudioStream, clock: Any, mono: bool = False) -> None:
        self.stream, self.clock, self.mono = stream, clock, mono
        self.channels = 1 if mono else stream.channels

    async def blocks(self) -> AsyncIterator[AudioBlock]:
        chunks = iterate_blocking(self.clock, self.stream.chunks(), AUDIO_AHEAD, name="audio")
        buf = np.zeros((0, self.stream.channels), np.int16)
        sent = 0
        try:
            async for c in chunks:
                buf = np.concatenate([buf, c]) if len(buf) else c
                full = len(buf) // BLOCK * BLOCK
                if full:
                    for b in audio_blocks(self._mix(buf[:full]), self.stream.start, sent):
                        yield b
                    sent += full
                    buf = buf[full:]
            if len(buf):
                for b in audio_blocks(self._mix(buf), self.stream.start, sent):
                    yield b
        finally:
            await chunks.aclose()

    def _mix(self, x: np.ndarray) -> np.ndarray:
        if self.mono and x.shape[1] > 1:
            return np.round(x.astype(np.float32).mean(axis=1, keepdims=True)).astype(np.int16)
        return x

    async def close(self) -> None:
        self.stream.close()


async def open_files(video: str, audio: str, clock: Any, mono: bool = False, name: str = "file") -> Devices:
    """Devices for a video and/or audio file; raises ModuleError (one line, naming the file) when unusable.

    Both files are opened (and their first packets decoded, which catches most bad files) on worker threads, at
    the same time; the rest is decoded while it plays."""
    if not video and not audio:
        raise ModuleError(f"[source.{name}] needs a video or an audio file: --video PATH and/or --audio PATH")

    def open_audio() -> AudioStream | None:
        if audio:
            return AudioStream(audio)
        try:
            return AudioStream(video)  # the video's own track, if it has one
        except NoAudioTrack:
            return None

    jobs = [clock.run_blocking(open_audio)]
    if video:
        jobs.append(clock.run_blocking(VideoReader, video))
    results = await asyncio.gather(*jobs, return_exceptions=True)
    for r in results[::-1]:  # the video's error first: a broken video's audio is broken too, for the same reason
        if isinstance(r, MediaError):
            raise ModuleError(str(r)) from None
        if isinstance(r, BaseException):
            raise r
    stream: AudioStream | None = results[0]  # type: ignore[assignment]
    camera = FileCamera(results[1], clock) if video else None  # type: ignore[arg-type]
    microphone = StreamMicrophone(stream, clock, mono) if stream is not None else None
    label = Path(video or audio).name
    return Devices(camera=camera, microphone=microphone, finite=True, extra={"name": label})


class FileBackend(Backend):
    """``[runtime] source = "file"``: ``run --source file --video clip.mp4 [--audio speech.wav]``."""

    name = "file"
    Config = FileConfig

    async def open(self, config: FileConfig, clock: Any, log: Any) -> Devices:
        devices = await open_files(config.video, config.audio, clock, config.mono, self.name)
        log.info("file_source", video=config.video or None, audio=config.audio or None,
                 fps=getattr(getattr(devices.camera, "reader", None), "fps", None))
        return devices
