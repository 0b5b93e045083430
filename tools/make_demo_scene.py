"""Make the built-in demo scene (``robot_runtime/hardware/demo_scene/``) from material the project may ship.

    .venv/bin/python tools/make_demo_scene.py            # writes scene.mp4, scene.wav, scene.csv
    .venv/bin/python tools/make_demo_scene.py --check    # also runs mediapipe face detection and Pose on it

Material: the person is scikit-image's ``skimage.data.astronaut()`` (NASA photograph, public domain), cut out with
mediapipe's selfie segmentation and shown three times (left, centre, right; the left one mirrored). The speech is
our own espeak-ng rendering. Needs (tool-only dependencies): scikit-image, mediapipe, espeak-ng (Debian package).

The scene (22 s, 640x480, 12.5 fps, the paper's frame rate; stereo 16 kHz audio): four utterances of 1.5-3 s with
more than 2 s of silence between them, each spoken by one person who turns their head toward the addressee - the
robot (the camera), the person on the robot's left (image left) or on its right. Heads are turned with a cylinder
warp of the head region (the nose moves toward the turn, the far cheek narrows); listeners glance at the speaker.
The audio is stereo with the speaker's interaural delay (microphones 0.2 m apart, 60 degree field of view), so
sound localisation sees the speaker's side; a faint fixed-seed noise floor keeps energy thresholds meaningful.

``scene.csv`` is the ground truth the scene intends: ``utterance_start,utterance_end,addressee,speaker,text``
(times in seconds of the voiced part, addressee in ROBOT/LEFT/RIGHT, speaker in left/centre/right).
Everything is seeded and single-threaded: running the tool again gives the same scene.
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "robot_runtime" / "hardware" / "demo_scene"
W, H, FPS, RATE = 640, 480, 12.5, 16000
DURATION = 22.0
SEED = 20250
HFOV = 60.0
MIC_SPACING = 0.2  # metres
SOUND_SPEED = 343.0
TURN = {"ROBOT": 0.0, "LEFT": -38.0, "RIGHT": 38.0}  # head yaw in image terms: negative looks toward image left
POSITIONS = {"left": 112, "centre": 320, "right": 528}  # x of each person's nose in the scene
NOSE_Y = 170  # faces of about 90 px: BlazeFace (short range) finds all three


@dataclass(frozen=True)
class Line:
    speaker: str
    addressee: str
    text: str
    voice: str


SCRIPT = (
    Line("centre", "ROBOT", "Hello robot, when does the shop close today?", "en+m3"),
    Line("right", "LEFT", "Anna, have you seen my keys anywhere?", "en+f3"),
    Line("left", "RIGHT", "No, but ask the robot, it sees everything.", "en+f2"),
    Line("centre", "RIGHT", "Maria, shall we get a coffee later?", "en+m3"),
)
FIRST_ONSET, GAP = 1.5, 2.6


# -- speech ---------------------------------------------------------------------------------------------------------
def speak(text: str, voice: str) -> np.ndarray:
    """espeak-ng's rendering at 16 kHz, float32 mono, with leading/trailing silence trimmed."""
    import soundfile as sf
    from scipy.signal import resample_poly

    exe = shutil.which("espeak-ng")
    if exe is None:
        sys.exit("make_demo_scene: espeak-ng is not installed (apt-get install espeak-ng)")
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "u.wav"
        subprocess.run([exe, "-v", voice, "-s", "165", "-w", str(wav), text], check=True, capture_output=True)
        data, rate = sf.read(str(wav), dtype="float32")
    g = math.gcd(rate, RATE)
    x = resample_poly(data, RATE // g, rate // g).astype(np.float32)
    env = np.convolve(np.abs(x), np.ones(160) / 160, mode="same")
    voiced = np.flatnonzero(env > 0.02 * env.max())
    return x[voiced[0]:voiced[-1] + 1]


def frac_delay(x: np.ndarray, samples: float) -> np.ndarray:
    """Delay ``x`` by a fractional number of samples (FFT phase shift on a zero-padded copy)."""
    n = len(x) + 64
    spec = np.fft.rfft(x, n)
    k = np.fft.rfftfreq(n)
    return np.fft.irfft(spec * np.exp(-2j * np.pi * k * samples), n)[: len(x)].astype(np.float32)


def azimuth_of(x: float) -> float:
    """Robot-centric azimuth (positive left) of an image column."""
    return (0.5 - x / W) * HFOV


def render_audio(rng: np.random.Generator) -> tuple[np.ndarray, list[tuple[float, float, Line]]]:
    total = int(DURATION * RATE)
    out = np.zeros((total, 2), np.float32)
    timeline = []
    t = FIRST_ONSET
    for line in SCRIPT:
        x = speak(line.text, line.voice) * 0.6
        az = math.radians(azimuth_of(POSITIONS[line.speaker]))
        delay = MIC_SPACING * math.sin(az) / SOUND_SPEED * RATE  # >0: the left channel hears it first
        left = frac_delay(x, max(0.0, -delay)) * (1.0 if delay >= 0 else 0.85)
        right = frac_delay(x, max(0.0, delay)) * (1.0 if delay <= 0 else 0.85)
        i = int(round(t * RATE))
        out[i:i + len(x), 0] += left
        out[i:i + len(x), 1] += right
        end = t + len(x) / RATE
        if not 1.5 <= end - t <= 3.0:
            sys.exit(f"make_demo_scene: {line.text!r} lasts {end - t:.2f} s, outside 1.5-3 s; shorten or lengthen it")
        timeline.append((round(t, 3), round(end, 3), line))
        t = end + GAP
    if t - GAP + 1.5 > DURATION:
        sys.exit(f"make_demo_scene: the script needs {t - GAP + 1.5:.1f} s, more than {DURATION} s")
    out += rng.normal(0.0, 0.001, out.shape).astype(np.float32)  # about -60 dBFS
    return np.clip(np.round(out * 32767), -32768, 32767).astype(np.int16), timeline


# -- people ---------------------------------------------------------------------------------------------------------
@dataclass
class Sprite:
    rgb: np.ndarray  # float32 (h, w, 3)
    alpha: np.ndarray  # float32 (h, w)
    nose: tuple[float, float]  # in sprite coordinates
    head: tuple[int, int, int, int]  # x0, y0, x1, y1 of the head region


def person_sprite() -> Sprite:
    import cv2
    import mediapipe as mp
    from skimage import data

    img = data.astronaut()  # (512, 512, 3) uint8 RGB, NASA, public domain
    with mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0) as seg:
        mask = seg.process(img).segmentation_mask.astype(np.float32)
    mask = cv2.GaussianBlur(np.clip((mask - 0.3) / 0.4, 0, 1), (5, 5), 0)
    x0, x1 = 10, 390  # the person, without most of the helmet on the right
    rgb = img[:, x0:x1].astype(np.float32)
    alpha = mask[:, x0:x1]
    # Head region and nose in the crop (measured with mediapipe Pose on the photo: nose at (223, 128)).
    return Sprite(rgb, alpha, nose=(223.0 - x0, 128.0), head=(150 - x0, 0, 305 - x0, 200))


