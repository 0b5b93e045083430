"""``robot-runtime vad AUDIO`` and ``robot-runtime transcribe AUDIO``: the hearing pipeline on a file.

Both print one JSON line per utterance and use the same segmenter and transcriber as the live modules. They are
plain functions of an :class:`argparse.Namespace`, so tests call them in-process. A bad file or model raises a
:class:`~robot_runtime.errors.UserError` (the CLI prints one line, exit code 2); a bad option value is a usage error
at parsing, with the same range as its config setting.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from robot_runtime.cli import Command, in_range
from robot_runtime.hardware.media import load_audio

from .framing import to_mono
from .segmenter import Ended, SegmenterSettings, segment
from .stt import SttConfig, Transcriber

RATE = 16000


def _add_common(p: argparse.ArgumentParser) -> None:
    d = SegmenterSettings()
    p.add_argument("audio", metavar="AUDIO", help="any audio file the file source reads (WAV, FLAC, MP3, a video ...)")
    p.add_argument("--silence", type=in_range(SegmenterSettings, "silence_s"), default=d.silence_s,
                   help=f"silence that ends an utterance, s (default {d.silence_s})")
    p.add_argument("--mode", type=int, default=d.mode, choices=(0, 1, 2, 3), help="webrtcvad aggressiveness")
    p.add_argument("--min-speech", type=in_range(SegmenterSettings, "min_speech_s"), default=d.min_speech_s,
                   help="shortest utterance, s")


def _utterances(a: argparse.Namespace) -> tuple[list[Ended], np.ndarray]:
    samples = to_mono(load_audio(a.audio, RATE))
    settings = SegmenterSettings(mode=a.mode, silence_s=a.silence, min_speech_s=a.min_speech)
    return segment(samples, RATE, settings), samples


def run_vad(a: argparse.Namespace) -> int:
    for u in _utterances(a)[0]:
        print(json.dumps({"start": round(u.onset, 3), "end": round(u.end, 3)}), flush=True)
    return 0


def _add_transcribe(p: argparse.ArgumentParser) -> None:
    _add_common(p)
    p.add_argument("--model", default="auto", help="'auto' (bundled whisper tiny.en), a model directory, or a name")
    p.add_argument("--beam-size", type=in_range(SttConfig, "beam_size", int), default=1)
    p.add_argument("--pad", type=in_range(SttConfig, "pad_s"), default=0.2, help="audio kept around each utterance, s")


def run_transcribe(a: argparse.Namespace) -> int:
    utterances, samples = _utterances(a)
    transcriber = Transcriber(a.model, beam_size=a.beam_size)
    pad = int(a.pad * RATE)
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
