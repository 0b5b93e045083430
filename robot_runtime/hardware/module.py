"""The ``hardware`` module: the one place where devices meet the bus.

It opens the backend named by ``[runtime] source`` and publishes its sensors (``camera.frame``, ``audio.chunk``),
the head orientation (``head.state``, at ``head_rate_hz``) and whether the robot speaks (``voice.state``, on each
change); it executes ``head.look``, ``face.expression`` and ``voice.say``. Actuators the backend lacks are virtual.

A finite source (file, demo, replay) is played as ONE timeline: audio blocks and frames merged by their source time
(audio first on a tie), each published when the clock reaches ``t0 + time``. On the fake clock that is as fast as
the pipeline allows and the same messages in the same order on every run; on the real clock it is real time. At the
end it publishes ``source.ended`` and asks the runtime to stop.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

from ..config import setting
from ..module import Module, ModuleError
from ..topics import (
    AUDIO, FACE, FRAME, HEAD_STATE, LOOK_AT, SAY, SOURCE_ENDED, VOICE_STATE, AudioChunk, FaceExpression, Frame,
    HeadState, LookAt, Say, SourceEnded, VoiceState,
)
from .interfaces import AudioBlock, Backend, CameraImage, Devices
from .media import MediaError
from .virtual import VirtualFace, VirtualHead, VirtualVoice


@dataclass(frozen=True)
class HardwareConfig:
    head_rate_hz: float = setting(20.0, min=1.0, max=200.0, help="how often head.state is published")
    head_speed_deg_s: float = setting(120.0, min=1.0, max=1000.0, help="virtual head: top angular speed")
    tts: str = setting("auto", choices=("auto", "espeak-ng", "off"),
                       help="virtual voice: espeak-ng if installed (auto), required (espeak-ng), or log only (off)")
    tts_voice: str = setting("en", help="espeak-ng voice name")
    play_speech: bool = setting(True, help="virtual voice: play the synthesised speech when an output device exists")


def backend_class(ctx: Any, name: str) -> type[Backend]:
    """The backend registered under ``name`` (plugins' through the runtime, else the built-ins)."""
    from .backends import BUILTIN

    rt = ctx.service("runtime")
    known: dict[str, type[Backend]] = dict(BUILTIN)
    known.update(getattr(getattr(rt, "plugins", None), "backends", None) or {})
    if name not in known:
        raise ModuleError(f"[runtime] source {name!r} is not a known source (known: {', '.join(sorted(known))})")
    return known[name]


async def _first_items(streams: list[AsyncIterator[Any]]) -> list[Any]:
    """Each stream's first item (None: empty), asked for at once, so every decoder starts now and not when the one
    before has delivered. Cancelled, ``gather`` waits until each stream has stopped, so all can then be closed."""
    got = await asyncio.gather(*(anext(s, None) for s in streams), return_exceptions=True)
    for g in got:  # the first stream's error first, as when asked one after the other
        if isinstance(g, BaseException):
            raise g
    return list(got)


class HardwareModule(Module):
    name = "hardware"
    Config = HardwareConfig
    is_source = True
    publishes = (FRAME, AUDIO, HEAD_STATE, VOICE_STATE, SOURCE_ENDED)
    subscribes = (LOOK_AT, FACE, SAY)

    devices: Devices | None = None

    async def start(self) -> None:
        ctx, cfg = self.ctx, self.config
        self.source = str(ctx.runtime_config.source)
        try:
            cls = backend_class(ctx, self.source)
            try:
                bconf = ctx.config_of(f"source.{self.source}")
            except KeyError:
                bconf = cls.Config()
            try:
                devices = await cls().open(bconf, ctx.clock, ctx.log)
            except MediaError as e:
                raise ModuleError(str(e)) from None
        except ModuleError as e:
            # Without its source a run has nothing to do: end it (exit code 2, the user's to fix) instead of idling.
            ctx.fail_run(str(e))
            raise
        self.devices = devices
        if devices.head is None:
            devices.head = VirtualHead(ctx.clock, cfg.head_speed_deg_s)
        if devices.face is None:
            devices.face = VirtualFace(ctx.log)
        if devices.voice is None:
            devices.voice = VirtualVoice(ctx.clock, ctx.log, cfg.tts, cfg.tts_voice, cfg.play_speech)
        self.frames = 0
        self.blocks = 0
        ctx.subscribe(LOOK_AT, self._look)
        ctx.subscribe(FACE, self._face)
        ctx.subscribe(SAY, self._say)
        ctx.every(1.0 / cfg.head_rate_hz, self._head_state, name="hardware:head.state")
        self.t0 = ctx.clock.now()
        if devices.finite:
            ctx.spawn(self._play_timeline(devices), name="hardware:timeline")
        else:
            if devices.camera is not None:
                ctx.spawn(self._pump(devices.camera.images()), name="hardware:camera")
            if devices.microphone is not None:
                ctx.spawn(self._pump(devices.microphone.blocks()), name="hardware:microphone")
        ctx.log.info("hardware_started", source=self.source, finite=devices.finite,
                     camera=devices.camera is not None, microphone=devices.microphone is not None,
                     head=type(devices.head).__name__, voice=type(devices.voice).__name__)

    async def stop(self) -> None:
        d = self.devices
        if d is None:
            return
        for dev in (d.camera, d.microphone, d.head, d.face, d.voice):
            if dev is not None:
                try:
                    await dev.close()
                except Exception as e:  # closing must not hide the reason we stop
                    self.ctx.log.warning("device_close_failed", device=type(dev).__name__, error=str(e))
        self.devices = None

    # -- sensors ----------------------------------------------------------------------------------------------------
    async def _emit(self, item: CameraImage | AudioBlock) -> None:
        if isinstance(item, CameraImage):
            await self.ctx.publish(FRAME, Frame(index=self.frames, frame_time=self.t0 + item.time, image=item.image))
            self.frames += 1
        else:
            await self.ctx.publish(AUDIO, AudioChunk(start=self.t0 + item.time, samples=item.samples))
            self.blocks += 1

    async def _pump(self, items: AsyncIterator[CameraImage | AudioBlock]) -> None:
        """A live device: publish as items arrive (the device stamps them)."""
        async for item in items:
            await self._emit(item)

    async def _play_timeline(self, d: Devices) -> None:
        """Merge audio and video by source time and publish each when the clock reaches it."""
        clock = self.ctx.clock
        streams: list[AsyncIterator[Any]] = []
        if d.microphone is not None:
            streams.append(aiter(d.microphone.blocks()))  # first: audio wins ties
        if d.camera is not None:
            streams.append(aiter(d.camera.images()))
        label = str(d.extra.get("name", self.source))
        reason = f"end of {label}"
        try:
            heads = await _first_items(streams)
            while True:
                i = -1
                for k, h in enumerate(heads):  # the earliest; on a tie the first stream (audio)
                    if h is not None and (i < 0 or h.time < heads[i].time):
                        i = k
                if i < 0:
                    break
                item = heads[i]
                await clock.sleep_until(self.t0 + item.time)
                await self._emit(item)
                heads[i] = await anext(streams[i], None)
        except MediaError as e:  # a file that breaks halfway (truncated): say so in one line and stop
            reason = f"error: {e}"
            self.ctx.fail_run(str(e))
        finally:
            for s in streams:  # now, not at garbage collection: their decoders stop before the devices close
                close = getattr(s, "aclose", None)  # async generators have it; a backend's own iterator may not
                if close is not None:
                    await close()
        # the runtime sees source.ended, lets pending decisions complete, then stops
        await self.ctx.publish(SOURCE_ENDED, SourceEnded(reason=reason))
        self.ctx.log.info("source_ended", source=self.source, reason=reason, frames=self.frames,
                          audio_blocks=self.blocks)

    # -- actuators --------------------------------------------------------------------------------------------------
    async def _head_state(self, t: float) -> None:
        if self.devices is None or self.devices.head is None:
            return
        az, el = self.devices.head.orientation()
        cam = (az, el) if self.devices.camera_on_head else (0.0, 0.0)
        await self.ctx.publish(HEAD_STATE, HeadState(azimuth=az, elevation=el, camera_azimuth=cam[0],
                                                     camera_elevation=cam[1]))

    async def _look(self, m: LookAt) -> None:
        assert self.devices is not None and self.devices.head is not None
        await self.devices.head.look(m.azimuth, m.elevation)

    async def _face(self, m: FaceExpression) -> None:
        assert self.devices is not None and self.devices.face is not None
        await self.devices.face.express(m.mouth, m.eyebrows, m.led)

    async def _say(self, m: Say) -> None:
        assert self.devices is not None and self.devices.voice is not None
        await self.ctx.publish(VOICE_STATE, VoiceState(speaking=True, text=m.text))
        try:
            await self.devices.voice.say(m.text)
        finally:
            await self.ctx.publish(VOICE_STATE, VoiceState(speaking=False, text=m.text))