def turned(s: Sprite, yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The sprite with its head turned by ``yaw_deg`` (positive: toward image right), modelled as a cylinder."""
    import cv2

    if abs(yaw_deg) < 0.5:
        return s.rgb, s.alpha
    hx0, hy0, hx1, hy1 = s.head
    cx, r = s.nose[0], (hx1 - hx0) / 2
    h, w = s.alpha.shape
    xs = np.arange(w, dtype=np.float32)
    u = np.clip((xs - cx) / r, -1, 1)
    phi = np.arcsin(u) - math.radians(yaw_deg)
    src = np.where(np.abs(xs - cx) < r, cx + r * np.sin(np.clip(phi, -math.pi / 2, math.pi / 2)), xs)
    map_x = np.repeat(src[None, :], h, axis=0).astype(np.float32)
    map_y = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    rgb = cv2.remap(s.rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    alpha = cv2.remap(s.alpha, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # Only the head turns: blend back to the untouched body below the chin.
    k = np.clip((hy1 + 10 - np.arange(h, dtype=np.float32)) / 20.0, 0, 1)[:, None]
    return rgb * k[..., None] + s.rgb * (1 - k[..., None]), alpha * k + s.alpha * (1 - k)


def background() -> np.ndarray:
    y = np.linspace(0, 1, H, dtype=np.float32)[:, None, None]
    wall = np.array([205, 196, 178], np.float32) * (1 - 0.15 * y) + np.zeros((1, W, 3), np.float32)
    wall[int(H * 0.78):] = np.array([120, 104, 90], np.float32)  # floor
    wall[60:170, 40:150] = np.array([90, 120, 150], np.float32)  # two pictures on the wall
    wall[50:150, 470:600] = np.array([150, 110, 90], np.float32)
    return wall


def composite(bg: np.ndarray, s: Sprite, yaw: float, nose_x: float, scale: float, mirror: bool) -> None:
    """Draw the person onto ``bg`` with the nose at (``nose_x``, NOSE_Y), head turned by ``yaw``."""
    import cv2

    rgb, alpha = turned(s, -yaw if mirror else yaw)
    if mirror:
        rgb, alpha = rgb[:, ::-1], alpha[:, ::-1]
    nx = (s.alpha.shape[1] - 1 - s.nose[0]) if mirror else s.nose[0]
    h, w = alpha.shape
    sw, sh = int(round(w * scale)), int(round(h * scale))
    rgb = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA)
    alpha = cv2.resize(alpha, (sw, sh), interpolation=cv2.INTER_AREA)
    x0, y0 = int(round(nose_x - nx * scale)), int(round(NOSE_Y - s.nose[1] * scale))
    xa, xb, ya, yb = max(0, x0), min(W, x0 + sw), max(0, y0), min(H, y0 + sh)
    if xb <= xa or yb <= ya:
        return
    a = alpha[ya - y0:yb - y0, xa - x0:xb - x0, None]
    region = bg[ya:yb, xa:xb]
    region[:] = rgb[ya - y0:yb - y0, xa - x0:xb - x0] * a + region * (1 - a)


def smooth_step(x: float) -> float:
    x = min(1.0, max(0.0, x))
    return x * x * (3 - 2 * x)


def yaw_at(who: str, t: float, timeline: list[tuple[float, float, Line]], sway: dict[str, np.ndarray]) -> float:
    """Head yaw of ``who`` at time ``t``: speakers turn to their addressee, listeners glance at the speaker."""
    yaw = float(np.interp(t, np.arange(len(sway[who])) * 0.5, sway[who]))  # idle sway, a few degrees
    for start, end, line in timeline:
        w = smooth_step((t - (start - 0.5)) / 0.4) * (1 - smooth_step((t - (end + 0.3)) / 0.4))
        if w <= 0:
            continue
        if who == line.speaker:
            target = TURN[line.addressee]
        else:
            target = 18.0 if POSITIONS[line.speaker] > POSITIONS[who] else -18.0
        yaw = (1 - w) * yaw + w * target
    return yaw


def render_video(path: Path, timeline: list[tuple[float, float, Line]], rng: np.random.Generator) -> int:
    import av

    sprite = person_sprite()
    sway = {k: rng.normal(0, 3.0, int(DURATION * 2) + 2) for k in POSITIONS}
    bg = background()
    n = int(round(DURATION * FPS))
    layout = (("left", 0.92, True), ("right", 0.92, False), ("centre", 1.0, False))  # drawn back to front
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=Fraction(25, 2))
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.options = {"crf": "26", "preset": "medium", "g": "25", "threads": "1"}
        for i in range(n):
            t = i / FPS
            frame = bg.copy()
            for who, scale, mirror in layout:
                composite(frame, sprite, yaw_at(who, t, timeline, sway), POSITIONS[who], scale, mirror)
            vf = av.VideoFrame.from_ndarray(np.clip(frame, 0, 255).astype(np.uint8), format="rgb24")
            vf.pts = i
            for packet in stream.encode(vf):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return n


def check(folder: Path) -> None:
    """Face detection and Pose (mediapipe) on every 25th frame: the scene must give real detections."""
    import mediapipe as mp

    sys.path.insert(0, str(ROOT))
    from robot_runtime.hardware.media import open_video

    fd = mp.solutions.face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.5)
    pose = mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1)
    for i, (t, img) in enumerate(open_video(folder / "scene.mp4")):
        if i % 25:
            continue
        faces = fd.process(img).detections or []
        p = pose.process(img).pose_landmarks
        nose = f"nose x={p.landmark[0].x * W:.0f}" if p else "no pose"
        print(f"t={t:5.2f}s faces={len(faces)} ({', '.join(f'{d.score[0]:.2f}' for d in faces)}) {nose}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help=f"output folder (default {OUT.relative_to(ROOT)})")
    ap.add_argument("--check", action="store_true", help="run mediapipe face detection and Pose on the result")
    a = ap.parse_args(argv)
    import soundfile as sf

    a.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    audio, timeline = render_audio(rng)
    sf.write(str(a.out / "scene.wav"), audio, RATE, subtype="PCM_16")
    n = render_video(a.out / "scene.mp4", timeline, rng)
    with open(a.out / "scene.csv", "w", encoding="utf-8", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["utterance_start", "utterance_end", "addressee", "speaker", "text"])
        for start, end, line in timeline:
            wr.writerow([f"{start:.3f}", f"{end:.3f}", line.addressee, line.speaker, line.text])
    size = sum(p.stat().st_size for p in a.out.iterdir() if p.is_file())
    print(f"wrote {a.out}: {n} frames, {len(audio) / RATE:.1f} s audio, {len(timeline)} utterances, "
          f"{size / 1e6:.2f} MB")
    for start, end, line in timeline:
        print(f"  {start:6.2f}-{end:6.2f} s  {line.speaker:>6} -> {line.addressee:<5} {line.text}")
    if a.check:
        check(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
