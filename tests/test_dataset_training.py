"""The dataset format, how utterances become 10-frame blocks, the Vernissage-style builder and the flip augmentation."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from robot_runtime.errors import UserError
from robot_runtime.topics import CLASSES
from robot_runtime_plugins.training.augment import AugmentConfig, augment, flip_pose
from robot_runtime_plugins.training.dataset import (
    Dataset, DatasetError, Frames, Sequences, cut_blocks, write_dataset,
)
from robot_runtime_plugins.training.from_features import build_from_features
from robot_runtime_plugins.training.plugin import robot_runtime_commands
from robot_runtime_plugins.training.truth import read_truth_csv

ROBOT, LEFT, RIGHT = range(3)


def test_blocks_are_cut_from_the_start_and_short_last_blocks_completed_or_dropped():
    assert cut_blocks(20) == [list(range(10)), list(range(10, 20))]
    assert cut_blocks(27)[2] == [20, 21, 22, 23, 24, 25, 26, 26, 26, 26]  # 7 real frames: completed
    assert len(cut_blocks(23)) == 2  # 3 real frames: dropped
    assert cut_blocks(4) == []
    assert cut_blocks(5) == [[0, 1, 2, 3, 4, 4, 4, 4, 4, 4]]


def _frames(n: int, missing: tuple[int, ...] = (), label: int = LEFT) -> Frames:
    faces = [None if i in missing else np.full((50, 50, 3), i, np.uint8) for i in range(n)]
    poses = [np.full(54, i, np.float32) for i in range(n)]
    return Frames("s1", 7, label, [0.08 * i for i in range(n)], faces, poses)


def test_a_block_with_a_missing_face_is_dropped_and_the_rest_round_trip_through_disk(tmp_path):
    seqs = Sequences()
    assert seqs.add_utterance(_frames(26, missing=(13,))) == 2  # blocks 0-9 and 20-25(+4); 10-19 has a hole
    assert seqs.dropped == 1
    write_dataset(tmp_path / "ds", seqs, source="unit test")
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 2 and ds.manifest["counts"] == {"ROBOT": 0, "LEFT": 2, "RIGHT": 0}
    assert isinstance(ds.arrays["faces"], np.memmap)
    faces, poses, labels = ds.batch(np.array([1, 0]))  # order as asked
    assert faces.shape == (2, 10, 50, 50, 3) and poses.shape == (2, 10, 54)
    assert faces[0, :, 0, 0, 0].tolist() == [20, 21, 22, 23, 24, 25, 25, 25, 25, 25]
    assert faces[1, :, 0, 0, 0].tolist() == list(range(10))
    assert labels.tolist() == [LEFT, LEFT]
    assert ds.column("real").tolist() == [10, 6]
    assert ds.column("times")[1][-1] == pytest.approx(0.08 * 25)
    assert ds.group_names == ["s1"] and ds.column("utterances").tolist() == [7, 7]


def test_broken_datasets_are_refused_with_the_file_named(tmp_path):
    with pytest.raises(DatasetError, match="no manifest.json"):
        Dataset(tmp_path)
    seqs = Sequences()
    seqs.add_utterance(_frames(10))
    write_dataset(tmp_path / "ds", seqs, source="t")
    np.save(tmp_path / "ds" / "poses.npy", np.zeros((1, 10, 53), np.float32))
    with pytest.raises(DatasetError, match=r"poses.npy: float32 \(1, 10, 53\)"):
        Dataset(tmp_path / "ds")


def test_truth_csv_errors_name_the_row(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("utterance_start,utterance_end,addressee\n1.0,2.0,ROBOT\n3.0,4.0,GROUP\n")
    with pytest.raises(DatasetError, match=r"row 2: addressee 'GROUP' is not one of ROBOT, LEFT, RIGHT"):
        read_truth_csv(p)
    p.write_text("start,end,addressee\n")
    with pytest.raises(DatasetError, match="needs a header"):
        read_truth_csv(p)


def test_flip_swaps_left_and_right_joints_and_labels():
    j = np.zeros((18, 3), np.float32)
    j[0] = (0.1, -0.5, 0.9)  # nose
    j[2] = (-0.3, 0.0, 0.8)  # r_shoulder (image left)
    j[5] = (0.4, 0.0, 0.7)  # l_shoulder
    j[16] = (-0.05, -0.5, 0.6)  # r_ear; l_ear (17) missing
    f = flip_pose(torch.from_numpy(j.reshape(1, 54))).numpy().reshape(18, 3)
    assert f[0].tolist() == pytest.approx([-0.1, -0.5, 0.9])  # nose mirrored in place
    assert f[2].tolist() == pytest.approx([-0.4, 0.0, 0.7])  # r_shoulder is the old l_shoulder, mirrored
    assert f[5].tolist() == pytest.approx([0.3, 0.0, 0.8])
    assert f[17].tolist() == pytest.approx([0.05, -0.5, 0.6]) and f[16].tolist() == [0, 0, 0]  # missing stays 0
    # the whole augmentation: flip everything LEFT/RIGHT (p=1), nothing else on; ROBOT is never flipped
    faces = torch.rand(3, 10, 3, 50, 50)
    poses = torch.from_numpy(np.tile(j.reshape(1, 1, 54), (3, 10, 1)))
    labels = torch.tensor([ROBOT, LEFT, RIGHT])
    c = AugmentConfig(brightness=0, contrast=0, saturation=0, hue=0, rotation_deg=0, blur_kernel=1, pose_shift=0, flip=1.0)
    f2, p2, l2 = augment(faces, poses, labels, c, torch.Generator().manual_seed(0))
    assert l2.tolist() == [ROBOT, RIGHT, LEFT]
    assert torch.equal(f2[0], faces[0]) and torch.equal(f2[1], faces[1].flip(-1))
    assert torch.allclose(p2[2, 0], torch.from_numpy(f.reshape(54))) and torch.equal(p2[0], poses[0])


def test_default_augmentation_keeps_shapes_and_ranges():
    faces = torch.rand(2, 10, 3, 50, 50)
    poses = torch.rand(2, 10, 54)
    f, p, lab = augment(faces, poses, torch.tensor([0, 1]), AugmentConfig(), torch.Generator().manual_seed(1))
    assert f.shape == faces.shape and p.shape == poses.shape and float(f.min()) >= 0 and float(f.max()) <= 1
    assert not torch.equal(f, faces)
    dx = (p - poses).reshape(2, 10, 18, 3)[..., 0]
    assert torch.allclose(dx[0], dx[0, 0, 0].expand_as(dx[0]), atol=1e-6)  # one shift per sequence


def write_features(root, interactions=2, frames=40, seed=0):
    """A small folder in the documented Vernissage-style layout."""
    rng = np.random.default_rng(seed)
    for k in range(interactions):
        d = root / f"interaction{k + 1:02d}"
        d.mkdir(parents=True)
        np.save(d / "faces.npy", rng.integers(0, 255, (frames, 50, 50, 3), dtype=np.uint8))
        np.save(d / "poses.npy", rng.random((frames, 54), dtype=np.float32))
        with open(d / "frames.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame", "time", "utterance", "addressee", "face"])
            for i in range(frames):
                utt, lab = ("", "") if i < 3 else ("1", "LEFT") if i < 25 else ("2", "GROUP") if i < 30 else ("3", "ROBOT")
                w.writerow([i, f"{i * 0.08:.2f}", utt, lab, 0 if (k == 1 and i == 5) else 1])


def test_vernissage_style_features_folder(tmp_path):
    write_features(tmp_path / "feat")
    seqs, skipped = build_from_features(tmp_path / "feat")
    # per interaction: utterance 1 = frames 3..24 (22: blocks 10, 10, 2 -> dropped), 2 = GROUP (skipped),
    # 3 = frames 30..39 (one block); interaction 2's frame 5 has no face -> its first block dropped
    assert skipped == {"other_label": 2}
    assert seqs.dropped == 1
    assert [CLASSES[i] for i in seqs.labels] == ["LEFT", "LEFT", "ROBOT", "LEFT", "ROBOT"]
    assert seqs.groups == ["interaction01"] * 3 + ["interaction02"] * 2
    faces = np.load(tmp_path / "feat" / "interaction01" / "faces.npy")
    assert np.array_equal(seqs.faces[1], faces[13:23])


def _command(name):
    c = next(c for c in robot_runtime_commands() if c.name == name)
    p = argparse.ArgumentParser()
    c.add_arguments(p)
    return c, p


def test_commands_refuse_bad_input_with_a_user_error(tmp_path):
    c, p = _command("train")
    with pytest.raises(UserError, match="no manifest.json"):
        c.run(p.parse_args([str(tmp_path)]))
    bad = tmp_path / "bad.toml"
    bad.write_text("[optim.brain]\nlr = 1.0\n")
    with pytest.raises(UserError, match=r"\[optim.brain\]: unknown part"):
        c.run(p.parse_args([str(tmp_path), "--config", str(bad)]))
    if not torch.cuda.is_available():
        from robot_runtime_plugins.training.synthetic import write_learnable

        write_learnable(tmp_path / "ds", n_per_group=2, groups=1)
        with pytest.raises(UserError, match="--device cuda: no CUDA device here"):
            c.run(p.parse_args([str(tmp_path / "ds"), "--device", "cuda", "--quiet"]))
    c, p = _command("dataset")
    (tmp_path / "feat").mkdir()
    with pytest.raises(UserError, match="no interaction folders"):
        c.run(p.parse_args(["from-features", str(tmp_path / "out"), str(tmp_path / "feat")]))
    c, p = _command("score")
    with pytest.raises(UserError, match="no such session folder"):
        c.run(p.parse_args([str(tmp_path / "nothing")]))


def test_cli_exit_code_2_and_one_line(tmp_path, monkeypatch, capsys):
    """Through the real `robot-runtime` entry function, as once the plugin is registered."""
    from robot_runtime import cli
    from robot_runtime import plugins as pl

    monkeypatch.setattr(pl, "commands", robot_runtime_commands)
    assert cli.main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"robot-runtime: error: {tmp_path}: not a dataset (no manifest.json); "
                   "build one with `robot-runtime dataset`")
    assert cli.main(["score", str(tmp_path / "missing")]) == 2
    assert "no such session folder" in capsys.readouterr().err


# -- bad input: one-line user errors naming the file, and nothing on disk destroyed ----------------------------------
def _tree(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_builders_never_write_into_an_existing_dataset_or_an_input_folder(tmp_path, monkeypatch):
    from robot_runtime_plugins.training.synthetic import write_learnable

    monkeypatch.chdir(tmp_path)
    write_features(tmp_path / "feat")
    write_learnable(tmp_path / "ds", n_per_group=2, groups=1)
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "session.json").write_text("{}")
    before = {**_tree(tmp_path / "feat"), **_tree(tmp_path / "ds"), **_tree(tmp_path / "s1")}
    c, p = _command("dataset")
    cases = [
        (["from-features", "ds", "feat"], "ds: already exists and is not empty; choose a new folder"),
        (["from-features", "feat/interaction01", "feat"], "already exists and is not empty"),
        (["from-features", "feat/new", "feat"], "feat/new: lies inside the input folder feat"),
        (["from-features", "feat", "feat"], "feat: already exists and is not empty"),
        (["from-session", "ds", "s1", "--truth", "t.csv"], "ds: already exists and is not empty"),
        (["from-session", "s1/new", "s1", "--truth", "t.csv"], "s1/new: lies inside the input folder s1"),
    ]
    for argv, message in cases:
        with pytest.raises(DatasetError, match=message):
            c.run(p.parse_args(argv))
    assert {**_tree(tmp_path / "feat"), **_tree(tmp_path / "ds"), **_tree(tmp_path / "s1")} == before
    assert not (tmp_path / "feat" / "new").exists() and not (tmp_path / "s1" / "new").exists()
    (tmp_path / "empty").mkdir()  # an empty folder is fine
    assert c.run(p.parse_args(["from-features", str(tmp_path / "empty"), str(tmp_path / "feat")])) == 0
    assert len(Dataset(tmp_path / "empty")) == 5


def _break_dataset(folder, what):
    import json

    m = json.loads((folder / "manifest.json").read_text())
    if what == "junk":
        (folder / "manifest.json").write_bytes(b"\xff\xfe\x00junk")
    elif what in ("list", "n", "groups", "version"):
        if what == "n":
            m["n"] = "x"
        elif what == "groups":
            del m["groups"]
        elif what == "version":
            m["version"] = 99
        (folder / "manifest.json").write_text(json.dumps([m] if what == "list" else m))
    elif what == "empty_labels":
        (folder / "labels.npy").write_bytes(b"")
    elif what in ("label", "group"):
        name = f"{what}s.npy"
        a = np.load(folder / name)
        a[1] = 7
        np.save(folder / name, a)
    elif what == "nan_pose":
        a = np.load(folder / "poses.npy")
        a[2, 3, 4] = np.nan
        np.save(folder / "poses.npy", a)


@pytest.mark.parametrize("what, message", [
    ("junk", r"manifest.json: not UTF-8 text"),
    ("list", r"manifest.json: expected a JSON object, got a list"),
    ("n", r"manifest.json: n must be the number of sequences, an integer >= 0 \(got 'x'\)"),
    ("groups", r"manifest.json: groups must be a list of group names \(got None\)"),
    ("version", r"manifest.json: version 99; this robot-runtime reads version 1"),
    ("empty_labels", r"labels.npy: not a .npy array"),
    ("label", r"labels.npy: row 1 holds 7, outside 0..2"),
    ("group", r"groups.npy: row 1 holds 7, outside 0..1"),
    ("nan_pose", r"poses.npy: row 2 holds NaN or infinite values"),
])
def test_broken_dataset_files_are_refused_naming_the_file(tmp_path, monkeypatch, capsys, what, message):
    from robot_runtime import cli
    from robot_runtime import plugins as pl
    from robot_runtime_plugins.training.synthetic import write_learnable

    write_learnable(tmp_path / "ds", n_per_group=3, groups=2)
    _break_dataset(tmp_path / "ds", what)
    with pytest.raises(DatasetError, match=message):
        Dataset(tmp_path / "ds")
    monkeypatch.setattr(pl, "commands", robot_runtime_commands)
    ds, out = str(tmp_path / "ds"), str(tmp_path / "m.pt")
    for argv in (["dataset", "info", ds], ["train", ds, "--out", out]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("robot-runtime: error: ") and err.count("\n") == 1
    assert not (tmp_path / "m.pt").exists()


def _break_features(folder, what):
    d = folder / "interaction01"
    if what == "empty_faces":
        (d / "faces.npy").write_bytes(b"")
    elif what == "junk_csv":
        (d / "frames.csv").write_bytes(b"frame,time,utterance,addressee\n\xff\xfe,1,,\n")
    elif what == "nan_pose":
        a = np.load(d / "poses.npy")
        a[7, 3] = np.nan
        np.save(d / "poses.npy", a)
    else:
        lines = (d / "frames.csv").read_text().splitlines()
        lines[4] = "4,nan,1,LEFT,1" if what == "nan_time" else "2,0.16"
        (d / "frames.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("what, message", [
    ("empty_faces", r"interaction01/faces.npy: not a .npy array"),
    ("junk_csv", r"interaction01/frames.csv: not UTF-8 text"),
    ("nan_pose", r"interaction01/poses.npy: row 7 holds NaN or infinite values"),
    ("nan_time", r"interaction01/frames.csv line 5: time 'nan' is not a finite number"),
    ("short_row", r"interaction01/frames.csv line 5: 2 columns, the header has 5"),
])
def test_broken_feature_files_are_refused_naming_the_file_and_line(tmp_path, what, message):
    write_features(tmp_path / "feat")
    _break_features(tmp_path / "feat", what)
    with pytest.raises(DatasetError, match=message):
        build_from_features(tmp_path / "feat")


@pytest.mark.parametrize("toml, message", [
    ('[optim.face]\nlr = "x"', r"\[optim.face\]: lr = 'x': expected a number > 0"),
    ('[optim.pose]\noptimizer = 1', r"\[optim.pose\]: optimizer = 1: expected one of rmsprop, adam, sgd"),
    ('[train]\nepochs = "x"', r"\[train\]: epochs = 'x': expected an integer >= 1"),
    ('[train]\nseed = "x"', r"\[train\]: seed = 'x': expected an integer >= 0"),
    ('[train]\nbatch_size = 1.5', r"\[train\]: batch_size = 1.5: expected an integer >= 1"),
    ('[train]\ndevice = 1', r"\[train\]: device = 1: expected cpu or cuda"),
    ('[train]\nthreads = -1', r"\[train\]: threads = -1: expected an integer >= 0"),
    ('[train]\nepoch = 3', r"\[train\]: unknown key 'epoch'"),
    ('[augment]\nflip = "x"', r"\[augment\]: flip = 'x': expected a probability in \[0, 1\]"),
    ('[augment]\nflip = 5.0', r"\[augment\]: flip = 5.0: expected a probability in \[0, 1\]"),
    ('[augment]\nrotation_deg = -3', r"\[augment\]: rotation_deg = -3: expected"),
    ('[augment]\nenabled = 1', r"\[augment\]: enabled = 1: expected true or false"),
    ('train = 1', r"\[train\]: expected a table of settings, got 1"),
    ('optim = 1', r"optim must be tables \[optim.PART\], got 1"),
    ('[optim]\nface = 1', r"\[optim.face\]: expected a table of settings, got 1"),
])
def test_training_config_values_are_checked_naming_the_file_and_key(tmp_path, toml, message):
    from robot_runtime_plugins.training.train import TrainError, load_config

    cfg = tmp_path / "t.toml"
    cfg.write_text(toml + "\n")
    with pytest.raises(TrainError, match=message) as e:
        load_config(cfg)
    assert str(e.value).startswith(f"training config {cfg}")


def test_training_config_that_is_a_folder_or_not_text_is_refused(tmp_path):
    from robot_runtime_plugins.training.train import TrainError, load_config

    (tmp_path / "adir.toml").mkdir()
    with pytest.raises(TrainError, match=r"adir.toml: is a folder, not a file"):
        load_config(tmp_path / "adir.toml")
    (tmp_path / "j.toml").write_bytes(b"\xff\xfe junk")
    with pytest.raises(TrainError, match=r"j.toml: not UTF-8 text"):
        load_config(tmp_path / "j.toml")
    ok = load_config(None, "xae", {"epochs": 2, "seed": 4})
    assert (ok.epochs, ok.seed, ok.augment.flip) == (2, 4, 0.5)


@pytest.mark.parametrize("argv", [
    ["train", "ds", "--seed", "-1"], ["train", "ds", "--epochs", "0"], ["train", "ds", "--device", "gpu"],
    ["train", "ds", "--batch-size", "0"],
    ["evaluate", "ds", "--seeds", "-1"], ["evaluate", "ds", "--seeds", "0,x"], ["evaluate", "ds", "--seeds", ","],
    ["dataset", "from-session", "out", "s1", "--detector", "bogus"],
    ["dataset", "from-session", "out", "s1", "--pose", "x"],
])
def test_bad_option_values_are_refused_when_parsing(argv, capsys):
    _, p = _command(argv[0])
    with pytest.raises(SystemExit) as e:
        p.parse_args(argv[1:])
    assert e.value.code == 2 and "error: argument --" in capsys.readouterr().err
    assert _command("evaluate")[1].parse_args(["ds", "--seeds", "0, 3"]).seeds == [0, 3]


def test_output_paths_are_checked_before_any_training(tmp_path, monkeypatch):
    from robot_runtime_plugins.training import evaluate, train
    from robot_runtime_plugins.training.synthetic import write_learnable

    def no_training(*a, **k):
        raise AssertionError("trained before checking the output paths")

    monkeypatch.setattr(train, "fit", no_training)
    monkeypatch.setattr(evaluate, "leave_one_group_out", no_training)
    write_learnable(tmp_path / "ds", n_per_group=2, groups=2)
    (tmp_path / "adir.txt").mkdir()
    (tmp_path / "junk.txt").write_text("x")
    ds = str(tmp_path / "ds")
    cases = [
        ("train", ["--out", "adir.txt"], r"--out .*adir.txt: is a folder; give a file"),
        ("train", ["--out", "junk.txt/x.pt"], r"--out .*junk.txt/x.pt: .*junk.txt is a file, not a folder"),
        ("train", ["--out", "/proc/x.pt"], r"--out /proc/x.pt: cannot create a file in /proc"),
        ("train", ["--curves", "adir.txt"], r"--curves .*adir.txt: is a folder; give a file"),
        ("train", ["--curves", "x.jpgx"], r"--curves .*x.jpgx: not an image format matplotlib writes; use .*\.png"),
        ("train", ["--out", "m.pt", "--curves", "curves"], r"--curves .*curves: not an image format"),
        ("evaluate", ["--out", "junk.txt"], r"--out .*junk.txt: is a file; give a folder"),
        ("evaluate", ["--out", "/proc/ev"], r"--out /proc/ev: cannot create a file in /proc"),
    ]
    for name, opts, message in cases:
        if "/proc" in opts[1] and not Path("/proc/self").exists():
            continue
        opts = [o if o.startswith(("-", "/")) else str(tmp_path / o) for o in opts]
        c, p = _command(name)
        with pytest.raises(DatasetError, match=message):
            c.run(p.parse_args([ds, "--quiet", *opts]))
    assert not (tmp_path / "m.pt").exists()


def test_evaluate_prints_its_results_before_writing_files(tmp_path, monkeypatch, capsys):
    from robot_runtime_plugins.training import evaluate, metrics
    from robot_runtime_plugins.training.evaluate import Evaluation, Fold
    from robot_runtime_plugins.training.synthetic import write_learnable

    ev = Evaluation("xae", [Fold(0, "g0", 2, 0.5, 0.5)], {0: 0.5})
    monkeypatch.setattr(evaluate, "leave_one_group_out", lambda *a, **k: ev)

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(metrics, "save_confusion_png", disk_full)
    write_learnable(tmp_path / "ds", n_per_group=2, groups=2)
    c, p = _command("evaluate")
    with pytest.raises(OSError):
        c.run(p.parse_args([str(tmp_path / "ds"), "--out", str(tmp_path / "ev"), "--json", "--quiet"]))
    assert '"weighted_f1_mean": 0.5' in capsys.readouterr().out


def test_a_checkpoint_whose_weights_are_not_finite_is_not_written(tmp_path):
    from robot_runtime_plugins.addressee.models import build_named
    from robot_runtime_plugins.training.train import TrainError, save_trained

    model = build_named("m2")
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    with pytest.raises(TrainError, match=r"training diverged: the weights are NaN or infinite .*m2.pt not written"):
        save_trained(model, tmp_path / "m2.pt", {})
    assert not (tmp_path / "m2.pt").exists()
