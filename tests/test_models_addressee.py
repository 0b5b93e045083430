"""The eight addressee networks: exact parameter counts, shapes of the outputs, deterministic evaluation."""

from __future__ import annotations

import argparse
import json

import pytest
import torch

from robot_runtime_plugins.addressee.models import VARIANTS, Dims, build_model, build_named, count_parameters
from robot_runtime_plugins.addressee.plugin import NETWORKS, _models_run


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_iae_has_677623_trainable_parameters() -> None:
    assert count_parameters(build_model("cnn", "concat", "gru")) == 677_623


def test_xae_has_192109_trainable_parameters_as_the_paper_describes() -> None:
    model = build_model("vit", "attention", "attention")
    assert count_parameters(model) == 192_109
    vit = model.face.vit
    assert vit.patch_embed.grid_size == (12, 12) and vit.pos_embed.shape[1] == 145  # CLS + 144 patches


def test_xae_parts_add_up() -> None:
    m = build_named("xae")
    parts = {name: count_parameters(getattr(m, name)) for name in ("face", "pose", "fusion", "temporal")}
    # ViT 146,513; pose 54->73->185: 17,705; scorer 185->14->1: 2,619; W_Q/W_K/W_V + GRU(20) + FC 81->3: 25,272
    assert parts == {"face": 146_513, "pose": 17_705, "fusion": 2_619, "temporal": 25_272}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_network_gives_log_probs_and_its_explanations(name: str) -> None:
    torch.manual_seed(0)
    model = build_named(name).eval()
    face, fusion, temporal = VARIANTS[name]
    out = model(torch.randn(2, 4, 3, 50, 50), torch.randn(2, 4, 54))
    assert out.log_probs.shape == (2, 3)
    assert torch.allclose(out.log_probs.exp().sum(-1), torch.ones(2), atol=1e-6)
    assert out.saliency_inputs.shape == ((2, 4, 6, 145) if face == "vit" else (2, 4, 64, 13, 13))
    assert (out.modality_weights is None) == (fusion == "concat")
    assert (out.frame_weights is None) == (temporal == "gru")
    if out.modality_weights is not None:
        assert out.modality_weights.shape == (2, 4, 2)
        assert torch.allclose(out.modality_weights.sum(-1), torch.ones(2, 4), atol=1e-6)
    if out.frame_weights is not None:
        assert out.frame_weights.shape == (2, 4)
        assert torch.allclose(out.frame_weights.sum(-1), torch.ones(2), atol=1e-6)


@pytest.mark.parametrize("name", ["xae", "iae"])
def test_evaluation_is_deterministic(name: str) -> None:
    model = build_named(name).eval()
    x, p = torch.randn(1, 10, 3, 50, 50), torch.randn(1, 10, 54)
    assert torch.equal(model(x, p).log_probs, model(x, p).log_probs)


def test_builder_refuses_unknown_switches_and_unequal_fusion_sizes() -> None:
    with pytest.raises(ValueError, match="face must be one of"):
        build_model("resnet", "attention", "attention")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="equal face and pose sizes"):
        build_model("vit", "attention", "attention", dims=Dims(pose_out=20))
    with pytest.raises(ValueError, match="unknown network"):
        build_named("xea")


def test_plugin_lists_the_same_networks() -> None:
    assert NETWORKS == tuple(VARIANTS)


def test_models_command_prints_both_counts(capsys: pytest.CaptureFixture[str]) -> None:
    assert _models_run(argparse.Namespace(json=False)) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert set(lines) == set(VARIANTS)
    assert lines["iae"].endswith("677,623") and lines["xae"].endswith("192,109")


def test_robot_runtime_models_through_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    """`robot-runtime models` as a user runs it: the command comes from the plugin's robot_runtime_commands hook."""
    from robot_runtime import cli

    assert cli.main(["models", "--json"]) == 0
    counts = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert counts["iae"]["parameters"] == 677_623 and counts["xae"]["parameters"] == 192_109
    assert counts["m2"] == {"face": "cnn", "fusion": "attention", "temporal": "gru", "parameters": 676_576}


@pytest.mark.parametrize("name", ["xae", "iae"])
def test_one_nll_loss_reaches_every_parameter(name: str) -> None:
    torch.manual_seed(0)
    model = build_named(name).train()
    out = model(torch.randn(2, 10, 3, 50, 50), torch.randn(2, 10, 54))
    torch.nn.functional.nll_loss(out.log_probs, torch.tensor([0, 2])).backward()
    silent = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 1e-7]
    # two biases are counted among the paper's 192,109 but cancel in a softmax, so they can never learn: the fusion
    # scorer's output bias (added to both the face and the pose score) and the key bias (b_K . q is the same for
    # every frame)
    assert silent == (["fusion.score.bias", "temporal.W_K.bias"] if name == "xae" else [])
