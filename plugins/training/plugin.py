"""The ``training`` plugin: ``robot-runtime dataset``, ``train``, ``evaluate`` and ``score``.

Bad input is a :class:`~robot_runtime.errors.UserError` (one line, exit code 2). Heavy imports (torch) happen
inside the commands, so ``robot-runtime --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from robot_runtime.hookspec import hookimpl

NETWORKS = ("xae", "iae", "m1", "m2", "m3", "m1m2", "m1m3", "m2m3")


def _natural(text: str) -> int:
    """argparse type: an integer >= 0 (a seed)."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def _positive(text: str) -> int:
    """argparse type: an integer >= 1 (epochs, batch size)."""
    v = _natural(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def _device(text: str) -> str:
    """argparse type: cpu, cuda or cuda:N."""
    if text != "cpu" and not text.startswith("cuda"):
        raise argparse.ArgumentTypeError(f"expected cpu or cuda, got {text!r}")
    return text


def _seeds(text: str) -> list[int]:
    """argparse type: comma-separated seeds, at least one."""
    try:
        seeds = [_natural(s) for s in text.split(",") if s.strip()]
    except argparse.ArgumentTypeError:
        seeds = []
    if not seeds:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers >= 0, got {text!r}")
    return seeds


# -- dataset -----------------------------------------------------------------------------------------------------------
def _dataset_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="dataset_cmd", required=True)
    s = sub.add_parser("from-session", help="build from recorded sessions (run --record DIR) and their ground truth")
    s.add_argument("out", help="dataset folder to write")
    s.add_argument("sessions", nargs="+", help="recording folders")
    s.add_argument("--truth", action="append", default=[], metavar="CSV",
                   help="utterance_start,utterance_end,addressee[,speaker] CSV, one per session in order "
                        "(default: SESSION/truth.csv if present, else the operator labels in messages.jsonl)")
    from robot_runtime_plugins.vision.bodypose import POSE_ESTIMATORS
    from robot_runtime_plugins.vision.faces import DETECTORS

    s.add_argument("--detector", default="mediapipe", choices=DETECTORS,
                   help="face detector of the perception pipeline")
    s.add_argument("--pose", default="mediapipe", choices=POSE_ESTIMATORS,
                   help="pose estimator of the perception pipeline")
    f = sub.add_parser("from-features", help="build from a folder of Vernissage-style per-frame features")
    f.add_argument("out", help="dataset folder to write")
    f.add_argument("root", help="features folder: ROOT/<interaction>/{frames.csv,faces.npy,poses.npy}")
    i = sub.add_parser("info", help="summarise a dataset folder")
    i.add_argument("dir")


def _dataset_run(a: argparse.Namespace) -> int:
    from .dataset import Dataset, DatasetError, Sequences, check_new_folder, write_dataset

    if a.dataset_cmd == "info":
        ds = Dataset(a.dir)
        m = ds.manifest
        print(f"{a.dir}: {len(ds)} sequences, groups {', '.join(ds.group_names)}; counts {m.get('counts')}")
        print(f"source: {m.get('source')}")
        return 0
    if a.dataset_cmd == "from-features":
        from .from_features import build_from_features

        check_new_folder(a.out, [a.root])
        seqs, skipped = build_from_features(a.root)
        write_dataset(a.out, seqs, source=f"Vernissage-style features from {a.root}",
                      extra={"skipped_other_label_utterances": skipped["other_label"]})
        print(f"{a.out}: {len(seqs)} sequences ({seqs.dropped} blocks dropped for missing faces, "
              f"{skipped['other_label']} utterances with other labels skipped)")
        return 0
    from .from_session import build_from_session

    if a.truth and len(a.truth) != len(a.sessions):
        raise DatasetError(f"--truth given {len(a.truth)} times for {len(a.sessions)} sessions: give one per session or none")
    check_new_folder(a.out, a.sessions)
    seqs = Sequences()
    for n, session in enumerate(a.sessions):
        truth = a.truth[n] if a.truth else (Path(session) / "truth.csv" if (Path(session) / "truth.csv").is_file() else None)
        before = len(seqs)
        build_from_session(session, truth, perception={"detector": a.detector, "pose": a.pose}, seqs=seqs)
        print(f"{session}: {len(seqs) - before} sequences (truth: {truth or 'operator labels'})", file=sys.stderr)
    write_dataset(a.out, seqs, source="recorded sessions: " + ", ".join(Path(s).name for s in a.sessions))
    print(f"{a.out}: {len(seqs)} sequences ({seqs.dropped} blocks dropped for missing faces)")
    return 0


# -- train / evaluate ----------------------------------------------------------------------------------------------
def _common_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (robot-runtime dataset ...)")
    p.add_argument("--network", choices=NETWORKS, help="which of the eight networks (default xae, or the config's)")
    p.add_argument("--config", help="TOML training config: [train], [optim.face|pose|fusion|temporal], [augment]")
    p.add_argument("--epochs", type=_positive)
    p.add_argument("--batch-size", type=_positive)
    p.add_argument("--device", type=_device, help="cpu (default) or cuda")
    p.add_argument("--no-augment", action="store_true", help="switch the augmentations off")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _config(a: argparse.Namespace, seed: int | None = None) -> Any:
    from dataclasses import replace

    from .train import load_config

    cfg = load_config(a.config, overrides={"network": a.network, "epochs": a.epochs, "batch_size": a.batch_size,
                                           "device": a.device, "seed": seed})
    if a.no_augment:
        cfg = replace(cfg, augment=replace(cfg.augment, enabled=False))
    return cfg


