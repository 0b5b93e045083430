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

Speed (``tools/bench/bench_xae.py``): a ViT frame goes through :class:`~.models.FrameViT` (the face model in one
call of a small compiled kernel, ``vit_frame.c``) and the small layers run on numpy vectors; the module path
(``model.embed`` and the temporal modules) remains for the CNN face, for a model in training mode, where the kernel
cannot be built (no C compiler, no AVX2), and as the reference the tests compare the fast path with.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .checkpoint import TRUE_STATS
from .explain import grad_cam, patch_attention, upsample_patches
from .models import CROP, GRID, POSE_DIM, AddresseeNet, AttentionFusion, FaceViT, FrameViT, RecurrentAttention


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


class _Rows:
    """A growing (n, ...) float32 tensor, one row appended per frame: an estimate reads a view, nothing is
    concatenated again. Rows are written through a numpy view (a torch index-assignment costs ~10 us)."""

    def __init__(self, *shape: int, capacity: int = 256) -> None:
        self.shape = shape
        self.data = torch.empty(capacity, *shape)
        self.arr = self.data.numpy()
        self.n = 0

    def append(self, row: torch.Tensor | np.ndarray) -> None:
        if self.n == self.data.shape[0]:
            grown = torch.empty(2 * self.n, *self.shape)
            grown[: self.n] = self.data
            self.data, self.arr = grown, grown.numpy()
        self.arr[self.n] = (row.detach().numpy() if isinstance(row, torch.Tensor) else row).reshape(self.shape)
        self.n += 1

    def __getitem__(self, index: slice | int) -> torch.Tensor:
        return self.data[: self.n][index]


class _Weights:
    """The small layers' weights as numpy views, for :meth:`OnlineEstimator._add_fast`: on one frame these layers
    are vector-sized, where a torch op costs ~10 us of dispatch and a numpy one ~1 us. Views share the parameters'
    memory, so in-place updates (``load_state_dict``, an optimiser step) reach them; collected at each reset."""

    def __init__(self, model: AddresseeNet) -> None:
        def arrays(*layers: nn.Module) -> tuple[np.ndarray, ...]:
            return tuple(a for layer in layers for a in (layer.weight.detach().numpy(), layer.bias.detach().numpy()))

        pose, fusion, t = model.pose, model.fusion, model.temporal
        self.pose = arrays(pose.fc1, pose.fc2)
        self.fusion = arrays(fusion.inner, fusion.score) if isinstance(fusion, AttentionFusion) else None
        self.qkv = arrays(t.W_Q, t.W_K, t.W_V) if isinstance(t, RecurrentAttention) else None
        g = t.gru
        self.gru = tuple(x.detach().numpy() for x in (g.weight_ih_l0, g.bias_ih_l0, g.weight_hh_l0, g.bias_hh_l0))
        self.hidden = t.hidden


