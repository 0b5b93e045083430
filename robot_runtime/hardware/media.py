"""Reading media files: audio at 16 kHz int16 and video as timestamped RGB frames, on one timeline.

Audio goes through soundfile for WAV/FLAC/OGG (exact, fast) and through PyAV (FFmpeg) for everything else,
including the audio track of a video. Resampling is libsoxr's (``soxr``, very high quality), so a 44.1 kHz file
keeps its duration and has no aliasing. Video goes through PyAV, which on these machines decodes faster than
``cv2.VideoCapture`` and gives real presentation times, so audio and video of one file share a timeline.

Every failure is a :class:`MediaError` whose message is one line naming the file.
"""

from __future__ import annotations

import ctypes
import functools
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError

RATE = 16000


class MediaError(UserError):
    """A media file that cannot be used: missing, not media, empty, corrupt. The message is one line."""

    user_error = True


class NoAudioTrack(MediaError):
    """A readable file without audio: an error where audio is asked for, fine for a video played silent."""


def _check_file(path: Path) -> None:
    """What can be told before decoding: the file is there, is a file, has bytes, and a WAV holds all it promises."""
    if not path.exists():
        raise MediaError(f"{path}: no such file")
    if path.is_dir():
        raise MediaError(f"{path}: is a directory, not a media file")
    if path.stat().st_size == 0:
        raise MediaError(f"{path}: empty file (0 bytes)")
    if path.suffix.lower() == ".wav":
        _check_wav_length(path)


def _check_wav_length(path: Path) -> None:
    """A WAV cut short (a copy or download that stopped) plays without a word from FFmpeg or libsndfile, and the
    cut would pass for the end of the conversation: compare the data size its header gives with the bytes there."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:] != b"WAVE":
            return  # not RIFF: the decoders say what it is
        while len(chunk := f.read(8)) == 8:
            n = int.from_bytes(chunk[4:], "little")
            if chunk[:4] == b"data":
                have = size - f.tell()
                if 0 < n < 0xFFFFFFFF and have < n:  # 0 and 0xFFFFFFFF: written while streaming, size unknown
                    raise MediaError(f"{path}: truncated audio: {have:,} of the {n:,} data bytes its header gives")
                return
            f.seek(n + (n & 1), 1)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


# libsoxr's very high quality (28-bit), measured 44.1 -> 16 kHz: flat within 0.01 dB to 91 % of the output's Nyquist
# frequency (-3 dB at 95 %), stopband below -155 dB with the float32 samples used here (int16 output: -96 dB).
QUALITY = "VHQ"


def resample(x: np.ndarray, rate_in: int, rate_out: int = RATE) -> np.ndarray:
    """Resampling of float audio ``(n, channels)`` along time, with libsoxr (``soxr``): band-limited, so a 44.1 kHz
    file keeps its duration and has no aliasing, and about twice as fast as a polyphase filter in scipy. The same
    samples as :class:`AudioStream`'s chunk-by-chunk resampling of the same signal."""
    if rate_in == rate_out or len(x) == 0:
        return x
    import soxr

    return soxr.resample(np.ascontiguousarray(x, np.float32), rate_in, rate_out, quality=QUALITY)


def to_int16(x: np.ndarray) -> np.ndarray:
    """Float audio in [-1, 1] to int16, clipping instead of wrapping."""
    return np.clip(np.round(x * 32767.0), -32768, 32767).astype(np.int16)


def _read_soundfile(path: Path) -> tuple[np.ndarray, int] | None:
    """(float32 (n, ch), rate), or None if libsndfile does not know the format (then FFmpeg gets a try)."""
    import soundfile as sf

    try:
        with sf.SoundFile(str(path)) as f:
            rate = f.samplerate
            data = f.read(dtype="float32", always_2d=True)
    except sf.LibsndfileError:
        return None
    except TypeError:  # libsndfile's RAW format: it needs the rate and sample format, which the file cannot give
        raise MediaError(f"{path}: headerless raw audio (no sample rate or format in the file); convert it to WAV "
                         "first") from None
    except (RuntimeError, ValueError) as e:  # header readable, data not
        raise MediaError(f"{path}: corrupt or truncated audio ({_one_line(e)})") from None
    return data, rate


def _frame_to_float(frame: object, channels: int) -> np.ndarray:
    """A decoded audio frame as float32 ``(n, channels)`` in [-1, 1], whatever its sample format."""
    if frame.format.name in ("fltp", "flt"):  # type: ignore[attr-defined]  # what AAC, MP3, Opus, Vorbis decode to
        return _float_planes(frame, channels)
    x = frame.to_ndarray()  # type: ignore[attr-defined]  # planar: (channels, n); packed: (1, n * channels)
    x = x.T if frame.format.is_planar else x.reshape(-1, channels)  # type: ignore[attr-defined]
    if x.dtype.kind == "f":
        return x.astype(np.float32, copy=False)
    if x.dtype == np.uint8:
        return (x.astype(np.float32) - 128.0) / 128.0
    return x.astype(np.float32) / float(np.iinfo(x.dtype).max)


