"""The ``dashboard`` module: watches the bus and feeds the web page (see :mod:`.server` for the HTTP side).

Bus handlers only store the newest message and hand pre-encoded text to the :class:`~.hub.Hub`; they never touch
a socket. Camera frames are encoded by one pump task, at most ``max_fps`` times a second, only while a page is
watching, always from the newest frame (older ones are simply overwritten).
"""

from __future__ import annotations

import asyncio
import secrets
from dataclasses import dataclass
from typing import Any

import cv2

from robot_runtime import Module, ModuleError, setting
from robot_runtime import topics as T

from . import encode
from .graph import graph_of
from .hub import Hub
from .panels import Panel, PanelError, collect_panels
from .server import DashboardServer, is_loopback


@dataclass(frozen=True)
class DashboardConfig:
    host: str = setting("127.0.0.1", help="address to listen on; anything but loopback requires a token")
    port: int = setting(8765, min=0, max=65535, help="TCP port; 0 picks a free one (the URL is logged)")
    token: str = setting("", help="required in the URL (?token=...) when set; generated when host is not loopback")
    max_fps: float = setting(15.0, min=0.5, max=60.0, help="camera frames per second sent to each page, at most")
    jpeg_quality: int = setting(75, min=10, max=100)
    max_width: int = setting(960, min=0, help="frames wider than this are downscaled before sending; 0 keeps size")
    log_size: int = setting(200, min=10, max=10000, help="log lines kept for pages that (re)connect")


