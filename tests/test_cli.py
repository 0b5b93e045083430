"""The robot-runtime command as a user runs it: listing plugins, checking configs, clean shutdown on SIGINT."""

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).with_name("robot-runtime")
TESTDATA = ROOT.parent / "shared" / "testdata"


def cli(*args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(EXE), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_plugins_lists_every_built_in_plugin():
    built_in = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["robot_runtime.plugins"]
    r = cli("plugins")
    assert r.returncode == 0, r.stderr
    listed = {line.split()[0]: line for line in r.stdout.splitlines() if line and not line.startswith(" ")}
    assert set(built_in) <= set(listed)
    assert all("BROKEN" not in line for line in listed.values())
    assert "module vad: publishes vad.flag" in r.stdout


def test_config_check_passes_on_the_default_config():
    r = cli("config", "check", "config.toml")
    assert r.returncode == 0, r.stderr
    assert "config.toml: ok" in r.stdout


def test_config_check_names_a_misspelt_key_and_exits_2(tmp_path: Path):
    text = (ROOT / "config.toml").read_text().replace("silence_s = 1.5", "silense_s = 1.5")
    (tmp_path / "bad.toml").write_text(text)
    r = cli("config", "check", str(tmp_path / "bad.toml"))
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "robot-runtime: error: bad.toml: [vad] unknown key 'silense_s' (did you mean 'silence_s'?)"
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "runtime.source=\"nosuch\""], "source 'nosuch' is not a known source"),
        (["--set", "vad.silence_s=-1"], "[vad] silence_s must be >= 0"),
        (["--set", "vad.silence_s=nan"], "[vad] silence_s must be a number, got nan"),
        (["--set", "runtime.plugins=[\"nosuch\"]"], "unknown plugin 'nosuch'"),
    ],
)
def test_config_errors_are_one_line_with_exit_code_2(args: list[str], message: str):
    r = cli("config", "check", "config.toml", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr


@pytest.mark.parametrize("args, message", [
    (["--duration=-1"], "robot-runtime run: error: argument --duration: expected a finite number of seconds > 0, got '-1'"),
    (["--duration=nan"], "robot-runtime run: error: argument --duration: expected a finite number of seconds > 0, got 'nan'"),
    (["--source", ""], "robot-runtime: error: config.toml: [runtime] source '' is not a known source"),
])
def test_run_options_out_of_range_are_refused_before_anything_starts(args: list[str], message: str):
    r = cli("run", "--no-dashboard", *args)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith(message), r.stderr


def test_a_config_that_is_no_toml_text_is_one_line_naming_it(tmp_path: Path):
    (tmp_path / "junk.toml").write_bytes(b"\xad\xff\x00 binary")
    (tmp_path / "folder.toml").mkdir()
    for name, message in [("junk.toml", "not a TOML file (not UTF-8 text)"), ("folder.toml", "is a folder, not a config file")]:
        r = cli("config", "check", str(tmp_path / name))
        assert r.returncode == 2
        assert r.stderr.strip().splitlines() == [f"robot-runtime: error: {tmp_path / name}: {message}"]


def test_run_never_overwrites_an_events_file_or_a_folder_that_holds_files(tmp_path: Path):
    old = tmp_path / "old.jsonl"
    old.write_text("an earlier run's log\n")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "video.mp4").write_bytes(b"the user's own video")
    (tmp_path / "demo.toml").write_text('[runtime]\nsource = "demo"\nplugins = []\n[hardware]\ntts = "off"\n')
    run = ("run", "--config", "demo.toml", "--fast", "--duration", "1", "--no-dashboard", "--quiet")
    r = cli(*run, "--events", str(old), cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == (
        f"robot-runtime: error: --events {old}: already exists; choose a new file (it was left as it is)")
    new = tmp_path / "new.jsonl"
    r = cli(*run, "--events", str(new), "--record", str(mine), cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == (
        f"robot-runtime: error: --record {mine}: the folder is not empty; choose a new or empty folder")
    assert old.read_text() == "an earlier run's log\n"
    assert [p.name for p in mine.iterdir()] == ["video.mp4"] and (mine / "video.mp4").read_bytes() == b"the user's own video"
    assert not new.exists()  # refused before the run: the same command can be run again once the folder is fixed
    r = cli(*run, "--events", str(new), "--record", str(tmp_path / "rec"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert new.stat().st_size > 0 and (tmp_path / "rec" / "session.json").exists()


@pytest.mark.skipif(not (TESTDATA / "audio" / "pyannote_sample.wav").exists(), reason="../shared/testdata is absent")
def test_sigint_exits_0_within_2_s_with_every_reliable_message_delivered(tmp_path: Path):
    received = tmp_path / "received.txt"
    events = tmp_path / "events.jsonl"
    config = tmp_path / "run.toml"
    config.write_text(
        "[runtime]\n"
        'source = "file"\n'
        'plugins = ["hearing", "sink_plugin"]\n'
        "[source.file]\n"
        f'audio = "{TESTDATA / "audio" / "pyannote_sample.wav"}"\n'
        "[sink]\n"
        f'path = "{received}"\n'
        "delay_s = 0.004\n"
        "[stt]\n"
        'model = "none"\n'
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "tests")}
    proc = subprocess.Popen([str(EXE), "run", "--config", str(config), "--events", str(events), "--quiet"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until audio flows
            if received.exists() and len(received.read_text().splitlines()) > 100:
                break
            if proc.poll() is not None:
                pytest.fail(f"the run ended early: {proc.stderr.read()}")
            time.sleep(0.1)
        else:
            pytest.fail("no audio delivered within 60 s")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert elapsed < 2.0, f"shutdown took {elapsed:.2f} s"
    published = [json.loads(line)["seq"] for line in events.read_text().splitlines()
                 if json.loads(line)["topic"] == "audio.chunk"]
    got = [int(s) for s in received.read_text().split()]
    assert len(published) > 100
    assert got == published, "every published audio chunk (a reliable topic) reaches the subscriber, in order"
