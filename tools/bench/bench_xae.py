"""Online XAE cost on one CPU thread: one new frame with the history cached, an estimate (readout + explanations),
against recomputing the whole utterance through the network at 10, 50 and 150 frames.

    python tools/bench/bench_xae.py [--frames 150] [--reps 7] [--network xae]

``ratio_150`` = recompute_ms_150 / (frame_ms_p50 + final_ms_p50): what an estimate at frame 150 costs online
(its new frame plus the readout) against running the 150 frames through ``model.forward``, both measured here.
``module_path_frame_ms_p50`` is the same estimator without its ViT kernel (``model.embed`` through timm's blocks,
the previous implementation), fed the same frames alternately with the fast one so both see the same machine load;
``speedup`` is their ratio. ``vit_kernel_ms_p50`` (ViT networks) is the compiled face kernel (``FrameViT``) alone on
the same crops: the rest of ``frame_ms_p50`` is the pose MLP, the fusion, K/V and the GRU step. The ``*_cpu_*`` figures
are this thread's CPU time (``time.thread_time``): on a shared, loaded machine the wall-clock figures include time
the thread waited for a core. The weights are random (timings do not depend on them). The last line is a JSON
object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from robot_runtime_plugins.addressee.explain import sentence, verbal_cue
from robot_runtime_plugins.addressee.models import FrameViT, build_named, count_parameters
from robot_runtime_plugins.addressee.online import OnlineEstimator, estimate_full


def ms(fn, reps: int) -> list[float]:  # noqa: ANN001
    out = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1e3)
    return out


def matmul_gflops() -> float:
    """This core's float32 speed on a 512x512 matmul: a yardstick for comparing the figures across machines."""
    a, b = torch.randn(512, 512), torch.randn(512, 512)
    for _ in range(3):
        a @ b
    return 2 * 512**3 / (min(ms(lambda: a @ b, 20)) / 1e3) / 1e9


def kernel_ms(kernel: FrameViT, crops: np.ndarray) -> list[float]:
    out = []
    for c in crops:
        t = time.perf_counter()
        kernel(c)
        out.append((time.perf_counter() - t) * 1e3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--network", default="xae")
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = build_named(a.network).eval()
    rng = np.random.default_rng(0)
    crops = rng.integers(0, 256, (a.frames, 50, 50, 3), dtype=np.uint8)
    poses = rng.uniform(-1, 1, (a.frames, 54)).astype(np.float32)

    load_before = os.getloadavg()[0]
    warm = OnlineEstimator(model)  # first calls allocate; keep them out of the figures
    for i in range(10):
        warm.add_frame(crops[i], poses[i])
    warm.estimate()
    estimate_full(model, crops[:10], poses[:10])

    online, reference = OnlineEstimator(model), OnlineEstimator(model)
    reference._kernel = None  # the module path: what add_frame ran before the ViT kernel
    wall: dict[str, list[float]] = {"online": [], "reference": []}
    cpu: dict[str, list[float]] = {"online": [], "reference": []}
    for i in range(a.frames):
        for name, est in (("online", online), ("reference", reference)):
            t, c = time.perf_counter(), time.thread_time()
            est.add_frame(crops[i], poses[i])
            cpu[name].append((time.thread_time() - c) * 1e3)
            wall[name].append((time.perf_counter() - t) * 1e3)
    frame_ms = wall["online"]
    gap = float(np.abs(online.estimate().probs - reference.estimate().probs).max())

    def final() -> None:
        r = online.estimate()
        cue = verbal_cue(r.frame_weights) if r.frame_weights is not None else None
        sentence(r.probs, cue)

    final_ms = ms(final, 5 * a.reps)
    recompute = {}
    for n in (10, 50, a.frames):
        recompute[n] = float(np.median(ms(lambda n=n: estimate_full(model, crops[:n], poses[:n]), a.reps)))

    kernel50 = None if online._kernel is None else float(np.median(kernel_ms(online._kernel, crops)))

    f50, fin50 = float(np.median(frame_ms)), float(np.median(final_ms))
    ref50 = float(np.median(wall["reference"]))
    c50, cref50 = float(np.median(cpu["online"])), float(np.median(cpu["reference"]))
    gflops = matmul_gflops()
    print(f"{a.network}: {count_parameters(model):,} parameters, torch {torch.__version__}, 1 thread "
          f"({gflops:.0f} GFLOP/s on a 512x512 float32 matmul)")
    f95 = float(np.percentile(frame_ms, 95))
    print(f"online frame (embed + fusion + K/V + one GRU step): p50 {f50:.2f} ms, "
          f"p90 {np.percentile(frame_ms, 90):.2f} ms, p95 {f95:.2f} ms")
    print(f"  CPU time p50 {c50:.2f} ms; module path (previous implementation), same frames alternately: "
          f"p50 {ref50:.2f} ms wall, {cref50:.2f} ms CPU: x{ref50 / f50:.2f} wall, x{cref50 / c50:.2f} CPU; "
          f"probabilities equal to {gap:.1e}")
    if kernel50 is not None:
        print(f"  of which the compiled ViT kernel alone: p50 {kernel50:.2f} ms")
    print(f"estimate at {a.frames} frames (readout, saliency, cue, sentence): p50 {fin50:.3f} ms")
    for n, v in recompute.items():
        print(f"recompute {n:>3} frames through forward: {v:.1f} ms")
    ratio = recompute[a.frames] / (f50 + fin50)
    print(f"estimate at frame {a.frames}: online {f50 + fin50:.2f} ms vs recompute {recompute[a.frames]:.1f} ms: x{ratio:.1f}")
    print(json.dumps({
        "network": a.network, "frames": a.frames, "frame_ms_p50": round(f50, 3), "frame_ms_p95": round(f95, 3),
        "final_ms_p50": round(fin50, 3),
        "recompute_ms_10": round(recompute[10], 2), "recompute_ms_50": round(recompute[50], 2),
        f"recompute_ms_{a.frames}": round(recompute[a.frames], 2), f"ratio_{a.frames}": round(ratio, 1),
        "cpu_matmul_gflops": round(gflops, 1), "frame_cpu_ms_p50": round(c50, 3),
        "module_path_frame_ms_p50": round(ref50, 3), "module_path_frame_cpu_ms_p50": round(cref50, 3),
        "vit_kernel_ms_p50": None if kernel50 is None else round(kernel50, 3),
        "speedup": round(ref50 / f50, 2), "speedup_cpu": round(cref50 / c50, 2), "paths_prob_gap": gap,
        "loadavg_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
