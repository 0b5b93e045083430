"""The addressee dataset on disk: 10-frame sequences as memory-mapped ``.npy`` arrays plus a JSON manifest.

A dataset is a folder (see docs/dataset.md)::

    manifest.json   {"format": "robot-runtime/addressee-dataset", "version": 1, "classes": [...], "groups": [...],
                     "n": N, "block": 10, "rate_hz": 12.5, "source": "...", "padding": "..."}
    faces.npy       uint8   (N, 10, 50, 50, 3)  speaker face crops, RGB
    poses.npy       float32 (N, 10, 54)         COCO-18 (x, y, confidence), x and y in [-1, 1]
    labels.npy      int64   (N,)                index into CLASSES (ROBOT, LEFT, RIGHT)
    groups.npy      int32   (N,)                index into manifest "groups" (session / interaction ids)
    utterances.npy  int64   (N,)                utterance id within its group
    times.npy       float64 (N, 10)             frame times, seconds on the group's own timeline
    real.npy        int8    (N,)                frames that are real (the rest repeat the last real one)

Arrays are opened with ``mmap_mode="r"``: a training batch reads only its own rows, so loading never bounds training.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime.errors import UserError
from robot_runtime.topics import CLASSES

FORMAT = "robot-runtime/addressee-dataset"
VERSION = 1
BLOCK = 10
CROP = 50
POSE_DIM = 54
RATE_HZ = 12.5
MIN_LAST = 5  # a short last block needs at least this many real frames to be completed, else it is dropped
PADDING = (f"utterances are cut into consecutive {BLOCK}-frame blocks from their start; a last block with at least "
           f"{MIN_LAST} real frames is completed by repeating its last frame, a shorter one is dropped; a block with "
           "a frame whose face is missing is dropped")

ARRAYS: dict[str, tuple[str, tuple[int, ...]]] = {  # name -> (dtype, shape per sequence)
    "faces": ("uint8", (BLOCK, CROP, CROP, 3)),
    "poses": ("float32", (BLOCK, POSE_DIM)),
    "labels": ("int64", ()),
    "groups": ("int32", ()),
    "utterances": ("int64", ()),
    "times": ("float64", (BLOCK,)),
    "real": ("int8", ()),
}


class DatasetError(UserError):
    """A dataset folder or builder input that cannot be used; the message names the file and the problem."""


def label_index(name: str, where: str = "") -> int:
    """'ROBOT' / 'LEFT' / 'RIGHT' (any case) -> its index in CLASSES."""
    key = str(name).strip().upper()
    if key not in CLASSES:
        raise DatasetError(f"{where}addressee {name!r} is not one of {', '.join(CLASSES)}")
    return CLASSES.index(key)


@dataclass(frozen=True)
class Frames:
    """The sampled frames of one utterance of one speaker; ``faces[i]`` is None where the face was missing."""

    group: str
    utterance: int
    label: int
    times: Sequence[float]
    faces: Sequence[np.ndarray | None]
    poses: Sequence[np.ndarray]


def cut_blocks(n: int, block: int = BLOCK, min_last: int = MIN_LAST) -> list[list[int]]:
    """Frame indices of each block of an ``n``-frame utterance: consecutive blocks of ``block``; a short last block
    of at least ``min_last`` frames is completed by repeating its last index, a shorter one is dropped."""
    out = []
    for s in range(0, n, block):
        idx = list(range(s, min(s + block, n)))
        if len(idx) < block:
            if len(idx) < min_last:
                break
            idx += [idx[-1]] * (block - len(idx))
        out.append(idx)
    return out


@dataclass
class Sequences:
    """Sequences in memory (lists of arrays), ready to be written as a dataset."""

    faces: list[np.ndarray] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    labels: list[int] = field(default_factory=list)
    groups: list[str] = field(default_factory=list)
    utterances: list[int] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)
    real: list[int] = field(default_factory=list)
    dropped: int = 0  # blocks dropped for a missing face

    def add_utterance(self, fr: Frames, block: int = BLOCK, min_last: int = MIN_LAST) -> int:
        """Cut one utterance into blocks (see :func:`cut_blocks`); returns how many were kept."""
        kept = 0
        for idx in cut_blocks(len(fr.times), block, min_last):
            if any(fr.faces[i] is None for i in idx):
                self.dropped += 1
                continue
            self.faces.append(np.stack([np.asarray(fr.faces[i], np.uint8) for i in idx]))
            self.poses.append(np.stack([np.asarray(fr.poses[i], np.float32) for i in idx]))
            self.times.append(np.array([fr.times[i] for i in idx], np.float64))
            self.labels.append(int(fr.label))
            self.groups.append(str(fr.group))
            self.utterances.append(int(fr.utterance))
            self.real.append(len(set(idx)))
            kept += 1
        return kept

    def __len__(self) -> int:
        return len(self.labels)


def write_dataset(folder: str | Path, seqs: Sequences, source: str, extra: dict[str, Any] | None = None,
                  padding: str = PADDING) -> Path:
    """Write ``seqs`` as a dataset folder (replacing the arrays of one already there)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = sorted(set(seqs.groups), key=lambda g: (seqs.groups.index(g)))
    gi = {g: i for i, g in enumerate(names)}
    n = len(seqs)
    data = {
        "faces": np.stack(seqs.faces) if n else np.zeros((0, *ARRAYS["faces"][1]), np.uint8),
        "poses": np.stack(seqs.poses) if n else np.zeros((0, *ARRAYS["poses"][1]), np.float32),
        "labels": np.array(seqs.labels, np.int64),
        "groups": np.array([gi[g] for g in seqs.groups], np.int32),
        "utterances": np.array(seqs.utterances, np.int64),
        "times": np.stack(seqs.times) if n else np.zeros((0, BLOCK), np.float64),
        "real": np.array(seqs.real, np.int8),
    }
    for name, (dtype, shape) in ARRAYS.items():
        a = np.ascontiguousarray(data[name], dtype=dtype)
        assert a.shape == (n, *shape), (name, a.shape)
        np.save(folder / f"{name}.npy", a)
    manifest = {"format": FORMAT, "version": VERSION, "classes": list(CLASSES), "groups": names, "n": n,
                "block": BLOCK, "rate_hz": RATE_HZ, "source": source, "padding": padding,
                "counts": {c: int((data["labels"] == i).sum()) for i, c in enumerate(CLASSES)},
                "dropped_missing_face": int(seqs.dropped), **(extra or {})}
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return folder