class Dashboard(Module):
    """Serves the explanation dashboard inside the runtime's event loop."""

    name = "dashboard"
    Config = DashboardConfig
    publishes = (T.OPERATOR_LABEL,)
    subscribes = (T.FRAME, T.PERCEPTION, T.SPEAKER, T.ESTIMATE, T.MEMORY, T.CONTROLLER, T.DECISION, T.TRANSCRIPT,
                  T.UTTERANCE_STARTED, T.UTTERANCE_ENDED, T.OPERATOR_LABEL, T.MODULE_STATUS)

    def __init__(self, ctx: Any, config: DashboardConfig) -> None:
        super().__init__(ctx, config)
        self.hub = Hub(config.log_size)
        self.server: DashboardServer | None = None
        self.url = ""
        self._frame: T.Frame | None = None
        self._frame_ready = asyncio.Event()
        self._perception: T.Perception | None = None
        self._speaker: int | None = None
        self._utterance: int | None = None
        self._statuses: dict[str, str] = {}
        self.frames_encoded = 0

    # -- lifecycle ----------------------------------------------------------------------------------------------------
    async def start(self) -> None:
        c = self.config
        token = c.token
        if not is_loopback(c.host) and not token:
            token = secrets.token_urlsafe(18)
        try:
            panels = self._panels()
        except PanelError as e:
            raise ModuleError(str(e)) from None
        self.server = DashboardServer(self.hub, self._label, panels, token=token)
        try:
            await self.server.start(c.host, c.port)
        except OSError as e:
            raise ModuleError(
                f"dashboard cannot listen on {c.host}:{c.port} ({e.strerror or e}); set dashboard.port (0 = any free port)"
            ) from None
        self.url = self.server.url()
        self.ctx.log.info("dashboard_ready", url=self.url, panels=[p.id for p in panels])
        graph = graph_of(self._module_classes())
        graph["edges"] = [e for e in graph["edges"] if e["target"] != self.name]  # it watches everything: no clutter
        self.hub.publish("graph", encode.dumps({"type": "graph", **graph}))
        for topic, handler in (
            (T.FRAME, self._on_frame), (T.PERCEPTION, self._on_perception), (T.SPEAKER, self._on_speaker),
            (T.ESTIMATE, self._on_estimate), (T.MEMORY, self._on_memory), (T.CONTROLLER, self._on_controller),
            (T.DECISION, self._on_decision), (T.TRANSCRIPT, self._on_transcript),
            (T.UTTERANCE_STARTED, self._on_utterance), (T.UTTERANCE_ENDED, self._on_utterance_end),
            (T.OPERATOR_LABEL, self._on_label), (T.MODULE_STATUS, self._on_status),
        ):
            self.ctx.subscribe(topic, handler)
        for p in panels:
            for topic in p.topics:
                self.ctx.subscribe(topic, self._forwarder(topic.name))
        self.ctx.spawn(self._pump_frames(), name="dashboard:frames")
        self.server.on_connect = self._frame_ready.set  # a new page gets a fresh frame even from a paused source

    async def stop(self) -> None:
        if self.server is not None:
            await self.server.stop()
            self.server = None

    # -- where the graph and the panels come from -----------------------------------------------------------------------
    def _module_classes(self) -> list[Any]:
        return list(self.ctx.modules().values())

    def _panels(self) -> list[Panel]:
        return collect_panels(self.ctx.hooks)

    # -- camera -------------------------------------------------------------------------------------------------------
    def _on_frame(self, msg: T.Frame) -> None:
        self._frame = msg
        self._frame_ready.set()

    def _on_perception(self, msg: T.Perception) -> None:
        self._perception = msg
        person = self._speaker_person(msg)
        if person is not None and person.pose is not None:
            self.hub.publish("pose", encode.dumps(
                {"type": "pose", "track_id": person.track_id, "pose": encode.pose_list(person.pose)}))

    async def _pump_frames(self) -> None:
        """Send the newest frame on a grid of ``1 / max_fps``: a frame that comes early is held until its slot, and
        replaced by any newer one meanwhile; one within a fifth of a period of its slot goes at once (no added wait)."""
        period = 1.0 / self.config.max_fps
        early = 0.2 * period
        due = float("-inf")
        clock = self.ctx.clock
        while True:
            await self._frame_ready.wait()
            self._frame_ready.clear()
            if not self.hub.clients:
                continue  # nobody watching: encode nothing; a new page sets the event again
            while clock.now() < due - early:
                await self._frame_or_time(due)
            now = clock.now()
            due = due + period if now - due < period else now + period  # keep to the grid unless far behind
            frame = self._frame
            if frame is None:
                continue
            url, w, h = await self.ctx.run_blocking(
                encode.jpeg_data_url, frame.image, self.config.jpeg_quality, self.config.max_width)
            p = self._perception
            iw, ih = frame.size
            self.hub.publish("frame", encode.dumps({
                "type": "frame", "index": frame.index, "seq": frame.seq, "t": frame.t, "jpeg": url, "w": w, "h": h,
                "image_w": iw, "image_h": ih, "boxes": encode.boxes_of(p),
                "boxes_frame": p.frame_index if p is not None else None,
                "speaker": self._speaker,
            }))
            self.frames_encoded += 1

    async def _frame_or_time(self, t: float) -> None:
        """Until a new frame arrives or the clock reaches ``t``."""
        self._frame_ready.clear()
        ev = asyncio.ensure_future(self._frame_ready.wait())
        timer = asyncio.ensure_future(self.ctx.clock.sleep_until(t))
        try:
            await asyncio.wait({ev, timer}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            ev.cancel()
            timer.cancel()

    # -- explanations -------------------------------------------------------------------------------------------------
    def _speaker_person(self, p: T.Perception | None) -> T.Person | None:
        if p is None or not p.people:
            return None
        for person in p.people:
            if person.track_id == self._speaker:
                return person
        return p.people[0] if len(p.people) == 1 else None

    def _on_speaker(self, msg: T.Speaker) -> None:
        self._speaker = msg.track_id

    async def _on_estimate(self, msg: T.Estimate) -> None:
        ex = msg.explanation
        self.hub.log(encode.dumps({
            "type": "log", "kind": "estimate", "t": msg.t, "utterance_id": msg.utterance_id, "final": msg.final,
            "label": msg.label, "confidence": round(msg.confidence, 3), "estimator": msg.estimator,
            "sentence": ex.sentence, "cue": ex.cue, "probs": [round(float(p), 3) for p in msg.probs],
        }))
        person = self._speaker_person(self._perception)
        crop = ex.crop if ex.crop is not None else (person.crop if person is not None else None)
        head = {"utterance_id": msg.utterance_id, "label": msg.label, "confidence": round(msg.confidence, 3),
                "cue": ex.cue, "final": msg.final}
        url = crop_url = None
        try:  # a malformed map or crop from some estimator must not take the dashboard down
            if ex.saliency is not None and crop is not None:
                overlay = await self.ctx.run_blocking(encode.attention_overlay, crop, ex.saliency)
                url = (await self.ctx.run_blocking(encode.jpeg_data_url, overlay, 90, 0))[0]
            if crop is not None:
                crop_url = (await self.ctx.run_blocking(encode.jpeg_data_url, crop, 90, 0))[0]
        except (ValueError, cv2.error) as e:
            self.ctx.log.warning("dashboard_bad_explanation", estimator=msg.estimator, error=str(e))
        self.hub.publish("attention", encode.dumps({"type": "attention", "jpeg": url, **head}))
        weights = encode.modality_weights(ex)
        pose = encode.pose_list(person.pose) if person is not None else None
        self.hub.publish("inputs", encode.dumps({
            "type": "inputs", "crop": crop_url, "pose": pose, "weights": weights, **head}))

    def _on_memory(self, msg: T.MemoryState) -> None:
        self.hub.publish("memory", encode.dumps({"type": "memory", "t": msg.t, "people": [
            {"track_id": p.track_id, "azimuth": round(p.azimuth, 1), "elevation": round(p.elevation, 1),
             "side": p.side, "role": p.role, "in_view": p.in_view, "last_seen": p.last_seen}
            for p in msg.people]}))

    def _on_controller(self, msg: T.ControllerState) -> None:
        self.hub.publish("controller", encode.dumps(
            {"type": "controller", "state": msg.state, "active": list(msg.active_modules)}))

    def _on_status(self, msg: T.ModuleStatus) -> None:
        self._statuses[msg.module] = msg.status
        self.hub.publish("status", encode.dumps({"type": "status", "modules": self._statuses}))

    # -- the running log and the operator -----------------------------------------------------------------------------
    def _on_transcript(self, msg: T.Transcript) -> None:
        self._utterance = msg.utterance_id if self._utterance is None else self._utterance
        self.hub.log(encode.dumps({"type": "log", "kind": "transcript", "t": msg.t, "utterance_id": msg.utterance_id,
                                   "text": msg.text, "onset": msg.onset, "end": msg.end}))

    def _on_decision(self, msg: T.Decision) -> None:
        self.hub.log(encode.dumps({
            "type": "log", "kind": "decision", "t": msg.t, "utterance_id": msg.utterance_id,
            "estimated": msg.estimated, "addressee": msg.addressee, "action": msg.action,
            "corrected": msg.corrected, "reason": msg.reason}))

    def _on_utterance(self, msg: T.UtteranceStarted) -> None:
        self._utterance = msg.utterance_id
        self.hub.publish("utterance", encode.dumps(
            {"type": "utterance", "utterance_id": msg.utterance_id, "speaking": True}))

    def _on_utterance_end(self, msg: T.UtteranceEnded) -> None:
        self.hub.publish("utterance", encode.dumps(
            {"type": "utterance", "utterance_id": msg.utterance_id, "speaking": False}))

    def _on_label(self, msg: T.OperatorLabel) -> None:
        self.hub.log(encode.dumps({"type": "log", "kind": "label", "t": msg.t, "utterance_id": msg.utterance_id,
                                   "addressee": msg.addressee}))

    async def _label(self, addressee: str, utterance_id: int | None) -> int | None:
        """The operator pressed a button: the true addressee of the given (or current) utterance goes on the bus."""
        utt = utterance_id if utterance_id is not None else self._utterance
        await self.ctx.publish(T.OPERATOR_LABEL, T.OperatorLabel(utterance_id=utt, addressee=addressee))
        self.ctx.log.info("operator_label", utterance_id=utt, addressee=addressee)
        return utt

    # -- plugin panels --------------------------------------------------------------------------------------------------
    def _forwarder(self, topic: str) -> Any:
        slot = f"panel:{topic}"

        def forward(msg: Any) -> None:
            self.hub.publish(slot, encode.dumps({"type": "panel", "topic": topic, "msg": encode.jsonable(msg)}))

        return forward
