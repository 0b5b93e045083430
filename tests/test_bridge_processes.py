"""Two ``robot-runtime run --config`` processes bridged on loopback (peer mode, no router), at the bridge level:
a scripted publisher in one, the receiving half in the other.

* what the receiver logs equals what the publisher logged, message for message, and both end by themselves;
* killing the receiver is reported by the publisher, which keeps running; a restarted receiver rejoins.

Every process is killed in ``finally``; every wait is bounded.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from robot_runtime.events import read_events

pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = "robot_runtime_plugins.bridge.plugin"

SCRIPT = textwrap.dedent('''
    """A scripted decision maker: waits for a peer, then publishes `count` decisions (0: forever)."""
    from dataclasses import dataclass

    from robot_runtime import Module, hookimpl, setting
    from robot_runtime.topics import DECISION, SOURCE_ENDED, Decision, SourceEnded
    from robot_runtime_plugins.bridge.topics import PEER


    @dataclass(frozen=True)
    class ScriptConfig:
        period_s: float = setting(0.02)
        count: int = setting(0)


    class Script(Module):
        name = "script"
        Config = ScriptConfig
        publishes = (DECISION, SOURCE_ENDED)
        subscribes = (PEER,)

        async def start(self):
            self.n = 0
            self.go = False
            self.ctx.subscribe(PEER, self.peer)
            self.ctx.every(self.config.period_s, self.tick)

        def peer(self, m):
            self.go = self.go or m.status == "joined"

        async def tick(self, t):
            if not self.go or (self.config.count and self.n >= self.config.count):
                return
            self.n += 1
            action = ("reply", "turn", "explore", "none")[self.n % 4]
            await self.ctx.publish(DECISION, Decision(self.n, "LEFT", "RIGHT", action, self.n % 3 == 0, f"#{self.n}"))
            if self.n == self.config.count:
                await self.ctx.publish(SOURCE_ENDED, SourceEnded("script done"))
                self.ctx.request_stop("script done")


    @hookimpl
    def robot_runtime_modules():
        return [Script]
''')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def toml_list(xs) -> str:
    return "[" + ", ".join(json.dumps(x) for x in xs) + "]"


class Proc:
    """One `robot-runtime run` child, its JSON log on a file, its events log."""

    def __init__(self, tmp: Path, name: str, config: Path, sets: tuple[str, ...] = ()) -> None:
        self.tmp, self.name, self.config, self.sets = tmp, name, config, list(sets)
        self.runs = 0
        self.p: subprocess.Popen | None = None

    @classmethod
    def write(cls, tmp: Path, name: str, plugins, bridge: dict, extra: str = "") -> "Proc":
        """A child with a config of its own: a `remote` source, the given plugins and [bridge] table."""
        lines = [f"{k} = {toml_list(v) if isinstance(v, list) else json.dumps(v)}" for k, v in bridge.items()]
        config = tmp / f"{name}.toml"
        config.write_text(
            f'[runtime]\nsource = "remote"\ndashboard = "off"\nplugins = {toml_list(plugins)}\n\n'
            "[bridge]\n" + "\n".join(lines) + "\n" + extra)
        return cls(tmp, name, config)

    def start(self) -> "Proc":
        self.runs += 1
        self.events = self.tmp / f"{self.name}-{self.runs}.jsonl"
        self.log = self.tmp / f"{self.name}-{self.runs}.log"
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(self.tmp), os.environ.get("PYTHONPATH", "")])}
        self._logf = open(self.log, "w")
        self.p = subprocess.Popen(
            [sys.executable, "-m", "robot_runtime.cli", "--log-json", "run", "--config", str(self.config),
             "--events", str(self.events), "--quiet", *(x for kv in self.sets for x in ("--set", kv))],
            cwd=self.tmp, env=env, stdout=subprocess.DEVNULL, stderr=self._logf)
        return self

    def records(self) -> list[dict]:
        out = []
        for line in self.log.read_text().splitlines() if self.log.exists() else []:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
        return out

    def logged(self, event: str, **match) -> list[dict]:
        return [r for r in self.records() if r.get("event") == event and all(r.get(k) == v for k, v in match.items())]

    def messages(self, topic: str, run: int | None = None) -> list[dict]:
        path = self.tmp / f"{self.name}-{run or self.runs}.jsonl"
        return [e["payload"] for e in read_events(path) if e["topic"] == topic] if path.exists() else []

    def decisions(self, run: int | None = None) -> list[dict]:
        return self.messages("decision", run)

    def alive(self) -> bool:
        return self.p is not None and self.p.poll() is None

    def kill(self) -> None:
        if self.alive():
            self.p.kill()
        if self.p is not None:
            self.p.wait(10)
            self._logf.close()

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT, as a user's Ctrl-C, then wait for the exit code."""
        if self.alive():
            self.p.send_signal(signal.SIGINT)
        try:
            return self.p.wait(timeout)
        finally:
            self.kill()


