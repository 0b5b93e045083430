"""The split deployment of docs/split/ on the demo source: the perception half (hearing, vision, addressee) in one
``robot-runtime run`` process, the decision half (memory, controller, actions, speech) in another, bridged on
loopback in peer mode.

* On one lockstep clock (``run --fast`` on both sides, ``[bridge] clock = "leader"`` / ``"follower"``) the decisions
  the decision half logs are exactly those of a single-process ``run --fast`` of the same plugins: every field,
  the reason with its confidence figure, and the clock time of each decision.
* Killing the decision half is reported by the perception half, which plays the demo to its end; a restarted
  decision half rejoins and decides again (on the real clock).

The three fake-clock processes run at once: on a fake clock the machine's load changes how long a run takes, not
what it does.
"""

import importlib
import json
from pathlib import Path

import pytest

from robot_runtime import plugins as pl
from robot_runtime.events import read_events

from test_bridge_processes import Proc, free_port, until

pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[1]
SPLIT = ROOT / "docs" / "split"
MODULES = {  # entry-point name -> module, for plugins whose entry point is not installed (yet)
    "hearing": "robot_runtime_plugins.hearing.plugin", "vision": "robot_runtime_plugins.vision.plugin",
    "addressee": "robot_runtime_plugins.addressee.plugin", "bridge": "robot_runtime_plugins.bridge.plugin",
    "memory": "robot_runtime_plugins.memory.plugin", "controller": "robot_runtime_plugins.controller.plugin",
    "actions": "robot_runtime_plugins.actions.plugin", "speech": "robot_runtime_plugins.speech.plugin",
}


def plugin_names(names: list[str]) -> list[str]:
    installed = pl.discovered()
    return [n if n in installed else MODULES[n] for n in names]


def config_plugins(path: Path) -> list[str]:
    import tomllib

    return tomllib.loads(path.read_text())["runtime"]["plugins"]


@pytest.fixture(scope="module")
def halves():
    for mod in MODULES.values():
        try:
            importlib.import_module(mod)
        except Exception as e:  # another helper's plugin not there yet
            pytest.skip(f"{mod} cannot be imported: {type(e).__name__}: {e}")
    return config_plugins(SPLIT / "perception.toml"), config_plugins(SPLIT / "decision.toml")


def split_pair(tmp: Path, perception: list[str], decision: list[str], lockstep: bool = False) -> tuple[Proc, Proc]:
    ep = json.dumps([f"tcp/127.0.0.1:{free_port()}"])
    fast = ('runtime.clock="fake"',) if lockstep else ()
    lead = ('bridge.clock="leader"', 'bridge.followers=["decision"]') if lockstep else ()
    per = Proc(tmp, "perception", SPLIT / "perception.toml",
               (f"runtime.plugins={json.dumps(plugin_names(perception))}", f"bridge.listen={ep}",
                'hardware.tts="off"', *fast, *lead))
    dec = Proc(tmp, "decision", SPLIT / "decision.toml",
               (f"runtime.plugins={json.dumps(plugin_names(decision))}", f"bridge.connect={ep}", *fast,
                *(('bridge.clock="follower"',) if lockstep else ())))
    return per, dec


def decisions(proc: Proc) -> list[tuple[float, dict]]:
    """Each decision of the run with its clock time."""
    return [(e["t"], e["payload"]) for e in read_events(proc.events) if e["topic"] == "decision"]


def test_split_run_on_one_lockstep_clock_decides_exactly_as_one_process(tmp_path, halves):
    perception, decision = halves
    assert perception[0] == decision[0] == "bridge"  # first: its gate is on before any other module's timer
    single_cfg = tmp_path / "single.toml"
    single_cfg.write_text('[runtime]\nsource = "demo"\ndashboard = "off"\nclock = "fake"\n'
                          f"plugins = {json.dumps(plugin_names(perception[1:] + decision[1:]))}\n"
                          '[hardware]\ntts = "off"\n')
    single = Proc(tmp_path, "single", single_cfg)
    per, dec = split_pair(tmp_path, perception, decision, lockstep=True)
    try:
        dec.start()  # the follower first: the leader holds its clock until it has reported (either order works)
        per.start()
        single.start()
        assert single.p.wait(300) == 0, single.log.read_text()[-3000:]
        assert per.p.wait(300) == 0, per.log.read_text()[-3000:]
        assert dec.p.wait(60) == 0, dec.log.read_text()[-3000:]
    finally:
        for p in (single, per, dec):
            p.kill()
    ref, got = decisions(single), decisions(dec)
    print("single-process decisions:", ref)
    print("split decisions:         ", got)
    assert len({d["utterance_id"] for _, d in ref}) >= 3
    assert got == ref  # whole payloads (reason and confidence included) and clock times
    assert not per.messages("decision")  # decided on the other side only
    # the decision half stopped where the single process did: the end linger after the demo's end
    assert [r["clock"] for r in dec.logged("stop_requested")] == [r["clock"] for r in single.logged("stop_requested")]
    assert len(per.logged("bridge_lockstep_follower_joined", follower="decision")) == 1
    assert not per.logged("bridge_lockstep_gave_up")


def test_losing_the_decision_half_is_reported_and_it_rejoins(tmp_path, halves):
    per, dec = split_pair(tmp_path, *halves)
    try:
        dec.start()
        per.start()
        until(lambda: per.messages("utterance.started"), 120, "the first utterance", [per, dec])
        until(lambda: dec.messages("utterance.started"), 10, "it crossing the bridge", [per, dec])
        dec.p.kill()
        until(lambda: per.logged("bridge_peer_lost", peer="decision"), 10, "the loss to be reported", [per])
        dec.kill()
        dec.start()
        until(lambda: len(per.logged("bridge_peer_joined", peer="decision")) == 2, 60, "the rejoin", [per, dec])
        assert per.p.wait(120) == 0, per.log.read_text()[-3000:]  # it played the demo to its end
        assert dec.p.wait(30) == 0, dec.log.read_text()[-3000:]  # and the new decision half followed it
        assert dec.messages("perception")  # the new decision half was fed
        assert per.messages("source.ended")
    finally:
        per.kill()
        dec.kill()
