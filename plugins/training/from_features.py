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
import io
import math
from pathlib import Path

from robot_runtime.topics import CLASSES

from .dataset import CROP, POSE_DIM, DatasetError, Frames, Sequences, check_finite, load_npy, read_text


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
        faces = load_npy(folder / "faces.npy", "uint8", (None, CROP, CROP, 3))
        poses = load_npy(folder / "poses.npy", "float32", (None, POSE_DIM))
        check_finite(poses, folder / "poses.npy")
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
                folder.name, uid, CLASSES.index(labels[u]), [rows[i]["time"] for i in idx],
                [faces[i] if rows[i]["face"] else None for i in idx], [poses[i] for i in idx]))
    return seqs, skipped


def _rows(path: Path) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    reader = csv.reader(io.StringIO(read_text(path), newline=""))
    header = [h.strip() for h in next(reader, [])]
    if not {"frame", "time", "utterance", "addressee"} <= set(header):
        raise DatasetError(f"{path}: needs the header frame,time,utterance,addressee[,face]")
    for row in reader:
        if not row:
            continue
        where = f"{path} line {reader.line_num}"
        if len(row) != len(header):
            raise DatasetError(f"{where}: {len(row)} columns, the header has {len(header)}")
        r = dict(zip(header, row))
        try:
            t = float(r["time"])
        except ValueError:
            raise DatasetError(f"{where}: time {r['time']!r} is not a number") from None
        if not math.isfinite(t):
            raise DatasetError(f"{where}: time {r['time']!r} is not a finite number")
        face = (r.get("face") or "1").strip()
        out.append({"time": t, "utterance": r["utterance"].strip(), "addressee": r["addressee"],
                    "face": face not in ("0", "false", "False")})
    return out