def _mv(w: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(out, in) @ (in,) or (in, n). einsum, not ``@``: numpy's OpenBLAS runs a product of more than 9216 elements
    on a second thread, which then spins and takes a core from the frame on a small machine."""
    return np.einsum("ij,j...->i...", w, x)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 + 0.5 * np.tanh(0.5 * x)  # no overflow for large |x|, unlike 1 / (1 + exp(-x))


class OnlineEstimator:
    """Feeds one utterance frame by frame: :meth:`add_frame` per 80 ms frame, :meth:`estimate` when wanted.

    With a ViT face model (in eval mode) a frame goes through :class:`FrameViT` and the small layers through their
    weights directly, the same arithmetic as the modules in fewer operations; other face models go through the
    modules (``model.embed``, ``temporal.project`` and ``temporal.step``).
    """

    def __init__(self, model: AddresseeNet, prep: FacePrep | None = None, saliency: bool = True) -> None:
        self.model = model.eval()
        self.prep = prep or FacePrep()
        self.saliency = saliency
        self.attention = isinstance(model.temporal, RecurrentAttention)
        self.vit = isinstance(model.face, FaceViT)
        self._kernel: FrameViT | None = None
        if self.vit and type(self.prep) is FacePrep:  # the kernel folds FacePrep's normalisation in
            try:
                self._kernel = FrameViT(model.face, self.prep.mean, self.prep.std)  # type: ignore[arg-type]
            except RuntimeError as e:  # an unexpected timm: the module path gives the same numbers, slower
                warnings.warn(f"addressee: online ViT kernel unavailable ({e}); using the module forward", stacklevel=2)
        self.reset()

    def reset(self) -> None:
        t = self.model.temporal
        if self._kernel is not None:
            self._kernel.refresh()
        self._w = _Weights(self.model) if self._kernel is not None else None
        self._r = _Rows(self.model.fusion.out_dim)  # fused vectors r_t
        self._h = _Rows(t.hidden)  # GRU state after each frame
        self._k = _Rows(t.W_K.out_features if self.attention else 0)  # type: ignore[union-attr]
        self._v = _Rows(t.W_V.out_features if self.attention else 0)  # type: ignore[union-attr]
        self._s = _Rows(2)  # modality weights
        self._att = _Rows(self.model.dims.vit_heads, 1 + GRID * GRID) if self.vit else None  # CLS attention rows
        self._crops: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []

    @property
    def n_frames(self) -> int:
        return self._h.n

    def add_frame(self, crop: np.ndarray, pose: np.ndarray) -> None:
        """Embed one frame (a (50, 50, 3) uint8 crop and a (54,) pose) and advance the recurrent state."""
        if self._kernel is not None and not self.model.training:
            self._add_fast(crop, pose)
        else:
            self._add_modules(crop, pose)
        self._crops.append(np.asarray(crop, dtype=np.uint8))
        self._poses.append(np.asarray(pose, dtype=np.float32))

    @torch.no_grad()
    def _add_modules(self, crop: np.ndarray, pose: np.ndarray) -> None:
        x = self.prep(crop)[None]
        p = _pose_tensor(pose, ())[None]
        r, s, sal = self.model.embed(x, p)
        temporal = self.model.temporal
        h0 = self._h[-1:] if self._h.n else r.new_zeros(1, temporal.hidden)
        if self.attention:
            assert isinstance(temporal, RecurrentAttention)
            q, k, v = temporal.project(r)
            h = temporal.step(q[:, None], h0)[:, -1]
            self._k.append(k)
            self._v.append(v)
        else:
            h = temporal.step(r[:, None], h0)[:, -1]
        self._store(r, h, s, sal[0] if self.vit else None)

    def _add_fast(self, crop: np.ndarray, pose: np.ndarray) -> None:
        """The ViT through :class:`FrameViT`; pose MLP, fusion, K/V and the GRU cell in numpy on (d,) vectors, the
        same equations as the modules (``nn.GRU``'s cell: gates r, z, n; h' = n + z (h - n))."""
        a = np.asarray(crop)
        if a.shape != (CROP, CROP, 3):
            raise ValueError(f"face crops must be (..., {CROP}, {CROP}, 3) RGB, got {a.shape}")
        p = _pose_tensor(pose, ()).numpy()
        assert self._kernel is not None
        f_t, sal = self._kernel(a)
        f = f_t.numpy()[0]
        w = self._w
        assert w is not None
        w1, b1, w2, b2 = w.pose
        e = _mv(w2, np.tanh(_mv(w1, p) + b1)) + b2
        s = None
        if w.fusion is None:
            r = np.concatenate((f, e))
        else:  # M2 on the (face, pose) pair: softmax of the shared scorer, r = s_f f + s_p p
            wi, bi, ws, bs = w.fusion
            scores = _mv(ws, np.maximum(_mv(wi, np.stack((f, e), axis=1)) + bi[:, None], 0.0))[0] + bs  # (2,)
            s = np.exp(scores - scores.max())
            s /= s.sum()
            r = s[0] * f + s[1] * e
        h = self._h.arr[self._h.n - 1] if self._h.n else np.zeros(w.hidden, np.float32)
        if w.qkv is None:
            q = r
        else:
            wq, bq, wk, bk, wv, bv = w.qkv
            q = np.tanh(_mv(wq, r) + bq)
            self._k.append(_mv(wk, r) + bk)
            self._v.append(_mv(wv, r) + bv)
        w_ih, b_ih, w_hh, b_hh = w.gru
        gi, gh = _mv(w_ih, q) + b_ih, _mv(w_hh, h) + b_hh
        k = w.hidden
        reset, update = _sigmoid(gi[:k] + gh[:k]), _sigmoid(gi[k : 2 * k] + gh[k : 2 * k])
        new = np.tanh(gi[2 * k :] + reset * gh[2 * k :])
        self._store(r, new + update * (h - new), s, sal)

    def _store(self, r: torch.Tensor | np.ndarray, h: torch.Tensor | np.ndarray, s: torch.Tensor | np.ndarray | None,
               sal: torch.Tensor | None) -> None:
        self._r.append(r)
        self._h.append(h)
        if s is not None:
            self._s.append(s)
        if self._att is not None and self.saliency and sal is not None:
            self._att.append(sal)

    @torch.no_grad()
    def _readout(self, n: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        h = self._h[n - 1 : n]
        temporal = self.model.temporal
        if self.attention:
            assert isinstance(temporal, RecurrentAttention)
            logits, c = temporal.readout(h, self._k[:n][None], self._v[:n][None])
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
            if self.vit:
                assert self._att is not None
                saliency = upsample_patches(patch_attention(self._att[j]))
            else:
                saliency = self._grad_cam(j, n, int(np.argmax(probs)))
        return OnlineResult(
            probs=probs,
            n_frames=n,
            modality_weights=self._s[:n].numpy().copy() if self._s.n else None,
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
            R = torch.cat([r_j, self._r[j + 1 : n]])[None]  # (1, n - j, d)
            h0 = self._h[j - 1 : j] if j > 0 else r_j.new_zeros(1, temporal.hidden)
            if self.attention:
                assert isinstance(temporal, RecurrentAttention)
                q, k, v = temporal.project(R)
                h = temporal.step(q, h0)[:, -1]
                K = torch.cat([self._k[:j], k[0]])[None]
                V = torch.cat([self._v[:j], v[0]])[None]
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
