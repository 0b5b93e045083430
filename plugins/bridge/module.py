"""The ``bridge`` module: chosen topics of this runtime's bus published on Zenoh, and other runtimes' topics
republished here.

Topic ``camera.frame`` travels on the key expression ``<namespace>/camera.frame``. Every payload names its sender
(this runtime's id), so a runtime never hears itself, and a message that arrived over the bridge is never sent on
again (no echo between two runtimes that both bridge the same topic). Each runtime also holds a Zenoh liveliness
token ``<namespace>/@bridge/<id>``; the others see it appear and vanish, which is how a lost peer is reported
(``bridge.peer``), within ``peer_timeout_s`` on a silent network and at once when the process dies.

Zenoh's API blocks and calls back on its own threads, so nothing here calls Zenoh from the event loop except at
start and stop: outgoing messages go through an :class:`~.outbox.Outbox` (one sender thread), incoming ones
through an :class:`~.inbox.Inbox` (one task on the loop).

With ``clock = "leader"`` / ``"follower"`` (fake clock only: ``run --fast``) the runtimes share one logical clock,
the lockstep of :mod:`.lockstep`: the bridge gates its FakeClock, holds what arrives until every runtime is idle,
and exchanges small reports and commands on ``<namespace>/@lockstep/report`` and ``.../command``.
"""

from __future__ import annotations

import asyncio
import os
import re
import secrets
import socket
from dataclasses import dataclass
from typing import Any

from robot_runtime.bus import Bus, Message, Topic
from robot_runtime.clock import FakeClock
from robot_runtime.config import setting
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import SOURCE_ENDED

from .codec import CodecError, Decoder, Encoder, Incompatible, preload_jpeg, read_header
from .courier import Courier
from .inbox import Inbox
from .lockstep import ROLES, Command, Lockstep, Report
from .outbox import Outbox
from .session import SessionError, SessionSettings, open_session
from .topics import PEER, PeerStatus

_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")  # one key-expression chunk, no wildcards or separators


@dataclass(frozen=True)
class BridgeConfig:
    namespace: str = setting("robot", help="key-expression prefix; runtimes bridge only within one namespace")
    name: str = setting("", help="this runtime's id on the bridge, unique on the network; default <hostname>-<pid>")
    publish: list[str] = setting([], help="topics of this bus to send to other runtimes")
    subscribe: list[str] = setting([], help="topics to receive from other runtimes and publish here")
    mode: str = setting("peer", choices=("peer", "client"), help="peer: direct links, no router; client: via zenohd")
    listen: list[str] = setting([], help='endpoints to accept peers on, e.g. ["tcp/0.0.0.0:7447"]')
    connect: list[str] = setting([], help='endpoints of other runtimes, e.g. ["tcp/192.168.1.20:7447"]')
    peer_timeout_s: float = setting(2.0, min=0.1, max=60.0, help="a silent peer is declared lost after this")
    multicast_scouting: bool = setting(False, help="also discover peers on the LAN by UDP multicast")
    jpeg_quality: int = setting(0, min=0, max=100, help="0: send images raw; 1-100: as JPEG of this quality")
    stop_on_remote_end: bool = setting(False, help="stop this runtime when a source.ended arrives over the bridge "
                                                   "(the decision half of a split run on a file or the demo)")
    express: bool = setting(False, help="send each message in its own network write instead of letting Zenoh batch "
                                        "(measured: no lower latency here, half the throughput)")
    reliable_high_water: int = setting(1000, min=2, help="reliable messages queued (for the network, or from it for "
                                                          "this loop) beyond which their publishers are held back; "
                                                          "nothing is dropped")
    clock: str = setting("off", choices=ROLES, help="one logical fake clock across runtimes (needs [runtime] clock = "
                                                    "\"fake\"): the runtime with the finite source leads, the "
                                                    "others follow; off: each runtime keeps its own clock")
    followers: list[str] = setting([], help="clock = \"leader\": names of the followers whose first report the "
                                            "clock waits for before it starts")
    lockstep_timeout_s: float = setting(10.0, min=0.1, max=3600.0,
                                        help="lockstep: a message still missing after this many wall seconds is "
                                             "taken as lost (logged) and the clock goes on")


