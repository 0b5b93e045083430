"""Checkpoints: a round trip rebuilds the same network; anything that does not match is refused, saying what."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from robot_runtime_plugins.addressee.checkpoint import (
    FORMAT, TRUE_STATS, CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint,
)
from robot_runtime_plugins.addressee.models import build_named
from robot_runtime_plugins.addressee.online import FacePrep, OnlineEstimator


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize("name", ["xae", "iae", "m2m3"])
def test_round_trip_gives_the_same_estimates(tmp_path: Path, name: str) -> None:
    torch.manual_seed(3)
    model = build_named(name).eval()
    path = save_checkpoint(model, tmp_path / "a.pt", training={"data": "Vernissage, interactions 1-9", "epochs": 8})
    loaded, info = load_checkpoint(path, expect=name)
    assert info.name == name and info.variant == model.variant and info.dims == model.dims
    assert info.face_mean == TRUE_STATS["mean"] and info.face_std == TRUE_STATS["std"]
    assert info.training == {"data": "Vernissage, interactions 1-9", "epochs": 8}
    assert not loaded.training
    raw = read_checkpoint(path)
    assert raw["format"] == FORMAT and raw["classes"] == ["ROBOT", "LEFT", "RIGHT"]
    assert raw["input"] == {"crop": 50, "pose": 54, "rate_hz": 12.5, "block": 10}
    rng = np.random.default_rng(0)
    crops, poses = rng.integers(0, 256, (10, 50, 50, 3), dtype=np.uint8), rng.uniform(-1, 1, (10, 54))
    a, b = OnlineEstimator(model), OnlineEstimator(loaded, FacePrep(info.face_mean, info.face_std))
    for c, p in zip(crops, poses):
        a.add_frame(c, p)
        b.add_frame(c, p)
    assert np.array_equal(a.estimate().probs, b.estimate().probs)


def test_weights_only_loading_reads_it(tmp_path: Path) -> None:
    path = save_checkpoint(build_named("iae"), tmp_path / "w.pt")
    assert torch.load(path, weights_only=True)["name"] == "iae"


def test_variant_mismatch_is_refused(tmp_path: Path) -> None:
    path = save_checkpoint(build_named("iae"), tmp_path / "iae.pt")
    with pytest.raises(CheckpointError, match="variant face=cnn, fusion=concat, temporal=gru but config asks "
                                              "face=vit, fusion=attention, temporal=attention"):
        load_checkpoint(path, expect="xae")
    with pytest.raises(CheckpointError, match="variant face=cnn but config asks face=vit"):
        load_checkpoint(path, expect=("vit", "concat", "gru"))


def edit(path: Path, change) -> Path:  # noqa: ANN001 - a callable on the raw dict
    ckpt = torch.load(path, weights_only=True)
    change(ckpt)
    torch.save(ckpt, path)
    return path


def test_missing_key_is_refused(tmp_path: Path) -> None:
    path = edit(save_checkpoint(build_named("xae"), tmp_path / "x.pt"), lambda c: c["state_dict"].pop("temporal.out.bias"))
    with pytest.raises(CheckpointError, match="missing key temporal.out.bias"):
        load_checkpoint(path)


def test_unexpected_key_is_refused(tmp_path: Path) -> None:
    def add(c: dict) -> None:
        c["state_dict"]["fusion.extra.weight"] = torch.zeros(20, 185)  # the research code's extra projection

    path = edit(save_checkpoint(build_named("xae"), tmp_path / "x.pt"), add)
    with pytest.raises(CheckpointError, match="unexpected key fusion.extra.weight"):
        load_checkpoint(path)


def test_wrong_shape_is_refused(tmp_path: Path) -> None:
    def grow(c: dict) -> None:
        c["state_dict"]["temporal.out.weight"] = torch.zeros(3, 82)

    path = edit(save_checkpoint(build_named("xae"), tmp_path / "x.pt"), grow)
    with pytest.raises(CheckpointError, match=r"shape of temporal.out.weight is \(3, 82\), expected \(3, 81\)"):
        load_checkpoint(path)


def test_class_order_format_version_and_file_are_checked(tmp_path: Path) -> None:
    base = save_checkpoint(build_named("iae"), tmp_path / "c.pt")
    edit(base, lambda c: c.update(classes=["LEFT", "ROBOT", "RIGHT"]))
    with pytest.raises(CheckpointError, match=r"class order \['LEFT', 'ROBOT', 'RIGHT'\] but the runtime uses"):
        load_checkpoint(base)
    edit(base, lambda c: c.update(classes=["ROBOT", "LEFT", "RIGHT"], version=7))
    with pytest.raises(CheckpointError, match="version 7; this runtime reads 1"):
        load_checkpoint(base)
    torch.save(build_named("iae").state_dict(), tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match="not an addressee checkpoint"):
        load_checkpoint(tmp_path / "bare.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip file")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "absent.pt")


def test_pickled_code_is_not_run(tmp_path: Path) -> None:
    import pickle

    class Evil:
        def __reduce__(self):  # noqa: ANN204
            return (print, ("ran",))

    (tmp_path / "evil.pt").write_bytes(pickle.dumps({"format": FORMAT, "x": Evil()}, protocol=2))
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(tmp_path / "evil.pt")
