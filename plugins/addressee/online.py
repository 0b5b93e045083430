"""Online inference: one frame at a time, nothing computed twice.

Each new frame goes through the face model, the pose MLP and the fusion once; its fused vector r_t, key k_t and
value v_t (recurrent attention) are cached, and the GRU advances one step from the cached state. An estimate at
frame n then costs only the readout: for the recurrent attention c = softmax(K_{1..n} q_n / sqrt 20) and the FC,
for the plain GRU the FC head on h_n.

What an estimate covers: the whole utterance so far (frames 1..n), not the last 10-frame block. The paper trains
on 10-frame blocks, but the GRU and the attention take any length, and the utterance-so-far is what the robot
needs at the end ("which part of the utterance decided"); :func:`estimate_full` (the whole sequence through
``model.forward``) gives the same probabilities, which the tests check at every estimate point.

Saliency: the map of the frame that weighed most (highest c_t) or, without frame weights, of the latest frame.
ViT: its last-block CLS attention, kept from that frame's own forward pass. CNN: Grad-CAM on the last convolution
for the estimated class, replayed from the cached GRU state just before that frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .checkpoint import TRUE_STATS
from .explain import grad_cam, patch_attention, upsample_patches
from .models import CROP, POSE_DIM, AddresseeNet, FaceViT, RecurrentAttention


@dataclass(frozen=True, eq=False)
class OnlineResult:
    probs: np.ndarray  # (3,) in CLASSES order
    n_frames: int
    modality_weights: np.ndarray | None  # (n, 2)
    frame_weights: np.ndarray | None  # (n,)
    saliency: np.ndarray | None  # (50, 50)
    saliency_frame: int | None  # which frame the saliency and crop are of
    crop: np.ndarray | None  # (50, 50, 3) uint8
    sentence: str | None = None  # set by estimators that word their own explanation (geometric)


class FacePrep:
    """uint8 RGB crops -> normalised float tensors with the checkpoint's statistics."""

    def __init__(self, mean: tuple[float, ...] = TRUE_STATS["mean"], std: tuple[float, ...] = TRUE_STATS["std"]) -> None:
        self.mean = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(3, 1, 1)

    def __call__(self, crops: np.ndarray) -> torch.Tensor:
        """(..., 50, 50, 3) uint8 -> (..., 3, 50, 50) float32."""
        a = np.asarray(crops)
        if a.shape[-3:] != (CROP, CROP, 3):
            raise ValueError(f"face crops must be (..., {CROP}, {CROP}, 3) RGB, got {a.shape}")
        x = torch.from_numpy(np.ascontiguousarray(a)).to(torch.float32).div_(255.0).movedim(-1, -3)
        return (x - self.mean) / self.std


def _pose_tensor(poses: np.ndarray, lead: tuple[int, ...]) -> torch.Tensor:
    p = np.asarray(poses, dtype=np.float32)
    if p.shape != (*lead, POSE_DIM):
        raise ValueError(f"pose must be {(*lead, POSE_DIM)}, got {p.shape}")
    return torch.from_numpy(np.ascontiguousarray(p))


