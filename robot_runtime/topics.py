"""The standard topics: the contract between the built-in plugins (and any plugin that wants to join in).

Conventions
-----------
* Images are ``numpy.uint8`` arrays ``(H, W, 3)`` in RGB. Audio is ``numpy.int16`` ``(n, channels)`` at 16 kHz.
* Angles are degrees, robot-centric: azimuth positive to the robot's **left**, elevation positive up.
* Addressee classes are always in the order of :data:`CLASSES`.
* Times are clock seconds. ``t`` (set by the bus) is when a message was published; fields such as ``onset`` or
  ``frame_time`` are when the thing happened on the source's timeline (the same clock).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .bus import Message, Topic, drop_oldest, latest, reliable

CLASSES: tuple[str, str, str] = ("ROBOT", "LEFT", "RIGHT")
Side = Literal["left", "front", "right"]


# -- sensors ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Frame(Message):
    index: int
    frame_time: float
    image: np.ndarray  # (H, W, 3) uint8 RGB

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)"""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass(frozen=True, eq=False)
class AudioChunk(Message):
    start: float  # time of the first sample
    samples: np.ndarray  # (n, channels) int16
    rate: int = 16000

    @property
    def duration(self) -> float:
        return len(self.samples) / self.rate


@dataclass(frozen=True)
class HeadState(Message):
    azimuth: float
    elevation: float
    vergence: float = 0.0
    # Where the camera looks: the head's orientation when the camera rides on it, 0 for a fixed camera
    # (webcam, file). Image positions map to robot-centric angles through this (robot_runtime.geometry).
    camera_azimuth: float = 0.0
    camera_elevation: float = 0.0


@dataclass(frozen=True)
class VoiceState(Message):
    speaking: bool
    text: str = ""


@dataclass(frozen=True)
class SourceEnded(Message):
    reason: str = "end of input"


FRAME = Topic("camera.frame", Frame, latest(), "camera images")
AUDIO = Topic("audio.chunk", AudioChunk, reliable(4096), "20 ms microphone chunks")
HEAD_STATE = Topic("head.state", HeadState, latest(), "head orientation, like neck encoders")
VOICE_STATE = Topic("voice.state", VoiceState, reliable(), "whether the robot is speaking")
SOURCE_ENDED = Topic("source.ended", SourceEnded, reliable(), "a finite source (file, demo, replay) ran out")


# -- hearing ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VadFlag(Message):
    frame_time: float
    speech: bool
    energy_db: float


@dataclass(frozen=True)
class UtteranceStarted(Message):
    utterance_id: int
    onset: float


@dataclass(frozen=True)
class UtteranceEnded(Message):
    utterance_id: int
    onset: float
    end: float


@dataclass(frozen=True)
class SoundDirection(Message):
    utterance_id: int
    delay_samples: float  # positive: the left channel hears it first
    azimuth: float
    side: Side


@dataclass(frozen=True)
class Transcript(Message):
    utterance_id: int
    onset: float
    end: float
    text: str


VAD = Topic("vad.flag", VadFlag, drop_oldest(100), "speech / no speech every 20 ms")
UTTERANCE_STARTED = Topic("utterance.started", UtteranceStarted, reliable())
UTTERANCE_ENDED = Topic("utterance.ended", UtteranceEnded, reliable())
SOUND_DIRECTION = Topic("sound.direction", SoundDirection, reliable())
TRANSCRIPT = Topic("transcript", Transcript, reliable())


# -- seeing ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    x1: float
    y1: float
    x2: float
    y2: float
    score: float = 1.0

    @property
    def center(self) -> tuple[float, float]:
        return (self.x1 + self.x2) / 2, (self.y1 + self.y2) / 2


@dataclass(frozen=True, eq=False)
class Person:
    """One tracked person in one frame."""

    track_id: int
    box: Box  # the face box
    pose: np.ndarray | None = None  # (54,) OpenPose COCO-18, x/y in [-1, 1]
    crop: np.ndarray | None = None  # (50, 50, 3) uint8 face crop


@dataclass(frozen=True, eq=False)
class Perception(Message):
    """Everything seen in one frame: detections and the tracks they were assigned to."""

    frame_index: int
    frame_time: float
    image_size: tuple[int, int]  # (width, height)
    faces: tuple[Box, ...] = ()
    poses: tuple[np.ndarray, ...] = ()
    people: tuple[Person, ...] = ()


