"""Session scoring: (A) every estimate, (B) the final one per utterance, (C) after correction, and ROBOT vs NOT-ROBOT,
from a session's events log and a CSV or the operator's labels."""

from __future__ import annotations

import json

import pytest

from robot_runtime.events import to_json_line
from robot_runtime.topics import (
    DECISION, ESTIMATE, OPERATOR_LABEL, UTTERANCE_ENDED, UTTERANCE_STARTED, Decision, Estimate, Explanation,
    OperatorLabel, UtteranceEnded, UtteranceStarted,
)
from robot_runtime_plugins.training.dataset import DatasetError
from robot_runtime_plugins.training.metrics import weighted_f1
from robot_runtime_plugins.training.score import format_table, score_session, write_pngs

P = {"ROBOT": (0.8, 0.1, 0.1), "LEFT": (0.1, 0.8, 0.1), "RIGHT": (0.1, 0.1, 0.8)}
ROBOT, LEFT, RIGHT = range(3)


def est(uid: int, label: str, final: bool) -> Estimate:
    return Estimate(utterance_id=uid, final=final, probs=P[label], n_frames=10, estimator="xae",
                    explanation=Explanation(sentence=""))


def write_session(folder, origin=100.0, operator=False):
    """Three utterances (true ROBOT, LEFT, RIGHT); a fourth the runtime heard but nobody labelled."""
    folder.mkdir()
    (folder / "session.json").write_text(json.dumps({"format": 1, "origin": origin}))
    msgs = []
    spans = {1: (1.0, 3.0), 2: (5.0, 7.0), 3: (9.0, 11.0), 4: (13.0, 14.0)}
    online = {1: ["ROBOT", "LEFT"], 2: ["LEFT"], 3: ["ROBOT", "RIGHT"], 4: ["ROBOT"]}
    final = {1: "ROBOT", 2: "ROBOT", 3: "RIGHT", 4: "ROBOT"}
    decided = {1: "ROBOT", 2: "LEFT", 3: "RIGHT", 4: "ROBOT"}  # utterance 2 corrected
    truth = {1: "ROBOT", 2: "LEFT", 3: "RIGHT"}
    for uid, (a, b) in spans.items():
        msgs.append((UTTERANCE_STARTED, UtteranceStarted(utterance_id=uid, onset=origin + a)))
        msgs += [(ESTIMATE, est(uid, lab, False)) for lab in online[uid]]
        if operator and uid in truth:
            msgs.append((OPERATOR_LABEL, OperatorLabel(utterance_id=None if uid == 2 else uid, addressee=truth[uid])))
        msgs.append((UTTERANCE_ENDED, UtteranceEnded(utterance_id=uid, onset=origin + a, end=origin + b)))
        msgs.append((ESTIMATE, est(uid, final[uid], True)))
        msgs.append((DECISION, Decision(utterance_id=uid, estimated=final[uid], addressee=decided[uid], action="none",
                                        corrected=final[uid] != decided[uid])))
    (folder / "messages.jsonl").write_text("".join(to_json_line(t, m) + "\n" for t, m in msgs))
    csv = folder.parent / f"{folder.name}.csv"
    csv.write_text("utterance_start,utterance_end,addressee\n0.9,3.1,ROBOT\n5.0,7.2,LEFT\n9.1,11.0,RIGHT\n"
                   "20.0,21.0,LEFT\n")  # the last one the runtime never heard
    return csv


@pytest.mark.parametrize("operator", [False, True])
def test_scores_all_final_and_corrected_estimates(tmp_path, operator):
    csv = write_session(tmp_path / "s", operator=operator)
    r = score_session(tmp_path / "s", None if operator else csv)
    assert r["true_utterances"] == (3 if operator else 4) and r["missed"] == (0 if operator else 1)
    a_true, a_pred = [ROBOT] * 3 + [LEFT] * 2 + [RIGHT] * 3, [ROBOT, LEFT, ROBOT, LEFT, ROBOT, ROBOT, RIGHT, RIGHT]
    assert r["all_estimates"]["n"] == 8
    assert r["all_estimates"]["weighted_f1"] == pytest.approx(weighted_f1(a_true, a_pred), abs=1e-5)
    assert r["final_estimate"]["n"] == 3
    assert r["final_estimate"]["weighted_f1"] == pytest.approx(weighted_f1([0, 1, 2], [0, 0, 2]), abs=1e-5)
    assert r["final_estimate"]["recall"] == {"ROBOT": 1.0, "LEFT": 0.0, "RIGHT": 1.0}
    assert r["corrected"]["weighted_f1"] == 1.0 and r["corrected_changed"] == 1
    # binary: final says ROBOT for the LEFT utterance -> one NOT-ROBOT missed
    assert r["final_estimate"]["binary_weighted_f1"] == pytest.approx(weighted_f1([0, 1, 1], [0, 0, 1], 2), abs=1e-5)
    assert r["corrected"]["binary_weighted_f1"] == 1.0
    pngs = write_pngs(r, tmp_path / "out")
    assert {p.name for p in pngs} >= {"confusion_all_estimates.png", "confusion_corrected.png", "binary_corrected.png"}
    assert "final_estimate" in format_table(r)


