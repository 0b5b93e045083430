"""Make the built-in demo scene (``robot_runtime/hardware/demo_scene/``) from material the project may ship.

    .venv/bin/python tools/make_demo_scene.py            # writes scene.mp4, scene.flac, scene.csv
    .venv/bin/python tools/make_demo_scene.py --check    # also runs the vision pipeline on it and checks the yaws

Material: the person is scikit-image's ``skimage.data.astronaut()`` (NASA photograph, public domain), cut out with
mediapipe's selfie segmentation and shown twice (on the robot's left, mirrored, and on its right). The speech is
our own espeak-ng rendering. Needs (tool-only dependencies): scikit-image, mediapipe, espeak-ng (Debian package);
``--check`` also needs the vision and addressee plugins.

The scene (about 31 s, 640x480, 12.5 fps, the paper's frame rate; stereo 16 kHz FLAC) is a short three-party
conversation, two people and the robot: three utterances of 1.5-3 s, each followed by a pause long enough for the
robot to hear it out (1.5 s of silence), transcribe it and, if it was addressed, answer it before the next one
starts (``pause`` per line below). Each is spoken by one person who turns their head toward the addressee - the
robot (the camera) or the other person, who is on the robot's left (image left) or right - and moves their jaw with
the loudness of the speech (the speaker module's mouth cue); the listener glances at the speaker. The audio is stereo with the speaker's interaural delay (microphones 0.14 m apart, the default
``[sound_direction] mic_distance_m``; 60 degree field of view), so sound localisation sees the speaker's side; a
faint fixed-seed noise floor keeps energy thresholds meaningful.

Turning a head in a photograph: the head is a vertical stack of ellipses, one per row, as wide as the cut-out's
silhouette in that row and ``DEPTH`` times as deep (the face sits in front of the neck, the axis of the turn), and
each row is rotated about its centre and projected back. The face slides across the head and the far cheek
narrows; what comes into view from behind is the side hair, mirrored. The photograph's own head turn (about 10
degrees as mediapipe Pose measures it) is taken out by ``FRONTAL``, so a head facing the robot measures about 0.

``scene.csv`` is the ground truth the scene intends: ``utterance_start,utterance_end,addressee,speaker,text``
(times in seconds of the voiced part, addressee in ROBOT/LEFT/RIGHT, speaker left/right). LEFT and RIGHT
are the robot's, as everywhere in the runtime: the robot's left is the image's left.
Everything is seeded and single-threaded: running the tool again gives the same bytes.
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
SEED = 20250
HFOV = 60.0
MIC_SPACING = 0.14  # metres, as [sound_direction] mic_distance_m
SOUND_SPEED = 343.0
FIRST_ONSET, TAIL = 1.0, 5.0  # silence before the first utterance; after the last (1.5 s end of speech + STT)

# Head yaw in image terms (positive: the face turns toward the image's right, which is the robot's right).
TURN = {"ROBOT": 0.0, "LEFT": -40.0, "RIGHT": 40.0}
GLANCE = 15.0  # listeners look toward the speaker
FRONTAL = 12.0  # warp (sprite terms) at which the photo's head faces the camera
DEPTH = 1.3  # head depth over head width: the turn's axis is behind the face
JAW_PX = 12.0  # how far the chin drops on the loudest syllables, sprite pixels

# People: x of the nose in the scene, scale of the photo, mirrored. Faces of about 100 px (BlazeFace short range
# needs them that big) and 310 px apart, so the region where the vision plugin runs Pose for one person (2.5 face
# widths each side of the face) holds no other face: with a third person between them, mediapipe Pose found the
# turned speaker in only 0-45 % of the frames of an utterance (measured with --check), here in nearly all.
LAYOUT = (("left", 165, 1.0, True), ("right", 475, 1.0, False))
NOSE_Y = 170
X_OF = {who: x for who, x, _, _ in LAYOUT}


@dataclass(frozen=True)
class Line:
    speaker: str
    addressee: str
    text: str
    voice: str
    rate: int  # espeak-ng words per minute: slow enough for whisper tiny.en to transcribe it right
    pause: float  # seconds of silence after it


# The robot answers what is addressed to it ("I heard you say: ..." takes espeak about 3.5 s, after 1.5 s of silence
# and 1-5 s of transcription: 5 s on this 2-core machine under load), and hearing ignores sound while it speaks:
# 10.5 s after that one. The others get no answer when the estimate is right; 6.5 s leaves room for the silence and
# the transcription, and most of an answer to a wrong ROBOT estimate.
SCRIPT = (
    Line("left", "ROBOT", "Excuse me robot, where is the coffee shop?", "en+f4", 140, 10.5),
    Line("right", "LEFT", "Hey Anna, do you want a coffee too?", "en+f3", 150, 6.5),
    Line("left", "RIGHT", "Yes please, a large one with milk.", "en+f4", 150, TAIL),
)


# -- speech ---------------------------------------------------------------------------------------------------------
def speak(text: str, voice: str, rate: int) -> np.ndarray:
    """espeak-ng's rendering at 16 kHz, float32 mono, with leading/trailing silence trimmed."""
    import soundfile as sf
    from scipy.signal import resample_poly

    exe = shutil.which("espeak-ng")
    if exe is None:
        sys.exit("make_demo_scene: espeak-ng is not installed (apt-get install espeak-ng)")
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "u.wav"
        subprocess.run([exe, "-v", voice, "-s", str(rate), "-w", str(wav), text], check=True, capture_output=True)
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
    """Robot-centric azimuth (positive left) of an image column, pinhole camera."""
    f = (W / 2) / math.tan(math.radians(HFOV / 2))
    return math.degrees(math.atan2(W / 2 - x, f))


