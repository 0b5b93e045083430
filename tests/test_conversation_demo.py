"""End to end on the demo scene (slow: the whole pipeline, ~2-3 min on 2 cores): ``robot-runtime run --fast
--events`` logs, per utterance, its start, estimates every 0.8 s, its end, the final estimate, the decision and the
action taken, in that order."""

from __future__ import annotations

import json

import pytest

from robot_runtime import cli

PLUGINS = [f"robot_runtime_plugins.{p}.plugin" for p in
           ("hearing", "vision", "addressee", "memory", "controller", "actions", "speech")]


def test_demo_events_show_each_utterance_in_order(tmp_path):
    pytest.importorskip("mediapipe")
    pytest.importorskip("faster_whisper")
    events = tmp_path / "events.jsonl"
    config = tmp_path / "config.toml"  # only the plugins this test needs, whatever ./config.toml holds
    config.write_text(f'[runtime]\nsource = "demo"\nplugins = {json.dumps(PLUGINS)}\n\n'
                      '[speech]\ntemplate = "Okay."  # short replies: the robot\'s voice hides less of the scene\n')
    rc = cli.main(["run", "--config", str(config), "--fast", "--no-dashboard", "--quiet", "--events", str(events)])
    assert rc == 0
    rows = [json.loads(line) for line in events.read_text().splitlines()]
    started = [r["payload"]["utterance_id"] for r in rows if r["topic"] == "utterance.started"]
    assert len(started) >= 3  # the scene has four; the robot's own voice may hide one
    for uid in started:
        def of(topic, **match):
            return [i for i, r in enumerate(rows) if r["topic"] == topic
                    and r["payload"].get("utterance_id") == uid
                    and all(r["payload"].get(k) == v for k, v in match.items())]
        [s] = of("utterance.started")
        [e] = of("utterance.ended")
        online = of("addressee.estimate", final=False)
        [f] = of("addressee.estimate", final=True)
        decisions = of("decision")
        assert online and decisions, f"utterance {uid}: no estimates or no decision"
        d = decisions[0]
        assert s < online[0] and online[-1] < e < f < d
        times = [rows[i]["t"] for i in online]
        assert all(abs((b - a) - 0.8) < 0.05 for a, b in zip(times, times[1:])), times
        action = rows[d]["payload"]["action"]
        after = rows[d + 1:]
        if action == "reply":
            assert any(r["topic"] == "voice.say" and r["payload"]["utterance_id"] == uid
                       and r["payload"]["kind"] == "reply" for r in after)
        elif action in ("turn", "explore"):
            assert any(r["topic"] == "head.look" for r in after)
