"""Checkpoint format: the weights plus everything needed to rebuild the network and to check it is the one wanted.

A checkpoint is a plain dict (so ``torch.load(..., weights_only=True)`` reads it, and nothing in it can run code)::

    format        "robot-runtime/addressee"
    version       1
    name          "xae", "iae", ... (see models.VARIANTS)
    variant       {"face": "vit", "fusion": "attention", "temporal": "attention"}
    dims          models.Dims as a dict
    classes       ["ROBOT", "LEFT", "RIGHT"]: the order of the outputs
    face_stats    {"mean": [r, g, b], "std": [r, g, b]}: normalisation of the 0..1 RGB crops
    input         {"crop": 50, "pose": 54, "rate_hz": 12.5, "block": 10}
    training      free-form description of the data and recipe (strings and numbers)
    state_dict    the weights

Anything that does not match is refused with a message that says what differs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from robot_runtime.topics import CLASSES

from .models import CROP, POSE_DIM, VARIANTS, AddresseeNet, Dims, build_model

FORMAT = "robot-runtime/addressee"
VERSION = 1
TRUE_STATS = {"mean": (0.5709, 0.4786, 0.4259), "std": (0.2066, 0.2014, 0.1851)}  # REFERENCE.md 2


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and what is wrong."""


@dataclass(frozen=True)
class CheckpointInfo:
    name: str
    variant: tuple[str, str, str]
    dims: Dims
    face_mean: tuple[float, float, float] = TRUE_STATS["mean"]
    face_std: tuple[float, float, float] = TRUE_STATS["std"]
    training: dict[str, Any] = field(default_factory=dict)
    path: str = ""


def save_checkpoint(
    model: AddresseeNet,
    path: str | Path,
    *,
    training: dict[str, Any] | None = None,
    face_mean: tuple[float, float, float] = TRUE_STATS["mean"],
    face_std: tuple[float, float, float] = TRUE_STATS["std"],
    rate_hz: float = 12.5,
    block: int = 10,
) -> Path:
    face, fusion, temporal = model.variant
    ckpt = {
        "format": FORMAT,
        "version": VERSION,
        "name": model.name,
        "variant": {"face": face, "fusion": fusion, "temporal": temporal},
        "dims": model.dims.to_dict(),
        "classes": list(CLASSES),
        "face_stats": {"mean": [float(x) for x in face_mean], "std": [float(x) for x in face_std]},
        "input": {"crop": CROP, "pose": POSE_DIM, "rate_hz": float(rate_hz), "block": int(block)},
        "training": dict(training or {"data": "untrained: random initialisation"}),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)
    return path


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The raw dict, read safely; CheckpointError if the file is missing or not a checkpoint of this format."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises many kinds; all mean "not a readable checkpoint"
        raise CheckpointError(f"checkpoint {path} cannot be read: {type(e).__name__}: {str(e).splitlines()[0]}") from e
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointError(f"checkpoint {path} is not an addressee checkpoint (format {got!r}, expected {FORMAT!r})")
    if ckpt.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path} has version {ckpt.get('version')!r}; this runtime reads {VERSION}")
    for key in ("variant", "dims", "classes", "face_stats", "state_dict"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {path} is missing {key!r}")
    return ckpt


def load_checkpoint(path: str | Path, expect: str | tuple[str, str, str] | None = None) -> tuple[AddresseeNet, CheckpointInfo]:
    """Rebuild the network from ``path`` in eval mode. ``expect`` (a name such as "xae" or a (face, fusion,
    temporal) tuple) is what the config asks for; a checkpoint of another variant is refused."""
    ckpt = read_checkpoint(path)
    v = ckpt["variant"]
    variant = (v.get("face"), v.get("fusion"), v.get("temporal"))
    if expect is not None:
        want = VARIANTS.get(expect) if isinstance(expect, str) else tuple(expect)
        if want is None:
            raise CheckpointError(f"unknown network {expect!r}; one of {', '.join(VARIANTS)}")
        diffs = [f"{k}={got}" for k, got, w in zip(("face", "fusion", "temporal"), variant, want) if got != w]
        if diffs:
            asks = [f"{k}={w}" for k, got, w in zip(("face", "fusion", "temporal"), variant, want) if got != w]
            raise CheckpointError(f"checkpoint {path}: variant {', '.join(diffs)} but config asks {', '.join(asks)}")
    if list(ckpt["classes"]) != list(CLASSES):
        raise CheckpointError(f"checkpoint {path}: class order {list(ckpt['classes'])} but the runtime uses {list(CLASSES)}")
    try:
        dims = Dims.from_dict(ckpt["dims"])
        model = build_model(*variant, dims=dims)  # type: ignore[arg-type]
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: cannot build the network: {e}") from e
    check_state_dict(model, ckpt["state_dict"], str(path))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    stats = ckpt["face_stats"]
    info = CheckpointInfo(
        name=str(ckpt.get("name", "")), variant=variant, dims=dims,  # type: ignore[arg-type]
        face_mean=tuple(float(x) for x in stats["mean"]), face_std=tuple(float(x) for x in stats["std"]),  # type: ignore[arg-type]
        training=dict(ckpt.get("training", {})), path=str(path),
    )
    return model, info


def check_state_dict(model: torch.nn.Module, state: dict[str, torch.Tensor], where: str) -> None:
    """Refuse weights whose keys or shapes differ from ``model``'s, naming the first few differences."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    extra = [k for k in state if k not in own]
    if missing:
        raise CheckpointError(f"checkpoint {where}: missing key {missing[0]}" + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    if extra:
        raise CheckpointError(f"checkpoint {where}: unexpected key {extra[0]}" + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else ""))
    for k, t in own.items():
        if tuple(state[k].shape) != tuple(t.shape):
            raise CheckpointError(f"checkpoint {where}: shape of {k} is {tuple(state[k].shape)}, expected {tuple(t.shape)}")