def _float_planes(frame: Any, channels: int) -> np.ndarray:
    """A float frame's samples read straight from its planes: a third of the cost of ``to_ndarray`` + transpose."""
    n = frame.samples
    if not frame.format.is_planar:
        return np.frombuffer(frame.planes[0], np.float32, n * channels).reshape(n, channels)
    out = np.empty((n, channels), np.float32)
    for c, plane in enumerate(frame.planes[:channels]):
        out[:, c] = np.frombuffer(plane, np.float32, n)
    return out


@dataclass(frozen=True, eq=False)
class Audio:
    """Decoded audio: int16 samples ``(n, channels)`` at ``rate``, the first one at ``start`` on the file's timeline."""

    samples: np.ndarray
    rate: int
    start: float = 0.0
    source_rate: int = 0

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


def read_audio(path: str | os.PathLike[str], rate: int = RATE) -> Audio:
    """Decode any audio file or the audio track of a video; see :func:`load_audio`."""
    p = Path(path)
    _check_file(p)
    got = _read_soundfile(p)
    if got is None:  # everything else through FFmpeg: the file source's streaming decoder, read to the end
        stream = AudioStream(p, rate)
        parts = list(stream.chunks(chunk_s=10.0))
        samples = np.concatenate(parts) if parts else np.zeros((0, stream.channels), np.int16)
        if len(samples) == 0:
            raise MediaError(f"{p}: audio has 0 samples")
        return Audio(samples, rate, stream.start, stream.source_rate)
    data, src_rate = got
    if len(data) == 0:
        raise MediaError(f"{p}: audio has 0 samples")
    _check_finite(p, data)
    return Audio(to_int16(resample(data, src_rate, rate)), rate, 0.0, src_rate)


def _check_finite(path: Path, x: np.ndarray) -> None:
    if not np.isfinite(x).all():
        raise MediaError(f"{path}: corrupt audio (non-finite samples)")


def load_audio(path: str | os.PathLike[str], rate: int = RATE) -> np.ndarray:
    """The whole audio of ``path`` as int16 ``(n, channels)`` at ``rate`` Hz (channels kept as in the file)."""
    return read_audio(path, rate).samples


# -- video ------------------------------------------------------------------------------------------------------------
@functools.cache
def keep_freed_frame_memory() -> None:
    """Let glibc keep freed frame buffers for the next frames instead of handing them back to the kernel.

    A decoded RGB frame is a block of 0.7 MB (VGA; 6 MB at 1080p), a dozen of them alive at once (read ahead, on
    the bus). glibc's defaults return such blocks to the kernel as they are freed, so each new frame faults its pages
    back in, zeroed: a fifth of the decoding thread's time on the test clip. Blocks up to 16 MB now come from the
    heap, and up to 128 MB of freed heap stays mapped for reuse. Process-wide, once; other C libraries do nothing.
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has it as a no-op; others may lack it)
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    mallopt(m_mmap_threshold, 16 << 20)
    mallopt(m_trim_threshold, 128 << 20)


def _only(stream: Any) -> None:
    """Let the demuxer skip every other stream's packets instead of handing them over to be dropped."""
    import av.stream

    discard = getattr(av.stream, "Discard", None)  # not in every PyAV version
    for other in stream.container.streams if discard is not None else ():
        if other is not stream:
            other.discard = discard.all


