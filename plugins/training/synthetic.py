"""Generated sequences whose label can be read off the inputs: for tests and benchmarks of the training loop.

Each frame's face crop is a noisy skin-coloured disc with a dark "nose" spot displaced toward the addressee (image
left for LEFT, right for RIGHT, centred for ROBOT), and the pose has its nose shifted the same way between the ears.
A network that learns anything at all separates them; nothing here looks like real people.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot_runtime.topics import CLASSES

from .dataset import BLOCK, CROP, Sequences, write_dataset

_SHIFT = {"ROBOT": 0.0, "LEFT": -1.0, "RIGHT": 1.0}
_YY, _XX = np.mgrid[0:CROP, 0:CROP].astype(np.float32)


def _face(direction: float, rng: np.random.Generator) -> np.ndarray:
    cx, cy = 25 + rng.normal(0, 1.5), 25 + rng.normal(0, 1.5)
    img = np.full((CROP, CROP, 3), rng.uniform(60, 140), np.float32)
    disc = (_XX - cx) ** 2 + (_YY - cy) ** 2 < rng.uniform(15, 19) ** 2
    img[disc] = np.array([210, 160, 130], np.float32) * rng.uniform(0.8, 1.1)
    nx = cx + direction * rng.uniform(8, 11)
    spot = (_XX - nx) ** 2 + (_YY - cy - 2) ** 2 < 30
    img[spot] = 40
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _pose(direction: float, rng: np.random.Generator) -> np.ndarray:
    j = np.zeros((18, 3), np.float32)
    x0, y0 = rng.uniform(-0.1, 0.1), rng.uniform(-0.45, -0.35)
    ear = rng.uniform(0.4, 0.5)
    j[16] = (x0 - ear, y0, 0.9)  # r_ear (image left)
    j[17] = (x0 + ear, y0, 0.9)  # l_ear
    j[0] = (x0 + direction * ear * rng.uniform(0.7, 0.9), y0 + 0.02, 0.95)  # nose
    j[14], j[15] = (x0 - ear / 2, y0 - 0.02, 0.9), (x0 + ear / 2, y0 - 0.02, 0.9)
    j[1] = (x0, y0 + 0.2, 0.9)  # neck
    j[2], j[5] = (x0 - 0.15, y0 + 0.2, 0.9), (x0 + 0.15, y0 + 0.2, 0.9)
    j[:, :2] += rng.normal(0, 0.005, (18, 2)).astype(np.float32)
    return j.reshape(54)


def learnable_sequences(n_per_group: int, groups: int, seed: int = 0) -> Sequences:
    rng = np.random.default_rng(seed)
    seqs = Sequences()
    uid = 0
    for g in range(groups):
        for i in range(n_per_group):
            name = CLASSES[i % len(CLASSES)]
            d = _SHIFT[name]
            seqs.faces.append(np.stack([_face(d, rng) for _ in range(BLOCK)]))
            seqs.poses.append(np.stack([_pose(d, rng) for _ in range(BLOCK)]))
            seqs.labels.append(CLASSES.index(name))
            seqs.groups.append(f"g{g}")
            seqs.utterances.append(uid)
            seqs.times.append(np.arange(BLOCK) * 0.08)
            seqs.real.append(BLOCK)
            uid += 1
    return seqs


def write_learnable(folder: str | Path, n_per_group: int = 60, groups: int = 3, seed: int = 0) -> Path:
    return write_dataset(folder, learnable_sequences(n_per_group, groups, seed),
                         source=f"generated: learnable synthetic discs (seed {seed}), not people")
