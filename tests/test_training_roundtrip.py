"""The lab's loop end to end (slow, ~3-5 min on 2 shared cores): record a session from a file source, label it with a
CSV, build a dataset, train the XAE for 1 epoch, evaluate it, load the checkpoint in the runtime, run the recorded
session again with it, and score that run."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import pytest

from robot_runtime.app import build_runtime, run_app
from robot_runtime.events import read_events
from robot_runtime.hardware.demo import SCENE_AUDIO, SCENE_TRUTH, SCENE_VIDEO, scene_truth
from robot_runtime.testing import plugin, runtime_config
from robot_runtime_plugins.training.plugin import robot_runtime_commands

DURATION = scene_truth()[1].end + 2.0  # the scene's first two utterances (ROBOT, LEFT) and the silence that ends the second


def modules() -> plugin:
    from robot_runtime_plugins.addressee.plugin import AddresseeModule
    from robot_runtime_plugins.controller.module import ControllerModule
    from robot_runtime_plugins.hearing.vad import VadModule
    from robot_runtime_plugins.memory.module import MemoryModule
    from robot_runtime_plugins.vision.perception import PerceptionModule
    from robot_runtime_plugins.vision.speaker import SpeakerModule

    return plugin(VadModule, PerceptionModule, SpeakerModule, AddresseeModule, MemoryModule, ControllerModule,
                  name="roundtrip")


def record(folder: Path, source: dict, addressee: dict) -> int:
    data = {"runtime": {"source": source["kind"], "dashboard": "off"}, "source": {source["kind"]: source["table"]},
            "hardware": {"tts": "off"}, "addressee": {"saliency": False, **addressee}}
    rt = build_runtime(runtime_config([], data), extra=(modules(),), core=True)
    return asyncio.run(run_app(rt, record=str(folder), duration=DURATION, echo=False))


def command(name: str, argv: list[str]) -> int:
    c = next(c for c in robot_runtime_commands() if c.name == name)
    p = argparse.ArgumentParser()
    c.add_arguments(p)
    return c.run(p.parse_args(argv))


def test_record_label_build_train_evaluate_deploy_score(tmp_path, capsys):
    pytest.importorskip("mediapipe")
    session = tmp_path / "session"
    file_source = {"kind": "file", "table": {"video": str(SCENE_VIDEO), "audio": str(SCENE_AUDIO)}}
    assert record(session, file_source, {"estimator": "geometric"}) == 0
    truth = tmp_path / "truth.csv"  # the scene's own ground truth, first two utterances
    truth.write_text("".join(SCENE_TRUTH.read_text().splitlines(keepends=True)[:3]))

    # build: one group per session for training, one per utterance to cross-validate within this one session
    from robot_runtime_plugins.training.dataset import Dataset, Sequences, write_dataset
    from robot_runtime_plugins.training.from_session import build_from_session

    assert command("dataset", ["from-session", str(tmp_path / "ds"), str(session), "--truth", str(truth)]) == 0
    ds = Dataset(tmp_path / "ds")
    assert ds.manifest["counts"]["ROBOT"] >= 2 and ds.manifest["counts"]["LEFT"] >= 2
    assert ds.group_names == ["session"]
    per_utt = write_dataset(tmp_path / "ds_utt", build_from_session(session, truth, seqs=Sequences(),
                                                                    group_per_utterance=True), source="per utterance")

    ckpt = tmp_path / "xae.pt"
    assert command("train", [str(tmp_path / "ds"), "--network", "xae", "--epochs", "1", "--seed", "3",
                             "--out", str(ckpt), "--quiet"]) == 0
    assert ckpt.is_file() and ckpt.with_suffix(".curves.png").is_file()
    from robot_runtime_plugins.addressee.checkpoint import load_checkpoint

    _, info = load_checkpoint(ckpt, expect="xae")
    assert info.training["sequences"] == len(ds) and info.training["epochs"] == 1

    capsys.readouterr()
    assert command("evaluate", [str(per_utt), "--network", "xae", "--epochs", "1", "--seeds", "0",
                                "--out", str(tmp_path / "eval"), "--quiet", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert {f["group"] for f in result["folds"]} == {"session/u1", "session/u2"}
    assert 0.0 <= result["weighted_f1_mean"] <= 1.0 and (tmp_path / "eval" / "confusion.png").is_file()

    # deploy: the same recorded session again, replayed, with the new checkpoint
    again = tmp_path / "again"
    replay = {"kind": "replay", "table": {"dir": str(session)}}
    assert record(again, replay, {"estimator": "xae", "checkpoint": str(ckpt)}) == 0
    estimates = [e for e in read_events(again / "messages.jsonl") if e["topic"] == "addressee.estimate"]
    assert estimates and {e["payload"]["estimator"] for e in estimates} == {"xae"}
    assert any(e["payload"]["final"] for e in estimates)

    capsys.readouterr()
    assert command("score", [str(again), "--truth", str(truth), "--json"]) == 0
    score = json.loads(capsys.readouterr().out)
    assert score["final_estimate"]["n"] >= 1 and score["all_estimates"]["n"] >= score["final_estimate"]["n"]
    assert score["corrected"]["n"] >= 1  # the controller's decisions
    assert (again / "score" / "confusion_final_estimate.png").is_file()
