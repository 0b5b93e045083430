"""Per-frame latency of the perception pipeline and the speed of the SORT tracker.

Perception: face detection + body pose + face crop + tracking (``Perceiver.process``) on a 640x480 frame holding
one person (the astronaut, resized and padded), median and p95 over ``--frames`` frames after a warm-up. The
pipeline runs the pose model's tracking pass beside the face detector; two baselines run in the same process,
interleaved with it in blocks of 10 frames so that load changes hit all three alike: the same pipeline with the two
models one after the other (``concurrent=False``; ``speedup_vs_sequential``), and the two bare mediapipe calls
(BlazeFace, then Pose) on the same frame (``overhead_ratio``: what conversion, crop and tracking add to them).

Tracker: SORT over TUD-Campus's public detections (71 frames), repeated, in frames per second; ``tracker_fps_ratio``
compares it with the pipeline's frame rate (how small a share of a frame tracking is).

    .venv/bin/python tools/bench/bench_perception.py [--frames 200] [--detector mediapipe] [--pose-threads 2]

``--pose-threads`` is the ``pose_threads`` setting; the bench uses 2 unless told (each Pose run split over two threads:
much faster on two idle cores, much slower when another process keeps a core busy), and also times the pipeline
with 1 thread, the runtime's default on machines with fewer than 4 cores (``one_thread_ms_p50/p95``).

Last line: JSON with perception_ms_p50, perception_ms_p95, tracker_fps (targets: p95 < 40 ms, tracker > 2000 fps),
plus the CPU time per frame (all threads) and the load average, since wall times on a shared machine depend on it:
running the models side by side needs a second idle core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "testdata"


def frame_640x480() -> np.ndarray:
    import cv2

    img = cv2.cvtColor(cv2.imread(str(DATA / "images" / "skimage_astronaut.png")), cv2.COLOR_BGR2RGB)
    canvas = np.zeros((480, 640, 3), np.uint8)
    canvas[:, 80:560] = cv2.resize(img, (480, 480), interpolation=cv2.INTER_AREA)
    return canvas


def timed(fns: dict[str, Callable[[], object]], n: int, warmup: int = 5, block: int = 10
          ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Wall-clock and CPU milliseconds (all the process's threads) of ``n`` calls of each function, taken in turns of
    ``block`` calls so that they share the machine's load."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    out = {k: (np.empty(n), np.empty(n)) for k in fns}
    for start in range(0, n, block):
        for k, fn in fns.items():
            wall, cpu = out[k]
            for i in range(start, min(n, start + block)):
                c0, t0 = time.process_time(), time.perf_counter()
                fn()
                wall[i], cpu[i] = time.perf_counter() - t0, time.process_time() - c0
    return {k: (wall * 1000.0, cpu * 1000.0) for k, (wall, cpu) in out.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--detector", default="mediapipe", choices=("mediapipe", "haar"))
    ap.add_argument("--pose-threads", type=int, default=2, help="[perception] pose_threads")
    ap.add_argument("--tracker-repeats", type=int, default=30)
    a = ap.parse_args()
    if not (DATA / "images" / "skimage_astronaut.png").exists():
        print(f"bench_perception: test data not found at {DATA}", file=sys.stderr)
        return 2

    from mediapipe.python.solutions import face_detection, pose

    from robot_runtime_plugins.vision.mot import read_mot, track_sequence
    from robot_runtime_plugins.vision.perception import PerceptionConfig, build_perceiver
    from robot_runtime_plugins.vision.sort import Sort

    image = frame_640x480()
    fd = face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.5)
    ps = pose.Pose(static_image_mode=False, model_complexity=1)
    config = PerceptionConfig(detector=a.detector, pose_threads=a.pose_threads)
    perceiver = build_perceiver(config)
    sequential = build_perceiver(config, concurrent=False)
    one_thread = build_perceiver(PerceptionConfig(detector=a.detector, pose_threads=1))
    one_thread.process(image)
    view, seq_view = perceiver.process(image), sequential.process(image)
    people = len(view.people)
    same = [f.box for f in view.faces] == [f.box for f in seq_view.faces] and len(view.poses) == len(
        seq_view.poses) and all(np.array_equal(p.joints, q.joints) for p, q in zip(view.poses, seq_view.poses))
    if not same:
        print("bench_perception: the concurrent and the sequential pipeline disagree on the frame", file=sys.stderr)
        return 1
    t = timed({
        "pipeline": lambda: perceiver.process(image),
        "sequential": lambda: sequential.process(image),
        "one_thread": lambda: one_thread.process(image),
        "bare": lambda: (fd.process(image), ps.process(image)),
    }, a.frames)
    for closing in (perceiver, sequential, one_thread, fd, ps):
        closing.close()
    ms, cpu_ms = t["pipeline"]
    seq_ms, seq_cpu = t["sequential"]
    one_ms, _ = t["one_thread"]
    bare, _ = t["bare"]

    dets = read_mot(DATA / "mot" / "TUD-Campus" / "det.txt")
    n_frames = max(dets)
    for _ in range(3):
        list(track_sequence(dets, Sort()))
    t0 = time.perf_counter()
    for _ in range(a.tracker_repeats):
        list(track_sequence(dets, Sort()))
    tracker_fps = n_frames * a.tracker_repeats / (time.perf_counter() - t0)

    p50, p95 = float(np.median(ms)), float(np.percentile(ms, 95))
    seq50, seq95 = float(np.median(seq_ms)), float(np.percentile(seq_ms, 95))
    bare50 = float(np.median(bare))
    load = os.getloadavg()[0]
    print(f"cpu cores: {os.cpu_count()}  detector: {a.detector}  people in frame: {people}  frames: {a.frames}")
    print(f"bare mediapipe face, then pose:   p50 {bare50:.1f} ms  p95 {np.percentile(bare, 95):.1f} ms")
    print(f"pipeline, models in turn:         p50 {seq50:.1f} ms  p95 {seq95:.1f} ms"
          f"  CPU time p50 {np.median(seq_cpu):.1f} ms")
    print(f"pipeline, pose beside the faces:  p50 {p50:.1f} ms  p95 {p95:.1f} ms  (target p95 < 40 ms)"
          f"  CPU time p50 {np.median(cpu_ms):.1f} ms")
    print(f"the same with 1 pose thread:      p50 {np.median(one_ms):.1f} ms  p95 {np.percentile(one_ms, 95):.1f} ms"
          "  (the default on fewer than 4 cores)")
    print(f"load average over the last minute: {load:.2f} on {os.cpu_count()} cores (wall times grow with it)")
    print(f"SORT on TUD-Campus:       {tracker_fps:.0f} frames/s (target > 2000)")
    print(json.dumps({
        "perception_ms_p50": round(p50, 2), "perception_ms_p95": round(p95, 2), "tracker_fps": round(tracker_fps),
        "perception_cpu_ms_p50": round(float(np.median(cpu_ms)), 2), "load_avg_1m": round(load, 2),
        "sequential_ms_p50": round(seq50, 2), "sequential_ms_p95": round(seq95, 2),
        "speedup_vs_sequential": round(seq50 / p50, 3),
        "bare_models_ms_p50": round(bare50, 2), "overhead_ratio": round(seq50 / bare50, 3),
        "tracker_fps_ratio": round(tracker_fps / (1000.0 / p50), 1), "people": people, "detector": a.detector,
        "frames": a.frames, "cpu_cores": os.cpu_count(), "pose_threads": a.pose_threads,
        "one_thread_ms_p50": round(float(np.median(one_ms)), 2),
        "one_thread_ms_p95": round(float(np.percentile(one_ms, 95)), 2),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
