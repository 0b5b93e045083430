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
"""

from __future__ import annotations

import asyncio
import os
import re
import socket
from dataclasses import dataclass
from typing import Any

from robot_runtime.bus import Bus, Message, Topic
from robot_runtime.config import setting
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import SOURCE_ENDED

from .codec import CodecError, Decoder, Encoder, Incompatible, preload_jpeg, read_header
from .inbox import Inbox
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
        self._publishers = {
            n: s.declare_publisher(
                self.key(n), express=c.express, priority=zenoh.Priority.DATA,
                congestion_control=(zenoh.CongestionControl.BLOCK if t.policy.kind == "reliable"
                                    else zenoh.CongestionControl.DROP))
            for n, t in self.out_topics.items()
        }
        self.inbox = Inbox(self.loop, self._republish, self._republish_nowait, c.reliable_high_water)
        self.ctx.spawn(self.inbox.drain(), name="bridge:inbox")
        # indirect=False: called on Zenoh's receiving thread, so samples from one peer stay in the order sent,
        # across topics (the default gives each subscriber its own Python thread, which reorders them).
        self._subscribers = [
            s.declare_subscriber(self.key(n), zenoh.handlers.Callback(self._receiver(t), indirect=False),
                                 allowed_origin=zenoh.Locality.REMOTE)
            for n, t in self.in_topics.items()
        ]
        self._token = s.liveliness().declare_token(f"{ns}/@bridge/{self.peer_id}")
        self._peer_sub = s.liveliness().declare_subscriber(
            f"{ns}/@bridge/*", zenoh.handlers.Callback(self._on_liveliness, indirect=False), history=True)
        self._room = asyncio.Event()
        self.outbox = Outbox(self._send, c.reliable_high_water, self._send_failed,
                             on_room=lambda: self._on_loop(self._room.set))
        self.outbox.start(name=f"bridge-sender-{self.peer_id}")
        self._untap = self.bus.tap(self._tap)
        for t in self.out_topics.values():
            if t.policy.kind == "reliable":
                self.ctx.subscribe(t, self._gate)
        self.ctx.provide("bridge", self)
        self.ctx.log.info("bridge_started", id=self.peer_id, zid=str(s.zid()), listen=list(c.listen),
                          connect=list(c.connect), publish=sorted(self.out_topics), subscribe=sorted(self.in_topics))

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
            self.inbox.put(topic, msg)
            if reliable:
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
        if topic.name == SOURCE_ENDED.name and self.config.stop_on_remote_end:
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
        self.inbox.put(PEER, PeerStatus(peer, "joined" if joined else "lost"))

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
        return {"id": self.peer_id, "peers": sorted(self.peers), "out": out,
                "in": {n: {"received": self.received.get(n, 0), "delivered": self.inbox.delivered.get(n, 0),
                           "dropped": self.inbox.dropped.get(n, 0)} for n in self.in_topics},
                "refused": sorted(f"{p}:{t}" for p, t in self.refused)}

    async def stop(self) -> None:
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
            await self.ctx.run_blocking(self.session.close)  # an open session would keep the process alive
