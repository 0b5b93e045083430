"""The ``addressee`` module: estimates whom the speaker addresses, online, with explanations.

During an utterance it samples the speaker's face crop and pose at ``rate_hz`` (12.5 Hz) on the perception frames'
own ``frame_time``, feeds each sampled frame once to the estimator, publishes an estimate every ``block`` frames
(0.8 s) and a final one at the utterance end. Every estimate covers the utterance so far (see ``online.py``).
The speaker is the track named by ``SPEAKER`` for this utterance; before that, the only person in view or, with
several, the one nearest the image centre.
"""

from __future__ import annotations

import argparse
import asyncio
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robot_runtime.config import setting
from robot_runtime.hookspec import hookimpl
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import (
    ESTIMATE, PERCEPTION, SPEAKER, UTTERANCE_ENDED, UTTERANCE_STARTED, Estimate, Explanation, Perception, Person,
    Speaker, UtteranceEnded, UtteranceStarted,
)

DEFAULT_CHECKPOINT = Path(__file__).with_name("default_checkpoint.pt")
NETWORKS = ("xae", "iae", "m1", "m2", "m3", "m1m2", "m1m3", "m2m3")  # models.VARIANTS, without importing torch


@dataclass(frozen=True)
class AddresseeConfig:
    # geometric, as in config.toml: the packaged checkpoint is trained on one synthetic face (README, "Addressee
    # estimation"); a config without this key must not silently get it.
    estimator: str = setting("geometric", choices=(*NETWORKS, "geometric"),
                             help="xae, iae, an ablation (m1, m2, m3, m1m2, m1m3, m2m3) or the training-free geometric")
    checkpoint: str = setting("", help="network weights; empty: the packaged default_checkpoint.pt, else geometric")
    theta: float = setting(0.02, min=0.0, max=1.0, help="verbal cue: a window's mean weight must exceed 1/k + theta")
    cue_window: int = setting(3, min=1, max=50, help="verbal cue: sliding window length, frames")
    rate_hz: float = setting(12.5, min=0.5, max=60.0, help="frames sampled per second of the utterance")
    block: int = setting(10, min=1, max=1000, help="publish an estimate every this many sampled frames")
    saliency: bool = setting(True, help="compute the face saliency map (Grad-CAM costs a backward pass per estimate)")
    yaw_threshold_deg: float = setting(20.0, min=1.0, max=90.0, help="geometric: head yaw beyond which it is LEFT/RIGHT")
    yaw_softness_deg: float = setting(6.0, min=0.1, max=45.0, help="geometric: width of the soft step at the threshold")
    mirrored: bool = setting(False, help="geometric: the camera frames are mirrored (selfie preview): swap sides")


@dataclass
class _Utterance:
    utterance_id: int
    onset: float
    next_due: float
    frame_times: list[float]


