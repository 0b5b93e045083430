"""One logical fake clock for the runtimes of a split deployment: the lockstep clock over the bridge.

Each runtime runs on its own :class:`~robot_runtime.clock.FakeClock`; the bridge installs a *gate* on it (see
``FakeClock.gate``), so time moves only when the leader says where to. Conservative lockstep, in rounds:

1. Every runtime works until it is idle (its clock settled, its outbox empty, nothing being republished), then
   each follower *reports*: its next timer, per topic the ``seq`` of the last message it handed to Zenoh, per sender
   and topic the ``seq`` of the last message that arrived, and how many arrivals it holds.
2. The leader waits for a report from every live follower for the current *epoch* (the last command) and checks
   that nothing is in flight: for every pair of runtimes, the last message one sent on a topic the other takes has
   arrived there.
3. Arrivals are *held* by each inbox until then. If any runtime holds some, the leader commands ``deliver``: each
   publishes exactly what it holds, on the same clock time, and the round starts again (what they publish in turn
   may cross back, still at the same time).
4. Nothing held, nothing in flight: the leader commands ``go T``, T the earliest timer of all; each moves its clock
   to T (firing its timer if it is due then) and the round starts again.

A follower is *taken in* when its first report (epoch -1) reaches the leader, which answers ``sync`` with its clock
time: the follower's clock jumps there before it reports again. Commands name the followers they are for, so one
that is not in yet ignores them (it only makes sure the leader has its report). Lost followers drop out; a follower
whose leader is lost stops its run.

Holding until the barrier makes a split run repeatable: what a runtime does at one clock time never depends on how
fast a message crossed the network. Two runtimes whose timers fall at the same time fire them in the same round,
each seeing what the other published before that time (in one process they would fire one after the other).

This module is the protocol, without Zenoh: the bridge gives it a :class:`Node` (its local state, and how to
send). Everything here runs on the event loop.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

ROLES = ("off", "leader", "follower")


@dataclass(frozen=True)
class Report:
    """A runtime's state when idle (see the module docstring)."""

    name: str
    inc: str  # incarnation: a process restarted under the same name starts afresh
    epoch: int  # the last command carried out (-1: none yet)
    due: float | None  # its next timer
    sent: dict[str, int] = field(default_factory=dict)  # topic -> seq of the last message sent
    sub: tuple[str, ...] = ()  # topics it takes from the bridge
    arrived: dict[str, dict[str, int]] = field(default_factory=dict)  # sender -> topic -> seq of the last arrival
    held: int = 0  # arrivals not yet published here

    def encode(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def decode(cls, data: bytes) -> Report:
        d = json.loads(data)
        return cls(d["name"], d["inc"], int(d["epoch"]), d["due"], {k: int(v) for k, v in d["sent"].items()},
                   tuple(d["sub"]), {s: {k: int(v) for k, v in t.items()} for s, t in d["arrived"].items()},
                   int(d["held"]))


@dataclass(frozen=True)
class Command:
    """From the leader: ``go`` (move the clock to ``t``), ``deliver`` (publish what you hold) or ``sync`` (report;
    with ``t``, to a follower that has just joined: first catch up with the leader's clock)."""

    leader: str
    epoch: int
    kind: str
    t: float | None = None
    to: tuple[str, ...] = ()  # the followers it is for: one not (yet) included ignores it

    def encode(self) -> bytes:
        return json.dumps(asdict(self)).encode()  # floats as repr: the same time on both sides, to the bit

    @classmethod
    def decode(cls, data: bytes) -> Command:
        d = json.loads(data)
        if d["kind"] not in ("go", "deliver", "sync"):
            raise ValueError(f"unknown lockstep command {d['kind']!r}")
        return cls(str(d["leader"]), int(d["epoch"]), d["kind"], d["t"], tuple(d["to"]))


class Node(Protocol):
    """What the lockstep needs from the bridge."""

    def snapshot(self, epoch: int, due: float | None) -> Report | None:
        """This runtime's report, or None while it is not idle yet (it pokes the lockstep when that changes)."""

    def release(self) -> None:
        """Publish the held arrivals."""

    def send_report(self, r: Report) -> None: ...

    def send_command(self, c: Command) -> None: ...


Pair = tuple[str, str, str, str, str]  # receiver name, receiver inc, sender name, sender inc, topic


class Lockstep:
    """The gate of one runtime's FakeClock, as leader or follower."""

    def __init__(self, role: str, name: str, node: Node, log: Any, now: Callable[[], float],
                 followers: tuple[str, ...] = (), timeout_s: float = 10.0, resend_s: float = 0.5,
                 on_leader_lost: Callable[[str], None] | None = None) -> None:
        if role not in ("leader", "follower"):
            raise ValueError(f"lockstep role must be 'leader' or 'follower', got {role!r}")
        self.role, self.name, self.node, self.log, self._now = role, name, node, log, now
        self.epoch = 0 if role == "leader" else -1
        self.changed = asyncio.Event()  # the gate's wake-up
        self.joined_event = asyncio.Event()  # set once joined() is true
        self.closed = False
        self.rounds = 0
        # leader
        self.reports: dict[str, Report] = {}  # the latest report of each live follower
        self.awaited = set(followers)  # time does not start before these have reported once
        self._included: set[tuple[str, str]] = set()
        self._bases: dict[Pair, int] = {}  # what was sent before the receiver joined: not waited for
        self._last: Command | None = None
        self._stall: tuple[tuple[str, ...], float] | None = None
        self._waiting: tuple[list[str], float] | None = None  # followers behind this epoch, since when (wall)
        self.timeout_s, self.resend_s = timeout_s, resend_s
        # follower
        self.leader: str | None = None
        self._pending: Command | None = None
        self._target: float | None = None  # the time of the last go, until this clock has reached it
        self._sent: Report | None = None
        self._force = False
        self._on_leader_lost = on_leader_lost or (lambda name: None)

    # -- events (on the loop) ----------------------------------------------------------------------------------------
    def poke(self) -> None:
        self.changed.set()

    def on_report(self, r: Report) -> None:
        if self.role == "leader" and not self.closed:
            self.reports[r.name] = r
            if self.joined():
                self.joined_event.set()
            if r.epoch < 0:  # a follower that has not joined yet: it first catches up with our clock
                self.node.send_command(Command(self.name, self.epoch, "sync", self._now(), (r.name,)))
            self.poke()

    def followers_text(self) -> str:
        return ", ".join(sorted(self.awaited)) or "nobody"

    def joined(self) -> bool:
        """Leader: every follower it waits for has reported; follower: a leader has spoken."""
        return (not self.awaited - self.reports.keys()) if self.role == "leader" else self.epoch >= 0

    def on_command(self, c: Command) -> None:
        if self.role != "follower" or self.closed:
            return
        if self.name not in c.to:  # not for us (yet): make sure the leader knows we are here
            self._force = True
            self.poke()
            return
        if self.leader is not None and c.leader != self.leader:
            self.log.error("bridge_lockstep_two_leaders", leader=self.leader, other=c.leader,
                           hint="give exactly one runtime [bridge] clock = \"leader\" per namespace")
            return
        if c.epoch > self.epoch:
            if self._pending is None or c.epoch > self._pending.epoch:
                self._pending = c
        else:
            self._force = True  # a resend: the leader did not get our last report
        self.poke()

    def peer_joined(self, name: str) -> None:
        if self.role == "follower":
            self._force = True  # the leader may have missed what we reported before it was up
            self.poke()

    def peer_lost(self, name: str) -> None:
        if self.role == "leader":
            if self.reports.pop(name, None) is not None:
                self.log.warning("bridge_lockstep_follower_lost", follower=name, note="the clock goes on without it")
                self.poke()
        elif name == self.leader:
            self._on_leader_lost(name)

    def close(self) -> None:
        """Stop gating: the gate returns at once and the bridge takes it off the clock."""
        self.closed = True
        self.poke()

    # -- the gate -----------------------------------------------------------------------------------------------------
    async def gate(self, due: float | None) -> float | None:
        self.changed.clear()  # before reading any state: a poke from here on is not lost
        if self.closed:
            return None
        return await (self._lead(due) if self.role == "leader" else self._follow(due))

    async def _wait(self, timeout: float | None = None) -> bool:
        """Until something changes (True) or ``timeout`` wall seconds pass (False)."""
        try:
            await asyncio.wait_for(self.changed.wait(), timeout)  # wall-clock: waiting on other processes
            return True
        except TimeoutError:
            return False

    async def _follow(self, due: float | None) -> float | None:
        if self._target is not None:
            if self._now() < self._target:  # a late joiner catching up: its timers fire one by one, locally
                return self._target
            self._target = None
        c = self._pending
        if c is not None:
            self._pending = None
            self.epoch, self.leader = c.epoch, c.leader
            self.joined_event.set()
            self.rounds += 1
            if c.kind == "deliver":
                self.node.release()
                return None
            if c.kind == "go" or (c.kind == "sync" and c.t is not None):
                self._target = c.t  # sync with a time: a late joiner first catches up with the leader's clock
                return c.t
        mine = self.node.snapshot(self.epoch, due)
        if mine is None:
            await self._wait()
            return None
        if mine != self._sent or self._force:
            self._force = False
            self._sent = mine
            self.node.send_report(mine)
        await self._wait()
        return None

    def _command(self, kind: str, t: float | None = None) -> None:
        self.epoch += 1
        self.rounds += 1
        self._last = Command(self.name, self.epoch, kind, t, tuple(sorted(self.reports)))
        self.node.send_command(self._last)

    def _resend(self) -> None:
        self.node.send_command(self._last or Command(self.name, self.epoch, "sync", None, tuple(sorted(self.reports))))

    async def _lead(self, due: float | None) -> float | None:
        mine = self.node.snapshot(self.epoch, due)
        if mine is None:
            await self._wait()
            return None
        missing = self.awaited - self.reports.keys()
        if missing:
            if not await self._wait(self.resend_s):
                self._resend()
            return None
        self.awaited = set()  # all there once: from now on a lost follower is not waited for
        behind = sorted(r.name for r in self.reports.values() if r.epoch != self.epoch)
        if behind:
            self._note_waiting(behind)
            if not await self._wait(self.resend_s):
                self._resend()
            return None
        self._waiting = None
        parts = [mine, *self.reports.values()]
        self._include(parts)
        flying = self._in_flight(parts)
        if flying:
            await self._wait_in_flight(parts, flying)
            return None
        self._stall = None
        if any(p.held for p in parts):
            self._command("deliver")
            self.node.release()
            return None
        dues = [p.due for p in parts if p.due is not None]
        if not dues:  # no timer anywhere and nothing in flight: only the outside world can wake us
            await self._wait()
            return None
        t = min(dues)
        self._command("go", t)
        return t

    def _note_waiting(self, behind: list[str]) -> None:
        """A live follower that does not report holds every clock still: say so once per ``timeout_s`` of it."""
        now = asyncio.get_running_loop().time()  # wall-clock: how long a follower has been silent
        if self._waiting is None or self._waiting[0] != behind:
            self._waiting = (behind, now)
        elif now - self._waiting[1] > self.timeout_s:
            self.log.warning("bridge_lockstep_follower_silent", followers=behind, waited_s=self.timeout_s,
                             epoch=self.epoch, note="the clock waits for their report (busy, or stuck?)")
            self._waiting = (behind, now)

    async def _wait_in_flight(self, parts: list[Report], flying: list[Pair]) -> None:
        now = asyncio.get_running_loop().time()  # wall-clock: how long a message has been missing
        key = tuple("/".join(p) for p in flying)
        if self._stall is None or self._stall[0] != key:
            self._stall = (key, now)
        elif now - self._stall[1] > self.timeout_s:
            by_name = {p.name: p for p in parts}
            for pair in flying:
                self._bases[pair] = by_name[pair[2]].sent[pair[4]]
            self.log.warning("bridge_lockstep_gave_up", waited_s=self.timeout_s,
                             missing=[f"{s} -> {r}: {x}" for r, _, s, _, x in flying],
                             note="taken as lost; the clock goes on")
            self._stall = None
            return
        if not await self._wait(self.resend_s):
            self._resend()

    def _include(self, parts: list[Report]) -> None:
        """A runtime seen for the first time: what was sent to or by it before is not waited for."""
        for p in parts:
            if (p.name, p.inc) in self._included:
                continue
            self._included.add((p.name, p.inc))
            if p.name != self.name:
                self.log.info("bridge_lockstep_follower_joined", follower=p.name, epoch=self.epoch)
            for pair, last in self._pairs(parts):
                if p.name in (pair[0], pair[2]):
                    self._bases[pair] = last

    @staticmethod
    def _pairs(parts: list[Report]) -> list[tuple[Pair, int]]:
        """Every (receiver, sender, topic) with something sent, and the seq of the last message sent."""
        out = []
        for s in parts:
            for r in parts:
                if r is s:
                    continue
                for x in r.sub:
                    last = s.sent.get(x)
                    if last is not None:
                        out.append(((r.name, r.inc, s.name, s.inc, x), last))
        return out

    def _in_flight(self, parts: list[Report]) -> list[Pair]:
        by_name = {p.name: p for p in parts}
        return [pair for pair, last in self._pairs(parts)
                if by_name[pair[0]].arrived.get(pair[2], {}).get(pair[4]) != last and self._bases.get(pair) != last]
