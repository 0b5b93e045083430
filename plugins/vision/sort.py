"""SORT: Simple Online and Realtime Tracking (Bewley et al., ICIP 2016), written from the paper.

Each track is a constant-velocity Kalman filter on the box state ``(cx, cy, area, aspect, vcx, vcy, varea)``: the
aspect ratio is assumed constant, so it has no velocity. Every frame all tracks are predicted, detections are matched
to predictions by the Hungarian algorithm on IoU (``scipy.optimize.linear_sum_assignment``), pairs below the IoU
threshold are rejected, matched tracks are corrected, unmatched detections start new tracks and tracks unmatched for
more than ``max_age`` frames are dropped. A track is reported only in frames where it was matched, once it has been
matched ``min_hits`` frames in a row (or during the first ``min_hits`` frames of the sequence), and what is reported
is its *corrected* state, not the raw detection.

Why it is written the way it is: with this motion model (each of cx, cy, area moves by its own velocity), diagonal
noises and a diagonal initial covariance, the 7-state filter never couples one quantity with another. It is exactly
four independent 2-state filters (value, velocity), the aspect's with a velocity that is zero and certain. So a track
keeps, per quantity, the three numbers of its 2x2 covariance block (``p00, p01, p11``), and predict and update are a
few scalar operations with no matrix inverse. At the handful of people a robot sees, plain Python floats are several
times faster than numpy here (numpy's cost is per call, not per number); only the assignment goes to scipy. The update
uses the Joseph form, which keeps the covariances positive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

# Process noise: unit on the observed quantities (cx, cy, area, aspect), small on the velocities, smallest on the
# area's velocity, none on the aspect's (there is none).
_Q_VALUE, _Q_VEL = (1.0, 1.0, 1.0, 1.0), (0.01, 0.01, 0.0001, 0.0)
# Measurement noise: scale (area, aspect) is ten times less certain than the centre.
_R = (1.0, 1.0, 10.0, 10.0)
# Initial uncertainty: the first box is fairly well known, its velocity not at all (the aspect's is known: 0).
_P0_VALUE, _P0_VEL = (10.0, 10.0, 10.0, 10.0), (10000.0, 10000.0, 10000.0, 0.0)

Box = tuple[float, float, float, float]


def box_to_z(box: Sequence[float]) -> list[float]:
    """Corner box ``x1, y1, x2, y2`` -> measurement ``cx, cy, area, aspect (w/h)``."""
    x1, y1, x2, y2 = box[0], box[1], box[2], box[3]
    w, h = x2 - x1, y2 - y1
    return [x1 + w / 2, y1 + h / 2, w * h, w / h]


def z_to_box(z: Sequence[float]) -> Box | None:
    """``cx, cy, area, aspect`` -> corner box; None when area * aspect is not positive (no box has that shape)."""
    sr = z[2] * z[3]
    if not sr > 0:
        return None
    w = math.sqrt(sr)
    h = z[2] / w
    return (z[0] - w / 2, z[1] - h / 2, z[0] + w / 2, z[1] + h / 2)


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two corner boxes."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def iou_matrix(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> np.ndarray:
    """IoU of every box in ``a`` with every box in ``b``, shape ``(len(a), len(b))``."""
    return np.array([[iou(x, y) for y in b] for x in a], dtype=float).reshape(len(a), len(b))


def associate(dets: Sequence[Sequence[float]], preds: Sequence[Sequence[float]],
              iou_threshold: float) -> list[tuple[int, int]]:
    """Matched ``(det_index, track_index)`` pairs.

    When every detection overlaps at most one prediction above the threshold and vice versa the answer is obvious and
    the assignment is skipped (it could pair differently to raise the total); otherwise the Hungarian algorithm
    maximises the total IoU. Pairs below the threshold are then rejected: unmatched on both sides.
    """
    if len(dets) == 0 or len(preds) == 0:
        return []
    m = [[iou(d, p) for p in preds] for d in dets]
    over = [(i, j) for i, row in enumerate(m) for j, v in enumerate(row) if v > iou_threshold]
    rows_over = [i for i, _ in over]
    cols_over = [j for _, j in over]
    if over and len(set(rows_over)) == len(over) and len(set(cols_over)) == len(over):
        return over
    r, c = linear_sum_assignment(np.array(m), maximize=True)
    return [(i, j) for i, j in zip(r.tolist(), c.tolist()) if m[i][j] >= iou_threshold]


class _Track:
    """One Kalman filter: per quantity (cx, cy, area, aspect) its value, velocity and 2x2 covariance block."""

    __slots__ = ("id", "v", "vel", "p00", "p01", "p11", "since_update", "hit_streak")

    def __init__(self, track_id: int, z: list[float]) -> None:
        self.id = track_id
        self.v, self.vel = z, [0.0, 0.0, 0.0, 0.0]
        self.p00, self.p01, self.p11 = list(_P0_VALUE), [0.0, 0.0, 0.0, 0.0], list(_P0_VEL)
        self.since_update = self.hit_streak = 0

    def predict(self) -> Box | None:
        v, vel, p00, p01, p11 = self.v, self.vel, self.p00, self.p01, self.p11
        if v[2] + vel[2] <= 0:  # an area that would shrink below zero is held still instead
            vel[2] = 0.0
        for i in range(4):  # x <- F x, P <- F P F' + Q with F = [[1, 1], [0, 1]]
            v[i] += vel[i]
            p00[i] += 2.0 * p01[i] + p11[i] + _Q_VALUE[i]
            p01[i] += p11[i]
            p11[i] += _Q_VEL[i]
        if self.since_update > 0:  # it missed the previous frame: a new streak starts
            self.hit_streak = 0
        self.since_update += 1
        return z_to_box(v)

    def correct(self, z: list[float]) -> None:
        v, vel, p00, p01, p11 = self.v, self.vel, self.p00, self.p01, self.p11
        for i in range(4):
            r = _R[i]
            k0 = p00[i] / (p00[i] + r)  # Kalman gain of the value ...
            k1 = p01[i] / (p00[i] + r)  # ... and of its velocity
            e = z[i] - v[i]
            v[i] += k0 * e
            vel[i] += k1 * e
            a, b = 1.0 - k0, -k1  # I - K H = [[a, 0], [b, 1]]; Joseph form
            p00[i], p01[i], p11[i] = (
                a * a * p00[i] + r * k0 * k0,
                a * b * p00[i] + a * p01[i] + r * k0 * k1,
                b * b * p00[i] + 2.0 * b * p01[i] + p11[i] + r * k1 * k1,
            )
        self.since_update = 0
        self.hit_streak += 1


@dataclass(frozen=True)
class TrackOutput:
    """One reported track in one frame: the filter's corrected box and the detection it was matched to."""

    track_id: int
    box: tuple[float, float, float, float]  # x1, y1, x2, y2 (the Kalman state after the update)
    det_index: int  # index into this frame's detections