class Bridge(Module):
    name = "bridge"
    Config = BridgeConfig
    publishes = (PEER,)
    subscribes = ()

    # -- start ----------------------------------------------------------------------------------------------------
    async def start(self) -> None:
        import zenoh

        c: BridgeConfig = self.config
        rt = self.ctx.service("runtime")
        self.bus: Bus = rt.bus
        self.loop = asyncio.get_running_loop()
        self.peer_id = c.name or f"{socket.gethostname()}-{os.getpid()}"
        ns = c.namespace.strip("/")
        if not ns or not all(_CHUNK.match(p) for p in ns.split("/")):
            raise ModuleError(f"[bridge] namespace {c.namespace!r} must be words separated by '/', "
                              "without wildcards such as '*' or '$'")
        if not _CHUNK.match(self.peer_id):
            raise ModuleError(f"[bridge] name {self.peer_id!r} may only hold letters, digits, '_', '-' and '.'")
        self.namespace = ns
        self.lockstep: Lockstep | None = None
        self._ready = False
        self.inc = secrets.token_hex(4)  # this incarnation: a restarted runtime is a new participant
        if c.clock != "off":
            clock = self.ctx.clock
            if self.ctx.runtime_config.clock != "fake" or not isinstance(clock, FakeClock):
                raise ModuleError(f'[bridge] clock = "{c.clock}" shares one fake clock across runtimes: run with '
                                  '--fast (or set [runtime] clock = "fake"), or set [bridge] clock = "off"')
            if clock.now() > 0:
                self.ctx.log.warning("bridge_lockstep_late", clock=clock.now(),
                                     hint="list bridge first in [runtime] plugins, so no timer fires before it")
            self.lockstep = Lockstep(c.clock, self.peer_id, self, self.ctx.log, clock.now, tuple(c.followers),
                                     c.lockstep_timeout_s, on_leader_lost=self._leader_lost)
            clock.gate = self.lockstep.gate  # before the first await: time stands still from here on
        self.out_topics = self._topics(c.publish, "publish")
        self.in_topics = self._topics(c.subscribe, "subscribe")
        self.encoders = {n: Encoder(self.peer_id, n, t.type, c.jpeg_quality) for n, t in self.out_topics.items()}
        self.decoders = {n: Decoder(t.type) for n, t in self.in_topics.items()}
        self.refused: set[tuple[str, str]] = set()
        self.received: dict[str, int] = {}
        self.peers: set[str] = set()
        self._echo: Message | None = None
        self._closed = False

        if self.in_topics:  # a peer may send JPEG images: load their decoder before the first one arrives
            await self.ctx.run_blocking(preload_jpeg)
        settings = SessionSettings(c.mode, list(c.listen), list(c.connect), c.peer_timeout_s, c.multicast_scouting)
        try:
            self.session = await self.ctx.run_blocking(open_session, settings)
        except SessionError as e:
            raise ModuleError(f"[bridge] {e}") from None
        s = self.session
        lock = self.lockstep
        self._publishers = {  # lockstep: nothing may be dropped on the way, or the leader would wait for it
            n: s.declare_publisher(
                self.key(n), express=c.express, priority=zenoh.Priority.DATA,
                congestion_control=(zenoh.CongestionControl.BLOCK if t.policy.kind == "reliable" or lock
                                    else zenoh.CongestionControl.DROP))
            for n, t in self.out_topics.items()
        }
        self.inbox = Inbox(self.loop, self._republish, self._republish_nowait, c.reliable_high_water,
                           on_wake=lock.poke if lock else None, hold=lock is not None)
        self.ctx.spawn(self.inbox.drain(), name="bridge:inbox")
        # indirect=False: called on Zenoh's receiving thread, so samples from one peer stay in the order sent,
        # across topics (the default gives each subscriber its own Python thread, which reorders them).
        self._subscribers = [
            s.declare_subscriber(self.key(n), zenoh.handlers.Callback(self._receiver(t), indirect=False),
                                 allowed_origin=zenoh.Locality.REMOTE)
            for n, t in self.in_topics.items()
        ]
        if lock is not None:
            self._declare_lockstep(lock)
        self._token = s.liveliness().declare_token(f"{ns}/@bridge/{self.peer_id}")
        self._peer_sub = s.liveliness().declare_subscriber(
            f"{ns}/@bridge/*", zenoh.handlers.Callback(self._on_liveliness, indirect=False), history=True)
        self._room = asyncio.Event()
        self.outbox = Outbox(self._send, c.reliable_high_water, self._send_failed,
                             on_room=lambda: self._on_loop(self._room.set),
                             on_idle=(lambda: self._on_loop(lock.poke)) if lock else None)
        self.outbox.start(name=f"bridge-sender-{self.peer_id}")
        self._untap = self.bus.tap(self._tap)
        for t in self.out_topics.values():
            if t.policy.kind == "reliable":
                self.ctx.subscribe(t, self._gate)
        self.ctx.provide("bridge", self)
        self._ready = True
        if lock is not None:
            lock.poke()
            await self._join(lock, rt)
        self.ctx.log.info("bridge_started", id=self.peer_id, zid=str(s.zid()), listen=list(c.listen),
                          connect=list(c.connect), publish=sorted(self.out_topics), subscribe=sorted(self.in_topics),
                          clock=c.clock)

    # -- lockstep: the node the protocol runs on --------------------------------------------------------------------
    def _declare_lockstep(self, lock: Lockstep) -> None:
        import zenoh

        s, ns = self.session, self.namespace
        mine, theirs = ("command", "report") if lock.role == "leader" else ("report", "command")
        pub = s.declare_publisher(f"{ns}/@lockstep/{mine}", priority=zenoh.Priority.DATA_HIGH,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        self._lockstep_pub = pub
        self.courier = Courier(lambda key, data: pub.put(data), self._courier_failed,
                               name=f"bridge-lockstep-{self.peer_id}")
        decode = Report.decode if lock.role == "leader" else Command.decode
        handle = lock.on_report if lock.role == "leader" else lock.on_command

        def on_sample(sample: Any) -> None:
            if self._closed:
                return
            try:
                item = decode(sample.payload.to_bytes())
            except (ValueError, KeyError, TypeError) as e:
                self._on_loop(self.ctx.log.error, "bridge_lockstep_bad_message", error=f"{type(e).__name__}: {e}")
                return
            self._on_loop(handle, item)

        self._lockstep_sub = s.declare_subscriber(f"{ns}/@lockstep/{theirs}",
                                                  zenoh.handlers.Callback(on_sample, indirect=False),
                                                  allowed_origin=zenoh.Locality.REMOTE)

    async def _join(self, lock: Lockstep, rt: Any) -> None:
        """Hold this runtime's start (the modules listed after the bridge) until the lockstep is joined, so that
        what they publish at clock time 0 reaches the other side as it would in one process."""
        waiting = lock.followers_text() if lock.role == "leader" else "a leader"
        said = False
        while not lock.joined() and not rt.stop_reason:
            if not said:
                said = True
                self.ctx.log.info("bridge_lockstep_waiting", role=lock.role, waiting_for=waiting)
            try:
                await asyncio.wait_for(lock.joined_event.wait(), 0.5)  # wall-clock: other processes starting
            except TimeoutError:
                pass
        if lock.joined():
            self.ctx.log.info("bridge_lockstep_joined", role=lock.role, leader=lock.leader or self.peer_id)

    def snapshot(self, epoch: int, due: float | None) -> Report | None:
        if not self._ready:
            return None
        sent = self.outbox.sent_so_far()
        got = self.inbox.arrivals()
        if sent is None or got is None:
            return None  # still sending or republishing: the outbox / inbox pokes the lockstep when done
        arrived, held = got
        return Report(self.peer_id, self.inc, epoch, due, {k: v for k, v in sent.items() if k in self.out_topics},
                      tuple(sorted(self.in_topics)), arrived, held)

    def release(self) -> None:
        self.inbox.release()

    def send_report(self, r: Report) -> None:
        self.courier.send("report", r.encode())

    def send_command(self, c: Command) -> None:
        self.courier.send("command", c.encode())

    def _courier_failed(self, err: BaseException) -> None:
        if not self._closed:
            self._on_loop(self.ctx.log.error, "bridge_lockstep_send_failed", error=f"{type(err).__name__}: {err}")

    def _leader_lost(self, leader: str) -> None:
        self.ctx.log.warning("bridge_lockstep_leader_lost", leader=leader, note="this runtime stops: its clock "
                             "cannot go on without the leader's")
        self._ungate()
        self.ctx.request_stop(f"the lockstep leader {leader} was lost")

    def _ungate(self) -> None:
        lock = getattr(self, "lockstep", None)
        if lock is None:
            return
        lock.close()
        clock = self.ctx.clock
        if isinstance(clock, FakeClock) and clock.gate == lock.gate:
            clock.gate = None

    def key(self, topic_name: str) -> str:
        return f"{self.namespace}/{topic_name}"

    def _topics(self, names: list[str], what: str) -> dict[str, Topic[Any]]:
        known = self.bus.topics
        out = {}
        for n in names:
            if n not in known:
                raise ModuleError(f"[bridge] {what}: unknown topic {n!r}; a topic is known here only when the "
                                  f"plugin defining it is loaded (known: {', '.join(sorted(known))})")
            if not _CHUNK.match(n):
                raise ModuleError(f"[bridge] {what}: topic name {n!r} cannot be a Zenoh key chunk")
            out[n] = known[n]
        return out

    # -- outgoing: bus tap (loop) -> outbox -> sender thread -> Zenoh -------------------------------------------------
    def _tap(self, topic: Topic[Any], msg: Message) -> None:
        if topic.name in self.out_topics and msg is not self._echo:
            self.outbox.offer(topic, msg)

    async def _gate(self, msg: Message) -> None:
        """Back-pressure for reliable topics: while the network lags, this subscriber waits, so its queue fills and
        the topic's publishers wait in ``publish``, as for any slow reliable subscriber. (The tap has already
        queued the message for sending; the gate only paces.)"""
        while not self.outbox.has_room():
            self._room.clear()
            if self.outbox.has_room():
                break
            await self._room.wait()

    def _send(self, topic: Topic[Any], msg: Message) -> None:
        self._publishers[topic.name].put(self.encoders[topic.name].encode(msg))

    def _send_failed(self, topic: Topic[Any], msg: Message | None, err: BaseException) -> None:
        self._on_loop(self.ctx.log.error, "bridge_send_failed", topic=topic.name, error=f"{type(err).__name__}: {err}")

    # -- incoming: Zenoh thread -> inbox -> loop ---------------------------------------------------------------
    def _receiver(self, topic: Topic[Any]) -> Any:
        decoder = self.decoders[topic.name]
        reliable = topic.policy.kind == "reliable"

        def on_sample(sample: Any) -> None:
            if self._closed:
                return
            data = bytearray(sample.payload.to_bytes())  # writable, so received arrays behave like local ones
            try:
                h = read_header(data)
                if h.sender == self.peer_id:
                    return  # our own message: two runtimes must not share a name, see the docs
                if h.topic != topic.name:
                    raise CodecError(f"payload for topic {h.topic!r} arrived on key {self.key(topic.name)!r}")
                msg = decoder.decode(data, h)
            except Incompatible as e:
                self._refuse(e.header.sender, topic.name, str(e))
                return
            except CodecError as e:
                self._refuse("?", topic.name, str(e))
                return
            self.received[topic.name] = self.received.get(topic.name, 0) + 1
            self.inbox.put(topic, msg, (h.sender, h.seq))
            if reliable and not self.inbox.hold:  # (held arrivals wait for the leader, who waits for them all)
                while not self.inbox.wait_for_room(0.1) and not self._closed:
                    pass  # our loop lags: hold Zenoh (and so the peer) back rather than queue without bound

        return on_sample

    def _refuse(self, peer: str, topic: str, reason: str) -> None:
        if (peer, topic) in self.refused:
            return
        self.refused.add((peer, topic))
        self._on_loop(self.ctx.log.error, "bridge_refused", peer=peer, topic=topic, reason=reason,
                      hint="run the same robot-runtime version on both sides (further messages refused silently)")

    async def _republish(self, topic: Topic[Any], msg: Message) -> None:
        self._echo = msg  # the tap runs synchronously inside publish: it sees this message and does not send it
        try:
            await self.bus.publish(topic, msg)
        finally:
            if self._echo is msg:
                self._echo = None
        if topic.name == SOURCE_ENDED.name and self.config.stop_on_remote_end and self.lockstep is None:
            # (on the lockstep clock the runtime's own end-of-source linger applies, at the leader's clock time)
            self.ctx.request_stop(f"the remote source ended ({getattr(msg, 'reason', '')})")

    def _republish_nowait(self, topic: Topic[Any], msg: Message) -> None:
        self._echo = msg
        try:
            self.bus.publish_nowait(topic, msg)
        finally:
            self._echo = None

    def _on_liveliness(self, sample: Any) -> None:
        if self._closed:
            return
        import zenoh

        peer = str(sample.key_expr).rsplit("/", 1)[-1]
        if peer == self.peer_id:
            return
        joined = sample.kind == zenoh.SampleKind.PUT
        self._on_loop(self._peer_event, peer, joined)

    def _peer_event(self, peer: str, joined: bool) -> None:
        if joined == (peer in self.peers):
            return
        if joined:
            self.peers.add(peer)
            self.ctx.log.info("bridge_peer_joined", peer=peer)
        else:
            self.peers.discard(peer)
            self.ctx.log.warning("bridge_peer_lost", peer=peer)
            self.inbox.forget(peer)
        self.inbox.put(PEER, PeerStatus(peer, "joined" if joined else "lost"))
        if self.lockstep is not None:
            (self.lockstep.peer_joined if joined else self.lockstep.peer_lost)(peer)

    def _on_loop(self, fn: Any, *args: Any, **kwargs: Any) -> None:
        """Run ``fn`` on the event loop (log lines carry the runtime clock, which lives there)."""
        try:
            self.loop.call_soon_threadsafe(lambda: fn(*args, **kwargs))
        except RuntimeError:
            pass  # loop closed: shutting down

    # -- introspection and stop ------------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        out = {n: {"sent": c.sent, "dropped": c.dropped, "failed": c.failed}
               for n, c in self.outbox.counters.items()}
        lock = self.lockstep
        return {"id": self.peer_id, "peers": sorted(self.peers), "out": out,
                "clock": {"role": lock.role, "epoch": lock.epoch, "rounds": lock.rounds} if lock else "off",
                "in": {n: {"received": self.received.get(n, 0), "delivered": self.inbox.delivered.get(n, 0),
                           "dropped": self.inbox.dropped.get(n, 0)} for n in self.in_topics},
                "refused": sorted(f"{p}:{t}" for p, t in self.refused)}

    async def stop(self) -> None:
        self._ungate()  # this runtime's clock goes on alone (a stopping runtime must not wait for the others)
        if not hasattr(self, "session"):
            return
        try:
            untap = getattr(self, "_untap", None)
            if untap is not None:
                untap()
            outbox = getattr(self, "outbox", None)
            if outbox is not None:
                flushed = await self.ctx.run_blocking(outbox.close, 1.0)
                if not flushed:
                    self.ctx.log.warning("bridge_unsent", messages=outbox.discard())
                self.ctx.log.info("bridge_stopped", **{k: v for k, v in self.stats().items() if k != "id"})
        finally:
            self._closed = True
            courier = getattr(self, "courier", None)
            if courier is not None:
                await self.ctx.run_blocking(courier.close, 1.0)
            await self.ctx.run_blocking(self.session.close)  # an open session would keep the process alive
