"""Training one of the eight networks with the paper's recipe (REFERENCE.md sections 3-4).

Each sub-network (face, pose, fusion, temporal) has its own optimiser, learning rate and exponential decay, stepped
once per epoch; one NLL loss for all. The defaults come from the design each part belongs to (ViT face, XAE pose,
attention fusion and recurrent attention from the XAE; CNN face, IAE pose and plain GRU from the IAE), so the
ablations train with the recipe of their parts. A TOML training config overrides any of it (docs/dataset.md).
"""

from __future__ import annotations

import math
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from robot_runtime.errors import UserError

from robot_runtime_plugins.addressee.checkpoint import TRUE_STATS, save_checkpoint
from robot_runtime_plugins.addressee.models import VARIANTS, AddresseeNet, build_named

from .augment import AugmentConfig, augment
from .dataset import Dataset, read_text
from .metrics import save_figure

PARTS = ("face", "pose", "fusion", "temporal")
OPTIMIZERS = ("rmsprop", "adam", "sgd")


class TrainError(UserError):
    """A training option or config the trainer cannot use."""


@dataclass(frozen=True)
class OptimConfig:
    optimizer: str = "rmsprop"
    lr: float = 1e-3
    gamma: float = 1.0  # learning rate multiplied by this after every epoch


# The paper's values (REFERENCE.md 3-4), by the design a part comes from.
XAE_OPTIM = {"face": OptimConfig("rmsprop", 3.791e-5, 0.70807), "pose": OptimConfig("rmsprop", 1.17708e-3, 0.96882),
             "fusion": OptimConfig("rmsprop", 1.85e-3, 0.51241), "temporal": OptimConfig("adam", 6.085e-5, 0.9274)}
IAE_OPTIM = {"face": OptimConfig("rmsprop", 1.8e-4, 0.75), "pose": OptimConfig("rmsprop", 1e-2, 0.9725),
             "fusion": OptimConfig("rmsprop", 1e-2, 0.9725),  # concatenation has no weights; kept for completeness
             "temporal": OptimConfig("adam", 9e-5, 0.5)}


@dataclass(frozen=True)
class TrainConfig:
    network: str = "xae"
    epochs: int = 8
    batch_size: int = 16
    seed: int = 0
    device: str = "cpu"
    optim: dict[str, OptimConfig] = field(default_factory=lambda: dict(XAE_OPTIM))
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    threads: int = 0  # torch intra-op threads; 0 leaves torch's default

    def describe(self) -> dict[str, Any]:
        d = asdict(self)
        d["augment"]["blur_sigma"] = list(self.augment.blur_sigma)
        return d


def default_config(network: str) -> TrainConfig:
    """The paper's recipe for ``network``: XAE 8 epochs, IAE 15, batch 16; optimisers by part (module docstring)."""
    if network not in VARIANTS:
        raise TrainError(f"unknown network {network!r}; one of {', '.join(VARIANTS)}")
    face, fusion, temporal = VARIANTS[network]
    vit = face == "vit"
    optim = {
        "face": (XAE_OPTIM if vit else IAE_OPTIM)["face"],
        "pose": (XAE_OPTIM if vit else IAE_OPTIM)["pose"],
        "fusion": (XAE_OPTIM if fusion == "attention" else IAE_OPTIM)["fusion"],
        "temporal": (XAE_OPTIM if temporal == "attention" else IAE_OPTIM)["temporal"],
    }
    return TrainConfig(network=network, epochs=8 if vit else 15, optim=optim)


