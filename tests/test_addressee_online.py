"""Online inference equals full-sequence inference at every estimate point; the saliency it publishes is the
attention the ViT really computed (and Grad-CAM for the CNN), on random and on real face crops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from robot_runtime_plugins.addressee.models import VARIANTS, build_named
from robot_runtime_plugins.addressee.online import FacePrep, OnlineEstimator, estimate_full


pytestmark = pytest.mark.usefixtures("one_torch_thread")


TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
ASTRONAUT = TESTDATA / "images" / "skimage_astronaut.png"
FACE_BOX = (160, 50, 270, 160)  # x1, y1, x2, y2 of the face in the 512x512 portrait


def random_frames(k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (k, 50, 50, 3), dtype=np.uint8), rng.uniform(-1, 1, (k, 54)).astype(np.float32)


def astronaut_frames(k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """k augmented 50x50 crops of the astronaut's face (box shifted, rotated, brightened, sometimes flipped) and
    poses around her face joints."""
    cv2 = pytest.importorskip("cv2")
    if not ASTRONAUT.is_file():
        pytest.skip(f"test data not found: {ASTRONAUT} (the shared testdata folder beside the repository)")
    image = cv2.cvtColor(cv2.imread(str(ASTRONAUT)), cv2.COLOR_BGR2RGB)
    rng = np.random.default_rng(seed)
    crops, poses = [], []
    base = np.zeros((18, 3), np.float32)
    for j, (x, y) in {0: (223, 128), 14: (205, 103), 15: (249, 112), 16: (190, 107), 17: (268, 123)}.items():
        base[j] = (x / 256 - 1, y / 256 - 1, 1.0)
    for _ in range(k):
        dx, dy = rng.integers(-6, 7, 2)
        x1, y1, x2, y2 = FACE_BOX
        crop = image[y1 + dy : y2 + dy, x1 + dx : x2 + dx]
        m = cv2.getRotationMatrix2D((crop.shape[1] / 2, crop.shape[0] / 2), float(rng.uniform(-15, 15)), 1.0)
        crop = cv2.warpAffine(crop, m, (crop.shape[1], crop.shape[0]), borderMode=cv2.BORDER_REFLECT)
        crop = cv2.resize(crop, (50, 50), interpolation=cv2.INTER_LINEAR)
        crop = np.clip(crop.astype(np.float32) * rng.uniform(0.7, 1.3), 0, 255).astype(np.uint8)
        crops.append(crop[:, ::-1] if rng.random() < 0.3 else crop)
        pose = base.copy()
        pose[:, :2] += rng.normal(0, 0.01, (18, 2)) * (pose[:, 2:] > 0)
        poses.append(pose.ravel())
    return np.ascontiguousarray(np.stack(crops)), np.stack(poses)


def check_incremental(name: str, crops: np.ndarray, poses: np.ndarray, block: int = 10) -> int:
    torch.manual_seed(0)
    model = build_named(name).eval()
    online = OnlineEstimator(model)
    checked = 0
    for t in range(len(crops)):
        online.add_frame(crops[t], poses[t])
        n = t + 1
        if n % block and n != len(crops):  # every block, and the final estimate at the end
            continue
        got, full = online.estimate(), estimate_full(model, crops[:n], poses[:n])
        np.testing.assert_allclose(got.probs, full["probs"], atol=1e-5, rtol=0)
        for key in ("frame_weights", "modality_weights"):
            if full[key] is None:
                assert getattr(got, key) is None
            else:
                np.testing.assert_allclose(getattr(got, key), full[key], atol=1e-5, rtol=0)
        checked += 1
    return checked


@pytest.mark.parametrize("name", list(VARIANTS))
def test_incremental_equals_full_sequence_on_random_crops(name: str) -> None:
    crops, poses = random_frames(25, seed=1)
    assert check_incremental(name, crops, poses) == 3  # after 10, 20, and the final one at 25


@pytest.mark.parametrize("name", ["xae", "iae", "m1m3"])
def test_incremental_equals_full_sequence_on_real_face_crops(name: str) -> None:
    crops, poses = astronaut_frames(33)
    assert check_incremental(name, crops, poses) == 4


def test_an_earlier_estimate_point_is_the_prefix_of_the_utterance() -> None:
    crops, poses = random_frames(20, seed=2)
    model = build_named("xae").eval()
    online = OnlineEstimator(model)
    for c, p in zip(crops, poses):
        online.add_frame(c, p)
    np.testing.assert_allclose(online.estimate(12).probs, estimate_full(model, crops[:12], poses[:12])["probs"], atol=1e-5)
    with pytest.raises(ValueError, match="21 frames: 20 seen"):
        online.estimate(21)


def vit_attention_by_hook(model: torch.nn.Module, crop: np.ndarray) -> tuple[torch.Tensor, float, float]:
    """Run timm's own, unmodified ViT forward with a hook on the last block's attention; recompute that block's
    softmax from the hook's input with the block's qkv and scale, checked to reproduce the attention's real output.
    Returns the attention (heads, 145, 145), the reconstruction error, and how far timm's embedding is from ours."""
    face = model.face
    attn = face.vit.blocks[-1].attn
    seen: dict[str, torch.Tensor] = {}

    def hook(mod: torch.nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        x = inp[0]
        B, N, C = x.shape
        q, k, v = mod.qkv(x).reshape(B, N, 3, mod.num_heads, mod.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
        a = ((q * mod.scale) @ k.transpose(-2, -1)).softmax(-1)
        seen["a"], seen["err"] = a[0], (mod.proj((a @ v).transpose(1, 2).reshape(B, N, C)) - out).abs().max()

    x = FacePrep()(crop)[None]
    handle = attn.register_forward_hook(hook)
    try:
        with torch.no_grad():
            timm_embedding = face.vit(x)
    finally:
        handle.remove()
    with torch.no_grad():
        ours = face(x)[0]
    return seen["a"], float(seen["err"]), float((timm_embedding - ours).abs().max())


def test_published_attention_map_is_the_softmax_the_vit_computed() -> None:
    crops, poses = astronaut_frames(10, seed=3)
    model = build_named("xae").eval()
    assert model.face.vit.blocks[-1].attn.scale == pytest.approx(7 ** -0.5)  # head dim 42 / 6 = 7
    online = OnlineEstimator(model)
    for c, p in zip(crops, poses):
        online.add_frame(c, p)
    result = online.estimate()
    j = result.saliency_frame
    assert j == int(np.argmax(result.frame_weights))
    assert np.array_equal(result.crop, crops[j])
    a, err, embedding_gap = vit_attention_by_hook(model, crops[j])
    assert err < 1e-5  # this softmax is what timm's block multiplied its values with
    assert embedding_gap < 1e-5  # and the CLS-only last block gives timm's embedding
    assert a.shape == (6, 145, 145)
    cls = a[:, 0, :]
    torch.testing.assert_close(cls.sum(-1), torch.ones(6), atol=1e-6, rtol=0)  # per head, over all 145 tokens
    expected = cls[:, 1:].mean(0).reshape(12, 12).numpy()
    got = result.saliency[:48, :48].reshape(12, 4, 12, 4)
    assert np.allclose(got.max((1, 3)), got.min((1, 3)))  # constant over each 4x4 patch
    np.testing.assert_allclose(got[:, 0, :, 0], expected, atol=1e-6)  # the 144 patch entries, kept
    assert not result.saliency[48:].any() and not result.saliency[:, 48:].any()


def test_online_grad_cam_equals_grad_cam_through_the_whole_sequence() -> None:
    crops, poses = astronaut_frames(12, seed=4)
    model = build_named("iae").eval()
    online = OnlineEstimator(model)
    for c, p in zip(crops, poses):
        online.add_frame(c, p)
    result = online.estimate()
    assert result.saliency_frame == 11  # no frame weights: the latest frame
    prep = FacePrep()
    out = model(prep(crops)[None], torch.from_numpy(poses)[None])
    cls = int(out.log_probs[0].argmax())
    score = out.log_probs[0, cls]
    (g,) = torch.autograd.grad(score, out.saliency_inputs)
    acts = out.saliency_inputs.detach()[0, 11]
    cam = torch.relu((g[0, 11].mean((1, 2), keepdim=True) * acts).sum(0))
    up = torch.nn.functional.interpolate(cam[None, None], size=(50, 50), mode="bilinear", align_corners=False)[0, 0]
    np.testing.assert_allclose(result.saliency, (up / up.max()).numpy(), atol=1e-4)


# -- the fast path (FrameViT kernel + vector-sized small layers) against the modules ------------------------------
def module_path(model: torch.nn.Module, prep: FacePrep | None = None) -> OnlineEstimator:
    """The estimator without its ViT kernel: every frame through ``model.embed`` and the temporal modules."""
    est = OnlineEstimator(model, prep)
    est._kernel = None
    return est


@pytest.mark.parametrize("name", ["xae", "m1", "m1m2", "m1m3"])
def test_fast_path_equals_the_module_path_frame_by_frame(name: str) -> None:
    """Every cached per-frame quantity (r, K, V, GRU state, modality weights, attention rows) of the fast path is the
    modules' own, to float32 rounding, on real face crops."""
    crops, poses = astronaut_frames(12, seed=5)
    torch.manual_seed(1)
    model = build_named(name).eval()
    fast, slow = OnlineEstimator(model), module_path(model)
    assert fast._kernel is not None
    for c, p in zip(crops, poses):
        fast.add_frame(c, p)
        slow.add_frame(c, p)
    for rows in ("_r", "_h", "_k", "_v", "_s", "_att"):
        a, b = getattr(fast, rows), getattr(slow, rows)
        assert a.n == b.n
        torch.testing.assert_close(a[:], b[:], atol=1e-5, rtol=0)
    got, want = fast.estimate(), slow.estimate()
    np.testing.assert_allclose(got.probs, want.probs, atol=1e-6, rtol=0)
    np.testing.assert_allclose(got.saliency, want.saliency, atol=1e-7, rtol=0)


def test_vit_kernel_uses_the_checkpoint_face_statistics() -> None:
    """The kernel folds the normalisation into the patch embedding: with other statistics it must still equal the
    face model on FacePrep's output for those statistics."""
    from robot_runtime_plugins.addressee.models import FrameViT

    crops, _ = astronaut_frames(4, seed=6)
    model = build_named("xae").eval()
    prep = FacePrep((0.3, 0.5, 0.7), (0.1, 0.2, 0.3))
    kernel = FrameViT(model.face, prep.mean, prep.std)
    for crop in crops:
        with torch.no_grad():
            want, want_att = model.face(prep(crop)[None])
        got, att = kernel(crop)
        torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
        torch.testing.assert_close(att, want_att[0], atol=1e-6, rtol=0)
        torch.testing.assert_close(att.sum(-1), torch.ones(6), atol=1e-6, rtol=0)


@pytest.mark.parametrize("scores", ["huge", "all very negative"])
def test_vit_kernel_softmax_holds_for_extreme_scores(scores: str) -> None:
    """The kernel's softmax shifts by the maximum: scores whose plain exponentials overflow (x100 weights) or
    underflow (q . k ~ -700 for every pair) give FaceViT's numbers, finite, rows summing to 1."""
    from robot_runtime_plugins.addressee.models import FrameViT

    crops, _ = astronaut_frames(2, seed=10)
    torch.manual_seed(2)
    model = build_named("xae").eval()
    prep = FacePrep()
    kernel = FrameViT(model.face, prep.mean, prep.std)
    qkv, d = model.face.vit.blocks[2].attn.qkv, model.face.vit.embed_dim
    with torch.no_grad():  # in place: the kernel refolds on its own
        if scores == "huge":
            qkv.weight.mul_(100.0)
        else:
            qkv.bias[:d].fill_(10.0)
            qkv.bias[d : 2 * d].fill_(-10.0)
    for crop in crops:
        got, att = kernel(crop)
        with torch.no_grad():
            want, want_att = model.face(prep(crop)[None])
        assert torch.isfinite(got).all()
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(att, want_att[0], atol=1e-6, rtol=0)
        torch.testing.assert_close(att.sum(-1), torch.ones(6), atol=1e-6, rtol=0)


def test_without_a_compiler_the_estimator_uses_the_modules(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    """No C compiler (and nothing cached): one warning that says why, and the module path's numbers."""
    from robot_runtime_plugins.addressee import vit_native

    monkeypatch.setenv("ROBOT_RUNTIME_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-compiler")
    vit_native.load.cache_clear()
    try:
        model = build_named("xae").eval()
        with pytest.warns(UserWarning, match="no C compiler .'no-such-compiler' not found"):
            est = OnlineEstimator(model)
        assert est._kernel is None
        crops, poses = random_frames(3, seed=4)
        for c, p in zip(crops, poses):
            est.add_frame(c, p)
        np.testing.assert_allclose(est.estimate().probs, estimate_full(model, crops, poses)["probs"], atol=1e-6)
    finally:
        vit_native.load.cache_clear()
    assert list(tmp_path.iterdir()) == []


def test_fast_path_follows_weights_loaded_after_it_was_built() -> None:
    """load_state_dict after the estimator exists (in-place copies): the folded patch embedding is rebuilt, the views
    see the new weights, and the estimate is still the full-sequence one of the loaded model."""
    crops, poses = random_frames(10, seed=7)
    model = build_named("xae").eval()
    online = OnlineEstimator(model)
    torch.manual_seed(123)
    model.load_state_dict(build_named("xae").state_dict())
    for c, p in zip(crops, poses):
        online.add_frame(c, p)
    full = estimate_full(model, crops, poses)
    np.testing.assert_allclose(online.estimate().probs, full["probs"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(online.estimate().frame_weights, full["frame_weights"], atol=1e-5, rtol=0)


def test_fast_path_refuses_bad_frames_with_the_module_path_messages() -> None:
    online = OnlineEstimator(build_named("xae").eval())
    with pytest.raises(ValueError, match=r"face crops must be \(\.\.\., 50, 50, 3\) RGB, got \(50, 50\)"):
        online.add_frame(np.zeros((50, 50), np.uint8), np.zeros(54, np.float32))
    with pytest.raises(ValueError, match=r"pose must be \(54,\), got \(53,\)"):
        online.add_frame(np.zeros((50, 50, 3), np.uint8), np.zeros(53, np.float32))
    assert online.n_frames == 0


def test_long_utterance_grows_the_caches_and_a_reset_leaves_earlier_results_alone() -> None:
    from robot_runtime_plugins.addressee.online import _Rows

    rows = _Rows(3, capacity=2)
    for i in range(5):
        rows.append(torch.full((1, 3), float(i)))
    assert rows.n == 5 and torch.equal(rows[:, 0], torch.arange(5.0))

    crops, poses = random_frames(6, seed=8)
    online = OnlineEstimator(build_named("xae").eval())
    for c, p in zip(crops[:3], poses[:3]):
        online.add_frame(c, p)
    first = online.estimate()
    kept = first.modality_weights.copy()
    online.reset()
    for c, p in zip(crops[3:], poses[3:]):
        online.add_frame(c, p)
    assert np.array_equal(first.modality_weights, kept)  # its own copy, not a view of the reused cache


def test_fast_path_takes_replaced_parameters_at_reset() -> None:
    """Parameters replaced by new objects (not updated in place) are taken at the next utterance (reset)."""
    crops, poses = random_frames(10, seed=9)
    model = build_named("xae").eval()
    online = OnlineEstimator(model)
    torch.manual_seed(5)
    fc1, pose_fc2 = model.face.vit.blocks[2].mlp.fc1, model.pose.fc2
    fc1.weight = torch.nn.Parameter(torch.randn_like(fc1.weight) * 0.3)
    pose_fc2.weight = torch.nn.Parameter(torch.randn_like(pose_fc2.weight) * 0.3)
    online.reset()
    for c, p in zip(crops, poses):
        online.add_frame(c, p)
    full = estimate_full(model, crops, poses)
    np.testing.assert_allclose(online.estimate().probs, full["probs"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(online.estimate().modality_weights, full["modality_weights"], atol=1e-5, rtol=0)


def test_vit_kernel_takes_float_crops_as_faceprep_does() -> None:
    """The kernel reads uint8 pixels; a float crop (0..255, with fractions) gives FaceViT's numbers on FacePrep's
    output, not those of a truncated copy."""
    from robot_runtime_plugins.addressee.models import FrameViT

    crops, _ = astronaut_frames(1, seed=3)
    crop = crops[0].astype(np.float32) + 0.5
    model = build_named("xae").eval()
    prep = FacePrep()
    got, att = FrameViT(model.face, prep.mean, prep.std)(crop)
    with torch.no_grad():
        want, want_att = model.face(prep(crop)[None])
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
    torch.testing.assert_close(att, want_att[0], atol=1e-7, rtol=0)