class VideoReader:
    """Frames of a video file as ``(time, rgb)``: time in seconds on the file's timeline (the container start is 0),
    the same timeline :func:`read_audio` uses for the file's own audio track.

    Opening decodes the first frame, so a file that is not a video fails here and not halfway through a run.
    Iterate once; each iteration re-opens the file, so iterating again starts over.
    """

    def __init__(self, path: str | os.PathLike[str], threads: bool = True, strict: bool = True) -> None:
        import av

        self.path = Path(path)
        _check_file(self.path)
        keep_freed_frame_memory()
        self._threads = threads
        self._strict = strict  # a file with fewer frames than its index promises is an error
        container, decoder, first = self._open()
        # Kept open: the first iteration goes on from this frame instead of opening and decoding it again.
        self._pending: tuple[Any, Iterator[Any], Any] | None = (container, decoder, first)
        s = container.streams.video[0]
        rate = s.average_rate or s.guessed_rate
        self.fps = float(rate) if rate else 25.0
        self.width, self.height = int(s.codec_context.width), int(s.codec_context.height)
        self.origin = container.start_time / 1e6 if container.start_time is not None else 0.0
        self.duration = container.duration / 1e6 if container.duration else 0.0
        self._indexed = int(s.frames)  # 0 when the container does not say (fragmented MP4, some MKV)
        self.frame_count = self._indexed or int(round(self.duration * self.fps))

    def _open(self) -> tuple[Any, Iterator[Any], Any]:
        import av

        try:
            container = av.open(str(self.path))
        except av.error.FFmpegError as e:
            raise MediaError(f"{self.path}: not a readable video ({_one_line(e)})") from None
        try:
            if not container.streams.video:
                raise MediaError(f"{self.path}: has no video track")
            stream = container.streams.video[0]
            _only(stream)
            if self._threads:
                stream.thread_type = "FRAME"  # whole-frame threading: the fastest for a file read start to end
            decoder = container.decode(stream)
            try:
                first = next(decoder, None)
            except av.error.FFmpegError as e:
                raise MediaError(f"{self.path}: corrupt video ({_one_line(e)})") from None
            if first is None:
                raise MediaError(f"{self.path}: video has 0 frames")
        except BaseException:
            container.close()
            raise
        return container, decoder, first

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)"""
        return self.width, self.height

    def close(self) -> None:
        """Close the file kept open since opening (iterating closes its own)."""
        if self._pending is not None:
            self._pending[0].close()
            self._pending = None

    def __iter__(self) -> Iterator[tuple[float, np.ndarray]]:
        import av

        pending, self._pending = self._pending, None
        container, decoder, first = pending if pending is not None else self._open()
        try:
            n = 0
            frame = first
            try:
                while frame is not None:
                    t = float(frame.time) - self.origin if frame.time is not None else n / self.fps
                    yield max(0.0, t), frame.to_ndarray(format="rgb24", threads=1)
                    n += 1
                    frame = next(decoder, None)
            except av.error.FFmpegError as e:
                raise MediaError(
                    f"{self.path}: corrupt or truncated video after {n} of {self.frame_count} frames ({_one_line(e)})"
                ) from None
            # Threaded decoding can end quietly on a cut file: the index says how many frames there should be.
            if self._strict and self._indexed and n < self._indexed - 1:
                raise MediaError(f"{self.path}: truncated video: {n} of {self._indexed} frames decodable")
        finally:
            container.close()


def open_video(path: str | os.PathLike[str]) -> VideoReader:
    """Open a video for reading; ``for t, rgb in open_video(p)``. Raises :class:`MediaError`."""
    return VideoReader(path)


class AudioStream:
    """Audio decoded while it is read, for sources that play a file start to end (any length, little memory).

    FFmpeg decodes; resampling to ``rate`` Hz gives the same samples as :func:`read_audio`, chunk by chunk. Channels
    are kept. Opening decodes the first packet, so a file without audio fails here, not mid-run.
    """

    def __init__(self, path: str | os.PathLike[str], rate: int = RATE) -> None:
        import av

        self.path, self.rate = Path(path), rate
        _check_file(self.path)
        try:
            self._container = av.open(str(self.path))
        except av.error.FFmpegError as e:
            raise MediaError(f"{self.path}: not a readable audio or video file ({_one_line(e)})") from None
        try:
            if not self._container.streams.audio:
                raise NoAudioTrack(f"{self.path}: has no audio track")
            stream = self._container.streams.audio[0]
            _only(stream)
            self.channels = stream.codec_context.channels or 1
            self.source_rate = int(stream.codec_context.sample_rate or stream.rate)
            self._decoder = self._container.decode(stream)
            try:
                self._first = next(self._decoder, None)
            except av.error.FFmpegError as e:
                raise MediaError(f"{self.path}: corrupt audio ({_one_line(e)})") from None
            if self._first is None or self._first.samples == 0:
                raise MediaError(f"{self.path}: audio has 0 samples")
            origin = self._container.start_time / 1e6 if self._container.start_time is not None else 0.0
            self.start = max(0.0, float(self._first.time) - origin) if self._first.time is not None else 0.0
        except BaseException:
            self._container.close()
            raise

    def chunks(self, chunk_s: float = 0.5) -> Iterator[np.ndarray]:
        """int16 ``(n, channels)`` arrays of about ``chunk_s`` seconds (the resampler's delay makes them vary), in
        order; iterate once. Decoded frames (AAC: 1024 samples) gather in an FFmpeg FIFO and are converted and
        resampled ``chunk_s`` at a time: per-frame conversion costs more than the decoding."""
        import av

        rs = None
        if self.source_rate != self.rate:
            import soxr  # streaming: the same samples as one `resample` call on the whole signal

            rs = soxr.ResampleStream(self.source_rate, self.rate, self.channels, dtype="float32", quality=QUALITY)
        fifo = av.AudioFifo()
        step = max(1, int(self.source_rate * chunk_s))

        def drain(last: bool = False) -> np.ndarray:
            """What the FIFO holds, converted, checked and resampled (``last``: with the filter's tail)."""
            x = _frame_to_float(fifo.read(), self.channels) if fifo.samples else np.zeros((0, self.channels), "f4")
            _check_finite(self.path, x)
            return to_int16(x if rs is None else rs.resample_chunk(x, last=last))

        frame = self._first
        try:
            while frame is not None:
                frame.pts = None  # the FIFO would check pts continuity; times here count samples from `start`
                fifo.write(frame)
                if fifo.samples >= step:
                    yield drain()
                frame = next(self._decoder, None)
            rest = drain(last=True)
            if len(rest):
                yield rest
        except av.error.FFmpegError as e:
            raise MediaError(f"{self.path}: corrupt or truncated audio ({_one_line(e)})") from None
        finally:
            self._container.close()

    def close(self) -> None:
        self._container.close()