def test_a_session_without_ground_truth_is_refused(tmp_path):
    write_session(tmp_path / "s")
    with pytest.raises(DatasetError, match="no ground truth"):
        score_session(tmp_path / "s")


@pytest.mark.parametrize("content, message", [
    (b'{"format": 1, "ori', r"session.json: damaged"),
    (b"\xff\xfe\x00junk", r"session.json: damaged"),
    (b"[1, 2]", r"session.json: damaged"),
    (b'{"format": 1, "origin": "x"}', r"session.json: damaged"),
    (b'{"format": 1, "origin": NaN}', r"session.json: damaged"),
    (b'{"format": 7, "origin": 0.0}', r"session.json: recording format 7 is not one this version reads"),
])
def test_a_broken_session_json_is_refused_naming_it(tmp_path, content, message):
    """The same check as replay's (robot_runtime.hardware.recording.session_origin), for score and the builder."""
    from robot_runtime.errors import UserError
    from robot_runtime_plugins.training.from_session import build_from_session

    csv = write_session(tmp_path / "s")
    (tmp_path / "s" / "session.json").write_bytes(content)
    with pytest.raises(UserError, match=message):
        score_session(tmp_path / "s", csv)
    with pytest.raises(UserError, match=message):
        build_from_session(tmp_path / "s", csv)


def test_a_broken_truth_csv_is_refused_naming_it(tmp_path):
    csv = write_session(tmp_path / "s")
    csv.write_bytes(b"utterance_start,utterance_end,addressee\n\xff\xfe,1,ROBOT\n")
    with pytest.raises(DatasetError, match=r"s.csv: not UTF-8 text"):
        score_session(tmp_path / "s", csv)
    csv.write_text("utterance_start,utterance_end,addressee\n1.0,2.0,ROBOT\nnan,3.1,LEFT\n")
    with pytest.raises(DatasetError, match=r"s.csv row 2: utterance_start/utterance_end must be finite numbers"):
        score_session(tmp_path / "s", csv)


def test_a_message_that_lacks_a_payload_field_is_refused_naming_the_log(tmp_path):
    from robot_runtime_plugins.training.from_session import build_from_session

    csv = write_session(tmp_path / "s")
    log = tmp_path / "s" / "messages.jsonl"
    lines = log.read_text().splitlines()
    first = json.loads(lines[0])
    del first["payload"]["onset"]
    log.write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    with pytest.raises(DatasetError, match=r"s/messages.jsonl: a message lacks the field 'onset'"):
        score_session(tmp_path / "s", csv)
    with pytest.raises(DatasetError, match=r"s/messages.jsonl: a message lacks the field 'onset'"):
        build_from_session(tmp_path / "s", csv)


def test_score_checks_its_out_folder_before_scoring(tmp_path, capsys):
    import argparse

    from robot_runtime_plugins.training.plugin import robot_runtime_commands

    csv = write_session(tmp_path / "s")
    c = next(c for c in robot_runtime_commands() if c.name == "score")
    p = argparse.ArgumentParser()
    c.add_arguments(p)
    (tmp_path / "junk.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"--out .*junk.txt: is a file; give a folder"):
        c.run(p.parse_args([str(tmp_path / "s"), "--truth", str(csv), "--out", str(tmp_path / "junk.txt")]))
    assert capsys.readouterr().out == ""
    assert c.run(p.parse_args([str(tmp_path / "s"), "--truth", str(csv), "--out", str(tmp_path / "sc")])) == 0
    assert "final_estimate" in capsys.readouterr().out and (tmp_path / "sc" / "confusion_corrected.png").is_file()
