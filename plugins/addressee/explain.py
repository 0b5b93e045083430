"""Turning the networks' inner weights into explanations (paper section 3.1.3, REFERENCE.md 5).

* :func:`attention_saliency`: the last ViT block's CLS->patch attention, heads averaged, as a map over the crop.
* :func:`grad_cam`: Grad-CAM over the last convolution, for the CNN face model (IAE).
* :func:`verbal_cue`: which part of the utterance (beginning / middle / end) carried the estimate, from the frame
  weights c_t; :func:`sentence` words an estimate.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from robot_runtime.topics import CLASSES

from .models import CROP, GRID, PATCH

PARTS = ("beginning", "middle", "end")
DEFAULT_THETA = 0.02
DEFAULT_WINDOW = 3


def patch_attention(cls_rows: np.ndarray | torch.Tensor) -> np.ndarray:
    """(heads, 145) CLS attention rows -> (12, 12): the mean over heads of the CLS token's weight on each patch.

    Token 0 is the CLS token itself (its self-weight is left out); patches follow row by row.
    """
    a = np.asarray(cls_rows.detach().cpu() if isinstance(cls_rows, torch.Tensor) else cls_rows, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 1 + GRID * GRID:
        raise ValueError(f"CLS attention rows must be (heads, {1 + GRID * GRID}), got {a.shape}")
    return a[:, 1:].mean(axis=0).reshape(GRID, GRID)


def upsample_patches(grid: np.ndarray) -> np.ndarray:
    """(12, 12) per-patch values -> (50, 50): each 4x4 patch gets its own value; the last 2 rows and columns,
    which the ViT never sees, are 0. Nearest, so the map keeps exactly its 144 patch values."""
    out = np.zeros((CROP, CROP), dtype=np.float32)
    out[: GRID * PATCH, : GRID * PATCH] = np.kron(grid, np.ones((PATCH, PATCH)))
    return out


def attention_saliency(cls_rows: np.ndarray | torch.Tensor) -> np.ndarray:
    """(heads, 145) -> (50, 50) saliency over the crop (raw mean attention weights, not rescaled)."""
    return upsample_patches(patch_attention(cls_rows))


def grad_cam(activations: torch.Tensor, score: torch.Tensor) -> np.ndarray:
    """Grad-CAM: one frame's last-convolution activations, (C, h, w) with any leading 1s, on the path to the scalar
    class score -> (50, 50) map in [0, 1]: ReLU(sum_c mean(dscore/dA_c) A_c), bilinearly upsampled to the crop."""
    (grads,) = torch.autograd.grad(score, activations, retain_graph=False)
    activations, grads = activations.reshape(activations.shape[-3:]), grads.reshape(activations.shape[-3:])
    weights = grads.mean(dim=(-2, -1), keepdim=True)
    cam = F.relu((weights * activations).sum(dim=-3)).detach()
    cam = F.interpolate(cam[None, None], size=(CROP, CROP), mode="bilinear", align_corners=False)[0, 0]
    peak = float(cam.max())
    return (cam / peak if peak > 0 else cam).numpy().astype(np.float32)


def verbal_cue(weights: np.ndarray, theta: float = DEFAULT_THETA, window: int = DEFAULT_WINDOW) -> str | None:
    """Which part of the utterance decided: slide a ``window``-frame window over the frame weights c (every start
    from frame 0 to k - window); among the windows whose mean exceeds 1/k + theta, the one with the highest mean
    names the part its centre falls in (first, middle or last third). None when no window crosses.

    The window has a fixed length (3 frames, 0.24 s): the mean of a w-frame window is at most 1/w, so a window that
    grows with k could never cross 1/k + theta on a long utterance.
    """
    c = np.asarray(weights, dtype=np.float64).ravel()
    k = c.size
    if k == 0:
        return None
    w = max(1, min(window, k))
    means = np.convolve(c, np.ones(w) / w, mode="valid")  # means[s] = mean of c[s:s+w], s = 0 .. k-w
    crossing = means > 1.0 / k + theta
    if not crossing.any():
        return None
    start = int(np.argmax(np.where(crossing, means, -np.inf)))
    centre = start + (w - 1) / 2
    return PARTS[min(2, int(3 * (centre + 0.5) / k))]


def place(label: str) -> str:
    return {"ROBOT": "the robot", "LEFT": "on the left", "RIGHT": "on the right"}[label]


def sentence(probs: np.ndarray | tuple[float, ...], cue: str | None) -> str:
    """"Based on the end of the utterance, the addressee is on the left (87 %)." (no cue: "The addressee is ...")"""
    p = np.asarray(probs, dtype=np.float64)
    i = int(np.argmax(p))
    tail = f"the addressee is {place(CLASSES[i])} ({round(100 * p[i])} %)."
    return f"Based on the {cue} of the utterance, {tail}" if cue else tail[0].upper() + tail[1:]
