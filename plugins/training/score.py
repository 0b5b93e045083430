"""Scoring a recorded live session against its ground truth, as the paper's real-time study (REFERENCE.md 6).

From the session's ``messages.jsonl``: (A) every estimate (the ones every 10 frames and the final ones), (B) the
final estimate of each utterance, (C) the final decision after the spatial-memory correction (``decision``'s
``addressee``), and binary ROBOT vs NOT-ROBOT for each. Recorded utterances are matched to the true ones by time
overlap; an utterance the runtime never detected has no estimate and is counted as ``missed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime.hardware.recording import session_origin
from robot_runtime.topics import CLASSES, DECISION, ESTIMATE

from .dataset import DatasetError
from .metrics import confusion, per_class, save_confusion_png, weighted_f1
from .truth import (
    TrueUtterance, match_recorded, message_fields, operator_truth, read_truth_csv, recorded_utterances, session_events,
)

ROBOT = CLASSES.index("ROBOT")


@dataclass
class Part:
    name: str
    y_true: list[int] = field(default_factory=list)
    y_pred: list[int] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        t, p = np.array(self.y_true, np.int64), np.array(self.y_pred, np.int64)
        bt, bp = (t != ROBOT).astype(np.int64), (p != ROBOT).astype(np.int64)
        cm = confusion(t, p)
        return {"n": int(len(t)), "weighted_f1": round(weighted_f1(t, p), 5),
                "accuracy": round(float((t == p).mean()) if len(t) else 0.0, 5),
                "recall": {c: round(float(r), 5) for c, r in zip(CLASSES, per_class(cm)["recall"])},
                "binary_weighted_f1": round(weighted_f1(bt, bp, 2), 5), "confusion": cm.tolist(),
                "binary_confusion": confusion(bt, bp, 2).tolist()}


def score_session(folder: str | Path, truth: str | Path | None = None) -> dict[str, Any]:
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such session folder")
    origin = session_origin(folder)
    events = session_events(folder)
    utts = read_truth_csv(truth) if truth is not None else None
    with message_fields(folder / "messages.jsonl"):
        return _score(folder, origin, events, utts)


def _score(folder: Path, origin: float, events: list[dict[str, Any]],
           utts: list[TrueUtterance] | None) -> dict[str, Any]:
    if utts is None:
        utts = operator_truth(events, origin, f"{folder}/messages.jsonl: ")
    if not utts:
        raise DatasetError(f"{folder}: no ground truth: pass --truth CSV or label utterances from the dashboard")
    label_of = {uid: t.label for uid, t in match_recorded(utts, recorded_utterances(events, origin)).items()}
    parts = {k: Part(k) for k in ("all_estimates", "final_estimate", "corrected")}
    finals: dict[int, int] = {}
    decisions: dict[int, int] = {}
    for e in events:
        p = e["payload"]
        uid = p.get("utterance_id")
        if uid is None or int(uid) not in label_of:
            continue
        uid = int(uid)
        if e["topic"] == ESTIMATE.name:
            pred = int(np.argmax(p["probs"]))
            parts["all_estimates"].y_true.append(label_of[uid])
            parts["all_estimates"].y_pred.append(pred)
            if p.get("final"):
                finals[uid] = pred
        elif e["topic"] == DECISION.name and p.get("addressee") in CLASSES:
            decisions[uid] = CLASSES.index(p["addressee"])
    for uid, pred in sorted(finals.items()):
        parts["final_estimate"].y_true.append(label_of[uid])
        parts["final_estimate"].y_pred.append(pred)
    for uid, pred in sorted(decisions.items()):
        parts["corrected"].y_true.append(label_of[uid])
        parts["corrected"].y_pred.append(pred)
    truth_hit = {t.utterance for uid, t in match_recorded(utts, recorded_utterances(events, origin)).items()
                 if uid in finals}
    return {"session": str(folder), "true_utterances": len(utts), "missed": len(utts) - len(truth_hit),
            "corrected_changed": sum(1 for u in decisions if u in finals and decisions[u] != finals[u]),
            **{k: v.summary() for k, v in parts.items()}}


def write_pngs(result: dict[str, Any], out: str | Path) -> list[Path]:
    out = Path(out)
    paths = []
    titles = {"all_estimates": "(A) every estimate", "final_estimate": "(B) final estimate per utterance",
              "corrected": "(C) final, after spatial-memory correction"}
    for key, title in titles.items():
        r = result[key]
        if r["n"]:
            paths.append(save_confusion_png(np.array(r["confusion"]), out / f"confusion_{key}.png",
                                            f"{title}: weighted F1 {100 * r['weighted_f1']:.1f} % (n={r['n']})"))
    for key in ("final_estimate", "corrected"):
        r = result[key]
        if r["n"]:
            paths.append(save_confusion_png(np.array(r["binary_confusion"]), out / f"binary_{key}.png",
                                            f"ROBOT vs NOT-ROBOT, {key}: {100 * r['binary_weighted_f1']:.1f} %",
                                            labels=("ROBOT", "NOT-ROBOT")))
    return paths


def format_table(result: dict[str, Any]) -> str:
    lines = [f"session {result['session']}: {result['true_utterances']} true utterances, {result['missed']} without "
             f"a final estimate; {result['corrected_changed']} changed by the correction",
             f"{'':<16} {'n':>5} {'weighted F1':>12} {'accuracy':>9} {'ROBOT vs NOT':>13}"]
    for key in ("all_estimates", "final_estimate", "corrected"):
        r = result[key]
        lines.append(f"{key:<16} {r['n']:>5} {100 * r['weighted_f1']:>11.2f}% {100 * r['accuracy']:>8.2f}% "
                     f"{100 * r['binary_weighted_f1']:>12.2f}%")
    return "\n".join(lines)
