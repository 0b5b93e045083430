"""Training throughput on CPU: sequences per second of the XAE and the IAE (a full training step: read, augment,
forward, backward, the per-part optimisers) and of the data loading alone (memory-mapped read of random batches
and the uint8 -> float conversion), all on the same generated dataset in this process.

    .venv/bin/python tools/bench/bench_train.py [--batches 4] [--threads 0]

Last line: JSON with xae_seq_per_s, iae_seq_per_s, loader_seq_per_s and loader_over_fastest_model (must be >= 10:
loading is never the bottleneck).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from robot_runtime_plugins.training.dataset import Dataset  # noqa: E402
from robot_runtime_plugins.training.synthetic import write_learnable  # noqa: E402
from robot_runtime_plugins.training.train import Normalise, batches, fit, load_config  # noqa: E402


def loader_rate(ds: Dataset, batch: int, seconds: float = 2.0) -> float:
    norm = Normalise(torch.device("cpu"))
    rng = np.random.default_rng(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for rows in batches(len(ds), batch, rng):
            faces, poses, labels = ds.batch(rows)
            norm.to_unit(faces), torch.from_numpy(poses), torch.from_numpy(labels)
            n += len(rows)
    return n / (time.perf_counter() - t0)


def model_rate(ds: Dataset, network: str, n_batches: int, batch: int) -> float:
    sub = ds.subset(np.arange(min(len(ds), n_batches * batch)))
    cfg = load_config(None, network, {"epochs": 1, "batch_size": batch})
    fit(sub.subset(np.arange(batch)), cfg, progress=False)  # warm-up: first-call allocations
    _, hist = fit(sub, cfg, progress=False)
    return hist.sequences / hist.seconds


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batches", type=int, default=4, help="training batches of 16 per network")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        ds = Dataset(write_learnable(Path(tmp) / "ds", n_per_group=max(64, a.batches * 16), groups=2))
        loader = loader_rate(ds, 16)
        print(f"data loading alone: {loader:.0f} sequences/s ({len(ds)} sequences, batch 16)")
        rates = {}
        for net in ("xae", "iae"):
            rates[net] = model_rate(ds, net, a.batches, 16)
            print(f"{net}: {rates[net]:.1f} sequences/s (training step with augmentation, batch 16)")
    fastest = max(rates.values())
    print(f"loader / fastest model: {loader / fastest:.0f}x; torch threads {torch.get_num_threads()}")
    print(json.dumps({"xae_seq_per_s": round(rates["xae"], 2), "iae_seq_per_s": round(rates["iae"], 2),
                      "loader_seq_per_s": round(loader, 1), "loader_over_fastest_model": round(loader / fastest, 1),
                      "torch_threads": torch.get_num_threads()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
