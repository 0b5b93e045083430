"""Leave-one-group-out evaluation, repeated over seeds, scored as the paper does (REFERENCE.md section 6).

For each seed and each group: train a fresh network on all other groups, predict the held-out group, take its
weighted F1. A seed's score is the average of its groups' F1s weighted by their sequence counts; the report gives the
mean and (population) standard deviation over seeds, per-class recall, and the confusion matrix summed over all
folds and seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from robot_runtime.topics import CLASSES

from .dataset import Dataset
from .metrics import confusion, cross_group_f1, per_class, weighted_f1
from .train import TrainConfig, TrainError, fit, predict


@dataclass
class Fold:
    seed: int
    group: str
    n: int
    f1: float
    accuracy: float


@dataclass
class Evaluation:
    network: str
    folds: list[Fold] = field(default_factory=list)
    per_seed: dict[int, float] = field(default_factory=dict)
    confusion: np.ndarray = field(default_factory=lambda: np.zeros((3, 3), np.int64))

    @property
    def mean(self) -> float:
        return float(np.mean(list(self.per_seed.values())))

    @property
    def std(self) -> float:
        return float(np.std(list(self.per_seed.values())))

    def recall(self) -> dict[str, float]:
        r = per_class(self.confusion)["recall"]
        return {c: float(r[i]) for i, c in enumerate(CLASSES)}

    def to_dict(self) -> dict[str, Any]:
        return {
            "network": self.network, "weighted_f1_mean": round(self.mean, 5), "weighted_f1_std": round(self.std, 5),
            "per_seed": {str(k): round(v, 5) for k, v in self.per_seed.items()},
            "recall": {k: round(v, 5) for k, v in self.recall().items()},
            "confusion": self.confusion.tolist(),
            "folds": [{"seed": f.seed, "group": f.group, "n": f.n, "weighted_f1": round(f.f1, 5),
                       "accuracy": round(f.accuracy, 5)} for f in self.folds],
        }


def leave_one_group_out(ds: Dataset, cfg: TrainConfig, seeds: list[int], progress: bool = True,
                        groups: list[str] | None = None) -> Evaluation:
    """``groups``: test only these held-out groups (default: every group)."""
    present = sorted(set(ds.groups.tolist()))
    if len(present) < 2:
        raise TrainError(f"{ds.folder}: leave-one-group-out needs at least 2 groups, the dataset has {len(present)}")
    names = {i: ds.group_names[i] for i in present}
    if groups:
        unknown = [g for g in groups if g not in names.values()]
        if unknown:
            raise TrainError(f"{ds.folder}: no group {unknown[0]!r}; groups are {', '.join(names.values())}")
    ev = Evaluation(cfg.network)
    g_all = ds.groups
    for seed in seeds:
        scores, sizes = [], []
        for gi in present:
            if groups and names[gi] not in groups:
                continue
            test = ds.subset(np.where(g_all == gi)[0])
            train = ds.subset(np.where(g_all != gi)[0])
            model, _ = fit(train, replace(cfg, seed=seed), progress=progress)
            pred = predict(model, test, cfg.device).argmax(1)
            y = test.labels
            f1 = weighted_f1(y, pred)
            ev.folds.append(Fold(seed, names[gi], len(test), f1, float((pred == y).mean())))
            ev.confusion += confusion(y, pred)
            scores.append(f1)
            sizes.append(len(test))
        ev.per_seed[seed] = cross_group_f1(scores, sizes)
    return ev
