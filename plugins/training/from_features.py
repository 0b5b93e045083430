"""Builder (b): a dataset from a folder of Vernissage-style per-frame features (layout in docs/dataset.md).

    ROOT/<interaction>/frames.csv   frame,time,utterance,addressee[,face]   one row per frame, 12.5 Hz
    ROOT/<interaction>/faces.npy    uint8 (F, 50, 50, 3)   the speaker's face crop of each frame
    ROOT/<interaction>/poses.npy    float32 (F, 54)        the speaker's OpenPose COCO-18 pose, x, y in [-1, 1]

Each interaction is a group. Frames with an empty ``utterance`` are outside utterances. An utterance whose
addressee is not ROBOT / LEFT / RIGHT (Vernissage's GROUP, NO-LABEL) is skipped, as in the paper. ``face`` is 1 (or
empty, the default) where the frame has its face crop and 0 where the crop is missing. Utterances are cut into
blocks like recorded sessions.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from robot_runtime.topics import CLASSES

from .dataset import CROP, POSE_DIM, DatasetError, Frames, Sequences


def build_from_features(root: str | Path, seqs: Sequences | None = None) -> tuple[Sequences, dict[str, int]]:
    """Returns the sequences and counts of what was skipped (``other_label`` utterances)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such features folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and (p / "frames.csv").is_file())
    if not folders:
        raise DatasetError(f"{root}: no interaction folders with frames.csv (see docs/dataset.md for the layout)")
    seqs = seqs if seqs is not None else Sequences()
    skipped = {"other_label": 0}
    for folder in folders:
        faces = _load(folder / "faces.npy", "uint8", (CROP, CROP, 3))
        poses = _load(folder / "poses.npy", "float32", (POSE_DIM,))
        rows = _rows(folder / "frames.csv")
        if not (len(rows) == len(faces) == len(poses)):
            raise DatasetError(f"{folder}: frames.csv has {len(rows)} rows, faces.npy {len(faces)}, poses.npy {len(poses)}")
        utts: dict[str, list[int]] = {}
        labels: dict[str, str] = {}
        for i, r in enumerate(rows):
            u = r["utterance"]
            if not u:
                continue
            utts.setdefault(u, []).append(i)
            lab = r["addressee"].strip().upper()
            if labels.setdefault(u, lab) != lab:
                raise DatasetError(f"{folder}/frames.csv: utterance {u} has two addressees, {labels[u]} and {lab}")
        for n, (u, idx) in enumerate(utts.items()):
            if labels[u] not in CLASSES:
                skipped["other_label"] += 1
                continue
            uid = int(u) if u.lstrip("-").isdigit() else n
            seqs.add_utterance(Frames(
                folder.name, uid, CLASSES.index(labels[u]), [float(rows[i]["time"]) for i in idx],
                [faces[i] if rows[i]["face"] else None for i in idx], [poses[i] for i in idx]))
    return seqs, skipped


def _load(path: Path, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"{path} not found")
    try:
        a = np.load(path, mmap_mode="r")
    except ValueError as e:
        raise DatasetError(f"{path}: not a .npy array ({e})") from None
    if a.dtype != np.dtype(dtype) or a.shape[1:] != shape:
        raise DatasetError(f"{path}: {a.dtype} {a.shape}, expected {dtype} (F, {', '.join(map(str, shape))})")
    return a


def _rows(path: Path) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    with open(path, encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        need = {"frame", "time", "utterance", "addressee"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise DatasetError(f"{path}: needs the header frame,time,utterance,addressee[,face]")
        for n, r in enumerate(reader, start=2):
            try:
                float(r["time"])
            except (TypeError, ValueError):
                raise DatasetError(f"{path} line {n}: time {r['time']!r} is not a number") from None
            face = (r.get("face") or "1").strip()
            out.append({"time": r["time"], "utterance": (r["utterance"] or "").strip(),
                        "addressee": r["addressee"] or "", "face": face not in ("0", "false", "False")})
    return out
