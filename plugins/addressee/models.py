"""The addressee networks: one builder, three switches, eight networks (paper section 3.1, REFERENCE.md 3-4).

``build_model(face, fusion, temporal)`` picks each of the three parts from the explainable (XAE) or the improved
baseline (IAE) design:

======== ================================================ ================================================
switch   XAE ("attention"/"vit")                          IAE ("cnn"/"concat"/"gru")
======== ================================================ ================================================
face     M1: timm ViT, 50x50 input, patch 4, dim 42,     CNN 8-16-pool-32-64-pool (kernel 5, tanh),
         depth 6, 6 heads, 185 outputs, CLS pooling       FC 2304->256, tanh, FC 32
pose     FC 54->73, tanh, FC 185                          FC 54->32, tanh, FC 20
fusion   M2: score(v) = w^T ReLU(W v + b), 14 inner;      concatenation
         softmax over (face, pose); r = s_f f + s_p p
temporal M3: q_t = tanh(W_Q r_t) -> GRU(20) -> q;        GRU(32) -> last state -> dropout 0.2 -> FC 20 ->
         c = softmax(K q / sqrt 20); u = tanh(sum c v);   tanh -> FC 3
         FC 81->3
======== ================================================ ================================================

Counts (trainable parameters, checked by the tests): IAE 677,623; XAE 192,109. That count includes two biases that
a softmax cancels, so they never receive a gradient: the fusion scorer's 14->1 bias (the same for face and pose)
and W_K's bias (b_K . q is the same for every frame); 21 of the 192,109 cannot learn. The XAE count is the paper's
description: no extra projection inside the fusion scorer (the research code has one: 193,518). Every linear layer
has a bias, the ViT is timm's default block (qkv bias, MLP ratio 4, LayerNorm), and 50 is not divisible by 4:
timm's strict patch embedding takes the 50x50 input and its stride-4 convolution covers 12x12 patches, so the last
2 pixel rows and columns are ignored (REFERENCE.md 4); 145 tokens: CLS + 144 patches.

Dimensions of the six ablation networks follow a simple rule (see :func:`default_dims`); the paper's ablations were
each tuned separately (its ablation table), so pass ``dims=`` to reproduce a particular one.

The GRUs always start from zeros, so evaluation is deterministic (the research code draws a random state).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Literal, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

FaceKind = Literal["vit", "cnn"]
FusionKind = Literal["attention", "concat"]
TemporalKind = Literal["attention", "gru"]

CROP = 50  # face crop side, pixels
POSE_DIM = 54  # 18 COCO keypoints x (x, y, confidence)
N_CLASSES = 3
PATCH = 4
GRID = CROP // PATCH  # 12: the patches cover 48x48 pixels

# name -> (face, fusion, temporal). "xae" and "iae" are the two extremes; the other six are the paper's ablations,
# named by which of M1, M2, M3 are on (explainable): e.g. "m1m3" = ViT face, concatenation, recurrent attention.
VARIANTS: dict[str, tuple[FaceKind, FusionKind, TemporalKind]] = {
    "xae": ("vit", "attention", "attention"),
    "iae": ("cnn", "concat", "gru"),
    "m1": ("vit", "concat", "gru"),
    "m2": ("cnn", "attention", "gru"),
    "m3": ("cnn", "concat", "attention"),
    "m1m2": ("vit", "attention", "gru"),
    "m1m3": ("vit", "concat", "attention"),
    "m2m3": ("cnn", "attention", "attention"),
}


def variant_name(face: str, fusion: str, temporal: str) -> str:
    for name, v in VARIANTS.items():
        if v == (face, fusion, temporal):
            return name
    raise ValueError(f"no network with face={face!r}, fusion={fusion!r}, temporal={temporal!r}")


@dataclass(frozen=True)
class Dims:
    """Every size that shapes a network; stored in checkpoints so a model can be rebuilt and checked."""

    face_out: int = 185  # face embedding (ViT head outputs / CNN last FC)
    vit_embed: int = 42
    vit_depth: int = 6
    vit_heads: int = 6
    cnn_channels: tuple[int, int, int, int] = (8, 16, 32, 64)
    cnn_hidden: int = 256
    pose_hidden: int = 73
    pose_out: int = 185
    fusion_inner: int = 14
    qk: int = 20  # keys, queries and the GRU hidden size of the recurrent attention
    values: int = 81
    gru_hidden: int = 32  # plain GRU head
    head_hidden: int = 20  # plain GRU head: FC after the GRU
    dropout: float = 0.2  # CNN and plain GRU head

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["cnn_channels"] = list(self.cnn_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Dims:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown dims {sorted(unknown)}")
        kw = dict(d)
        if "cnn_channels" in kw:
            kw["cnn_channels"] = tuple(kw["cnn_channels"])  # type: ignore[arg-type]
        return cls(**kw)  # type: ignore[arg-type]


def default_dims(face: FaceKind, fusion: FusionKind, temporal: TemporalKind) -> Dims:
    """The paper's sizes for XAE and IAE; for an ablation, each part keeps the sizes of the design it comes from.

    The pose MLP goes with the face model (XAE 73->185 beside the ViT, IAE 32->20 beside the CNN); attention fusion
    needs equal face and pose sizes, so with the CNN face its pose output becomes the CNN's 32.
    """
    d = Dims() if face == "vit" else Dims(face_out=32, pose_hidden=32, pose_out=20)
    if fusion == "attention" and d.pose_out != d.face_out:
        d = replace(d, pose_out=d.face_out)
    return d


class AddresseeOutput(NamedTuple):
    """What every network's forward returns (B sequences of k frames).

    log_probs: (B, 3) log-probabilities in ``topics.CLASSES`` order (ROBOT, LEFT, RIGHT); train with NLL.
    saliency_inputs: ViT face: (B, k, heads, 145) the last block's real softmax attention rows of the CLS token
        (token 0 is CLS, 1..144 the patches row by row); CNN face: (B, k, C, 13, 13) the last convolution's output,
        part of the graph, for Grad-CAM (``torch.autograd.grad(score, saliency_inputs)``).
    modality_weights: (B, k, 2) (s_face, s_pose) per frame, or None with concatenation.
    frame_weights: (B, k) c_t per frame (sums to 1), or None with the plain GRU.
    """

    log_probs: torch.Tensor
    saliency_inputs: torch.Tensor
    modality_weights: torch.Tensor | None
    frame_weights: torch.Tensor | None


# -- face ------------------------------------------------------------------------------------------------------------
class FaceViT(nn.Module):
    """M1: timm's VisionTransformer, with the last block computed for the CLS token only.

    The embedding is the CLS token after the last block, and that token's output depends only on its own query
    row: so the last block computes q.k for the CLS query alone, from the block's own qkv weights and scale
    (1/sqrt(7)), softmax over all 145 tokens, and runs the projection and MLP for that token. Same numbers as timm's
    forward (checked at construction, and against timm's attention in the tests), a sixth less work per frame, and
    the CLS attention row is the real softmax the block uses, with no hook and no second pass. The first five blocks
    are timm's, with its fused attention.
    """

    def __init__(self, dims: Dims) -> None:
        super().__init__()
        from timm.models.vision_transformer import VisionTransformer

        self.vit = VisionTransformer(
            img_size=CROP, patch_size=PATCH, embed_dim=dims.vit_embed, depth=dims.vit_depth,
            num_heads=dims.vit_heads, num_classes=dims.face_out,
        )
        self.out_dim = dims.face_out
        self._check_against_timm()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, 50, 50) normalised crops -> ((N, face_out) embeddings, (N, heads, 145) CLS attention rows:
        token 0 is CLS, 1..144 the patches row by row)."""
        v = self.vit
        t = v.norm_pre(v.patch_drop(v._pos_embed(v.patch_embed(x))))
        for blk in v.blocks[:-1]:
            t = blk(t)
        cls, attn = self._last_block_cls(t)
        return v.head(v.head_drop(v.fc_norm(v.norm(cls)[:, 0]))), attn

    def _last_block_cls(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        blk = self.vit.blocks[-1]
        a = blk.attn
        B, N, _ = t.shape
        h = blk.norm1(t)
        q, k, v = a.qkv(h).reshape(B, N, 3, a.num_heads, a.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        q, k = a.q_norm(q), a.k_norm(k)
        w = ((q[:, :, :1] * a.scale) @ k.transpose(-2, -1)).softmax(dim=-1)  # (B, heads, 1, N)
        o = (a.attn_drop(w) @ v).transpose(1, 2).reshape(B, 1, a.attn_dim)
        c = t[:, :1] + blk.drop_path1(blk.ls1(a.proj_drop(a.proj(a.norm(o)))))
        c = c + blk.drop_path2(blk.ls2(blk.mlp(blk.norm2(c))))
        return c, w[:, :, 0]

    @torch.no_grad()
    def _check_against_timm(self) -> None:
        """Refuse a timm whose ViT differs from what the CLS-only last block assumes."""
        v = self.vit
        a = v.blocks[-1].attn
        if getattr(a, "gate", None) is not None or v.global_pool != "token" or v.attn_pool is not None:
            raise RuntimeError("unexpected timm VisionTransformer layout (gated attention or non-token pooling)")
        was = self.training
        self.eval()
        x = torch.randn(2, 3, CROP, CROP, generator=torch.Generator().manual_seed(0))
        ours, _ = self.forward(x)
        self.train(was)
        if not torch.allclose(ours, v.eval()(x), atol=1e-5, rtol=0):
            raise RuntimeError("the CLS-only last ViT block does not reproduce timm's forward: timm changed")
        v.train(was)


class FrameViT:
    """M1 on one uint8 crop, for online inference: :class:`FaceViT` on ``FacePrep(crop)`` in one call of the
    compiled kernel ``vit_frame.c`` (built by :mod:`.vit_native`; its header says how it computes).

    Why: at 145 tokens x 42 dims a frame is ~90 operations too small for torch to run near the core's speed
    (5 ms through this class's earlier torch version, 9 ms through the modules); the kernel does the same
    arithmetic in ~2 ms. What it needs from the model is folded here, in float64 and rounded once: every
    LayerNorm's affine into the linear layer after it, the input normalisation ``(u / 255 - mean) / std`` and the
    positional embedding into the patch embedding, the attention scale times log2(e) into W_q (the kernel's
    softmax is exp2-based, with the max shift). Checked at construction against :class:`FaceViT`, and frame by
    frame in the tests. Raises :class:`~.vit_native.NativeUnavailable` (a RuntimeError) where the kernel cannot
    run; the caller then uses the modules.

    The folded weights are rebuilt whenever a weight changes in place (version counters: ``load_state_dict``, an
    optimiser step); parameters replaced by new objects are taken up by :meth:`refresh` (the online estimator calls
    it at each reset). The kernel's scratch memory is this object's: not thread-safe, like the estimator that owns it.
    """

    def __init__(
        self, face: FaceViT, mean: torch.Tensor | tuple[float, ...], std: torch.Tensor | tuple[float, ...]
    ) -> None:
        from .vit_native import load

        v = face.vit
        _check_plain_vit(v)
        self.face = face
        self.mean = torch.as_tensor(mean, dtype=torch.float64).reshape(3)
        self.std = torch.as_tensor(std, dtype=torch.float64).reshape(3)
        a = v.blocks[0].attn
        self.heads, self.dim, self.tokens = a.num_heads, v.embed_dim, 1 + GRID * GRID
        self.lib = load(self.dim, self.heads, v.blocks[0].mlp.fc1.out_features, v.head.out_features, len(v.blocks))
        self._params = np.zeros(self.lib.param_floats, np.float32)
        self._scratch = np.zeros(self.lib.scratch_floats, np.float32)  # pad columns must start (and stay) 0
        self._addr = (self._params.ctypes.data, self._scratch.ctypes.data)
        self._weights: tuple[nn.Parameter, ...] = ()
        self._key: list[int] = []
        self.refresh()
        self._check_against()

    @torch.no_grad()
    def refresh(self) -> None:
        """Take the face model's parameters again: needed only after some were replaced rather than updated in
        place (in-place updates move their version counters, and the kernel refolds). Refolds (~2 ms) only if
        something changed: the estimator calls this at every utterance start, on the event loop."""
        params, old = tuple(self.face.vit.parameters()), self._weights
        if len(params) != len(old) or any(p is not q for p, q in zip(params, old)) or self._key != self._versions():
            self._weights = params
            self._fold()

    def _versions(self) -> list[int]:
        return [p._version for p in self._weights]

    @torch.no_grad()
    def _fold(self) -> None:
        """Write the kernel's parameter block (layout: the header of vit_frame.c)."""
        v, D = self.face.vit, self.dim

        def f64(t: torch.Tensor) -> torch.Tensor:
            return t.detach().to(torch.float64)

        def fold_norm(norm: nn.LayerNorm, lin: nn.Linear) -> tuple[torch.Tensor, torch.Tensor]:
            w = f64(lin.weight)
            return w * f64(norm.weight), w @ f64(norm.bias) + f64(lin.bias)

        pe = v.patch_embed.proj
        w, b, pos, cls = (f64(t) for t in (pe.weight, pe.bias, v.pos_embed, v.cls_token))
        w = w / (255.0 * self.std.view(1, 3, 1, 1))  # (D, 3, 4, 4) on raw 0..255 pixels
        b = b - (w * (255.0 * self.mean).view(1, 3, 1, 1)).sum((1, 2, 3))
        x_init = torch.zeros(D, _PADDED_TOKENS, dtype=torch.float64)
        x_init[:, 0] = cls[0, 0] + pos[0, 0]
        x_init[:, 1 : self.tokens] = (b + pos[0, 1:]).t()
        parts = [w.permute(0, 2, 3, 1).reshape(D, -1), x_init]  # a patch's pixels in (row, column, channel) order
        q_scale = float(v.blocks[0].attn.scale) * math.log2(math.e)
        for blk in v.blocks:
            w, b = fold_norm(blk.norm1, blk.attn.qkv)
            w[:D] *= q_scale
            b[:D] *= q_scale
            w1, b1 = fold_norm(blk.norm2, blk.mlp.fc1)
            parts += [w, b, f64(blk.attn.proj.weight), f64(blk.attn.proj.bias), w1, b1, f64(blk.mlp.fc2.weight),
                      f64(blk.mlp.fc2.bias), torch.tensor([blk.norm1.eps, blk.norm2.eps], dtype=torch.float64)]
        w, b = fold_norm(v.norm, v.head)
        parts += [w, b, torch.tensor([v.norm.eps], dtype=torch.float64)]
        flat = torch.cat([p.reshape(-1) for p in parts])
        if flat.numel() != self._params.size:
            raise RuntimeError(f"ViT kernel layout: {flat.numel()} parameters packed, the kernel takes "
                               f"{self._params.size}")
        self._params[:] = flat.numpy()
        self._key = self._versions()

    def __call__(self, crop: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(50, 50, 3) RGB crop, 0..255 (uint8, as FacePrep takes it) -> ((1, face_out) embedding, (heads, 145)
        the last block's CLS attention). Inference only: dropout is off."""
        if self._key != self._versions():
            self._fold()
        a = np.ascontiguousarray(crop)
        if a.shape != (CROP, CROP, 3):
            raise ValueError(f"face crops must be ({CROP}, {CROP}, 3) RGB, got {a.shape}")
        if a.dtype != np.uint8:  # the kernel reads bytes; other pixel types take the modules, as FacePrep does
            return self._reference(a)
        emb = np.empty((1, self.face.out_dim), np.float32)
        att = np.empty((self.heads, self.tokens), np.float32)
        self.lib.frame(*self._addr, a.ctypes.data, emb.ctypes.data, att.ctypes.data)
        return torch.from_numpy(emb), torch.from_numpy(att)

    def _reference(self, crop: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """:class:`FaceViT` (in eval mode) on ``FacePrep(crop)``: the construction check, and crops that are not
        uint8."""
        x = torch.from_numpy(np.ascontiguousarray(crop)).to(torch.float32).div(255.0).movedim(-1, -3)
        x = (x - self.mean.view(3, 1, 1).float()) / self.std.view(3, 1, 1).float()
        was = self.face.training
        self.face.eval()
        try:
            with torch.no_grad():
                emb, att = self.face(x[None])
        finally:
            self.face.train(was)
        return emb, att[0]

    def _check_against(self) -> None:
        crop = np.random.default_rng(0).integers(0, 256, (CROP, CROP, 3), dtype=np.uint8)
        ref, ref_att = self._reference(crop)
        got, att = self(crop)
        if not (torch.allclose(got, ref, atol=1e-4, rtol=1e-4) and torch.allclose(att, ref_att, atol=1e-6, rtol=0)):
            raise RuntimeError("the online ViT kernel does not reproduce FaceViT: timm changed")


_PADDED_TOKENS = 152  # vit_frame.c's NP: 145 tokens padded to whole 8-float vectors


def _check_plain_vit(v: nn.Module) -> None:
    """Refuse a ViT with parts :class:`FrameViT` leaves out (layer scale, q/k norms, registers, other pooling...)."""
    identity = (nn.Identity, nn.Dropout)
    pe = v.patch_embed
    ok = (
        isinstance(v.norm_pre, identity) and isinstance(v.patch_drop, identity) and isinstance(v.fc_norm, identity)
        and isinstance(v.head_drop, identity) and isinstance(pe.norm, nn.Identity) and v.reg_token is None
        and v.cls_token is not None and not v.no_embed_class and not v.dynamic_img_size and v.global_pool == "token"
        and v.attn_pool is None and isinstance(v.norm, nn.LayerNorm) and isinstance(v.head, nn.Linear)
        and tuple(pe.proj.kernel_size) == (PATCH, PATCH) and tuple(pe.proj.stride) == (PATCH, PATCH)
        and tuple(pe.proj.padding) == (0, 0) and pe.proj.bias is not None and v.pos_embed is not None
    )
    for blk in v.blocks:
        a, m = blk.attn, blk.mlp
        plain = (blk.ls1, blk.ls2, blk.drop_path1, blk.drop_path2, a.q_norm, a.k_norm, a.norm, a.attn_drop,
                 a.proj_drop, m.norm, m.drop1, m.drop2)
        ok = ok and all(isinstance(x, identity) for x in plain) and getattr(a, "gate", None) is None
        ok = ok and isinstance(m.act, nn.GELU) and m.act.approximate == "none" and a.qkv.bias is not None
        ok = ok and isinstance(blk.norm1, nn.LayerNorm) and isinstance(blk.norm2, nn.LayerNorm)
    if not ok:
        raise RuntimeError("unexpected timm VisionTransformer layout for the online ViT kernel")


class FaceCNN(nn.Module):
    """The IAE face CNN. Returns the last convolution's output too, for Grad-CAM."""

    def __init__(self, dims: Dims) -> None:
        super().__init__()
        c1, c2, c3, c4 = dims.cnn_channels
        self.conv1 = nn.Conv2d(3, c1, 5)
        self.conv2 = nn.Conv2d(c1, c2, 5)
        self.conv3 = nn.Conv2d(c2, c3, 5)
        self.conv4 = nn.Conv2d(c3, c4, 5)
        self.drop = nn.Dropout(dims.dropout)
        side = ((CROP - 8) // 2 - 8) // 2  # 50 -> 46 -> 42 -> 21 -> 17 -> 13 -> 6
        self.fc1 = nn.Linear(c4 * side * side, dims.cnn_hidden)
        self.fc2 = nn.Linear(dims.cnn_hidden, dims.face_out)
        self.out_dim = dims.face_out

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, 50, 50) -> (N, C, 13, 13) the last convolution's output (before its tanh)."""
        x = torch.tanh(self.conv2(torch.tanh(self.conv1(x))))
        x = self.drop(F.max_pool2d(x, 2))
        return self.conv4(torch.tanh(self.conv3(x)))

    def head(self, last: torch.Tensor) -> torch.Tensor:
        x = self.drop(F.max_pool2d(torch.tanh(last), 2))
        return self.fc2(torch.tanh(self.fc1(x.flatten(1))))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, 50, 50) -> ((N, face_out), (N, C, 13, 13) last conv output, on the path to the embedding)."""
        last = self.features(x)
        return self.head(last), last


class PoseMLP(nn.Module):
    def __init__(self, dims: Dims) -> None:
        super().__init__()
        self.fc1 = nn.Linear(POSE_DIM, dims.pose_hidden)
        self.fc2 = nn.Linear(dims.pose_hidden, dims.pose_out)
        self.out_dim = dims.pose_out

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.fc2(torch.tanh(self.fc1(p)))


# -- fusion ----------------------------------------------------------------------------------------------------------
class AttentionFusion(nn.Module):
    """M2: one scorer shared by face and pose; softmax over the two scores weighs their sum."""

    def __init__(self, dims: Dims, face_dim: int, pose_dim: int) -> None:
        super().__init__()
        if face_dim != pose_dim:
            raise ValueError(f"attention fusion needs equal face and pose sizes, got {face_dim} and {pose_dim}")
        self.inner = nn.Linear(face_dim, dims.fusion_inner)
        self.score = nn.Linear(dims.fusion_inner, 1)
        self.out_dim = face_dim

    def forward(self, f: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., d) face and pose -> ((..., d) fused, (..., 2) weights (s_face, s_pose))."""
        scores = self.score(F.relu(self.inner(torch.stack((f, p), dim=-2)))).squeeze(-1)
        s = scores.softmax(dim=-1)
        return s[..., :1] * f + s[..., 1:] * p, s


class ConcatFusion(nn.Module):
    def __init__(self, face_dim: int, pose_dim: int) -> None:
        super().__init__()
        self.out_dim = face_dim + pose_dim

    def forward(self, f: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, None]:
        return torch.cat((f, p), dim=-1), None


# -- temporal --------------------------------------------------------------------------------------------------------
class RecurrentAttention(nn.Module):
    """M3: queries through a GRU; its last state scores every frame's key; the values are summed with those scores.

    The online path uses :meth:`project` and :meth:`step` once per frame and :meth:`readout` per estimate; the
    sequence path (:meth:`forward`) is the same operations on the whole sequence at once.
    """

    def __init__(self, dims: Dims, in_dim: int) -> None:
        super().__init__()
        self.W_Q = nn.Linear(in_dim, dims.qk)
        self.W_K = nn.Linear(in_dim, dims.qk)
        self.W_V = nn.Linear(in_dim, dims.values)
        self.gru = nn.GRU(dims.qk, dims.qk, batch_first=True)
        self.out = nn.Linear(dims.values, N_CLASSES)
        self.hidden = dims.qk
        self.scale = 1.0 / math.sqrt(dims.qk)

    def project(self, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, k, d) -> queries tanh(W_Q r), keys, values."""
        return torch.tanh(self.W_Q(r)), self.W_K(r), self.W_V(r)

    def step(self, q: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """Advance the GRU: (B, n, qk) new queries, (B, qk) state -> (B, n, qk) states after each of them."""
        states, _ = self.gru(q, h.unsqueeze(0).contiguous())
        return states

    def readout(self, h: torch.Tensor, K: torch.Tensor, V: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Last state (B, qk), keys (B, k, qk), values (B, k, v) -> (logits (B, 3), frame weights c (B, k))."""
        c = (torch.bmm(K, h.unsqueeze(-1)).squeeze(-1) * self.scale).softmax(dim=-1)  # bmm: einsum's own cost
        u = torch.tanh(torch.bmm(c.unsqueeze(1), V).squeeze(1))  # is most of an estimate's
        return self.out(u), c

    def forward(self, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q, K, V = self.project(r)
        h0 = r.new_zeros(r.shape[0], self.hidden)
        return self.readout(self.step(q, h0)[:, -1], K, V)


class GRUHead(nn.Module):
    """The IAE recurrent part: GRU, last state, dropout, FC, tanh, FC."""

    def __init__(self, dims: Dims, in_dim: int) -> None:
        super().__init__()
        self.gru = nn.GRU(in_dim, dims.gru_hidden, batch_first=True)
        self.drop = nn.Dropout(dims.dropout)
        self.fc = nn.Linear(dims.gru_hidden, dims.head_hidden)
        self.out = nn.Linear(dims.head_hidden, N_CLASSES)
        self.hidden = dims.gru_hidden

    def step(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        states, _ = self.gru(x, h.unsqueeze(0).contiguous())
        return states

    def readout(self, h: torch.Tensor) -> torch.Tensor:
        return self.out(torch.tanh(self.fc(self.drop(h))))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        h0 = x.new_zeros(x.shape[0], self.hidden)
        return self.readout(self.step(x, h0)[:, -1]), None


# -- the network -----------------------------------------------------------------------------------------------------
class AddresseeNet(nn.Module):
    """Face model + pose MLP + fusion + temporal model. ``forward(faces, poses)`` -> :class:`AddresseeOutput`.

    faces: (B, k, 3, 50, 50) crops normalised with the face statistics; poses: (B, k, 54).
    """

    def __init__(self, face: FaceKind, fusion: FusionKind, temporal: TemporalKind, dims: Dims) -> None:
        super().__init__()
        self.variant = (face, fusion, temporal)
        self.name = variant_name(face, fusion, temporal)
        self.dims = dims
        self.face: FaceViT | FaceCNN = FaceViT(dims) if face == "vit" else FaceCNN(dims)
        self.pose = PoseMLP(dims)
        self.fusion: AttentionFusion | ConcatFusion = (
            AttentionFusion(dims, self.face.out_dim, self.pose.out_dim) if fusion == "attention"
            else ConcatFusion(self.face.out_dim, self.pose.out_dim)
        )
        self.temporal: RecurrentAttention | GRUHead = (
            RecurrentAttention(dims, self.fusion.out_dim) if temporal == "attention"
            else GRUHead(dims, self.fusion.out_dim)
        )

    def embed(self, faces: torch.Tensor, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Per-frame work, any leading shape (..., 3, 50, 50) / (..., 54) -> (fused r, modality weights, saliency in)."""
        lead = faces.shape[:-3]
        flat = faces.reshape(-1, *faces.shape[-3:])
        if isinstance(self.face, FaceCNN):  # reshape first, so the returned activations are on the gradient's path
            sal = self.face.features(flat)
            sal = sal.reshape(*lead, *sal.shape[1:])
            f = self.face.head(sal.reshape(-1, *sal.shape[len(lead):]))
        else:
            f, sal = self.face(flat)
            sal = sal.reshape(*lead, *sal.shape[1:])
        p = self.pose(poses.reshape(-1, POSE_DIM))
        r, s = self.fusion(f, p)
        r = r.reshape(*lead, -1)
        s = None if s is None else s.reshape(*lead, 2)
        return r, s, sal

    def forward(self, faces: torch.Tensor, poses: torch.Tensor) -> AddresseeOutput:
        if faces.dim() != 5 or faces.shape[2:] != (3, CROP, CROP):
            raise ValueError(f"faces must be (B, k, 3, {CROP}, {CROP}), got {tuple(faces.shape)}")
        if poses.shape != (*faces.shape[:2], POSE_DIM):
            raise ValueError(f"poses must be (B, k, {POSE_DIM}) matching faces, got {tuple(poses.shape)}")
        r, s, sal = self.embed(faces, poses)
        logits, c = self.temporal(r)
        return AddresseeOutput(F.log_softmax(logits, dim=-1), sal, s, c)


def build_model(
    face: FaceKind = "vit",
    fusion: FusionKind = "attention",
    temporal: TemporalKind = "attention",
    dims: Dims | None = None,
) -> AddresseeNet:
    """One of the eight networks. ``build_model()`` is the XAE; ``build_model("cnn", "concat", "gru")`` the IAE."""
    for what, value, allowed in (("face", face, ("vit", "cnn")), ("fusion", fusion, ("attention", "concat")),
                                 ("temporal", temporal, ("attention", "gru"))):
        if value not in allowed:
            raise ValueError(f"{what} must be one of {allowed}, got {value!r}")
    return AddresseeNet(face, fusion, temporal, dims or default_dims(face, fusion, temporal))


def build_named(name: str, dims: Dims | None = None) -> AddresseeNet:
    """``build_named("xae")``: a network by its name in :data:`VARIANTS`."""
    if name not in VARIANTS:
        raise ValueError(f"unknown network {name!r}; one of {', '.join(VARIANTS)}")
    return build_model(*VARIANTS[name], dims=dims)


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