class AddresseeModule(Module):
    name = "addressee"
    Config = AddresseeConfig
    publishes = (ESTIMATE,)
    subscribes = (UTTERANCE_STARTED, UTTERANCE_ENDED, SPEAKER, PERCEPTION)

    async def start(self) -> None:
        cfg: AddresseeConfig = self.config
        self.period = 1.0 / cfg.rate_hz
        self.estimator_name, self.estimator = await self.ctx.run_blocking(self._make_estimator)
        self.blocking = self.estimator_name != "geometric"  # network steps take ms: keep them off the loop
        self.lock = asyncio.Lock()
        self.utt: _Utterance | None = None
        self.speakers: dict[int, int | None] = {}
        self.ctx.subscribe(UTTERANCE_STARTED, self.on_started)
        self.ctx.subscribe(SPEAKER, self.on_speaker)
        self.ctx.subscribe(PERCEPTION, self.on_perception)
        self.ctx.subscribe(UTTERANCE_ENDED, self.on_ended)

    def _make_estimator(self) -> tuple[str, Any]:
        cfg: AddresseeConfig = self.config
        if cfg.estimator == "geometric":
            if cfg.checkpoint:
                self.ctx.log.warning("checkpoint_ignored", checkpoint=cfg.checkpoint,
                                     hint="the estimator is geometric; set [addressee] estimator to the network's name")
            return "geometric", self._geometric()
        path = Path(cfg.checkpoint).expanduser() if cfg.checkpoint else DEFAULT_CHECKPOINT
        if not cfg.checkpoint and not path.is_file():
            self.ctx.log.warning("no_checkpoint", estimator=cfg.estimator, fallback="geometric",
                                 hint="set [addressee] checkpoint to trained weights; using the geometric estimator")
            return "geometric", self._geometric()
        from .checkpoint import CheckpointError, load_checkpoint
        from .online import FacePrep, OnlineEstimator

        try:
            model, info = load_checkpoint(path, expect=cfg.estimator)
        except CheckpointError as e:
            raise ModuleError(f"[addressee] {e}") from e
        self.ctx.log.info("checkpoint_loaded", path=str(path), network=info.name, training=info.training.get("data", ""))
        return cfg.estimator, OnlineEstimator(model, FacePrep(info.face_mean, info.face_std), saliency=cfg.saliency)

    def _geometric(self) -> Any:
        from .geometric import GeometricEstimator

        cfg: AddresseeConfig = self.config
        return GeometricEstimator(cfg.yaw_threshold_deg, cfg.yaw_softness_deg, cfg.mirrored)

    # -- handlers ------------------------------------------------------------------------------------------------
    async def on_started(self, msg: UtteranceStarted) -> None:
        async with self.lock:
            if self.utt is not None:
                self.ctx.log.info("utterance_replaced", old=self.utt.utterance_id, new=msg.utterance_id)
            self.estimator.reset()
            self.utt = _Utterance(msg.utterance_id, msg.onset, msg.onset, [])
            for uid in [u for u in self.speakers if u < msg.utterance_id - 8]:
                del self.speakers[uid]

    async def on_speaker(self, msg: Speaker) -> None:
        self.speakers[msg.utterance_id] = msg.track_id

    async def on_perception(self, msg: Perception) -> None:
        async with self.lock:
            utt = self.utt
            if utt is None or msg.frame_time < utt.next_due - 1e-6:
                return
            person = self._speaker_in(msg, utt.utterance_id)
            if person is None:
                return
            crop, pose = person.crop, person.pose
            if self.blocking and crop is None:
                return  # the networks need the face
            pose = np.zeros(54, np.float32) if pose is None else pose
            # the next slot on the sampling grid after this frame: one frame per period
            slot = math.floor((msg.frame_time - utt.onset) / self.period + 1e-6)
            utt.next_due = utt.onset + (slot + 1) * self.period
            utt.frame_times.append(msg.frame_time)
            due = len(utt.frame_times) % self.config.block == 0
            result = await self._run(self._step, crop, pose, due)
            if result is not None:
                await self._publish(utt, result, final=False)

    async def on_ended(self, msg: UtteranceEnded) -> None:
        async with self.lock:
            utt = self.utt
            if utt is None or utt.utterance_id != msg.utterance_id:
                return
            self.utt = None
            n = sum(1 for t in utt.frame_times if t <= msg.end + 1e-6)  # not the frames of the trailing silence
            if n == 0:
                self.ctx.log.info("no_frames", utterance_id=msg.utterance_id)
                return
            result = await self._run(self.estimator.estimate, n)
            await self._publish(utt, result, final=True)

    # -- helpers -------------------------------------------------------------------------------------------------
    async def _run(self, fn: Any, *args: Any) -> Any:
        return await self.ctx.run_blocking(fn, *args) if self.blocking else fn(*args)

    def _step(self, crop: np.ndarray | None, pose: np.ndarray, due: bool) -> Any:
        self.estimator.add_frame(crop, pose)
        return self.estimator.estimate() if due else None

    def _speaker_in(self, msg: Perception, utterance_id: int) -> Person | None:
        if not msg.people:
            return None
        track = self.speakers.get(utterance_id)
        if track is not None:
            return next((p for p in msg.people if p.track_id == track), None)
        if len(msg.people) == 1:
            return msg.people[0]
        cx = msg.image_size[0] / 2
        return min(msg.people, key=lambda p: abs(p.box.center[0] - cx))

    async def _publish(self, utt: _Utterance, r: Any, final: bool) -> None:
        from .explain import sentence, verbal_cue

        cfg: AddresseeConfig = self.config
        cue = None if r.frame_weights is None else verbal_cue(r.frame_weights, cfg.theta, cfg.cue_window)
        text = r.sentence if r.sentence is not None else sentence(r.probs, cue)
        p = tuple(float(x) for x in r.probs)
        est = Estimate(
            utterance_id=utt.utterance_id, final=final, probs=(p[0], p[1], p[2]), n_frames=r.n_frames,
            estimator=self.estimator_name,
            explanation=Explanation(sentence=text, cue=cue, saliency=r.saliency, modality_weights=r.modality_weights,
                                    frame_weights=r.frame_weights, crop=r.crop),
            frame_times=tuple(utt.frame_times[: r.n_frames]),
        )
        await self.ctx.publish(ESTIMATE, est)


# -- CLI ---------------------------------------------------------------------------------------------------------------
def _models_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="one JSON object instead of the table")


def _models_run(args: argparse.Namespace) -> int:
    import json

    from .models import VARIANTS, build_named, count_parameters

    rows = [(n, *VARIANTS[n], count_parameters(build_named(n))) for n in VARIANTS]
    if args.json:
        print(json.dumps({n: {"face": f, "fusion": fu, "temporal": t, "parameters": c} for n, f, fu, t, c in rows}))
        return 0
    print(f"{'network':<8} {'face (M1)':<10} {'fusion (M2)':<12} {'temporal (M3)':<14} {'trainable parameters':>21}")
    for n, f, fu, t, c in rows:
        print(f"{n:<8} {f:<10} {fu:<12} {t:<14} {c:>21,}")
    return 0


@hookimpl
def robot_runtime_modules() -> list[type[Module]]:
    return [AddresseeModule]


@hookimpl
def robot_runtime_commands() -> list[Any]:
    from robot_runtime.cli import Command

    return [Command("models", "list the eight addressee networks with their trainable parameter counts",
                    _models_args, _models_run)]