class Sort:
    """Multi-object tracker. Call :meth:`update` once per frame, with an empty array for frames without detections."""

    def __init__(self, max_age: int = 1, min_hits: int = 3, iou_threshold: float = 0.3) -> None:
        if max_age < 0 or min_hits < 0 or not 0.0 <= iou_threshold <= 1.0:
            raise ValueError("SORT needs max_age >= 0, min_hits >= 0 and 0 <= iou_threshold <= 1")
        self.max_age, self.min_hits, self.iou_threshold = max_age, min_hits, iou_threshold
        self.frame_count = 0
        self._next_id = 1
        self.tracks: list[_Track] = []  # in creation order

    def __len__(self) -> int:
        return len(self.tracks)

    def update(self, dets: np.ndarray | Sequence[Sequence[float]]) -> list[TrackOutput]:
        """Advance one frame. ``dets`` holds corner boxes ``x1, y1, x2, y2`` first in each row (extra columns, such
        as scores, are ignored; boxes without area are skipped); pass an empty array for a frame without detections.
        Returns the tracks to report this frame, newest track first, with ``det_index`` into ``dets``."""
        rows = dets.tolist() if isinstance(dets, np.ndarray) else dets
        index = [i for i, r in enumerate(rows) if r[2] > r[0] and r[3] > r[1]]  # empty boxes cannot be tracked
        boxes = [rows[i][:4] for i in index]
        self.frame_count += 1
        preds: list[Box] = []
        alive: list[_Track] = []
        for t in self.tracks:
            box = t.predict()
            if box is not None:  # a state that can no longer be a box: the track is forgotten
                preds.append(box)
                alive.append(t)
        tracks = self.tracks = alive

        det_of: dict[int, int] = {}
        matched = set()
        for d, k in associate(boxes, preds, self.iou_threshold):
            tracks[k].correct(box_to_z(boxes[d]))
            det_of[id(tracks[k])] = d
            matched.add(d)
        for d, box in enumerate(boxes):
            if d not in matched:
                t = _Track(self._next_id, box_to_z(box))
                self._next_id += 1
                tracks.append(t)
                det_of[id(t)] = d

        warming_up = self.frame_count <= self.min_hits
        out = []
        for t in reversed(tracks):
            if t.since_update < 1 and (t.hit_streak >= self.min_hits or warming_up):
                box = z_to_box(t.v)
                if box is not None:
                    out.append(TrackOutput(t.id, box, index[det_of[id(t)]]))
        self.tracks = [t for t in tracks if t.since_update <= self.max_age]
        return out
