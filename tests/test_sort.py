"""SORT against the reference output on TUD-Campus, scored with motmetrics, plus the filter's own rules."""

from __future__ import annotations

import io
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from robot_runtime_plugins.vision.commands import main
from robot_runtime_plugins.vision.mot import read_mot, track_sequence
from robot_runtime_plugins.vision.sort import Sort, associate, iou_matrix

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
TUD = DATA / "mot" / "TUD-Campus"
needs_tud = pytest.mark.skipif(not (TUD / "det.txt").exists(), reason=f"test data not found at {TUD}")


def run_track_mot(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(["track-mot", *args], out=out, err=err)
    return code, out.getvalue(), err.getvalue()


def by_frame(text: str) -> dict[int, dict[tuple[str, ...], int]]:
    """{frame: {(x, y, w, h) as printed: id}}"""
    frames: dict[int, dict[tuple[str, ...], int]] = defaultdict(dict)
    for line in text.split():
        p = line.split(",")
        frames[int(p[0])][tuple(p[2:6])] = int(p[1])
    return frames


@needs_tud
def test_tud_campus_matches_reference_sort_box_for_box_with_one_to_one_ids():
    code, out, _ = run_track_mot(str(TUD / "det.txt"))
    assert code == 0
    ours, ref = by_frame(out), by_frame((TUD / "sort_reference.txt").read_text())
    assert sorted(ours) == sorted(ref)
    mapping: dict[int, set[int]] = defaultdict(set)
    for frame in ref:
        assert set(ours[frame]) == set(ref[frame]), f"frame {frame} boxes differ"
        for box, tid in ours[frame].items():
            mapping[tid].add(ref[frame][box])
    assert all(len(v) == 1 for v in mapping.values()), "one of our ids covers several reference ids"
    targets = [next(iter(v)) for v in mapping.values()]
    assert len(set(targets)) == len(targets), "two of our ids map to one reference id"
    assert len(mapping) == 15


@needs_tud
def test_tud_campus_scores_like_the_reference_with_motmetrics():
    mm = pytest.importorskip("motmetrics")
    _, out, _ = run_track_mot(str(TUD / "det.txt"))
    hyp = np.array([[float(v) for v in line.split(",")] for line in out.split()])
    gt = np.loadtxt(TUD / "gt.txt", delimiter=",")
    acc = mm.MOTAccumulator(auto_id=False)
    for frame in range(1, int(gt[:, 0].max()) + 1):
        g, h = gt[gt[:, 0] == frame], hyp[hyp[:, 0] == frame]
        acc.update(g[:, 1].astype(int), h[:, 1].astype(int),
                   mm.distances.iou_matrix(g[:, 2:6], h[:, 2:6], max_iou=0.5), frameid=frame)
    s = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches"], name="sort")
    assert abs(float(s["mota"].iloc[0]) - 0.6267) < 0.01
    assert abs(float(s["idf1"].iloc[0]) - 0.6065) < 0.01
    assert int(s["num_switches"].iloc[0]) == 6


@needs_tud
def test_parameters_change_the_output():
    _, default, _ = run_track_mot(str(TUD / "det.txt"))
    _, patient, _ = run_track_mot(str(TUD / "det.txt"), "--max-age", "5", "--min-hits", "1", "--iou-threshold", "0.2")
    assert patient != default
    assert len(patient.split()) > len(default.split())  # min_hits=1 reports tracks sooner


@needs_tud
@pytest.mark.skipif(shutil.which("robot-runtime", path=str(Path(sys.executable).parent)) is None,
                    reason="robot-runtime is not installed in this environment")
def test_track_mot_through_the_installed_cli():
    exe = str(Path(sys.executable).parent / "robot-runtime")
    r = subprocess.run([exe, "track-mot", str(TUD / "det.txt")], capture_output=True, text=True, timeout=120)
    if "invalid choice: 'track-mot'" in r.stderr:
        pytest.skip("the vision plugin's entry point is not installed yet")
    assert r.returncode == 0, r.stderr
    assert r.stdout == (TUD / "sort_reference.txt").read_text()
    bad = subprocess.run([exe, "track-mot", "/no/such/det.txt"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "no such file" in bad.stderr


def test_bad_input_is_one_line_and_exit_code_2(tmp_path):
    code, _, err = run_track_mot(str(tmp_path / "missing.txt"))
    assert code == 2 and "missing.txt: no such file" in err and err.count("\n") == 1
    garbage = tmp_path / "det.txt"
    garbage.write_text("1,-1,10,10,20,20,0.9\nnot,a,row\n")
    code, _, err = run_track_mot(str(garbage))
    assert code == 2 and "det.txt:2" in err and err.count("\n") == 1
    code, _, err = run_track_mot(str(garbage), "--iou-threshold", "1.5")
    assert code == 2 and "iou_threshold" in err


@pytest.mark.parametrize("row", [
    "inf,-1,10,10,20,20,0.9", "nan,-1,10,10,20,20,0.9", "1.5,-1,10,10,20,20,0.9", "0,-1,10,10,20,20,0.9",
    "2,-1,nan,10,20,20,0.9", "2,-1,10,inf,20,20,0.9", "2,-1,10,10,inf,20,0.9", "2,-1,10,10,20,20,nan",
    "2,-1,10,10,0,20,0.9",
])
def test_bad_numbers_are_one_line_naming_file_and_line(tmp_path, row):
    det = tmp_path / "det.txt"
    det.write_text(f"1,-1,10,10,20,20,0.9\n{row}\n")
    code, out, err = run_track_mot(str(det))
    assert code == 2 and out == "" and err.startswith(f"robot-runtime: error: {det}:2: ") and err.count("\n") == 1


def every_frame(dets, tracker):
    """The reference SORT's loop: one update for every frame from 1 to the last one with detections."""
    for frame in range(1, max(dets) + 1):
        for t in tracker.update(dets.get(frame, np.empty((0, 5)))):
            yield frame, t.track_id, t.box


@pytest.mark.parametrize(("max_age", "min_hits"), [(0, 1), (1, 3), (3, 3), (5, 6)])
def test_gaps_without_detections_track_as_if_every_frame_were_run(max_age, min_hits):
    rng = np.random.default_rng(max_age * 10 + min_hits)
    frames = np.cumsum(rng.choice([1, 1, 1, 2, 4, 9], size=60)) + 2  # a leading gap, short and long gaps
    dets = {int(f): np.array([[10 + 3 * f, 50, 40 + 3 * f, 110, 0.9], [300 - 2 * f, 80, 330 - 2 * f, 150, 0.8]])
            for f in frames}
    assert list(track_sequence(dets, Sort(max_age, min_hits))) == list(every_frame(dets, Sort(max_age, min_hits)))


def test_a_huge_frame_number_does_not_run_every_empty_frame(tmp_path):
    class CountingSort(Sort):
        calls = 0

        def update(self, dets):
            self.calls += 1
            assert self.calls < 100, "ran the empty frames of a gap one by one"
            return super().update(dets)

    box = [10.0, 10.0, 30.0, 30.0, 0.9]
    dets = {f: np.array([box]) for f in (1, 2, 3, 10**11, 10**11 + 1)}
    rows = list(track_sequence(dets, CountingSort(max_age=1, min_hits=1)))
    assert [(f, tid) for f, tid, _ in rows] == [(1, 1), (2, 1), (3, 1), (10**11 + 1, 2)]  # a new track after the gap


def test_iou_and_association():
    a = np.array([[0, 0, 10, 10], [20, 20, 30, 30]], dtype=float)
    b = np.array([[5, 0, 15, 10], [0, 0, 10, 10], [100, 100, 110, 110]], dtype=float)
    iou = iou_matrix(a, b)
    assert iou[0, 0] == pytest.approx(50 / 150) and iou[0, 1] == 1.0 and iou[1].max() == 0.0
    assert associate(a, b, 0.3) == [(0, 1)]  # the best overlap wins; box 2 matches nothing
    assert associate(a, np.empty((0, 4)), 0.3) == []
    # one detection over the threshold with each of two tracks: the Hungarian algorithm decides (total IoU)
    dets = [[0, 0, 10, 10], [6, 0, 16, 10]]
    preds = [[1, 0, 11, 10], [5, 0, 15, 10]]
    assert sorted(associate(dets, preds, 0.3)) == [(0, 0), (1, 1)]


def box_at(x: float, y: float = 50.0, w: float = 20.0, h: float = 40.0) -> np.ndarray:
    return np.array([[x, y, x + w, y + h, 1.0]])


def test_tracks_are_shown_after_min_hits_and_dropped_after_max_age():
    t = Sort(max_age=1, min_hits=3)
    for _ in range(3):  # the first min_hits frames show everything matched
        assert [o.track_id for o in t.update(box_at(0))] == [1]
    t = Sort(max_age=1, min_hits=3)
    for _ in range(4):
        t.update(np.empty((0, 5)))
    shown = [t.update(box_at(10.0 * k)) for k in range(5)]
    # created in frame 5, matched in 6, 7, 8: shown once its streak reaches 3
    assert [len(s) for s in shown] == [0, 0, 0, 1, 1]
    assert t.update(np.empty((0, 5))) == [] and len(t) == 1  # one miss: kept, not shown
    t.update(np.empty((0, 5)))
    assert len(t) == 0  # two misses > max_age: gone


def test_constant_velocity_is_learned_and_the_updated_state_is_reported():
    t = Sort(max_age=3, min_hits=0)
    outs = [t.update(box_at(5.0 * k)) for k in range(30)]
    x1 = outs[-1][0].box[0]
    assert x1 == pytest.approx(5.0 * 29, abs=0.05)  # corrected state sits on the detection
    assert t.tracks[0].vel[0] == pytest.approx(5.0, abs=0.05)  # velocity of the centre learned
    assert t.tracks[0].vel[3] == 0.0  # the aspect has no velocity
    assert outs[-1][0].det_index == 0
    # a missed frame is bridged by the prediction: the next detection still matches the same track
    t.update(np.empty((0, 5)))
    out = t.update(box_at(5.0 * 31))
    assert [o.track_id for o in out] == [1]


def test_shrinking_area_is_clamped_instead_of_going_negative():
    t = Sort(max_age=5, min_hits=0)
    t.update(box_at(0, w=20, h=20))
    t.tracks[0].vel[2] = -1000.0  # an area velocity that would make the predicted area negative
    t.update(np.empty((0, 5)))
    assert t.tracks[0].vel[2] == 0.0 and t.tracks[0].v[2] == pytest.approx(400.0) and len(t) == 1


def test_read_mot_groups_by_frame(tmp_path):
    f = tmp_path / "det.txt"
    f.write_text("1,-1,10,20,30,40,0.5,-1,-1,-1\n3.0,-1,1,2,3,4,0.9,-1,-1,-1\n1,-1,0,0,1,1,1,-1,-1,-1\n")
    d = read_mot(f)
    assert sorted(d) == [1, 3] and d[1].shape == (2, 5)
    assert d[1][0].tolist() == [10, 20, 40, 60, 0.5]


def test_factorised_filter_equals_the_full_seven_state_kalman_filter():
    """The per-quantity 2x2 filters are the 7-state filter of the paper's model, step for step."""
    from robot_runtime_plugins.vision.sort import _Track, box_to_z

    F = np.eye(7)
    F[0, 4] = F[1, 5] = F[2, 6] = 1.0
    H = np.eye(4, 7)
    Q = np.diag([1, 1, 1, 1, 0.01, 0.01, 0.0001])
    R = np.diag([1.0, 1.0, 10.0, 10.0])
    P = np.diag([10.0, 10, 10, 10, 1e4, 1e4, 1e4])
    rng = np.random.default_rng(3)
    box = np.array([100.0, 80.0, 140.0, 180.0])
    x = np.zeros(7)
    x[:4] = box_to_z(box)
    track = _Track(1, box_to_z(box))
    for step in range(40):
        x, P = F @ x, F @ P @ F.T + Q
        track.predict()
        if step % 5 != 4:  # some frames without a detection
            box = box + np.r_[rng.normal(3, 1, 2), rng.normal(3, 1, 2)]
            z = np.array(box_to_z(box))
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            x = x + K @ (z - H @ x)
            IKH = np.eye(7) - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T
            track.correct(list(z))
        assert track.v + track.vel[:3] == pytest.approx(list(x), rel=1e-9, abs=1e-9)
        assert track.p00 == pytest.approx(list(np.diag(P)[:4]), rel=1e-9)
        assert track.p01[:3] == pytest.approx([P[0, 4], P[1, 5], P[2, 6]], rel=1e-9, abs=1e-9)
        assert track.p11[:3] == pytest.approx(list(np.diag(P)[4:]), rel=1e-9)
        off = P.copy()
        for i, j in [(0, 4), (1, 5), (2, 6)]:
            off[i, j] = off[j, i] = 0.0
        assert np.count_nonzero(off - np.diag(np.diag(off))) == 0  # nothing else is ever coupled


def test_empty_boxes_are_skipped_and_detection_indices_still_point_into_the_input():
    t = Sort(min_hits=0)
    (out,) = t.update(np.array([[5, 5, 5, 20, 0.9], [10, 10, 30, 50, 0.8]]))  # the first has no width
    assert out.det_index == 1 and out.box == pytest.approx((10, 10, 30, 50))
