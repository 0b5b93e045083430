"""Frames per second the file source decodes and publishes, against a bare ``cv2.VideoCapture`` read loop.

The source run is the whole path a frame takes: the ``hardware`` module on the fake clock (``run --fast``) decoding
the hamilton clip with PyAV, converting to RGB, merging its 16 kHz audio on one timeline, publishing ``camera.frame``
and ``audio.chunk`` (with one subscriber on each) until ``source.ended``. The baseline reads the same file with
``cv2.VideoCapture.read()`` (BGR, no audio, no bus) in the same process. Runs alternate; each figure is the median.
``VideoReader`` alone (the decoder the source uses, RGB) is measured too, and both of the source's decoders at once
(the video in the calling thread, the audio on its own, nothing published), to tell decoding from the rest; both
decoders read by the event loop as the source reads them (``iterate_blocking`` on a fake clock), still nothing
published: the source's speed if the bus, the clock's timers and the timeline cost nothing; and the CPU time of each
run (all threads: FFmpeg decodes on threads of its own), to tell a slow path from a busy machine.
Last line: JSON with ``fps``, ``baseline_fps``, ``ratio`` (target >= 0.8), ``reader_fps``, ``reader_ratio``,
``decoders_fps``, ``decoders_ratio``, ``loop_fps``, ``loop_ratio``, ``cpu_ms``, ``baseline_cpu_ms``.

    .venv/bin/python tools/bench/bench_file_source.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import structlog

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "testdata"
CLIP = DATA / "video" / "face_recognition_short_hamilton_clip.mp4"


def baseline() -> tuple[int, float]:
    import cv2

    t0 = time.perf_counter()
    cap = cv2.VideoCapture(str(CLIP))
    n = 0
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n, time.perf_counter() - t0


def reader() -> tuple[int, float]:
    """The decoder the file source uses, alone: PyAV to RGB, no audio, no bus."""
    from robot_runtime.hardware.media import open_video

    t0 = time.perf_counter()
    n = sum(1 for _ in open_video(CLIP))
    return n, time.perf_counter() - t0


def decoders() -> tuple[int, float]:
    """Video and audio decoded at once as the source does (the audio on a thread of its own), no event loop, nothing
    published: what decoding alone costs."""
    from robot_runtime.hardware.media import AudioStream, open_video

    t0 = time.perf_counter()
    audio = threading.Thread(target=lambda: sum(len(c) for c in AudioStream(CLIP).chunks()))
    audio.start()
    n = sum(1 for _ in open_video(CLIP))
    audio.join()
    return n, time.perf_counter() - t0


async def loop_read() -> tuple[int, float]:
    """Both decoders read by the event loop as the file source reads them, with its read-ahead, nothing published:
    how fast the source would be if the clock's timers, the bus and the timeline cost nothing."""
    from robot_runtime.clock import FakeClock, iterate_blocking
    from robot_runtime.hardware.file_source import AHEAD, AUDIO_AHEAD
    from robot_runtime.hardware.media import AudioStream, open_video

    async def count(items: Any) -> int:
        n = 0
        async for _ in items:
            n += 1
        return n

    clock = FakeClock()
    t0 = time.perf_counter()
    video, audio = open_video(CLIP), AudioStream(CLIP)
    n, _ = await asyncio.gather(count(iterate_blocking(clock, iter(video), AHEAD, name="video")),
                                count(iterate_blocking(clock, audio.chunks(), AUDIO_AHEAD, name="audio")))
    return n, time.perf_counter() - t0


async def source_run() -> tuple[int, int, float]:
    from robot_runtime import config as cfg
    from robot_runtime.app import build_runtime
    from robot_runtime.topics import AUDIO, FRAME

    config = cfg.load(data={"runtime": {"source": "file", "clock": "fake", "plugins": []},
                            "source": {"file": {"video": str(CLIP)}}, "hardware": {"tts": "off"}})
    rt = build_runtime(config)
    counts = {"frames": 0, "audio": 0}

    def on_frame(_: object) -> None:
        counts["frames"] += 1

    def on_audio(_: object) -> None:
        counts["audio"] += 1

    subs = [asyncio.ensure_future(s.run()) for s in (rt.bus.subscribe(FRAME, on_frame, owner="bench"),
                                                     rt.bus.subscribe(AUDIO, on_audio, owner="bench"))]
    t0 = time.perf_counter()
    driver = rt.clock.auto()
    await rt.run(handle_signals=False)
    dt = time.perf_counter() - t0
    driver.cancel()
    for s in subs:
        s.cancel()
    return rt.bus.published[FRAME.name], rt.bus.published[AUDIO.name], dt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    if not CLIP.exists():
        print(f"bench_file_source: test clip not found at {CLIP}", file=sys.stderr)
        return 2
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(40))  # errors only: no log I/O timed
    baseline()  # warm both paths (codec libraries, page cache)
    asyncio.run(source_run())
    base, ours, dec, both, loop, base_cpu, our_cpu = [], [], [], [], [], [], []
    frames = chunks = 0
    for _ in range(a.repeat):
        c = time.process_time()
        n, dt = baseline()
        base_cpu.append(time.process_time() - c)
        base.append(n / dt)
        n, dt = reader()
        dec.append(n / dt)
        n, dt = decoders()
        both.append(n / dt)
        n, dt = asyncio.run(loop_read())
        loop.append(n / dt)
        c = time.process_time()
        frames, chunks, dt = asyncio.run(source_run())
        our_cpu.append(time.process_time() - c)
        ours.append(frames / dt)
    fps, baseline_fps = statistics.median(ours), statistics.median(base)
    reader_fps, decoders_fps, loop_fps = statistics.median(dec), statistics.median(both), statistics.median(loop)
    print(f"cv2.VideoCapture read loop: {baseline_fps:8.1f} frames/s (BGR, video only)")
    print(f"VideoReader alone:          {reader_fps:8.1f} frames/s (RGB, video only)")
    print(f"video + audio decoders:     {decoders_fps:8.1f} frames/s (the audio on a thread, nothing published)")
    print(f"  read by the event loop:   {loop_fps:8.1f} frames/s (as the source reads them, nothing published)")
    print(f"file source on fake clock:  {fps:8.1f} frames/s ({frames} frames + {chunks} audio chunks published)")
    cpu, base_cpu_ms = statistics.median(our_cpu) * 1000, statistics.median(base_cpu) * 1000
    print(f"CPU time, all threads:      {cpu:8.1f} ms for the source run, {base_cpu_ms:.1f} ms for the cv2 loop")
    print(json.dumps({"fps": round(fps, 1), "baseline_fps": round(baseline_fps, 1),
                      "ratio": round(fps / baseline_fps, 3), "reader_fps": round(reader_fps, 1),
                      "reader_ratio": round(reader_fps / baseline_fps, 3), "decoders_fps": round(decoders_fps, 1),
                      "decoders_ratio": round(decoders_fps / baseline_fps, 3), "loop_fps": round(loop_fps, 1),
                      "loop_ratio": round(loop_fps / baseline_fps, 3), "frames": frames,
                      "audio_chunks": chunks, "cpu_ms": round(cpu, 1), "baseline_cpu_ms": round(base_cpu_ms, 1),
                      "repeat": a.repeat}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
