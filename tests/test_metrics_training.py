"""The paper's scores: weighted F1 as sklearn defines it, the cross-group average by sequence counts, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_runtime_plugins.training import evaluate as ev_mod
from robot_runtime_plugins.training.dataset import Dataset
from robot_runtime_plugins.training.metrics import confusion, cross_group_f1, per_class, weighted_f1
from robot_runtime_plugins.training.dataset import write_dataset
from robot_runtime_plugins.training.synthetic import learnable_sequences
from robot_runtime_plugins.training.train import default_config

sklearn_metrics = pytest.importorskip("sklearn.metrics")


@pytest.mark.parametrize("seed", range(8))
def test_weighted_f1_equals_sklearn_on_random_labels(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 200))
    y = rng.integers(0, 3, n)
    p = rng.integers(0, 3, n) if seed % 2 else np.where(rng.random(n) < 0.6, y, rng.integers(0, 3, n))
    if seed == 3:
        p[p == 2] = 0  # a class never predicted
    ours = weighted_f1(y, p)
    theirs = sklearn_metrics.f1_score(y, p, average="weighted", zero_division=0)
    assert ours == pytest.approx(theirs, abs=1e-12)


def test_a_class_never_predicted_scores_zero_not_nan():
    y = [0, 0, 1, 2, 2, 2]
    p = [0, 0, 0, 0, 0, 0]  # LEFT and RIGHT never predicted
    pc = per_class(confusion(y, p))
    assert pc["f1"].tolist()[1:] == [0.0, 0.0]
    assert not np.isnan(pc["precision"]).any()
    f1 = weighted_f1(y, p)
    assert math.isfinite(f1)
    assert f1 == pytest.approx((2 / 6) * (2 * (2 / 6) * 1.0 / (2 / 6 + 1.0)))  # only ROBOT scores: P 1/3, R 1
    assert weighted_f1([], []) == 0.0


def test_cross_group_average_weights_by_sequence_counts():
    assert cross_group_f1([1.0, 0.5], [10, 30]) == pytest.approx(0.625)
    assert cross_group_f1([1.0, 0.5], [30, 10]) == pytest.approx(0.875)
    with pytest.raises(ValueError):
        cross_group_f1([1.0], [0])


def test_leave_one_group_out_weights_groups_by_their_sizes(tmp_path, monkeypatch):
    """Training replaced by a stub that is right on group g0 and always says ROBOT on the others: the seed's score
    must be the size-weighted mean of the per-group F1s, not their plain mean."""
    seqs = learnable_sequences(3, 3, seed=0)  # g0, g1, g2 with 3 sequences each
    more = learnable_sequences(9, 1, seed=1)  # 9 more for g0
    for name in ("faces", "poses", "labels", "groups", "utterances", "times", "real"):
        getattr(seqs, name).extend(getattr(more, name))
    ds = Dataset(write_dataset(tmp_path / "ds", seqs, source="test"))
    sizes = sorted(int((ds.groups == i).sum()) for i in range(3))
    assert sizes == [3, 3, 12]

    class Stub:
        pass

    def fake_fit(train, cfg, progress=True, **kw):
        return Stub(), None

    def fake_predict(model, test, device="cpu"):
        y = test.labels
        g = int(test.groups[0])
        pred = y if g == 0 else np.zeros_like(y)
        return np.eye(3)[pred]

    monkeypatch.setattr(ev_mod, "fit", fake_fit)
    monkeypatch.setattr(ev_mod, "predict", fake_predict)
    result = ev_mod.leave_one_group_out(ds, default_config("iae"), seeds=[0, 1], progress=False)
    per_group = {f.group: (f.f1, f.n) for f in result.folds if f.seed == 0}
    expect = sum(f * n for f, n in per_group.values()) / sum(n for _, n in per_group.values())
    plain = np.mean([f for f, _ in per_group.values()])
    assert result.per_seed[0] == pytest.approx(expect)
    assert abs(expect - plain) > 0.05  # the weighting matters here
    assert per_group["g0"][0] == 1.0
    assert result.std == 0.0 and result.mean == pytest.approx(expect)
    assert result.confusion.sum() == 2 * len(ds)