@dataclass(frozen=True)
class Speaker(Message):
    utterance_id: int
    track_id: int | None
    reason: str


PERCEPTION = Topic("perception", Perception, drop_oldest(8), "faces, poses and tracks per frame")
SPEAKER = Topic("speaker", Speaker, reliable(), "who speaks the current utterance, and why")


# -- addressee estimation --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Explanation:
    sentence: str  # "Based on the end of the utterance, the addressee is on the left (87 %)."
    cue: str | None = None  # "beginning" | "middle" | "end" | None
    saliency: np.ndarray | None = None  # (50, 50) float, the attention or Grad-CAM map over the face crop
    modality_weights: np.ndarray | None = None  # (k, 2): (face, pose) per frame
    frame_weights: np.ndarray | None = None  # (k,): importance of each frame, sums to 1
    crop: np.ndarray | None = None  # the face crop the saliency refers to


@dataclass(frozen=True, eq=False)
class Estimate(Message):
    utterance_id: int
    final: bool
    probs: tuple[float, float, float]  # in CLASSES order
    n_frames: int
    estimator: str
    explanation: Explanation
    frame_times: tuple[float, ...] = ()  # the frames it used

    @property
    def label(self) -> str:
        return CLASSES[int(np.argmax(self.probs))]

    @property
    def confidence(self) -> float:
        return float(max(self.probs))


ESTIMATE = Topic("addressee.estimate", Estimate, reliable(), "estimates every 10 frames and at utterance end")


# -- cognition and action --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Remembered:
    track_id: int
    azimuth: float
    elevation: float
    side: Side
    last_seen: float
    role: Literal["speaker", "addressee", "listener"] = "listener"
    in_view: bool = True


@dataclass(frozen=True)
class MemoryState(Message):
    people: tuple[Remembered, ...]


@dataclass(frozen=True)
class ControllerState(Message):
    state: str
    active_modules: tuple[str, ...]


@dataclass(frozen=True)
class Decision(Message):
    utterance_id: int
    estimated: str  # what the estimator said
    addressee: str  # after correction
    action: Literal["reply", "turn", "explore", "none"]
    corrected: bool = False
    reason: str = ""


@dataclass(frozen=True)
class LookAt(Message):
    azimuth: float
    elevation: float = 0.0
    reason: str = ""


@dataclass(frozen=True)
class FaceExpression(Message):
    mouth: Literal["happy", "neutral", "sad", "surprised"] = "neutral"
    eyebrows: Literal["neutral", "left", "right", "up"] = "neutral"
    led: Literal["green", "red", "white", "off"] = "white"


@dataclass(frozen=True)
class Say(Message):
    text: str
    utterance_id: int | None = None
    kind: Literal["reply", "explanation", "other"] = "other"


@dataclass(frozen=True)
class OperatorLabel(Message):
    utterance_id: int | None
    addressee: str  # one of CLASSES


@dataclass(frozen=True)
class ModuleStatus(Message):
    module: str
    status: Literal["started", "crashed", "restarting", "stopped", "failed"]
    error: str = ""
    extra: dict[str, object] = field(default_factory=dict, compare=False)


MEMORY = Topic("memory.state", MemoryState, latest(), "the people the robot remembers, at 2 Hz")
CONTROLLER = Topic("controller.state", ControllerState, reliable(), "state machine state and active modules")
DECISION = Topic("decision", Decision, reliable(), "what the robot concluded about an utterance and will do")
LOOK_AT = Topic("head.look", LookAt, reliable(), "gaze command")
FACE = Topic("face.expression", FaceExpression, reliable(), "embodied explanation on the face")
SAY = Topic("voice.say", Say, reliable(), "text for the robot to speak")
OPERATOR_LABEL = Topic("operator.label", OperatorLabel, reliable(), "the true addressee, logged by an operator")
MODULE_STATUS = Topic("runtime.module", ModuleStatus, reliable(), "module lifecycle and failures")

STANDARD_TOPICS: tuple[Topic, ...] = (
    FRAME, AUDIO, HEAD_STATE, VOICE_STATE, SOURCE_ENDED, VAD, UTTERANCE_STARTED, UTTERANCE_ENDED, SOUND_DIRECTION,
    TRANSCRIPT, PERCEPTION, SPEAKER, ESTIMATE, MEMORY, CONTROLLER, DECISION, LOOK_AT, FACE, SAY, OPERATOR_LABEL,
    MODULE_STATUS,
)
