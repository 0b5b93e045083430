"""Real-time factors of hearing: sound detection, sound direction and speech-to-text on the 30 s conversation.

RTF = processing time / audio time (lower is better; < 1 keeps up with a live microphone). Sound detection is also
given as a ratio to webrtcvad alone on the same frames, in the same process, which is what the energy threshold and
the utterance logic cost on top. The last line is JSON: ``vad_rtf``, ``stt_rtf`` and the rest.

    .venv/bin/python tools/bench/bench_audio.py [--repeat 5] [--threads 0]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import webrtcvad

from robot_runtime.hardware.media import load_audio
from robot_runtime_plugins.hearing.direction import gcc_phat, max_delay_samples
from robot_runtime_plugins.hearing.framing import iter_frames
from robot_runtime_plugins.hearing.segmenter import SegmenterSettings, segment
from robot_runtime_plugins.hearing.stt import Transcriber
from robot_runtime_plugins.hearing.wer import wer

AUDIO = Path(__file__).resolve().parents[2].parent / "shared" / "testdata" / "audio"
RATE = 16000


def best_of(repeat: int, fn) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="CTranslate2 CPU threads (0: library default)")
    a = ap.parse_args()
    wav = AUDIO / "pyannote_sample.wav"
    if not wav.exists():
        print(f"bench_audio: test data not found at {wav}", file=sys.stderr)
        return 2
    x = load_audio(wav, RATE)[:, 0]
    duration = len(x) / RATE

    vad = webrtcvad.Vad(2)
    frames = [f.tobytes() for _, f in iter_frames(x)]
    t_webrtc = best_of(a.repeat, lambda: [vad.is_speech(f, RATE) for f in frames])
    t_vad = best_of(a.repeat, lambda: segment(x, RATE, SegmenterSettings()))
    utterances = segment(x, RATE, SegmenterSettings())
    print(f"sound detection: {t_vad * 1000:.1f} ms for {duration:.1f} s, RTF {t_vad / duration:.5f} "
          f"({t_vad / t_webrtc:.2f}x webrtcvad alone, {t_webrtc * 1000:.1f} ms); {len(utterances)} utterance(s)")

    speech = x[int(6.6 * RATE) :].astype(np.float64)
    stereo_r = np.concatenate([np.zeros(3), speech[:-3]])
    limit = max_delay_samples(0.14, RATE)
    t_dir = best_of(a.repeat, lambda: gcc_phat(speech, stereo_r, limit, RATE))
    print(f"sound direction: {t_dir * 1000:.1f} ms for {len(speech) / RATE:.1f} s of stereo, "
          f"RTF {t_dir / (len(speech) / RATE):.5f}")

    t0 = time.perf_counter()
    tr = Transcriber("auto", cpu_threads=a.threads)
    t_load = time.perf_counter() - t0
    pad = int(0.2 * RATE)

    def transcribe() -> list[str]:
        return [tr.transcribe(x[max(0, int(u.onset * RATE) - pad) : int(u.end * RATE) + pad]) for u in utterances]

    texts = transcribe()  # warm-up
    t_stt = best_of(max(1, a.repeat // 2), transcribe)
    ref = " ".join(line.split(None, 5)[5] for line in (AUDIO / "pyannote_sample.stm").read_text().splitlines())
    score = wer(ref, " ".join(texts))
    print(f"speech-to-text (whisper tiny.en int8, greedy): {t_stt:.2f} s for {duration:.1f} s, "
          f"RTF {t_stt / duration:.3f}; model load {t_load:.2f} s; WER {score:.3f}")
    print(json.dumps({
        "vad_rtf": round(t_vad / duration, 6),
        "vad_vs_webrtcvad": round(t_vad / t_webrtc, 3),
        "direction_rtf": round(t_dir / (len(speech) / RATE), 6),
        "stt_rtf": round(t_stt / duration, 4),
        "stt_load_s": round(t_load, 3),
        "wer": round(score, 4),
        "audio_s": duration,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