# Each setting's allowed range (its type is its default's); the message says what is allowed.
RULES: dict[str, tuple[Any, str]] = {
    "network": (lambda v: v in VARIANTS, f"one of {', '.join(VARIANTS)}"),
    "epochs": (lambda v: v >= 1, "an integer >= 1"),
    "batch_size": (lambda v: v >= 1, "an integer >= 1"),
    "seed": (lambda v: v >= 0, "an integer >= 0"),
    "threads": (lambda v: v >= 0, "an integer >= 0"),
    "device": (lambda v: v == "cpu" or v.startswith("cuda"), "cpu or cuda"),
    "optimizer": (lambda v: v in OPTIMIZERS, f"one of {', '.join(OPTIMIZERS)}"),
    "lr": (lambda v: 0 < v < math.inf, "a number > 0"),
    "gamma": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
    "brightness": (lambda v: 0 <= v < math.inf, "a number >= 0"),
    "contrast": (lambda v: 0 <= v < math.inf, "a number >= 0"),
    "saturation": (lambda v: 0 <= v < math.inf, "a number >= 0"),
    "hue": (lambda v: 0 <= v <= 0.5, "a number in [0, 0.5]"),
    "rotation_deg": (lambda v: 0 <= v <= 180, "a number of degrees in [0, 180]"),
    "blur_kernel": (lambda v: v >= 1 and v % 2 == 1, "an odd integer >= 1"),
    "blur_sigma": (lambda v: len(v) == 2 and 0 < v[0] <= v[1] < math.inf, "two numbers [low, high], 0 < low <= high"),
    "pose_shift": (lambda v: 0 <= v < math.inf, "a number >= 0"),
    "flip": (lambda v: 0 <= v <= 1, "a probability in [0, 1]"),
    "enabled": (lambda v: True, "true or false"),
}


def _of_type(v: Any, default: Any) -> Any:
    """``v`` as the type of ``default`` (an int is a float too), or None if it is not one."""
    if isinstance(default, bool) or isinstance(v, bool):
        return v if isinstance(v, bool) and isinstance(default, bool) else None
    if isinstance(default, float):
        return float(v) if isinstance(v, (int, float)) else None
    if isinstance(default, tuple):
        items = [_of_type(x, d) for x, d in zip(v, default)] if isinstance(v, (list, tuple)) else [None]
        return tuple(items) if None not in items and len(v) == len(default) else None
    return v if isinstance(v, type(default)) else None


def _typed(cls: type, table: Any, where: str) -> dict[str, Any]:
    """Check one config table against ``cls``'s fields: known keys, each value of its default's type and in range."""
    if not isinstance(table, dict):
        raise TrainError(f"{where}: expected a table of settings, got {table!r}")
    defaults = {f.name: getattr(cls(), f.name) for f in fields(cls) if f.name not in ("optim", "augment")}
    out = {}
    for k, v in table.items():
        if k not in defaults:
            raise TrainError(f"{where}: unknown key {k!r}; known: {', '.join(sorted(defaults))}")
        value = _of_type(v, defaults[k])
        check, allowed = RULES.get(k, (lambda _: True, f"a {type(defaults[k]).__name__}"))
        if value is None or not check(value):
            raise TrainError(f"{where}: {k} = {v!r}: expected {allowed}")
        out[k] = value
    return out