class Dataset:
    """A dataset folder opened read-only, arrays memory-mapped. ``subset(idx)`` views without copying."""

    def __init__(self, folder: str | Path, index: np.ndarray | None = None) -> None:
        self.folder = Path(folder)
        mpath = self.folder / "manifest.json"
        if not mpath.is_file():
            raise DatasetError(f"{self.folder}: not a dataset (no manifest.json); build one with `robot-runtime dataset`")
        try:
            self.manifest: dict[str, Any] = json.loads(mpath.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise DatasetError(f"{mpath}: not valid JSON ({e.msg}, line {e.lineno})") from None
        if self.manifest.get("format") != FORMAT:
            raise DatasetError(f"{mpath}: format {self.manifest.get('format')!r}, expected {FORMAT!r}")
        if list(self.manifest.get("classes", [])) != list(CLASSES):
            raise DatasetError(f"{mpath}: classes {self.manifest.get('classes')} differ from {list(CLASSES)}")
        self.arrays: dict[str, np.ndarray] = {}
        n = int(self.manifest.get("n", -1))
        for name, (dtype, shape) in ARRAYS.items():
            p = self.folder / f"{name}.npy"
            if not p.is_file():
                raise DatasetError(f"{self.folder}: missing {name}.npy")
            try:
                a = np.load(p, mmap_mode="r")
            except ValueError as e:
                raise DatasetError(f"{p}: not a .npy array ({e})") from None
            if a.dtype != np.dtype(dtype) or a.shape != (n, *shape):
                raise DatasetError(f"{p}: {a.dtype} {a.shape}, expected {dtype} {(n, *shape)}")
            self.arrays[name] = a
        self.group_names: list[str] = list(self.manifest["groups"])
        self.index = np.arange(n) if index is None else np.asarray(index, np.int64)

    def __len__(self) -> int:
        return len(self.index)

    def subset(self, index: Iterable[int]) -> Dataset:
        sub = object.__new__(Dataset)
        sub.folder, sub.manifest, sub.arrays, sub.group_names = self.folder, self.manifest, self.arrays, self.group_names
        sub.index = self.index[np.asarray(list(index) if not isinstance(index, np.ndarray) else index, np.int64)]
        return sub

    def column(self, name: str) -> np.ndarray:
        return np.asarray(self.arrays[name][self.index])

    @property
    def labels(self) -> np.ndarray:
        return self.column("labels")

    @property
    def groups(self) -> np.ndarray:
        return self.column("groups")

    def batch(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(faces uint8 (b,10,50,50,3), poses float32 (b,10,54), labels int64 (b,)) for positions ``rows``."""
        idx = self.index[rows]
        order = np.argsort(idx)  # ascending reads from the memory map, then back to the asked order
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        s = idx[order]
        return (np.asarray(self.arrays["faces"][s])[inv], np.asarray(self.arrays["poses"][s])[inv],
                np.asarray(self.arrays["labels"][s])[inv])
