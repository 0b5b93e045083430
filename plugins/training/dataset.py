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
import os
import tempfile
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
    """A dataset folder, builder input or output path that cannot be used; the message names the file and the
    problem."""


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


def read_text(path: str | Path) -> str:
    """A UTF-8 text file's contents; a missing file, a folder or bytes that are not UTF-8 are a DatasetError."""
    path = Path(path)
    if path.is_dir():
        raise DatasetError(f"{path}: is a folder, not a file")
    if not path.is_file():
        raise DatasetError(f"{path}: not found")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not UTF-8 text (byte {e.start})") from None


def read_json_object(path: str | Path) -> dict[str, Any]:
    """A JSON file that must hold one object; anything else is a DatasetError naming the file."""
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected a JSON object, got a {type(data).__name__}")
    return data


def load_npy(path: Path, dtype: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """A memory-mapped ``.npy`` of this dtype and shape (None: any length there); else a DatasetError naming it."""
    if not path.is_file():
        raise DatasetError(f"{path}: not found")
    try:
        a = np.load(path, mmap_mode="r")
    except (ValueError, EOFError, OSError) as e:
        raise DatasetError(f"{path}: not a .npy array ({e or 'empty or truncated'})") from None
    if a.dtype != np.dtype(dtype) or len(a.shape) != len(shape) or any(
            want is not None and got != want for got, want in zip(a.shape, shape)):
        want = ", ".join("N" if w is None else str(w) for w in shape)
        raise DatasetError(f"{path}: {a.dtype} {a.shape}, expected {dtype} ({want})")
    return a


def check_finite(a: np.ndarray, path: Path, chunk: int = 65536) -> None:
    """Refuse NaN and infinite values, naming the file and the first bad row (counted from 0)."""
    for s in range(0, len(a), chunk):
        ok = np.isfinite(np.asarray(a[s:s + chunk])).reshape(min(chunk, len(a) - s), -1).all(1)
        if not ok.all():
            raise DatasetError(f"{path}: row {s + int(np.argmin(ok))} holds NaN or infinite values")


def check_new_folder(out: str | Path, inputs: Iterable[str | Path] = ()) -> Path:
    """The output folder of a builder: it must be new (or empty) and lie outside every input folder, so that
    building never overwrites a dataset or the inputs. Checked before any work."""
    out = Path(out)
    if out.exists() and not (out.is_dir() and not any(out.iterdir())):
        raise DatasetError(f"{out}: already exists and is not empty; choose a new folder")
    real = Path(os.path.realpath(out))
    for src in inputs:
        s = Path(os.path.realpath(src))
        if real == s or s in real.parents:
            raise DatasetError(f"{out}: lies inside the input folder {src}; choose a folder outside it")
    return out


def check_output(path: str | Path, option: str, folder: bool = False, image: bool = False) -> Path:
    """Refuse, before any work, an output path that cannot be written: a folder where a file is wanted (or the
    reverse), a file where a parent folder should be, a place not writable, an image format matplotlib lacks."""
    path = Path(path)
    want, other = ("folder", "file") if folder else ("file", "folder")
    if path.exists() and path.is_dir() != folder:
        raise DatasetError(f"{option} {path}: is a {other}; give a {want}")
    if image:
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        formats = ", ".join(f".{f}" for f in sorted(FigureCanvasAgg.get_supported_filetypes()))
        if path.suffix.lower() not in formats.split(", "):
            raise DatasetError(f"{option} {path}: not an image format matplotlib writes; use one of {formats}")
    start = path if folder else path.parent
    base = next(p for p in (start, *start.parents) if p.exists())
    if not base.is_dir():
        raise DatasetError(f"{option} {path}: {base} is a file, not a folder")
    try:
        tempfile.TemporaryFile(dir=base).close()
    except OSError as e:
        raise DatasetError(f"{option} {path}: cannot create a file in {base} ({e.strerror})") from None
    return path


def write_dataset(folder: str | Path, seqs: Sequences, source: str, extra: dict[str, Any] | None = None,
                  padding: str = PADDING) -> Path:
    """Write ``seqs`` as a dataset folder (replacing the arrays of one already there; the commands call
    :func:`check_new_folder` first)."""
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
        self.manifest: dict[str, Any] = read_json_object(mpath)
        m = self.manifest
        if m.get("format") != FORMAT:
            raise DatasetError(f"{mpath}: format {m.get('format')!r}, expected {FORMAT!r}")
        if m.get("version") != VERSION:
            raise DatasetError(f"{mpath}: version {m.get('version')!r}; this robot-runtime reads version {VERSION}")
        if m.get("classes") != list(CLASSES):
            raise DatasetError(f"{mpath}: classes {m.get('classes')} differ from {list(CLASSES)}")
        n = m.get("n")
        if type(n) is not int or n < 0:
            raise DatasetError(f"{mpath}: n must be the number of sequences, an integer >= 0 (got {n!r})")
        groups = m.get("groups")
        if not isinstance(groups, list) or not all(isinstance(g, str) for g in groups):
            raise DatasetError(f"{mpath}: groups must be a list of group names (got {groups!r})")
        self.group_names: list[str] = list(groups)
        self.arrays: dict[str, np.ndarray] = {}
        for name, (dtype, shape) in ARRAYS.items():
            self.arrays[name] = load_npy(self.folder / f"{name}.npy", dtype, (n, *shape))
        for name, top in (("labels", len(CLASSES)), ("groups", len(groups))):
            a = self.arrays[name]
            bad = np.flatnonzero((a < 0) | (a >= top))
            if len(bad):
                raise DatasetError(f"{self.folder / f'{name}.npy'}: row {bad[0]} holds {a[bad[0]]}, "
                                   f"outside 0..{top - 1}")
        for name in ("poses", "times"):
            check_finite(self.arrays[name], self.folder / f"{name}.npy")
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
