"""The paper's scores (REFERENCE.md section 6), written out so that their definition is visible and tested.

* :func:`weighted_f1`: per-class F1 weighted by each class's support (true count), as
  ``sklearn.metrics.f1_score(average="weighted")``; a class never predicted has precision 0/0, taken as 0, so its F1
  is 0 and never NaN.
* :func:`cross_group_f1`: the per-test-set weighted F1s averaged with weights = sequences in each test set.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime.topics import CLASSES


def confusion(y_true: Sequence[int] | np.ndarray, y_pred: Sequence[int] | np.ndarray, n: int = len(CLASSES)) -> np.ndarray:
    """(n, n) counts, rows = true class, columns = predicted class."""
    t, p = np.asarray(y_true, np.int64), np.asarray(y_pred, np.int64)
    if t.shape != p.shape:
        raise ValueError(f"y_true {t.shape} and y_pred {p.shape} differ in length")
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (t, p), 1)
    return m


def _safe_div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.divide(a, b, out=np.zeros_like(a, dtype=np.float64), where=b > 0)


def per_class(cm: np.ndarray) -> dict[str, np.ndarray]:
    """precision, recall, f1 and support per class from a confusion matrix; 0 where undefined."""
    tp = np.diag(cm).astype(np.float64)
    support = cm.sum(1).astype(np.float64)
    predicted = cm.sum(0).astype(np.float64)
    precision, recall = _safe_div(tp, predicted), _safe_div(tp, support)
    f1 = _safe_div(2 * precision * recall, precision + recall)
    return {"precision": precision, "recall": recall, "f1": f1, "support": support}


def weighted_f1(y_true: Sequence[int] | np.ndarray, y_pred: Sequence[int] | np.ndarray, n: int = len(CLASSES)) -> float:
    """Per-class F1 weighted by class support; 0.0 for an empty set."""
    pc = per_class(confusion(y_true, y_pred, n))
    total = pc["support"].sum()
    return float((pc["f1"] * pc["support"]).sum() / total) if total > 0 else 0.0


def cross_group_f1(scores: Sequence[float], sizes: Sequence[int]) -> float:
    """Average of per-test-set weighted F1s, weighted by each test set's number of sequences."""
    s, w = np.asarray(scores, np.float64), np.asarray(sizes, np.float64)
    if s.shape != w.shape or w.sum() <= 0:
        raise ValueError("need one positive size per score")
    return float((s * w).sum() / w.sum())


def accuracy(y_true: Sequence[int] | np.ndarray, y_pred: Sequence[int] | np.ndarray) -> float:
    t, p = np.asarray(y_true), np.asarray(y_pred)
    return float((t == p).mean()) if len(t) else 0.0


def save_confusion_png(cm: np.ndarray, path: str | Path, title: str, labels: Sequence[str] = CLASSES) -> Path:
    """A confusion matrix as a PNG: counts and row percentages (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cm = np.asarray(cm)
    rows = cm.sum(1, keepdims=True)
    frac = _safe_div(cm.astype(np.float64), np.broadcast_to(rows, cm.shape).astype(np.float64))
    fig, ax = plt.subplots(figsize=(1.4 + 1.2 * len(labels), 1.2 + 1.1 * len(labels)), dpi=100)
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            ax.text(j, i, f"{cm[i, j]}\n{100 * frac[i, j]:.0f} %", ha="center", va="center",
                    color="white" if frac[i, j] > 0.5 else "black", fontsize=9)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlabel("estimated")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    return save_figure(fig, path)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write and close a matplotlib figure (the confusion matrix, the training curves)."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
