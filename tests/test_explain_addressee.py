"""Explanations: the verbal cue on hand-made frame weights, the sentence, the patch map, Grad-CAM."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robot_runtime_plugins.addressee.explain import (
    attention_saliency, grad_cam, patch_attention, sentence, upsample_patches, verbal_cue,
)
from robot_runtime_plugins.addressee.models import build_named


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def weights(*peaks: tuple[int, float], k: int = 10) -> np.ndarray:
    """k frame weights, the given frames raised, normalised to sum to 1."""
    c = np.ones(k)
    for i, v in peaks:
        c[i] = v
    return c / c.sum()


@pytest.mark.parametrize(("c", "part"), [
    (weights((0, 2.0), (1, 2.0), (2, 1.8)), "beginning"),
    (weights((4, 2.0), (5, 2.0)), "middle"),
    (weights((8, 2.0), (9, 2.2)), "end"),
    (weights((0, 2.0), (1, 2.0), (2, 2.0), k=30), "beginning"),
    (weights((14, 2.0), (15, 2.0), (16, 2.0), k=30), "middle"),
    (weights((27, 2.0), (28, 2.0), (29, 2.0), k=30), "end"),
])
def test_verbal_cue_names_the_part(c: np.ndarray, part: str) -> None:
    assert verbal_cue(c) == part


def test_verbal_cue_none_without_a_clear_part() -> None:
    assert verbal_cue(np.full(10, 0.1)) is None
    # std 0.0055 around 0.1, as the paper reports for 10-frame sequences: nothing crosses 0.1 + 0.02
    rng = np.random.default_rng(1)
    c = 0.1 + rng.normal(0, 0.0055, 10)
    assert verbal_cue(c / c.sum()) is None
    assert verbal_cue(np.array([1.0])) is None  # one frame: its weight is exactly 1/k


def test_verbal_cue_threshold_is_one_over_k_plus_theta() -> None:
    c = weights((0, 1.5), (1, 1.5), (2, 1.5))  # first three frames at 0.1304, above 0.1 + 0.02 but not 0.1 + 0.04
    assert verbal_cue(c, theta=0.02) == "beginning"
    assert verbal_cue(c, theta=0.04) is None


def test_verbal_cue_tests_the_window_at_frame_zero() -> None:
    # the research code never tests the window that starts at frame 0; here it is the only one that crosses
    c = weights((0, 2.0), (1, 2.0))
    means = [c[s : s + 3].mean() for s in range(8)]
    assert means[0] > 0.12 and max(means[1:]) < 0.12
    assert verbal_cue(c) == "beginning"
    assert verbal_cue(np.array([0.4] + [0.6 / 9] * 9), window=1) == "beginning"


def test_sentence_shapes() -> None:
    assert sentence((0.05, 0.87, 0.08), "end") == "Based on the end of the utterance, the addressee is on the left (87 %)."
    assert sentence((0.7, 0.1, 0.2), None) == "The addressee is the robot (70 %)."
    assert sentence((0.1, 0.2, 0.7), "beginning").endswith("the addressee is on the right (70 %).")


def test_patch_map_keeps_its_144_entries_and_ignores_the_unseen_border() -> None:
    rows = np.random.default_rng(0).dirichlet(np.ones(145), size=6)
    grid = patch_attention(rows)
    assert grid.shape == (12, 12)
    assert np.allclose(grid.ravel(), rows[:, 1:].mean(0))
    sal = attention_saliency(rows)
    assert sal.shape == (50, 50)
    assert np.allclose(sal[:48, :48].reshape(12, 4, 12, 4).mean((1, 3)), grid)
    assert not sal[48:].any() and not sal[:, 48:].any()
    assert np.array_equal(upsample_patches(grid), sal)
    with pytest.raises(ValueError, match="145"):
        patch_attention(rows[:, :100])


def test_grad_cam_on_the_iae_last_convolution() -> None:
    torch.manual_seed(0)
    model = build_named("iae").eval()
    out = model(torch.randn(1, 1, 3, 50, 50), torch.randn(1, 1, 54))
    acts = out.saliency_inputs  # (1, 1, 64, 13, 13): the single frame's last-conv output, on the gradient's path
    score = out.log_probs[0].max()
    g = torch.autograd.grad(score, acts, retain_graph=True)[0][0, 0]
    manual = torch.relu((g.mean((1, 2), keepdim=True) * acts[0, 0]).sum(0)).detach()
    cam = grad_cam(acts, score)
    assert cam.shape == (50, 50) and cam.min() >= 0 and cam.max() == pytest.approx(1.0)
    up = torch.nn.functional.interpolate(manual[None, None], size=(50, 50), mode="bilinear", align_corners=False)[0, 0]
    assert np.allclose(cam, (up / up.max()).numpy(), atol=1e-6)
