"""The dataset format, how utterances become 10-frame blocks, the Vernissage-style builder and the flip augmentation."""

from __future__ import annotations

import argparse
import csv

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
    with pytest.raises(UserError, match="no interaction folders"):
        c.run(p.parse_args(["from-features", str(tmp_path / "out"), str(tmp_path)]))
    c, p = _command("score")
    with pytest.raises(UserError, match="no such session folder"):
        c.run(p.parse_args([str(tmp_path / "nothing")]))


def test_cli_exit_code_2_and_one_line(tmp_path, monkeypatch, capsys):
    """Through the real `robot-runtime` entry function, as once the plugin is registered."""
    from robot_runtime import cli
    from robot_runtime import plugins as pl

    monkeypatch.setattr(pl, "commands", robot_runtime_commands)
    assert cli.main(["evaluate", str(tmp_path), "--seeds", "x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "robot-runtime: error: --seeds 'x': comma-separated integers"
    assert cli.main(["score", str(tmp_path / "missing")]) == 2
    assert "no such session folder" in capsys.readouterr().err
