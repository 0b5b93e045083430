"""Per-frame latency of the perception pipeline and the speed of the SORT tracker.

Perception: face detection + body pose + face crop + tracking (``Perceiver.process``) on a 640x480 frame holding
one person (the astronaut, resized and padded), median and p95 over ``--frames`` frames after a warm-up. Baseline in
the same process: the two bare mediapipe calls (BlazeFace + Pose) on the same frame, so ``overhead_ratio`` is what
the conversion, crop and tracking add on top of the models.

Tracker: SORT over TUD-Campus's public detections (71 frames), repeated, in frames per second; ``tracker_fps_ratio``
compares it with the pipeline's frame rate (how small a share of a frame tracking is).

    .venv/bin/python tools/bench/bench_perception.py [--frames 100] [--detector mediapipe]

Last line: JSON with perception_ms_p50, perception_ms_p95, tracker_fps (targets: p95 < 40 ms, tracker > 2000 fps),
plus the CPU time per frame (all threads) and the load average, since wall times on a shared machine depend on it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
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


def timed(fn, n: int, warmup: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and CPU milliseconds (all the process's threads) of each of ``n`` calls."""
    for _ in range(warmup):
        fn()
    wall, cpu = np.empty(n), np.empty(n)
    for i in range(n):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall[i], cpu[i] = time.perf_counter() - t0, time.process_time() - c0
    return wall * 1000.0, cpu * 1000.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--detector", default="mediapipe", choices=("mediapipe", "haar"))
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

    # baseline: the bare models, tracking mode as the pipeline uses them for one person
    fd = face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.5)
    ps = pose.Pose(static_image_mode=False, model_complexity=1)
    bare, _ = timed(lambda: (fd.process(image), ps.process(image)), a.frames)
    fd.close()
    ps.close()

    perceiver = build_perceiver(PerceptionConfig(detector=a.detector))
    view = perceiver.process(image)
    people = len(view.people)
    ms, cpu_ms = timed(lambda: perceiver.process(image), a.frames)
    perceiver.close()

    dets = read_mot(DATA / "mot" / "TUD-Campus" / "det.txt")
    n_frames = max(dets)
    for _ in range(3):
        list(track_sequence(dets, Sort()))
    t0 = time.perf_counter()
    for _ in range(a.tracker_repeats):
        list(track_sequence(dets, Sort()))
    tracker_fps = n_frames * a.tracker_repeats / (time.perf_counter() - t0)

    p50, p95 = float(np.median(ms)), float(np.percentile(ms, 95))
    bare50 = float(np.median(bare))
    print(f"cpu cores: {os.cpu_count()}  detector: {a.detector}  people in frame: {people}")
    print(f"bare mediapipe face+pose: p50 {bare50:.1f} ms  p95 {np.percentile(bare, 95):.1f} ms")
    print(f"perception pipeline:      p50 {p50:.1f} ms  p95 {p95:.1f} ms  (target p95 < 40 ms)"
          f"  CPU time p50 {np.median(cpu_ms):.1f} ms")
    print(f"load average over the last minute: {os.getloadavg()[0]:.2f} (wall times grow with it)")
    print(f"SORT on TUD-Campus:       {tracker_fps:.0f} frames/s (target > 2000)")
    print(json.dumps({
        "perception_ms_p50": round(p50, 2), "perception_ms_p95": round(p95, 2), "tracker_fps": round(tracker_fps),
        "perception_cpu_ms_p50": round(float(np.median(cpu_ms)), 2), "load_avg_1m": round(os.getloadavg()[0], 2),
        "bare_models_ms_p50": round(bare50, 2), "overhead_ratio": round(p50 / bare50, 3),
        "tracker_fps_ratio": round(tracker_fps / (1000.0 / p50), 1), "people": people, "detector": a.detector,
        "frames": a.frames, "cpu_cores": os.cpu_count(),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