def load_config(path: str | Path | None, network: str | None = None, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Defaults for the network, then the TOML file's ``[train]``, ``[optim.PART]`` and ``[augment]``, then the
    command line's ``overrides`` (values that are None are ignored). Every value is checked for type and range."""
    raw: dict[str, Any] = {}
    here = "training config"
    if path:
        here = f"training config {path}"
        try:
            raw = tomllib.loads(read_text(path))
        except UserError as e:
            raise TrainError(f"training config {e}") from None
        except tomllib.TOMLDecodeError as e:
            raise TrainError(f"{here}: {e}") from None
        unknown = set(raw) - {"train", "optim", "augment"}
        if unknown:
            raise TrainError(f"{here}: unknown table(s) {sorted(unknown)}; use [train], [optim.PART], [augment]")
    train = _typed(TrainConfig, raw.get("train", {}), f"{here} [train]")
    over = _typed(TrainConfig, {k: v for k, v in (overrides or {}).items() if v is not None}, "overrides")
    name = over.get("network") or network or train.get("network") or "xae"
    cfg = replace(default_config(str(name)), **{**train, **over, "network": name})
    optim = dict(cfg.optim)
    tables = raw.get("optim", {})
    if not isinstance(tables, dict):
        raise TrainError(f"{here}: optim must be tables [optim.PART], got {tables!r}")
    for part, table in tables.items():
        if part not in PARTS:
            raise TrainError(f"{here} [optim.{part}]: unknown part; one of {', '.join(PARTS)}")
        optim[part] = replace(optim[part], **_typed(OptimConfig, table, f"{here} [optim.{part}]"))
    aug = replace(cfg.augment, **_typed(AugmentConfig, raw.get("augment", {}), f"{here} [augment]"))
    return replace(cfg, optim=optim, augment=aug)


def pick_device(name: str) -> torch.device:
    if name == "cpu":
        return torch.device("cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise TrainError(f"--device {name}: no CUDA device here (torch.cuda.is_available() is False); use --device cpu")
        return torch.device(name)
    raise TrainError(f"--device {name!r}: use cpu or cuda")


@dataclass
class History:
    epochs: list[int] = field(default_factory=list)
    loss: list[float] = field(default_factory=list)
    acc: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_acc: list[float] = field(default_factory=list)
    seconds: float = 0.0
    sequences: int = 0  # sequences trained on, all epochs together


class Normalise:
    """uint8 (b, k, 50, 50, 3) -> float (b, k, 3, 50, 50) in [0, 1] and then normalised with the face statistics."""

    def __init__(self, device: torch.device, mean: tuple[float, ...] = TRUE_STATS["mean"],
                 std: tuple[float, ...] = TRUE_STATS["std"]) -> None:
        self.mean = torch.tensor(mean, device=device).view(1, 1, 3, 1, 1)
        self.std = torch.tensor(std, device=device).view(1, 1, 3, 1, 1)
        self.device = device

    def to_unit(self, faces: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(faces).to(self.device).movedim(-1, -3).float().div_(255.0)

    def __call__(self, unit: torch.Tensor) -> torch.Tensor:
        return (unit - self.mean) / self.std


def make_optimizers(model: AddresseeNet, cfg: TrainConfig) -> tuple[list[torch.optim.Optimizer], list[Any]]:
    opts, scheds = [], []
    for part in PARTS:
        params = [p for p in getattr(model, part).parameters() if p.requires_grad]
        if not params:
            continue
        o = cfg.optim[part]
        cls = {"rmsprop": torch.optim.RMSprop, "adam": torch.optim.Adam, "sgd": torch.optim.SGD}[o.optimizer]
        opt = cls(params, lr=o.lr)
        opts.append(opt)
        scheds.append(torch.optim.lr_scheduler.ExponentialLR(opt, gamma=o.gamma))
    return opts, scheds


def batches(n: int, size: int, rng: np.random.Generator | None) -> list[np.ndarray]:
    order = rng.permutation(n) if rng is not None else np.arange(n)
    return [order[i:i + size] for i in range(0, n, size)]


@torch.no_grad()
def predict(model: AddresseeNet, ds: Dataset, device: torch.device | str = "cpu", batch_size: int = 64) -> np.ndarray:
    """(n, 3) probabilities in CLASSES order, model in eval mode."""
    device = torch.device(device)
    model.eval()
    norm = Normalise(device)
    out = []
    for rows in batches(len(ds), batch_size, None):
        faces, poses, _ = ds.batch(rows)
        lp = model(norm(norm.to_unit(faces)), torch.from_numpy(poses).to(device)).log_probs
        out.append(lp.exp().cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, 3))


def fit(ds: Dataset, cfg: TrainConfig, val: Dataset | None = None, progress: bool = True,
        model: AddresseeNet | None = None) -> tuple[AddresseeNet, History]:
    """Train a fresh network (or ``model``) on ``ds``; ``val`` is scored after every epoch."""
    if len(ds) == 0:
        raise TrainError(f"{ds.folder}: no sequences to train on")
    device = pick_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    g = torch.Generator(device=device)
    g.manual_seed(cfg.seed)
    model = (model or build_named(cfg.network)).to(device)
    opts, scheds = make_optimizers(model, cfg)
    norm = Normalise(device)
    hist = History()
    t0 = time.perf_counter()  # wall-clock: training speed is a figure about the machine
    for epoch in range(1, cfg.epochs + 1):
        model.train()
        parts = batches(len(ds), cfg.batch_size, rng)
        bar = _bar(parts, f"{cfg.network} epoch {epoch}/{cfg.epochs}", progress)
        total_loss, correct, seen = 0.0, 0, 0
        for rows in bar:
            faces, poses, labels = ds.batch(rows)
            f = norm.to_unit(faces)
            p = torch.from_numpy(poses).to(device)
            y = torch.from_numpy(labels).to(device)
            f, p, y = augment(f, p, y, cfg.augment, g)
            out = model(norm(f), p)
            loss = F.nll_loss(out.log_probs, y)
            for o in opts:
                o.zero_grad(set_to_none=True)
            loss.backward()
            for o in opts:
                o.step()
            total_loss += float(loss.detach()) * len(rows)
            correct += int((out.log_probs.argmax(1) == y).sum())
            seen += len(rows)
            if progress:
                bar.set_postfix(loss=f"{total_loss / seen:.4f}", acc=f"{correct / seen:.3f}")  # type: ignore[attr-defined]
        for s in scheds:
            s.step()
        hist.epochs.append(epoch)
        hist.loss.append(total_loss / seen)
        hist.acc.append(correct / seen)
        hist.sequences += seen
        if val is not None and len(val):
            vl, va = evaluate_loss(model, val, device)
            hist.val_loss.append(vl)
            hist.val_acc.append(va)
            if progress:
                print(f"{cfg.network} epoch {epoch}: loss {hist.loss[-1]:.4f} acc {hist.acc[-1]:.3f} "
                      f"val_loss {vl:.4f} val_acc {va:.3f}", file=sys.stderr)
    hist.seconds = time.perf_counter() - t0  # wall-clock: as above
    model.eval()
    return model, hist


def evaluate_loss(model: AddresseeNet, ds: Dataset, device: torch.device) -> tuple[float, float]:
    probs = predict(model, ds, device)
    y = ds.labels
    loss = float(-np.log(np.clip(probs[np.arange(len(y)), y], 1e-12, None)).mean())
    return loss, float((probs.argmax(1) == y).mean())


def _bar(items: list[np.ndarray], desc: str, on: bool) -> Any:
    if not on:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="batch", file=sys.stderr, leave=True, dynamic_ncols=True)


def save_curves(hist: History, path: str | Path, title: str) -> Path:
    """Loss and accuracy per epoch (train, and validation when there was one) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4), dpi=100)
    a1.plot(hist.epochs, hist.loss, "o-", label="train")
    a2.plot(hist.epochs, hist.acc, "o-", label="train")
    if hist.val_loss:
        a1.plot(hist.epochs, hist.val_loss, "s--", label="validation")
        a2.plot(hist.epochs, hist.val_acc, "s--", label="validation")
    a1.set(xlabel="epoch", ylabel="NLL loss", title="loss")
    a2.set(xlabel="epoch", ylabel="accuracy", title="accuracy", ylim=(0, 1.02))
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend()
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


def training_record(ds: Dataset, cfg: TrainConfig, hist: History, data: str | None = None) -> dict[str, Any]:
    """The checkpoint's free-form ``training`` entry: what data, what recipe, what it reached."""
    rec: dict[str, Any] = {
        "data": data or str(ds.manifest.get("source", str(ds.folder))),
        "dataset": str(ds.folder),
        "sequences": int(len(ds)),
        "groups": [ds.group_names[i] for i in sorted(set(ds.groups.tolist()))],
        "network": cfg.network,
        "epochs": cfg.epochs,
        "batch_size": cfg.batch_size,
        "seed": cfg.seed,
        "optimisers": {p: f"{o.optimizer} lr {o.lr:g} gamma {o.gamma:g}" for p, o in cfg.optim.items()},
        "augment": "on" if cfg.augment.enabled else "off",
        "final_train_loss": round(hist.loss[-1], 5),
        "final_train_accuracy": round(hist.acc[-1], 5),
        "seconds": round(hist.seconds, 2),
    }
    if hist.val_acc:
        rec["final_validation_accuracy"] = round(hist.val_acc[-1], 5)
    return rec


def save_trained(model: AddresseeNet, path: str | Path, record: dict[str, Any]) -> Path:
    """Write the checkpoint; refused (nothing written) when a weight is NaN or infinite: training diverged."""
    if not all(bool(torch.isfinite(t).all()) for t in model.state_dict().values() if t.is_floating_point()):
        raise TrainError(f"training diverged: the weights are NaN or infinite (non-finite inputs, or a learning rate "
                         f"too high); {path} not written")
    return save_checkpoint(model.cpu(), path, training=record)


def throughput(hist: History) -> float:
    return hist.sequences / hist.seconds if hist.seconds > 0 else math.nan
