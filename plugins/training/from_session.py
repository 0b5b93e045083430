"""Builder (a): a dataset from recorded sessions (``run --record DIR``) and their ground truth.

Perception: when the recording holds the run's own ``perception`` messages (the vision plugin was on), those are
used - poses and face boxes are logged in full - and each face crop is cut again from the recorded video by the
vision plugin's rule (:mod:`vision.crop`), so the dataset sees what the live estimator saw. Otherwise (or with
``rerun``) the video goes through the vision plugin's pipeline (:func:`perception.build_perceiver`) on the
perception module's 12.5 Hz grid. Within each true utterance the speaker's frames are sampled as the addressee
module samples them (one per 80 ms slot from the utterance start) and cut into 10-frame blocks
(:func:`dataset.cut_blocks`); a slot where the speaker's face is missing drops its block.

Who speaks: the CSV's ``speaker`` column (left / centre / right: the leftmost, most central or rightmost person in
view) when present; else the ``speaker`` track the recorded run chose for the overlapping utterance (after a rerun:
found again by face-box overlap with the recorded perception); else the only person in view or the one nearest
the image centre (the addressee module's own fallback).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime.hardware.recording import read_index, session_origin
from robot_runtime.topics import PERCEPTION, SPEAKER, Box, Perception, Person

from .dataset import RATE_HZ, DatasetError, Frames, Sequences
from .truth import (
    TrueUtterance, match_recorded, message_fields, operator_truth, read_truth_csv, recorded_utterances,
    session_events,
)


@dataclass(frozen=True)
class RecordedSpeaker:
    """What the recorded run said about one utterance's speaker: its track's face boxes by frame time."""

    track_id: int
    boxes: dict[float, tuple[float, float, float, float]]


def _frames(folder: Path) -> list[tuple[int, float]]:
    """``(index, time)`` of each recorded frame, read as replay reads them."""
    p = folder / "frames.csv"
    if not (folder / "video.mp4").is_file() or not p.is_file():
        raise DatasetError(f"{folder}: the recording has no video (video.mp4 and frames.csv)")
    return read_index(p, ("index", "time"))


def perceive_video(folder: Path, perception: dict[str, Any] | None = None) -> Iterator[Perception]:
    """Perception messages for the recording's frames on the perception module's grid (12.5 Hz by default)."""
    from robot_runtime.hardware.media import VideoReader
    from robot_runtime_plugins.vision.perception import PerceptionConfig, build_perceiver
    from robot_runtime_plugins.vision.pipeline import to_message

    cfg = PerceptionConfig(**(perception or {}))
    times = [t for _, t in _frames(folder)]
    perceiver = build_perceiver(cfg)
    period, due = 1.0 / cfg.rate_hz, float("-inf")
    try:
        for i, ((_, image), t) in enumerate(zip(VideoReader(folder / "video.mp4", strict=False), times)):
            if t < due - 0.25 * period:
                continue
            due = max(due, t) + period
            yield to_message(perceiver.process(image), i, t)
    finally:
        perceiver.close()


def recorded_perception(folder: Path, events: list[dict[str, Any]], origin: float) -> list[Perception]:
    """The recorded run's own ``perception`` messages, with the face crops cut again from the recorded video by the
    vision plugin's rule (the log keeps poses and boxes in full but only summarises images)."""
    from robot_runtime.hardware.media import VideoReader
    from robot_runtime_plugins.vision.crop import crop, square_from_box, square_from_pose
    from robot_runtime_plugins.vision.keypoints import from_vector

    records = {int(e["payload"]["frame_index"]): e["payload"] for e in events if e["topic"] == PERCEPTION.name}
    if not records:
        return []
    index = [i for i, _ in _frames(folder)]
    out = []
    for (_, image), frame_index in zip(VideoReader(folder / "video.mp4", strict=False), index):
        rec = records.get(frame_index)
        if rec is None:
            continue
        h, w = image.shape[:2]
        people = []
        for person in rec.get("people", []):
            b = person["box"]
            box = Box(b["x1"], b["y1"], b["x2"], b["y2"], b.get("score", 1.0))
            pose = None if person.get("pose") is None else np.asarray(person["pose"], np.float32)
            sq = square_from_pose(from_vector(pose, w, h), w, h) if pose is not None else None
            sq = sq or square_from_box((box.x1, box.y1, box.x2, box.y2), w, h)
            people.append(Person(int(person["track_id"]), box, pose, crop(image, sq)))
        out.append(Perception(frame_index=frame_index, frame_time=rec["frame_time"] - origin,
                              image_size=(w, h), people=tuple(people)))
    return out


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def recorded_speakers(events: list[dict[str, Any]], origin: float) -> dict[int, RecordedSpeaker]:
    """recorded utterance id -> the speaker track's boxes, from the recorded ``speaker`` and ``perception``."""
    track_of: dict[int, int] = {}
    for e in events:
        if e["topic"] == SPEAKER.name and e["payload"].get("track_id") is not None:
            track_of[int(e["payload"]["utterance_id"])] = int(e["payload"]["track_id"])
    if not track_of:
        return {}
    boxes: dict[int, dict[float, tuple[float, float, float, float]]] = {}
    for e in events:
        if e["topic"] != PERCEPTION.name:
            continue
        p = e["payload"]
        for person in p.get("people", []):
            b = person.get("box", {})
            boxes.setdefault(int(person["track_id"]), {})[round(p["frame_time"] - origin, 6)] = (
                b["x1"], b["y1"], b["x2"], b["y2"])
    return {u: RecordedSpeaker(t, boxes.get(t, {})) for u, t in track_of.items()}