def _train_args(p: argparse.ArgumentParser) -> None:
    _common_train_args(p)
    p.add_argument("--seed", type=_natural)
    p.add_argument("--out", default="addressee.pt", help="checkpoint to write (default addressee.pt)")
    p.add_argument("--curves", help="training curves PNG (default: beside the checkpoint, NAME.curves.png)")
    p.add_argument("--val-group", help="hold this group out and report its accuracy every epoch")


def _train_run(a: argparse.Namespace) -> int:
    import numpy as np

    from .dataset import Dataset, check_output
    from .train import TrainError, fit, save_curves, save_trained, training_record

    cfg = _config(a, a.seed)
    out = check_output(a.out, "--out")
    curves = check_output(a.curves or out.with_suffix(".curves.png"), "--curves", image=True)
    ds = Dataset(a.dataset)
    val = None
    if a.val_group:
        if a.val_group not in ds.group_names:
            raise TrainError(f"--val-group {a.val_group!r}: groups are {', '.join(ds.group_names)}")
        gi = ds.group_names.index(a.val_group)
        g = ds.groups
        ds, val = ds.subset(np.where(g != gi)[0]), ds.subset(np.where(g == gi)[0])
    model, hist = fit(ds, cfg, val=val, progress=not a.quiet)
    save_trained(model, out, training_record(ds, cfg, hist))
    save_curves(hist, curves, f"{cfg.network} on {Path(a.dataset).name} ({len(ds)} sequences)")
    line = f"wrote {out} ({cfg.network}, {cfg.epochs} epochs, train acc {hist.acc[-1]:.3f}"
    line += f", val acc {hist.val_acc[-1]:.3f})" if hist.val_acc else ")"
    print(line + f" and {curves}")
    return 0


def _evaluate_args(p: argparse.ArgumentParser) -> None:
    _common_train_args(p)
    p.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4],
                   help="comma-separated seeds (default 0,1,2,3,4: the paper's five)")
    p.add_argument("--groups", help="comma-separated held-out groups to test (default: all)")
    p.add_argument("--out", default="evaluation", help="folder for evaluation.json and confusion.png")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")


def _evaluate_run(a: argparse.Namespace) -> int:
    from .dataset import Dataset, check_output
    from .evaluate import leave_one_group_out
    from .metrics import save_confusion_png

    cfg = _config(a)
    out = check_output(a.out, "--out", folder=True)
    ds = Dataset(a.dataset)
    groups = [g.strip() for g in a.groups.split(",")] if a.groups else None
    ev = leave_one_group_out(ds, cfg, a.seeds, progress=not a.quiet, groups=groups)
    result = ev.to_dict()
    if a.json:  # the results first: a failure to write the files below loses nothing
        print(json.dumps(result), flush=True)
    else:
        print(f"{cfg.network}: weighted F1 {100 * ev.mean:.2f} % (std {100 * ev.std:.2f}) over seeds {a.seeds}, "
              f"leave-one-group-out on {len(set(f.group for f in ev.folds))} groups")
        print("recall: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in ev.recall().items()), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluation.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    title = f"{cfg.network}: weighted F1 {100 * ev.mean:.2f} % (std {100 * ev.std:.2f}), {len(a.seeds)} seeds"
    save_confusion_png(ev.confusion, out / "confusion.png", title)
    if not a.json:
        print(f"wrote {out / 'evaluation.json'} and {out / 'confusion.png'}")
    return 0


# -- score ---------------------------------------------------------------------------------------------------------
def _score_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="a recording folder (run --record DIR) of a live session")
    p.add_argument("--truth", help="ground truth CSV (default: SESSION/truth.csv if present, else operator labels)")
    p.add_argument("--out", help="folder for the confusion-matrix PNGs (default SESSION/score)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")


def _score_run(a: argparse.Namespace) -> int:
    from .dataset import check_output
    from .score import format_table, score_session, write_pngs

    out = check_output(a.out or Path(a.session) / "score", "--out", folder=True)
    truth = a.truth or (Path(a.session) / "truth.csv" if (Path(a.session) / "truth.csv").is_file() else None)
    result = score_session(a.session, truth)
    print(json.dumps(result) if a.json else format_table(result), flush=True)  # first: a failed write loses nothing
    for p in write_pngs(result, out):
        if not a.json:
            print(f"wrote {p}")
    return 0


@hookimpl
def robot_runtime_commands() -> list[Any]:
    from robot_runtime.cli import Command

    return [
        Command("dataset", "build addressee datasets from recordings or Vernissage-style features", _dataset_args, _dataset_run),
        Command("train", "train one of the eight addressee networks on a dataset", _train_args, _train_run),
        Command("evaluate", "leave-one-group-out evaluation over seeds: weighted F1, recall, confusion matrix",
                _evaluate_args, _evaluate_run),
        Command("score", "score a recorded live session against its ground truth", _score_args, _score_run),
    ]