Timeline = list[tuple[float, float, Line]]


def render_audio(rng: np.random.Generator) -> tuple[np.ndarray, Timeline, np.ndarray]:
    """The stereo int16 track, the utterances' voiced spans, and the speech loudness at each video frame (0-1)."""
    xs, t, timeline = [], FIRST_ONSET, []
    for line in SCRIPT:
        x = speak(line.text, line.voice, line.rate) * 0.6
        end = t + len(x) / RATE
        if not 1.5 <= end - t <= 3.0:
            sys.exit(f"make_demo_scene: {line.text!r} lasts {end - t:.2f} s, outside 1.5-3 s; shorten or lengthen it")
        xs.append(x)
        timeline.append((round(t, 3), round(end, 3), line))
        t = end + line.pause
    total = int(math.ceil(t * FPS)) / FPS  # a whole number of frames
    out = np.zeros((int(round(total * RATE)), 2), np.float32)
    for x, (start, _, line) in zip(xs, timeline):
        az = math.radians(azimuth_of(X_OF[line.speaker]))
        delay = MIC_SPACING * math.sin(az) / SOUND_SPEED * RATE  # >0: the left channel hears it first
        left = frac_delay(x, max(0.0, -delay)) * (1.0 if delay >= 0 else 0.85)
        right = frac_delay(x, max(0.0, delay)) * (1.0 if delay <= 0 else 0.85)
        i = int(round(start * RATE))
        out[i:i + len(x), 0] += left
        out[i:i + len(x), 1] += right
    mono = out.mean(axis=1)
    hop = int(RATE / FPS)
    loud = np.array([np.sqrt(np.mean(mono[max(0, k * hop - hop // 2):k * hop + hop // 2] ** 2))
                     for k in range(int(round(total * FPS)))])
    loud = np.clip(loud / max(np.percentile(loud[loud > 0.01], 90), 1e-6), 0.0, 1.0)
    out += rng.normal(0.0, 0.001, out.shape).astype(np.float32)  # about -60 dBFS
    return np.clip(np.round(out * 32767), -32768, 32767).astype(np.int16), timeline, loud


# -- people ---------------------------------------------------------------------------------------------------------
@dataclass
class Sprite:
    rgb: np.ndarray  # float32 (h, w, 3)
    alpha: np.ndarray  # float32 (h, w)
    nose: tuple[float, float]  # in sprite coordinates
    centre: np.ndarray  # per row: the head's centre (0 outside the head)
    half: np.ndarray  # per row: the head's half-width (0 outside the head)


HEAD_ROWS = (14, 152)  # rows of the cut-out where the silhouette is the head (below: the collar joins it)
FADE_ROWS = (158, 184)  # the chin: the turn fades out into the neck
MOUTH_Y, CHIN_Y = 150, 176  # the lower lip and the chin in the cut-out (mediapipe Pose mouth landmarks at y 148-154)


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
    centre, half = np.zeros(len(alpha), np.float32), np.zeros(len(alpha), np.float32)
    last = None
    for y in range(HEAD_ROWS[0], FADE_ROWS[1]):
        if y < HEAD_ROWS[1]:
            row = np.flatnonzero(alpha[y, 90:320] > 0.5) + 90
            if len(row) >= 4:
                last = ((row[0] + row[-1]) / 2, (row[-1] - row[0]) / 2 + 1)
        if last is not None:
            centre[y], half[y] = last  # below the head rows, the last one's: the jaw
    # Nose measured with mediapipe Pose on the photo: (223, 128).
    return Sprite(rgb, alpha, nose=(223.0 - x0, 128.0), centre=centre, half=half)


def with_jaw(s: Sprite, drop: float) -> np.ndarray:
    """The sprite's colours with the jaw dropped by ``drop`` pixels: the lower lip and chin move down, the mouth opens."""
    import cv2

    if drop < 0.05:
        return s.rgb
    h, w = s.alpha.shape
    ys = np.arange(h, dtype=np.float32)
    open_ = np.clip((ys - (MOUTH_Y - 8)) / 8.0, 0, 1) * np.clip((CHIN_Y + 18 - ys) / 18.0, 0, 1)
    xs = np.arange(w, dtype=np.float32)
    across = np.clip((46.0 - np.abs(xs - s.nose[0])) / 12.0, 0, 1)
    map_y = (ys[:, None] - drop * open_[:, None] * across[None, :]).astype(np.float32)
    map_x = np.repeat(xs[None, :], h, axis=0)
    return cv2.remap(s.rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def turned(s: Sprite, rgb: np.ndarray, yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """``rgb`` (the sprite's colours) with the head turned by ``yaw_deg`` (positive: toward the sprite's image right).

    Row by row the head is an ellipse, ``half`` wide and ``DEPTH * half`` deep, at angle t: x = half sin t. Turned by
    yaw it projects to x' = half * A sin(t + d), A = sqrt(cos^2 yaw + DEPTH^2 sin^2 yaw), d = atan2(DEPTH sin, cos);
    each output column takes the colour at t = asin(x' / (half A)) - d, mirrored back before ``LIMIT`` (behind the
    head's visible edge: side hair)."""
    import cv2

    if abs(yaw_deg) < 0.05:
        return rgb, s.alpha
    h, w = s.alpha.shape
    th = math.radians(yaw_deg)
    amp = math.hypot(math.cos(th), DEPTH * math.sin(th))
    d = math.atan2(DEPTH * math.sin(th), math.cos(th))
    limit = math.radians(80.0)
    xs = np.arange(w, dtype=np.float32)[None, :]
    c, a = s.centre[:, None], np.maximum(s.half[:, None], 1.0)
    head = s.half[:, None] > 0
    u = (xs - c) / a
    t = np.arcsin(np.clip(u / amp, -1, 1)) - d
    t = np.where(t > limit, 2 * limit - t, t)
    t = np.where(t < -limit, -2 * limit - t, t)
    src = np.where(head & (np.abs(u) < amp), c + 0.95 * a * np.sin(t), xs)  # 0.95: not the edge's halo
    ys = np.arange(h, dtype=np.float32)
    k = np.clip((FADE_ROWS[1] - ys) / (FADE_ROWS[1] - FADE_ROWS[0]), 0, 1)[:, None]
    map_x = (k * src + (1 - k) * xs).astype(np.float32)
    map_y = np.repeat(ys[:, None], w, axis=1)
    out = cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # A deep head turned is wider than it was: grow the silhouette (only where the row is the head itself).
    rows = (ys < HEAD_ROWS[1])[:, None]
    grown = np.clip((amp - np.abs(u)) * a / 1.5, 0, 1) * head * rows
    alpha = k * np.maximum(s.alpha, grown) + (1 - k) * s.alpha
    return out, alpha.astype(np.float32)


def background() -> np.ndarray:
    y = np.linspace(0, 1, H, dtype=np.float32)[:, None, None]
    wall = np.array([205, 196, 178], np.float32) * (1 - 0.15 * y) + np.zeros((1, W, 3), np.float32)
    wall[int(H * 0.78):] = np.array([120, 104, 90], np.float32)  # floor
    wall[60:170, 40:150] = np.array([90, 120, 150], np.float32)  # two pictures on the wall
    wall[50:150, 470:600] = np.array([150, 110, 90], np.float32)
    return wall


def composite(bg: np.ndarray, s: Sprite, yaw: float, jaw: float, nose_x: float, scale: float, mirror: bool) -> None:
    """Draw the person onto ``bg`` with the nose at (``nose_x``, NOSE_Y), head turned by ``yaw`` (image terms)."""
    import cv2

    rgb, alpha = turned(s, with_jaw(s, jaw), FRONTAL + (-yaw if mirror else yaw))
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


def yaw_at(who: str, t: float, timeline: Timeline, sway: dict[str, np.ndarray]) -> float:
    """Head yaw of ``who`` at time ``t`` (image terms): speakers turn to their addressee a moment before they speak
    and back after, listeners glance at the speaker."""
    yaw = float(np.interp(t, np.arange(len(sway[who])) * 0.5, sway[who]))  # idle sway, a few degrees
    for start, end, line in timeline:
        w = smooth_step((t - (start - 0.6)) / 0.4) * (1 - smooth_step((t - (end + 0.4)) / 0.5))
        if w <= 0:
            continue
        if who == line.speaker:
            target = TURN[line.addressee]
        else:
            target = GLANCE if X_OF[line.speaker] > X_OF[who] else -GLANCE
        yaw = (1 - w) * yaw + w * target
    return yaw


def jaw_at(who: str, i: int, timeline: Timeline, loud: np.ndarray) -> float:
    """The jaw of ``who`` at frame ``i`` follows the loudness while they speak."""
    t = i / FPS
    speaking = any(line.speaker == who and start <= t <= end for start, end, line in timeline)
    return JAW_PX * float(loud[i]) if speaking and i < len(loud) else 0.0


def render_video(path: Path, timeline: Timeline, loud: np.ndarray, rng: np.random.Generator) -> int:
    import av

    sprite = person_sprite()
    n = len(loud)
    sway = {w: rng.normal(0, 3.0, int(n / FPS * 2) + 2) for w, _, _, _ in LAYOUT}
    bg = background()
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=Fraction(25, 2))
        stream.width, stream.height, stream.pix_fmt = W, H, "yuv420p"
        stream.options = {"crf": "27", "preset": "medium", "g": "25", "threads": "1"}
        for i in range(n):
            t = i / FPS
            frame = bg.copy()
            for who, x, scale, mirror in LAYOUT:
                composite(frame, sprite, yaw_at(who, t, timeline, sway), jaw_at(who, i, timeline, loud), x, scale,
                          mirror)
            vf = av.VideoFrame.from_ndarray(np.clip(frame, 0, 255).astype(np.uint8), format="rgb24")
            vf.pts = i
            for packet in stream.encode(vf):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return n


# -- checking -------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Seen:
    """What the vision plugin sees of one utterance's speaker on the frames inside it."""

    start: float
    end: float
    speaker: str
    addressee: str
    frames: int  # frames looked at
    faces: int  # frames with everyone's face
    posed: int  # frames where the speaker's track has a pose (the one the pipeline attached)
    yaws: tuple[float, ...]  # geometric.head_yaw of those poses
    mouth: float  # spread (std) of the speaker's mouth opening, eye distances: the speaker module's cue
    other_mouth: float  # the largest spread among the listeners

    @property
    def median_yaw(self) -> float | None:
        return float(np.median(self.yaws)) if self.yaws else None

    def ok(self, threshold: float = 20.0, margin: float = 8.0) -> bool:
        """The speaker's median yaw is past the geometric estimator's threshold by ``margin`` toward the addressee,
        or within ``threshold - margin`` of 0 for ROBOT."""
        y = self.median_yaw
        if y is None or self.faces < self.frames or self.posed < 0.8 * self.frames or self.mouth <= self.other_mouth:
            return False
        if self.addressee == "ROBOT":
            return abs(y) < threshold - margin
        return (y if self.addressee == "RIGHT" else -y) > threshold + margin


def seen_by_vision(folder: Path, every: int = 1, margin_s: float = 0.3) -> list[Seen]:
    """Run the vision plugin's pipeline (mediapipe faces and Pose, SORT) on the scene's video as the runtime does,
    and measure the head yaw of each utterance's speaker on every ``every``-th frame from ``margin_s`` after its
    start to ``margin_s`` before its end. The speaker's track is the one whose face is nearest their place."""
    sys.path.insert(0, str(ROOT))
    from robot_runtime.hardware.demo import scene_truth
    from robot_runtime.hardware.media import open_video
    from robot_runtime_plugins.addressee.geometric import head_yaw
    from robot_runtime_plugins.vision.perception import PerceptionConfig, build_perceiver
    from robot_runtime_plugins.vision.pipeline import to_message

    truth = scene_truth(folder / "scene.csv")
    acc: list[dict] = [{"frames": 0, "faces": 0, "posed": 0, "yaws": [], "mouth": {}} for _ in truth]
    perceiver = build_perceiver(PerceptionConfig())
    try:
        for k, (t, img) in enumerate(open_video(folder / "scene.mp4")):
            if not any(u.start - 1.0 <= t <= u.end for u in truth):
                continue  # from a second before each utterance every frame goes through SORT, as at 12.5 Hz
            view = perceiver.process(img)
            msg = to_message(view, k, t)
            live = [i for i, u in enumerate(truth) if u.start + margin_s <= t <= u.end - margin_s]
            if not live or k % every:
                continue
            u, a = truth[live[0]], acc[live[0]]
            a["frames"] += 1
            a["faces"] += len(msg.faces) == len(LAYOUT)
            for p in view.people:
                if p.mouth_open is not None:
                    who = min(X_OF, key=lambda w: abs((p.face.box[0] + p.face.box[2]) / 2 - X_OF[w]))
                    a["mouth"].setdefault(who, []).append(p.mouth_open)
            person = min(msg.people, key=lambda p: abs(p.box.center[0] - X_OF[u.speaker]), default=None)
            if person is None or abs(person.box.center[0] - X_OF[u.speaker]) > 60 or person.pose is None:
                continue
            a["posed"] += 1
            y = head_yaw(person.pose)
            if y is not None:
                a["yaws"].append(round(y, 1))
    finally:
        perceiver.close()
    out = []
    for u, a in zip(truth, acc):
        spread = {w: float(np.std(v)) if len(v) >= 3 else 0.0 for w, v in a["mouth"].items()}
        others = max((v for w, v in spread.items() if w != u.speaker), default=0.0)
        out.append(Seen(u.start, u.end, u.speaker, u.addressee, a["frames"], a["faces"], a["posed"],
                        tuple(a["yaws"]), spread.get(u.speaker, 0.0), others))
    return out


def check(folder: Path) -> bool:
    ok = True
    for s in seen_by_vision(folder):
        y = s.median_yaw
        good = s.ok()
        ok &= good
        print(f"  {s.start:6.2f}-{s.end:6.2f} s  {s.speaker:>6} -> {s.addressee:<5} frames {s.frames}, all faces "
              f"{s.faces}, speaker posed {s.posed}, yaw median {'-' if y is None else f'{y:+.0f}'} "
              f"(min {min(s.yaws, default=0):+.0f}, max {max(s.yaws, default=0):+.0f}), mouth spread "
              f"{s.mouth:.3f} (listener {s.other_mouth:.3f})  {'ok' if good else 'WRONG'}")
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help=f"output folder (default {OUT.relative_to(ROOT)})")
    ap.add_argument("--check", action="store_true",
                    help="run the vision pipeline on the result: faces, the speaker's pose, head yaw and mouth")
    a = ap.parse_args(argv)
    import soundfile as sf

    a.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(SEED)
    audio, timeline, loud = render_audio(rng)
    (a.out / "scene.wav").unlink(missing_ok=True)  # the scene's audio was WAV before (too big at this length)
    sf.write(str(a.out / "scene.flac"), audio, RATE, format="FLAC", subtype="PCM_16")
    n = render_video(a.out / "scene.mp4", timeline, loud, rng)
    with open(a.out / "scene.csv", "w", encoding="utf-8", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["utterance_start", "utterance_end", "addressee", "speaker", "text"])
        for start, end, line in timeline:
            wr.writerow([f"{start:.3f}", f"{end:.3f}", line.addressee, line.speaker, line.text])
    size = sum(p.stat().st_size for p in a.out.iterdir() if p.is_file())
    print(f"wrote {a.out}: {n} frames, {len(audio) / RATE:.2f} s audio, {len(timeline)} utterances, "
          f"{size / 1e6:.2f} MB")
    for start, end, line in timeline:
        print(f"  {start:6.2f}-{end:6.2f} s  {line.speaker:>6} -> {line.addressee:<5} {line.text}  "
              f"(then {line.pause:.1f} s of silence)")
    if a.check:
        print("vision check (mediapipe faces and Pose through the vision plugin, geometric head yaw):")
        if not check(a.out):
            print("make_demo_scene: the vision pipeline does not see the scene as intended", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
