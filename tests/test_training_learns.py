"""Training really learns: on generated sequences whose label can be read off the inputs, the XAE and the IAE each
reach >= 95 % accuracy on a held-out group.

Budget (2 shared cores): 60 training sequences, 30 held out. The IAE uses the paper's recipe (REFERENCE.md 3) for
2 epochs. The XAE's paper learning rates (ViT RMSprop 3.8e-5, recurrent Adam 6e-5) are tuned for thousands of
steps; in the ~45 steps this test can afford its attention layers are still on their initial plateau, so the test
trains it with Adam 3e-3 (ViT 3e-4), batch 4, 3 epochs. Augmentations are off here (they are tested on their own).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_runtime_plugins.training.dataset import Dataset
from robot_runtime_plugins.training.synthetic import write_learnable
from robot_runtime_plugins.training.train import OptimConfig, fit, load_config, predict


@pytest.fixture(scope="module")
def split(tmp_path_factory):
    folder = write_learnable(tmp_path_factory.mktemp("learn") / "ds", n_per_group=30, groups=3, seed=0)
    ds = Dataset(folder)
    g = ds.groups
    return ds.subset(np.where(g != 2)[0]), ds.subset(np.where(g == 2)[0])


def held_out_accuracy(model, test) -> float:
    return float((predict(model, test).argmax(1) == test.labels).mean())


def test_iae_learns_with_the_paper_recipe(split):
    train, test = split
    cfg = load_config(None, "iae", {"epochs": 2})
    cfg = replace(cfg, augment=replace(cfg.augment, enabled=False))
    model, hist = fit(train, cfg, progress=False)
    assert hist.loss[-1] < hist.loss[0]
    assert held_out_accuracy(model, test) >= 0.95


def test_xae_learns(split):
    train, test = split
    cfg = load_config(None, "xae", {"epochs": 3, "batch_size": 4})
    optim = {part: OptimConfig("adam", 3e-4 if part == "face" else 3e-3, 1.0) for part in cfg.optim}
    cfg = replace(cfg, optim=optim, augment=replace(cfg.augment, enabled=False))
    model, hist = fit(train, cfg, progress=False)
    assert hist.acc[-1] > hist.acc[0]
    assert held_out_accuracy(model, test) >= 0.95
