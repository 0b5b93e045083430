"""The ``memory`` module: folds perception and head state into the spatial memory at 2 Hz and publishes it."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from robot_runtime.config import setting
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import (
    DECISION, HEAD_STATE, MEMORY, PERCEPTION, SPEAKER, UTTERANCE_STARTED, Decision, HeadState, MemoryState,
    Perception, Speaker, UtteranceStarted,
)

from .geometry import image_to_angles
from .store import MemorySettings, Observation, SpatialMemory


@dataclass(frozen=True)
class MemoryConfig:
    period_s: float = setting(0.5, min=0.05, max=10.0, help="update period (the paper: 2 Hz)")
    hfov_deg: float = setting(60.0, min=1.0, max=179.0, help="camera horizontal field of view, maps image x to azimuth")
    bin_edges_deg: list[float] = setting(
        [-15.0, 15.0], help="azimuths splitting right | front | left (front includes the edges)")
    forget_s: float = setting(20.0, min=0.0, help="forget a person out of view this long")
    in_view_s: float = setting(1.0, min=0.0, help="a person seen within this long counts as in view")
    vanish_s: float = setting(3.0, min=0.0, help="forget a person not seen this long where the camera is looking")
    merge_deg: float = setting(8.0, min=0.0, help="a new track this close to an unseen remembered person replaces it")
    min_separation_deg: float = setting(
        5.0, min=0.0, help="how much further left/right of the speaker a person must be for LEFT/RIGHT")


class MemoryModule(Module):
    """People around the robot, with robot-centric azimuth = head azimuth + image offset (see ``geometry``).

    Offered to other modules as ``ctx.service("memory")`` (a :class:`SpatialMemory`).
    """

    name = "memory"
    Config = MemoryConfig
    publishes = (MEMORY,)
    subscribes = (PERCEPTION, HEAD_STATE, SPEAKER, DECISION, UTTERANCE_STARTED)

    async def start(self) -> None:
        c: MemoryConfig = self.config
        edges = tuple(c.bin_edges_deg)
        if len(edges) != 2 or edges[0] > edges[1]:
            raise ModuleError(
                f"[memory] bin_edges_deg must be two ascending azimuths like [-15.0, 15.0], got {list(edges)}")
        self.store = SpatialMemory(MemorySettings(
            bin_edges=(float(edges[0]), float(edges[1])), forget_s=c.forget_s, in_view_s=c.in_view_s,
            vanish_s=c.vanish_s, merge_deg=c.merge_deg, min_separation_deg=c.min_separation_deg,
            hfov_deg=c.hfov_deg,
        ))
        self._heads: deque[tuple[float, float, float]] = deque(maxlen=128)  # (t, azimuth, elevation)
        self._seen: list[Observation] = []
        self._last_frame: float | None = None
        self.ctx.provide("memory", self.store)
        self.ctx.subscribe(HEAD_STATE, self._on_head)
        self.ctx.subscribe(PERCEPTION, self._on_perception)
        self.ctx.subscribe(SPEAKER, self._on_speaker)
        self.ctx.subscribe(DECISION, self._on_decision)
        self.ctx.subscribe(UTTERANCE_STARTED, self._on_utterance)
        self.ctx.every(c.period_s, self._update, name="memory:update")

    def _head_at(self, t: float) -> tuple[float, float]:
        """The head orientation when the frame was taken: the newest state not after ``t`` (else the oldest)."""
        best = None
        for ht, az, el in self._heads:
            if ht <= t + 1e-9:
                best = (az, el)
            else:
                break
        if best is None:
            best = (self._heads[0][1], self._heads[0][2]) if self._heads else (0.0, 0.0)
        return best

    def _on_head(self, msg: HeadState) -> None:
        self._heads.append((msg.t, msg.camera_azimuth, msg.camera_elevation))  # where the camera looked

    def _on_perception(self, msg: Perception) -> None:
        head = self._head_at(msg.frame_time)
        for p in msg.people:
            x, y = p.box.center
            az, el = image_to_angles(x, y, msg.image_size, self.config.hfov_deg, camera=head)
            self._seen.append(Observation(p.track_id, az, el, msg.frame_time))
        if self._last_frame is None or msg.frame_time > self._last_frame:
            self._last_frame = msg.frame_time

    def _on_speaker(self, msg: Speaker) -> None:
        self.store.set_speaker(msg.track_id)

    def _on_utterance(self, msg: UtteranceStarted) -> None:
        self.store.set_addressee(None)

    def _on_decision(self, msg: Decision) -> None:
        if msg.action == "explore":  # provisional: the controller is still looking
            return
        who = self.store.toward(msg.addressee)
        self.store.set_addressee(who[0].track_id if who else None)

    async def _update(self, t: float) -> None:
        seen, self._seen = self._seen, []
        head_az = self._head_at(self._last_frame)[0] if self._last_frame is not None else (
            self._heads[-1][1] if self._heads else 0.0)
        self.store.update(self.ctx.clock.now(), seen, head_az, self._last_frame)
        for what, tid, other in self.store.drain_events():
            p = self.store.where(tid)
            self.ctx.log.info(f"memory_{what}", track=tid, replaced=other,
                              azimuth=None if p is None else round(p.azimuth, 1),
                              side=None if p is None else p.side)
        await self.ctx.publish(MEMORY, MemoryState(people=self.store.snapshot()))