def until(pred, timeout: float, what: str, procs=()) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        for pr in procs:
            assert pr.alive(), f"{pr.name} exited early ({pr.p.returncode}): {pr.log.read_text()[-2000:]}"
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


@pytest.fixture
def script_dir(tmp_path: Path) -> Path:
    (tmp_path / "bridge_script.py").write_text(SCRIPT)
    return tmp_path


def pair(tmp: Path, count: int):
    port = free_port()
    ep = [f"tcp/127.0.0.1:{port}"]
    pub = Proc.write(tmp, "pub", [BRIDGE, "bridge_script:"],
               {"name": "pub", "listen": ep, "publish": ["decision", "source.ended"], "peer_timeout_s": 1.0},
               f"\n[script]\ncount = {count}\n")
    sub = Proc.write(tmp, "sub", [BRIDGE],
               {"name": "sub", "connect": ep, "subscribe": ["decision", "source.ended"], "peer_timeout_s": 1.0,
                "stop_on_remote_end": True})
    return pub, sub


def test_the_receiving_process_logs_the_same_decisions(script_dir):
    pub, sub = pair(script_dir, count=60)
    try:
        sub.start()  # the connecting side first: it retries until the listener is up
        pub.start()
        assert pub.p.wait(60) == 0, pub.log.read_text()[-2000:]
        assert sub.p.wait(30) == 0, sub.log.read_text()[-2000:]
        sent, got = pub.decisions(), sub.decisions()
        assert len(sent) == 60
        assert got == sent  # same payloads, same order
        assert sub.logged("stop_requested")[0]["reason"].startswith("the remote source ended")
    finally:
        pub.kill()
        sub.kill()


def test_a_killed_peer_is_reported_and_a_restarted_one_rejoins(script_dir):
    pub, sub = pair(script_dir, count=0)
    try:
        pub.start()
        sub.start()
        until(lambda: len(sub.decisions()) >= 20, 30, "decisions reaching the receiver", [pub, sub])
        assert pub.logged("bridge_peer_joined", peer="sub")
        sub.p.kill()  # no goodbye: the TCP link just drops
        t_kill = time.monotonic()
        until(lambda: pub.logged("bridge_peer_lost", peer="sub"), 10, "the publisher to report the loss", [pub])
        detected_s = time.monotonic() - t_kill
        sub.kill()
        first = [d["utterance_id"] for d in sub.decisions(1)]
        n_at_loss = len(pub.decisions())
        until(lambda: len(pub.decisions()) > n_at_loss + 10, 10, "the publisher to keep going", [pub])
        sub.start()
        until(lambda: len(pub.logged("bridge_peer_joined", peer="sub")) == 2, 20, "the rejoin", [pub, sub])
        until(lambda: len(sub.decisions()) >= 10, 20, "decisions after the rejoin", [pub, sub])
        second = [d["utterance_id"] for d in sub.decisions(2)]
        assert pub.alive()
        assert first == list(range(first[0], first[0] + len(first)))  # no gap, no duplicate
        assert second == list(range(second[0], second[0] + len(second)))
        assert second[0] > first[-1]
        assert detected_s < 3.0
        lost = pub.logged("bridge_peer_lost", peer="sub")
        assert len(lost) == 1 and lost[0]["level"] == "warning"
        assert pub.stop() == 0
    finally:
        pub.kill()
        sub.kill()
