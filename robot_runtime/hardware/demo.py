"""The ``demo`` source, the embedded default: a 31 s built-in scene (two people and the robot, three utterances
addressed to the robot, to the person on the robot's left and to the one on its right, each followed by a pause
long enough for the robot to answer), played like a file, finite. ``robot-runtime run`` with no arguments plays it.

The scene is made by ``tools/make_demo_scene.py`` (espeak-ng speech and scikit-image's public-domain astronaut
photo, its head turned toward the addressee); ``scene.csv`` beside it is what the scene intends:
``utterance_start,utterance_end,addressee,speaker,text``.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import setting
from .file_source import open_files
from .interfaces import Backend, Devices

SCENE_DIR = Path(__file__).resolve().parent / "demo_scene"
SCENE_VIDEO = SCENE_DIR / "scene.mp4"
SCENE_AUDIO = SCENE_DIR / "scene.flac"  # stereo 16 kHz; FLAC keeps the folder under 3 MB
SCENE_TRUTH = SCENE_DIR / "scene.csv"


@dataclass(frozen=True)
class Utterance:
    start: float
    end: float
    addressee: str  # ROBOT | LEFT | RIGHT
    speaker: str  # left | right (the side of the image, which is the robot's side)
    text: str


def scene_truth(path: Path = SCENE_TRUTH) -> list[Utterance]:
    """The utterances the demo scene intends, in order."""
    with open(path, encoding="utf-8", newline="") as f:
        return [Utterance(float(r["utterance_start"]), float(r["utterance_end"]), r["addressee"], r["speaker"],
                          r["text"]) for r in csv.DictReader(f)]


@dataclass(frozen=True)
class DemoConfig:
    mono: bool = setting(False, help="mix the scene's stereo audio down to one channel")


class DemoBackend(Backend):
    name = "demo"
    Config = DemoConfig

    async def open(self, config: DemoConfig, clock: Any, log: Any) -> Devices:
        devices = await open_files(str(SCENE_VIDEO), str(SCENE_AUDIO), clock, config.mono, self.name)
        devices.extra["name"] = "the demo scene"
        return devices