def pick_speaker(msg: Perception, truth: TrueUtterance, recorded: RecordedSpeaker | None,
                 same_tracks: bool = False) -> Person | None:
    """``same_tracks``: ``msg`` is the recorded run's own perception, so its track ids are the recorded ones."""
    people = list(msg.people)
    if not people:
        return None
    if truth.speaker is not None:
        xs = sorted(people, key=lambda p: p.box.center[0])
        if truth.speaker == "left":
            return xs[0]
        if truth.speaker == "right":
            return xs[-1]
        cx = msg.image_size[0] / 2
        return min(people, key=lambda p: abs(p.box.center[0] - cx))
    if recorded is not None and same_tracks:
        return next((p for p in people if p.track_id == recorded.track_id), None)
    if recorded is not None and recorded.boxes:
        t = min(recorded.boxes, key=lambda s: abs(s - msg.frame_time))
        if abs(t - msg.frame_time) < 0.2:
            box = recorded.boxes[t]
            best = max(people, key=lambda p: _iou((p.box.x1, p.box.y1, p.box.x2, p.box.y2), box))
            if _iou((best.box.x1, best.box.y1, best.box.x2, best.box.y2), box) > 0.3:
                return best
            return None
    if len(people) == 1:
        return people[0]
    cx = msg.image_size[0] / 2
    return min(people, key=lambda p: abs(p.box.center[0] - cx))


def sample_utterance(frames: list[Perception], truth: TrueUtterance, group: str,
                     recorded: RecordedSpeaker | None = None, rate_hz: float = RATE_HZ,
                     same_tracks: bool = False) -> Frames:
    """The speaker's frames of one utterance, one per 1/rate_hz slot from its start (the addressee module's rule)."""
    period = 1.0 / rate_hz
    due = truth.start
    times, faces, poses = [], [], []
    for msg in frames:
        t = msg.frame_time
        if t < due - 1e-6 or t > truth.end + 1e-6:
            continue
        due = truth.start + (np.floor((t - truth.start) / period + 1e-6) + 1) * period
        person = pick_speaker(msg, truth, recorded, same_tracks)
        times.append(t)
        faces.append(None if person is None else person.crop)
        pose = None if person is None else person.pose
        poses.append(np.zeros(54, np.float32) if pose is None else np.asarray(pose, np.float32))
    return Frames(group, truth.utterance, truth.label, times, faces, poses)


def build_from_session(folder: str | Path, truth: str | Path | None = None, group: str | None = None,
                       perception: dict[str, Any] | None = None, seqs: Sequences | None = None,
                       group_per_utterance: bool = False, rerun: bool = False) -> Sequences:
    """Add the session's blocks to ``seqs``. ``truth``: a CSV path, or None for the operator labels.
    ``group_per_utterance``: each utterance its own group (``NAME/uN``), to cross-validate within one session.
    ``rerun``: run perception on the video again even when the recording holds the run's own perception."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such recording folder")
    origin = session_origin(folder)
    events = session_events(folder)
    with message_fields(folder / "messages.jsonl"):
        if truth is not None:
            utts = read_truth_csv(truth)
        else:
            utts = operator_truth(events, origin, f"{folder}/messages.jsonl: ")
            if not utts:
                raise DatasetError(f"{folder}: no ground truth: pass --truth CSV or label utterances from the dashboard")
        speakers = recorded_speakers(events, origin)
        by_truth: dict[int, RecordedSpeaker] = {}
        for uid, t in match_recorded(utts, recorded_utterances(events, origin)).items():
            if uid in speakers:
                by_truth.setdefault(t.utterance, speakers[uid])
        frames = [] if rerun else recorded_perception(folder, events, origin)
    same_tracks = bool(frames)
    if not frames:
        frames = list(perceive_video(folder, perception))
    seqs = seqs if seqs is not None else Sequences()
    name = group or folder.name
    for u in utts:
        g = f"{name}/u{u.utterance}" if group_per_utterance else name
        seqs.add_utterance(sample_utterance(frames, u, g, by_truth.get(u.utterance), same_tracks=same_tracks))
    return seqs
