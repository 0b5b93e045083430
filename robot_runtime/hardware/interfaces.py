"""The hardware abstraction: what a robot, a webcam or a file must offer.

A *backend* (``demo``, ``file``, ``webcam``, ``replay``, ``icub`` ...) implements some of these interfaces; the
``hardware`` module turns them into bus topics (``camera.frame``, ``audio.chunk``, ``head.state``, ``voice.state``)
and executes the action topics (``head.look``, ``face.expression``, ``voice.say``) on them. Nothing else in the
runtime touches hardware, so swapping the iCub for a webcam is a config change.

Sensors are async iterators yielding items stamped on the *source's* timeline (seconds from its start). The hardware
module schedules them on the runtime clock, merging audio and video by time, so a file plays the same on a fake
clock (as fast as possible) as in real time, message for message.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True, eq=False)
class CameraImage:
    time: float  # seconds on the source timeline
    image: np.ndarray  # (H, W, 3) uint8 RGB


@dataclass(frozen=True, eq=False)
class AudioBlock:
    time: float  # time of the first sample on the source timeline
    samples: np.ndarray  # (n, channels) int16 at 16 kHz


class Camera(ABC):
    @abstractmethod
    def images(self) -> AsyncIterator[CameraImage]:
        """Images in time order. Live cameras yield the newest image and drop older ones."""

    async def close(self) -> None:
        pass


class Microphone(ABC):
    channels: int = 1

    @abstractmethod
    def blocks(self) -> AsyncIterator[AudioBlock]:
        """Consecutive 20 ms blocks (320 samples per channel) at 16 kHz, int16."""

    async def close(self) -> None:
        pass


class Head(ABC):
    @abstractmethod
    async def look(self, azimuth: float, elevation: float) -> None:
        """Start turning the gaze toward robot-centric angles (degrees, azimuth positive left)."""

    @abstractmethod
    def orientation(self) -> tuple[float, float]:
        """The current (azimuth, elevation), as the neck encoders report it."""

    def field_of_view(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the camera, degrees: maps image points to angles."""
        return (60.0, 45.0)

    async def close(self) -> None:
        pass


class Face(ABC):
    @abstractmethod
    async def express(self, mouth: str, eyebrows: str, led: str) -> None: ...

    async def close(self) -> None:
        pass


class Voice(ABC):
    @abstractmethod
    async def say(self, text: str) -> None:
        """Speak and return when done."""

    @property
    @abstractmethod
    def speaking(self) -> bool: ...

    async def close(self) -> None:
        pass


@dataclass
class Devices:
    """What one backend provides. Missing sensors are None; missing actuators fall back to virtual ones."""

    camera: Camera | None = None
    microphone: Microphone | None = None
    head: Head | None = None
    face: Face | None = None
    voice: Voice | None = None
    finite: bool = False  # a file or a demo: the runtime stops when it runs out
    camera_on_head: bool = False  # a robot's eye camera turns with the head; a webcam or a file does not
    extra: dict[str, Any] = field(default_factory=dict)


class Backend(ABC):
    """A named way to get :class:`Devices`; registered by plugins through ``robot_runtime_backends``."""

    name: ClassVar[str] = ""
    Config: ClassVar[type] = type(None)

    @abstractmethod
    async def open(self, config: Any, clock: Any, log: Any) -> Devices:
        """Open the devices. Raise ``robot_runtime.ModuleError`` with a one-line message when one is missing."""