class OnlineEstimator:
    """Feeds one utterance frame by frame: :meth:`add_frame` per 80 ms frame, :meth:`estimate` when wanted."""

    def __init__(self, model: AddresseeNet, prep: FacePrep | None = None, saliency: bool = True) -> None:
        self.model = model.eval()
        self.prep = prep or FacePrep()
        self.saliency = saliency
        self.attention = isinstance(model.temporal, RecurrentAttention)
        self.vit = isinstance(model.face, FaceViT)
        self.reset()

    def reset(self) -> None:
        self._r: list[torch.Tensor] = []  # (1, d) fused vectors
        self._k: list[torch.Tensor] = []  # (1, qk)
        self._v: list[torch.Tensor] = []  # (1, values)
        self._h: list[torch.Tensor] = []  # (1, hidden) GRU state after each frame
        self._s: list[np.ndarray] = []  # (2,) modality weights
        self._att: list[np.ndarray] = []  # (12, 12) ViT patch attention
        self._crops: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []

    @property
    def n_frames(self) -> int:
        return len(self._h)

    @torch.no_grad()
    def add_frame(self, crop: np.ndarray, pose: np.ndarray) -> None:
        """Embed one frame (a (50, 50, 3) uint8 crop and a (54,) pose) and advance the recurrent state."""
        x = self.prep(crop)[None]
        p = _pose_tensor(pose, ())[None]
        r, s, sal = self.model.embed(x, p)
        temporal = self.model.temporal
        h0 = self._h[-1] if self._h else r.new_zeros(1, temporal.hidden)
        if self.attention:
            assert isinstance(temporal, RecurrentAttention)
            q, k, v = temporal.project(r)
            h = temporal.step(q[:, None], h0)[:, -1]
            self._k.append(k)
            self._v.append(v)
        else:
            h = temporal.step(r[:, None], h0)[:, -1]
        self._r.append(r)
        self._h.append(h)
        if s is not None:
            self._s.append(s[0].numpy().astype(np.float32))
        if self.vit and self.saliency:
            self._att.append(patch_attention(sal[0]))
        self._crops.append(np.asarray(crop, dtype=np.uint8))
        self._poses.append(np.asarray(pose, dtype=np.float32))

    @torch.no_grad()
    def _readout(self, n: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        h = self._h[n - 1]
        temporal = self.model.temporal
        if self.attention:
            assert isinstance(temporal, RecurrentAttention)
            K = torch.cat(self._k[:n])[None]
            V = torch.cat(self._v[:n])[None]
            logits, c = temporal.readout(h, K, V)
            return logits[0], c[0]
        return temporal.readout(h)[0], None  # type: ignore[union-attr]

    def estimate(self, n: int | None = None) -> OnlineResult:
        """The estimate over frames 1..n (default: all so far), with its explanation tensors."""
        n = self.n_frames if n is None else n
        if not 1 <= n <= self.n_frames:
            raise ValueError(f"cannot estimate over {n} frames: {self.n_frames} seen")
        logits, c = self._readout(n)
        probs = logits.softmax(-1).numpy().astype(np.float64)
        frame_weights = None if c is None else c.numpy().astype(np.float32)
        j = int(np.argmax(frame_weights)) if frame_weights is not None else n - 1
        saliency = None
        if self.saliency:
            saliency = upsample_patches(self._att[j]) if self.vit else self._grad_cam(j, n, int(np.argmax(probs)))
        return OnlineResult(
            probs=probs,
            n_frames=n,
            modality_weights=np.stack(self._s[:n]) if self._s else None,
            frame_weights=frame_weights,
            saliency=saliency,
            saliency_frame=j if self.saliency else None,
            crop=self._crops[j] if self.saliency else None,
        )

    def _grad_cam(self, j: int, n: int, cls: int) -> np.ndarray:
        """Grad-CAM of frame j for class ``cls`` of the estimate over 1..n: frame j re-embedded with gradients,
        the GRU replayed from the cached state before it over the cached fused vectors of frames j+1..n."""
        model, temporal = self.model, self.model.temporal
        with torch.enable_grad():
            x = self.prep(self._crops[j])[None]
            p = _pose_tensor(self._poses[j], ())[None]
            f, last = model.face(x)
            r_j, _ = model.fusion(f, model.pose(p))
            R = torch.cat([r_j, *self._r[j + 1 : n]])[None]  # (1, n - j, d)
            h0 = self._h[j - 1] if j > 0 else r_j.new_zeros(1, temporal.hidden)
            if self.attention:
                assert isinstance(temporal, RecurrentAttention)
                q, k, v = temporal.project(R)
                h = temporal.step(q, h0)[:, -1]
                K = torch.cat([*self._k[:j], k[0]])[None]
                V = torch.cat([*self._v[:j], v[0]])[None]
                logits, _ = temporal.readout(h, K, V)
            else:
                logits = temporal.readout(temporal.step(R, h0)[:, -1])  # type: ignore[union-attr]
            score = torch.log_softmax(logits, -1)[0, cls]
            return grad_cam(last, score)


@torch.no_grad()
def estimate_full(model: AddresseeNet, crops: np.ndarray, poses: np.ndarray, prep: FacePrep | None = None) -> dict[str, np.ndarray | None]:
    """The whole sequence through ``model.forward`` at once (what online inference avoids): probs, frame weights,
    modality weights and the CLS attention rows (ViT) for (k, 50, 50, 3) crops and (k, 54) poses."""
    prep = prep or FacePrep()
    x = prep(crops)[None]
    p = _pose_tensor(poses, (x.shape[1],))[None]
    out = model.eval()(x, p)
    return {
        "probs": out.log_probs[0].exp().numpy().astype(np.float64),
        "frame_weights": None if out.frame_weights is None else out.frame_weights[0].numpy(),
        "modality_weights": None if out.modality_weights is None else out.modality_weights[0].numpy(),
        "saliency_inputs": out.saliency_inputs[0].numpy() if isinstance(model.face, FaceViT) else None,
    }
