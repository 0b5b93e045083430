"""``robot-runtime vad AUDIO`` and ``robot-runtime transcribe AUDIO``: the hearing pipeline on a file.

Both print one JSON line per utterance and use the same segmenter and transcriber as the live modules. They are
plain functions of an :class:`argparse.Namespace`, so tests call them in-process. A bad file or model is one line on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from robot_runtime.cli import Command
from robot_runtime.hardware.media import MediaError, load_audio

from .framing import FramingError, to_mono
from .segmenter import Ended, SegmenterSettings, segment
from .stt import ModelUnavailable, Transcriber

RATE = 16000


def _add_common(p: argparse.ArgumentParser) -> None:
    d = SegmenterSettings()
    p.add_argument("audio", metavar="AUDIO", help="any audio file the file source reads (WAV, FLAC, MP3, a video ...)")
    p.add_argument("--silence", type=float, default=d.silence_s, help=f"silence that ends an utterance, s "
                                                                        f"(default {d.silence_s})")
    p.add_argument("--mode", type=int, default=d.mode, choices=(0, 1, 2, 3), help="webrtcvad aggressiveness")
    p.add_argument("--min-speech", type=float, default=d.min_speech_s, help="shortest utterance, s")


def _utterances(a: argparse.Namespace) -> tuple[list[Ended], np.ndarray]:
    if a.silence <= 0 or a.min_speech < 0:
        raise ValueError("--silence must be > 0 and --min-speech >= 0")
    samples = to_mono(load_audio(a.audio, RATE))
    settings = SegmenterSettings(mode=a.mode, silence_s=a.silence, min_speech_s=a.min_speech)
    return segment(samples, RATE, settings), samples


def _fail(command: str, e: BaseException) -> int:
    print(f"robot-runtime {command}: error: {e}", file=sys.stderr)
    return 2


def run_vad(a: argparse.Namespace) -> int:
    try:
        utterances, _ = _utterances(a)
    except (MediaError, FramingError, ValueError, OSError) as e:
        return _fail("vad", e)
    for u in utterances:
        print(json.dumps({"start": round(u.onset, 3), "end": round(u.end, 3)}), flush=True)
    return 0


def _add_transcribe(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.add_argument("--model", default="auto", help="'auto' (bundled whisper tiny.en), a model directory, or a name")
    p.add_argument("--beam-size", type=int, default=1)
    p.add_argument("--pad", type=float, default=0.2, help="audio kept around each utterance, s")


def run_transcribe(a: argparse.Namespace) -> int:
    try:
        utterances, samples = _utterances(a)
        transcriber = Transcriber(a.model, beam_size=a.beam_size)
    except (MediaError, FramingError, ModelUnavailable, ValueError, OSError) as e:
        return _fail("transcribe", e)
    pad = max(0, int(a.pad * RATE))
    for u in utterances:
        clip = samples[max(0, int(u.onset * RATE) - pad) : int(u.end * RATE) + pad]
        text = transcriber.transcribe(clip, RATE)
        print(json.dumps({"start": round(u.onset, 3), "end": round(u.end, 3), "text": text}), flush=True)
    return 0


COMMANDS = [
    Command("vad", "print the utterances of an audio file, one JSON line each (start, end in s)", _add_common, run_vad),
    Command("transcribe", "transcribe each utterance of an audio file, one JSON line each (start, end, text)",
            _add_transcribe, run_transcribe),
]
