"""The ``remote`` source: for a runtime whose sensors are in another runtime, reached over the bridge.

It opens no device: camera images and audio arrive through ``[bridge] subscribe``. The ``hardware`` module still
fills in virtual actuators, so the gaze, face and voice commands this runtime publishes are executed on a local
mirror of the robot (and, when ``[bridge] publish`` lists them, by the robot itself on the other side). It never
ends by itself; ``[bridge] stop_on_remote_end`` stops it when the other side's finite source ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from robot_runtime.hardware.interfaces import Backend, Devices


@dataclass(frozen=True)
class RemoteConfig:
    pass


class RemoteBackend(Backend):
    name = "remote"
    Config = RemoteConfig

    async def open(self, config: Any, clock: Any, log: Any) -> Devices:
        log.info("remote_source", note="sensors arrive over the bridge")
        return Devices(finite=False, extra={"name": "a remote runtime"})
