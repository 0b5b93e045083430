"""Make the packaged default XAE checkpoint (plugins/addressee/default_checkpoint.pt) from generated data only.

    .venv/bin/python tools/make_default_checkpoint.py            # render, train, write the checkpoint
    .venv/bin/python tools/make_default_checkpoint.py --compare  # also score it against `geometric` on real faces

Data: scikit-image's public-domain astronaut photograph with its head turned by the demo scene's cylinder warp
(tools/make_demo_scene.py ``person_sprite`` and ``turned``), yaw -60..60 degrees, at three sizes, plain and mirrored, placed on a
640x480 canvas. Every rendering goes through the real vision pipeline (mediapipe BlazeFace + Pose, the paper's crop),
so crops and poses are what the runtime computes. Labels follow the head's yaw: |yaw| <= 10 ROBOT, yaw <= -25
LEFT (turned toward the image's left = the robot's left), yaw >= 25 RIGHT; 10-frame sequences wander around a yaw
of their class. It is ONE synthetic face, never a conversation: the checkpoint says so in its ``training`` entry.

Reproducible: fixed seeds, single-threaded torch. Needs scikit-image and mediapipe (tool-only dependencies).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "plugins" / "addressee" / "default_checkpoint.pt"
TESTDATA = ROOT.parent / "shared" / "testdata"
SEED = 20251
YAWS = tuple(range(-60, 61, 3))
SCALES = (0.45, 0.6, 0.8)
W, H = 640, 480
ROBOT_MAX, SIDE_MIN = 10.0, 25.0
CLASS_YAWS = {0: (-ROBOT_MAX, ROBOT_MAX), 1: (-60.0, -SIDE_MIN), 2: (SIDE_MIN, 60.0)}  # ROBOT, LEFT, RIGHT


def _demo_scene():
    spec = importlib.util.spec_from_file_location("make_demo_scene", ROOT / "tools" / "make_demo_scene.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["make_demo_scene"] = mod
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def perceiver():
    from robot_runtime_plugins.vision.perception import PerceptionConfig, build_perceiver
    from robot_runtime_plugins.vision.pipeline import Perceiver
    from robot_runtime_plugins.vision.sort import Sort

    p = build_perceiver(PerceptionConfig())
    return Perceiver(p.detector, p.pose, Sort(1, 0, 0.3))  # min_hits 0: every still image reports its face


def person(per, image: np.ndarray):
    """(crop, pose) of the largest face in the image, or None."""
    from robot_runtime_plugins.vision.pipeline import to_message

    msg = to_message(per.process(image), 0, 0.0)
    people = [p for p in msg.people if p.pose is not None and p.crop is not None]
    if not people:
        return None
    best = max(people, key=lambda p: (p.box.x2 - p.box.x1) * (p.box.y2 - p.box.y1))
    return best.crop, best.pose


def render_bank(log=print) -> dict[tuple[int, float, bool], tuple[np.ndarray, np.ndarray]]:
    """(yaw, scale, mirrored) -> (crop, pose) for every rendering the pipeline found a face and pose in."""
    import cv2

    scene = _demo_scene()
    sprite = scene.person_sprite()
    per = perceiver()
    bank = {}
    bg = np.full((H, W, 3), 200.0, np.float32) * np.linspace(0.85, 1.0, W, dtype=np.float32)[None, :, None]
    for mirror in (False, True):
        for scale in SCALES:
            for yaw in YAWS:
                rgb, alpha = scene.turned(sprite, sprite.rgb, -yaw if mirror else yaw)
                if mirror:
                    rgb, alpha = rgb[:, ::-1], alpha[:, ::-1]
                size = (int(rgb.shape[1] * scale), int(rgb.shape[0] * scale))
                rgb = cv2.resize(np.ascontiguousarray(rgb), size, interpolation=cv2.INTER_AREA)
                alpha = cv2.resize(np.ascontiguousarray(alpha), size, interpolation=cv2.INTER_AREA)[..., None]
                canvas = bg.copy()
                h, w = min(rgb.shape[0], H - 40), rgb.shape[1]
                ox = (W - w) // 2
                region = canvas[40:40 + h, ox:ox + w]
                region[:] = rgb[:h] * alpha[:h] + region * (1 - alpha[:h])
                found = person(per, np.clip(canvas, 0, 255).astype(np.uint8))
                if found is not None:
                    bank[(yaw, scale, mirror)] = found
    per.close()
    log(f"bank: {len(bank)} of {2 * len(SCALES) * len(YAWS)} renderings with a face and a pose")
    return bank


def sequences(bank, n: int, seed: int, variants: list[tuple[float, bool]]):
    from robot_runtime_plugins.training.dataset import BLOCK, Sequences

    rng = np.random.default_rng(seed)
    seqs = Sequences()
    avail = {(v, c): [y for y in YAWS if (y, *v) in bank and CLASS_YAWS[c][0] <= y <= CLASS_YAWS[c][1]]
             for v in variants for c in CLASS_YAWS}
    for i in range(n):
        label = i % 3
        usable = [v for v in variants if avail[(v, label)]]
        scale, mirror = usable[rng.integers(len(usable))]
        keys = avail[((scale, mirror), label)]
        lo, hi = CLASS_YAWS[label]
        centre = rng.uniform(lo, hi)
        frames_c, frames_p = [], []
        for _ in range(BLOCK):
            want = float(np.clip(centre + rng.normal(0, 3), lo, hi))
            yaw = min(keys, key=lambda y: abs(y - want))
            c, p = bank[(yaw, scale, mirror)]
            pose = np.array(p, np.float32)
            present = pose.reshape(18, 3)[:, 2] > 0
            jitter = np.zeros((18, 3), np.float32)
            jitter[present, :2] = rng.normal(0, 0.003, (int(present.sum()), 2))
            frames_c.append(c)
            frames_p.append(pose + jitter.reshape(54))
        seqs.faces.append(np.stack(frames_c))
        seqs.poses.append(np.stack(frames_p))
        seqs.labels.append(label)
        seqs.groups.append(f"scale{scale}{'-mirrored' if mirror else ''}")
        seqs.utterances.append(i)
        seqs.times.append(np.arange(BLOCK) * 0.08)
        seqs.real.append(BLOCK)
    return seqs


def train(work: Path, epochs: int, n_train: int, gamma: float = 0.85, log=print):
    import torch

    from robot_runtime_plugins.training.dataset import Dataset, write_dataset
    from robot_runtime_plugins.training.train import OptimConfig, fit, load_config, predict

    torch.set_num_threads(1)
    cache = work / "bank.npz"
    if cache.is_file():
        z = np.load(cache)
        bank = {(int(y), float(sc), bool(m)): (c, p) for y, sc, m, c, p in
                zip(z["yaw"], z["scale"], z["mirror"], z["crops"], z["poses"])}
    else:
        bank = render_bank(log)
        work.mkdir(parents=True, exist_ok=True)
        keys = sorted(bank)
        np.savez(cache, yaw=[k[0] for k in keys], scale=[k[1] for k in keys], mirror=[k[2] for k in keys],
                 crops=np.stack([bank[k][0] for k in keys]), poses=np.stack([bank[k][1] for k in keys]))
    log("bank per (scale, mirrored): " + ", ".join(
        f"{s}/{m}: {sum(1 for k in bank if k[1:] == (s, m))}" for s in SCALES for m in (False, True)))
    variants = [(s, m) for s in SCALES for m in (False, True)]
    write_dataset(work / "train", sequences(bank, n_train, SEED, variants), source="generated astronaut head turns")
    write_dataset(work / "test", sequences(bank, 150, SEED + 1, variants), source="generated astronaut head turns")
    tr, te = Dataset(work / "train"), Dataset(work / "test")
    cfg = load_config(None, "xae", {"epochs": epochs, "batch_size": 8, "seed": SEED})
    optim = {part: OptimConfig("adam", 3e-4 if part == "face" else 3e-3, gamma) for part in cfg.optim}
    cfg = replace(cfg, optim=optim, augment=replace(cfg.augment, rotation_deg=10.0))
    model, hist = fit(tr, cfg, val=te, progress=True)
    acc = float((predict(model, te).argmax(1) == te.labels).mean())
    return model, hist, cfg, acc, len(tr), len(te)


# Frames of the hamilton clip labelled by eye: head turned toward the image's left (LEFT) or facing the camera.
HAMILTON = ((2.25, "LEFT"), (5.25, "LEFT"), (6.05, "ROBOT"), (6.45, "ROBOT"), (7.65, "LEFT"), (7.85, "LEFT"))


def real_faces(log=print) -> list[tuple[str, int, list[np.ndarray], list[np.ndarray]]]:
    """Checkable real faces: (name, true label, crops, poses), each still repeated for 10 frames; every image also
    mirrored (LEFT and RIGHT swapped)."""
    import cv2

    from robot_runtime.topics import CLASSES

    per = perceiver()
    out = []
    stills = [("astronaut facing the camera", "images/skimage_astronaut.png"),
              ("two people facing the camera", "images/face_recognition_two_people.jpg")]
    for name, rel in stills:
        path = TESTDATA / rel
        if not path.is_file():
            continue
        img = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
        for flip in (False, True):
            im = np.ascontiguousarray(img[:, ::-1]) if flip else img
            from robot_runtime_plugins.vision.pipeline import to_message

            msg = to_message(per.process(im), 0, 0.0)
            for k, p in enumerate(q for q in msg.people if q.pose is not None):
                out.append((f"{name}{' (mirrored)' if flip else ''} #{k}", 0, [p.crop] * 10, [p.pose] * 10))
    clip = TESTDATA / "video" / "face_recognition_short_hamilton_clip.mp4"
    if clip.is_file():
        from robot_runtime.hardware.media import VideoReader
        from robot_runtime_plugins.vision.pipeline import to_message

        todo = dict(HAMILTON)
        for t, img in VideoReader(clip):
            hit = next((w for w in todo if abs(t - w) < 0.017), None)
            if hit is None:
                continue
            label = todo.pop(hit)
            for flip in (False, True):
                im = np.ascontiguousarray(img[:, ::-1]) if flip else img
                msg = to_message(per.process(im), 0, 0.0)
                people = [q for q in msg.people if q.pose is not None]
                if people:
                    lab = {"LEFT": "RIGHT", "RIGHT": "LEFT"}.get(label, label) if flip else label
                    out.append((f"hamilton clip t={hit:.2f}s{' (mirrored)' if flip else ''}", CLASSES.index(lab),
                                [people[0].crop] * 10, [people[0].pose] * 10))
    per.close()
    log(f"real faces: {len(out)} checkable sequences")
    return out


def compare(ckpt: Path, log=print) -> dict[str, object]:
    from robot_runtime.topics import CLASSES
    from robot_runtime_plugins.addressee.checkpoint import load_checkpoint
    from robot_runtime_plugins.addressee.geometric import GeometricEstimator
    from robot_runtime_plugins.addressee.online import FacePrep, OnlineEstimator

    model, info = load_checkpoint(ckpt, expect="xae")
    rows = []
    for name, label, crops, poses in real_faces(log):
        row = {"face": name, "true": CLASSES[label]}
        for est_name, est in (("xae", OnlineEstimator(model, FacePrep(info.face_mean, info.face_std), saliency=False)),
                              ("geometric", GeometricEstimator())):
            est.reset()
            for c, p in zip(crops, poses):
                est.add_frame(c, p)
            r = est.estimate()
            row[est_name] = CLASSES[int(np.argmax(r.probs))]
            row[f"{est_name}_p_true"] = round(float(r.probs[label]), 3)
        rows.append(row)
        log(json.dumps(row))
    summary = {e: sum(r[e] == r["true"] for r in rows) for e in ("xae", "geometric")}
    return {"faces": len(rows), "correct": summary, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--work", default="/tmp/default_checkpoint_data", help="folder for the generated datasets")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--sequences", type=int, default=360)
    ap.add_argument("--gamma", type=float, default=0.85, help="learning-rate decay per epoch, every part")
    ap.add_argument("--compare", action="store_true", help="score the checkpoint and `geometric` on real faces")
    ap.add_argument("--compare-only", action="store_true", help="only the comparison, with the existing checkpoint")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    out = Path(a.out)
    if not a.compare_only:
        from robot_runtime_plugins.addressee.checkpoint import save_checkpoint
        from robot_runtime_plugins.training.train import training_record
        from robot_runtime_plugins.training.dataset import Dataset

        t0 = time.perf_counter()
        model, hist, cfg, acc, n_tr, n_te = train(Path(a.work), a.epochs, a.sequences, a.gamma)
        rec = training_record(Dataset(Path(a.work) / "train"), cfg, hist, data=(
            "SYNTHETIC ONLY: one public-domain face (scikit-image astronaut) with generated head turns, "
            "labels from head yaw; never trained on real conversations (tools/make_default_checkpoint.py)"))
        rec["dataset"] = "generated by tools/make_default_checkpoint.py"
        rec["recipe_note"] = (f"Adam 3e-3 (ViT 3e-4), gamma {cfg.optim['face'].gamma:g}, batch 8, rotation 10 deg: not the paper's rates, which "
                              "need thousands of steps; the other augmentations as the paper")
        rec["synthetic_test_accuracy"] = round(acc, 4)
        rec["synthetic_test_sequences"] = n_te
        save_checkpoint(model, out, training=rec)
        print(f"wrote {out}: synthetic held-out accuracy {100 * acc:.1f} % on {n_te} sequences "
              f"({n_tr} training sequences, {time.perf_counter() - t0:.0f} s)")
    if a.compare or a.compare_only:
        import torch

        from robot_runtime_plugins.addressee.checkpoint import read_checkpoint

        result = compare(out)
        c = result["correct"]
        raw = read_checkpoint(out)  # record the check in the checkpoint itself
        raw["training"]["real_faces_check"] = (
            f"argmax right on {c['xae']} of {result['faces']} real faces (testdata stills and hamilton-clip frames "
            f"labelled by eye, plain and mirrored); the geometric estimator: {c['geometric']}")
        torch.save(raw, out)
        print(json.dumps({"faces": result["faces"], "correct": c}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
