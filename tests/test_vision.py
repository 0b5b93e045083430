"""Faces, poses and crops on real images with real (shipped) weights, the keypoint conversions, the YOLO adapters on
architecture-only models, and the ``perceive`` command."""

from __future__ import annotations

import io
import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from robot_runtime_plugins.vision import keypoints as kp
from robot_runtime_plugins.vision.bodypose import MediapipePose, YoloPose, make_pose_estimator
from robot_runtime_plugins.vision.commands import main
from robot_runtime_plugins.vision.crop import crop, square_from_box, square_from_pose
from robot_runtime_plugins.vision.faces import DetectorError, FaceDetection, YoloFaces, make_detector
from robot_runtime_plugins.vision.pipeline import Perceiver, mouth_opening
from robot_runtime_plugins.vision.sort import Sort

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
ASTRONAUT = DATA / "images" / "skimage_astronaut.png"
TWO = DATA / "images" / "face_recognition_two_people.jpg"
CLIP = DATA / "video" / "face_recognition_short_hamilton_clip.mp4"
needs_data = pytest.mark.skipif(not ASTRONAUT.exists(), reason=f"test data not found at {DATA}")


def load_rgb(path: Path) -> np.ndarray:
    cv2 = pytest.importorskip("cv2")
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="module")
def mp_pose():
    pytest.importorskip("mediapipe")
    p = MediapipePose()
    yield p
    p.close()


@pytest.fixture(scope="module")
def mp_faces():
    pytest.importorskip("mediapipe")
    d = make_detector("mediapipe")
    yield d
    d.close()


def inside(point: np.ndarray, box: tuple[float, float, float, float]) -> bool:
    return box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3]


# -- real images -------------------------------------------------------------------------------------------------
@needs_data
def test_astronaut_one_face_one_pose_nose_in_face_and_a_centred_crop(mp_faces, mp_pose):
    image = load_rgb(ASTRONAUT)
    view = Perceiver(mp_faces, mp_pose, Sort()).process(image)
    assert len(view.faces) == 1 and len(view.poses) == 1
    face = view.faces[0]
    assert face.score > 0.8
    nose = view.poses[0].joints[kp.J["nose"]]
    assert nose[2] > 0.5 and inside(nose, face.box)

    (vec,) = view.pose_vectors()
    assert vec.shape == (54,) and vec.dtype == np.float32
    xy = vec.reshape(18, 3)[:, :2]
    assert xy.min() >= -1.0 and xy.max() <= 1.0
    present = vec.reshape(18, 3)[:, 2] > 0
    assert present[[kp.J[n] for n in ("nose", "neck", "r_shoulder", "l_shoulder", "r_eye", "l_eye")]].all()
    neck = view.poses[0].joints[kp.J["neck"]]
    r, l = view.poses[0].joints[kp.J["r_shoulder"]], view.poses[0].joints[kp.J["l_shoulder"]]
    assert neck[:2] == pytest.approx((r[:2] + l[:2]) / 2) and neck[2] == min(r[2], l[2])
    # the subject's right shoulder is on the image's left
    assert r[0] < l[0]

    (person,) = view.people
    assert person.track_id == 1 and person.pose is view.poses[0]
    assert person.crop.shape == (50, 50, 3) and person.crop.dtype == np.uint8
    cx, cy = person.square.center
    fcx, fcy = (face.box[0] + face.box[2]) / 2, (face.box[1] + face.box[3]) / 2
    fw = face.box[2] - face.box[0]
    assert inside(np.array([cx, cy]), face.box)
    assert abs(cx - fcx) < 0.25 * fw and abs(cy - fcy) < 0.25 * fw
    assert person.square.side >= fw  # the whole face is in the crop
    assert person.mouth_open is not None and 0.2 < person.mouth_open < 1.5


@needs_data
def test_two_people_two_faces_and_a_pose_for_each(mp_faces, mp_pose):
    image = load_rgb(TWO)
    view = Perceiver(mp_faces, mp_pose, Sort()).process(image)
    assert len(view.faces) == 2
    assert len(view.poses) == 2  # mediapipe Pose run around each face
    assert len(view.people) == 2 and {p.track_id for p in view.people} == {1, 2}
    for p in view.people:
        assert p.pose is not None and inside(p.pose.joints[kp.J["nose"]], p.face.box)
    for vec in view.pose_vectors():
        assert np.abs(vec.reshape(18, 3)[:, :2]).max() <= 1.0


@needs_data
def test_haar_finds_the_same_faces():
    pytest.importorskip("cv2")
    haar = make_detector("haar")
    (face,) = haar.detect(load_rgb(ASTRONAUT))
    assert 0.5 <= face.score <= 1.0 and face.landmarks is None
    faces = haar.detect(load_rgb(TWO))
    assert len(faces) == 2
    assert sorted((f.box[0] + f.box[2]) / 2 > 563 for f in faces) == [False, True]  # one on each half


@needs_data
def test_tracks_keep_their_ids_over_video_frames():
    cv2 = pytest.importorskip("cv2")
    pytest.importorskip("mediapipe")
    cap = cv2.VideoCapture(str(CLIP))
    far = make_detector("mediapipe", face_range="full")  # the singer is a 40 px face, beyond short range
    perceiver = Perceiver(far, MediapipePose(), Sort())
    ids = []
    for _ in range(12):
        ok, frame = cap.read()
        assert ok
        view = perceiver.process(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        ids.append([p.track_id for p in view.people])
    cap.release()
    perceiver.close()
    assert ids == [[1]] * 12


def scene_changes() -> list[np.ndarray]:
    """640x480 frames whose face count goes 1, 1, 2, 2, 1, 2, 1, 1: the astronaut walking right, cut with the two
    people (letterboxed)."""
    cv2 = pytest.importorskip("cv2")
    astronaut = np.zeros((480, 640, 3), np.uint8)
    astronaut[:, 80:560] = cv2.resize(load_rgb(ASTRONAUT), (480, 480), interpolation=cv2.INTER_AREA)
    two = np.zeros((480, 640, 3), np.uint8)
    two[52:428] = cv2.resize(load_rgb(TWO), (640, 376), interpolation=cv2.INTER_AREA)
    walk = [np.roll(astronaut, 6 * i, axis=1) for i in range(6)]
    return [walk[0], walk[1], two, two, walk[2], two, walk[3], walk[4]]


@needs_data
def test_pose_beside_the_detector_gives_what_running_them_in_turn_gives():
    """The pose tracking pass runs on a worker thread while the face detector runs; across frames where the number
    of faces changes, every face, joint, crop and track is what the two models give one after the other."""
    pytest.importorskip("mediapipe")
    frames = scene_changes()
    runs = {}
    for concurrent in (True, False):
        pose = MediapipePose()
        threads: list[str] = []
        track = pose.track
        pose.track = lambda image: (threads.append(threading.current_thread().name), track(image))[1]
        perceiver = Perceiver(make_detector("mediapipe"), pose, Sort(max_age=1, min_hits=0), concurrent=concurrent)
        views = [perceiver.process(f) for f in frames]
        perceiver.close()
        runs[concurrent] = views, threads
    (views, threads), (seq_views, seq_threads) = runs[True], runs[False]
    assert [len(v.faces) for v in views] == [1, 1, 2, 2, 1, 2, 1, 1]
    # the tracking pass ran on the one-face frames and on every frame after one: beside the detector where it was
    # known in advance (not on a one-face frame after two faces), in turn without concurrency
    beside = [t.startswith("pose-track") for t in threads]
    assert beside == [True, True, True, False, True, False, True] and len(seq_threads) == 7
    assert not any(t.startswith("pose-track") for t in seq_threads)
    for a, b in zip(views, seq_views):
        assert [f.box for f in a.faces] == [f.box for f in b.faces]
        assert len(a.poses) == len(b.poses) and all(np.array_equal(p.joints, q.joints) for p, q in zip(a.poses, b.poses))
        assert [(p.track_id, p.track_box, p.square) for p in a.people] == [(p.track_id, p.track_box, p.square)
                                                                           for p in b.people]
        assert all(np.array_equal(p.crop, q.crop) for p, q in zip(a.people, b.people))


@needs_data
def test_pose_threads_split_the_model_run_without_changing_the_joints():
    pytest.importorskip("mediapipe")
    image = load_rgb(ASTRONAUT)
    one, two = MediapipePose(threads=1), MediapipePose(threads=2)
    try:
        # the thread count reached both inference nodes (person detector, landmarks) of the running graph
        assert two._video._graph.text_config.count("num_threads: 2") == 2
        assert "num_threads" not in one._video._graph.text_config
        for _ in range(2):  # the first frame runs the person detector, the second tracks
            (a,), (b,) = one.estimate(image, []), two.estimate(image, [])
            np.testing.assert_allclose(a.joints, b.joints, atol=1e-3)
    finally:
        one.close()
        two.close()


def test_a_failing_detector_waits_for_the_pose_pass_it_started():
    """A detector error reaches the caller only once the pose pass on the same frame is over, so the models are never
    released (Perceiver.close) under a running pass."""
    started, release = threading.Event(), threading.Event()
    done: list[bool] = []

    class Pose:
        name = "fake"

        def track_next(self) -> bool:
            return True

        def track(self, image: np.ndarray) -> list:
            started.set()
            release.wait(10)
            done.append(True)
            return []

        def estimate(self, image, faces, tracked=None):
            return tracked

    class Detector:
        name = "fake"

        def detect(self, image: np.ndarray) -> list:
            assert started.wait(10), "the pose pass did not start beside the detector"
            release.set()
            raise RuntimeError("camera unplugged")

    perceiver = Perceiver(Detector(), Pose(), Sort())
    with pytest.raises(RuntimeError, match="camera unplugged"):
        perceiver.process(np.zeros((48, 64, 3), np.uint8))
    assert done == [True]
    perceiver.close()


# -- conversions -------------------------------------------------------------------------------------------------
def test_blazepose_and_coco17_map_to_the_same_coco18_joints():
    rng = np.random.default_rng(0)
    coco17 = np.column_stack([rng.uniform(0, 100, 17), rng.uniform(0, 100, 17), rng.uniform(0.6, 1, 17)])
    # put the same named points where BlazePose keeps them
    names17 = ["nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
               "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle"]
    blaze_index = {"nose": 0, "l_eye": 2, "r_eye": 5, "l_ear": 7, "r_ear": 8, "l_shoulder": 11, "r_shoulder": 12,
                   "l_elbow": 13, "r_elbow": 14, "l_wrist": 15, "r_wrist": 16, "l_hip": 23, "r_hip": 24,
                   "l_knee": 25, "r_knee": 26, "l_ankle": 27, "r_ankle": 28}
    blaze = np.zeros((33, 3))
    for i, n in enumerate(names17):
        blaze[blaze_index[n]] = coco17[i]
    a, b = kp.to_coco18(coco17, "coco17"), kp.to_coco18(blaze, "blazepose")
    assert a == pytest.approx(b)
    for i, n in enumerate(names17):
        assert a[kp.J[n]] == pytest.approx(coco17[i])
    r, l = coco17[6], coco17[5]
    assert a[kp.NECK] == pytest.approx([(r[0] + l[0]) / 2, (r[1] + l[1]) / 2, min(r[2], l[2])])


def test_missing_joints_are_zero_and_coordinates_scale_to_unit_range():
    joints = np.zeros((18, 3))
    joints[kp.J["nose"]] = (0, 0, 0.9)  # top-left corner
    joints[kp.J["neck"]] = (639, 479, 0.8)  # bottom-right corner
    joints[kp.J["r_eye"]] = (320, 240, 0.2)  # below the confidence threshold
    joints[kp.J["l_eye"]] = (700, 10, 0.9)  # outside the image
    clean = kp.clean(joints, 640, 480, 0.5)
    vec = kp.to_vector(clean, 640, 480).reshape(18, 3)
    assert vec[kp.J["nose"]].tolist() == pytest.approx([-1, -1, 0.9])
    assert vec[kp.J["neck"]].tolist() == pytest.approx([1, 1, 0.8])
    assert vec[kp.J["r_eye"]].tolist() == [0, 0, 0] and vec[kp.J["l_eye"]].tolist() == [0, 0, 0]
    assert kp.from_vector(vec.reshape(54), 640, 480)[kp.J["neck"]] == pytest.approx([639, 479, 0.8])


def test_crop_follows_the_papers_radius_rule_and_stays_inside():
    j = np.zeros((18, 3))
    j[kp.J["nose"]] = (300, 200, 1)
    j[kp.J["neck"]] = (300, 300, 1)  # 0.6 * 100 = 60
    sq = square_from_pose(j, 640, 480)
    assert (sq.side, sq.center) == (120, (300, 200))
    j[kp.J["r_ear"]] = (230, 200, 1)  # 70 > 60
    assert square_from_pose(j, 640, 480).side == 140
    j[kp.J["neck"], 2] = j[kp.J["r_ear"], 2] = 0  # nothing but the nose: 30 px minimum
    assert square_from_pose(j, 640, 480).side == 60
    j[kp.J["nose"]] = (5, 470, 1)  # near a corner: shifted in, not cut
    sq = square_from_pose(j, 640, 480)
    assert (sq.x, sq.y, sq.side) == (0, 420, 60)
    j[kp.J["nose"], 2] = 0
    assert square_from_pose(j, 640, 480) is None
    assert square_from_box((100, 100, 180, 200), 640, 480).side == 100

    image = np.zeros((480, 640, 3), np.uint8)
    image[420:, :60] = 200
    c = crop(image, sq)
    assert c.shape == (50, 50, 3) and c.dtype == np.uint8 and (c == 200).all()


def test_mouth_opening_from_face_landmarks():
    face = FaceDetection((0, 0, 100, 100), 0.9,
                         {"right_eye": (30, 40), "left_eye": (70, 40), "nose": (50, 60), "mouth": (50, 80)})
    assert mouth_opening(face, None) == pytest.approx(0.5)
    assert mouth_opening(FaceDetection((0, 0, 1, 1), 0.9), None) is None


# -- YOLO adapters on models built from their architecture files (no weights exist offline) -----------------------
@pytest.fixture
def no_network(monkeypatch):
    """Fail the test if anything opens a network connection."""
    attempts: list[object] = []

    def refuse(self, address, *a, **k):
        attempts.append(address)
        raise OSError("network disabled in tests")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setenv("YOLO_OFFLINE", "1")
    return attempts


def test_yolo_without_weights_says_where_to_get_them(tmp_path):
    with pytest.raises(DetectorError, match="yolo_face_weights.*yolov8-face/releases"):
        make_detector("yolo")
    with pytest.raises(DetectorError, match="no weights file at .*nope.pt"):
        make_detector("yolo", yolo_weights=str(tmp_path / "nope.pt"))
    with pytest.raises(DetectorError, match="yolo_pose_weights"):
        make_pose_estimator("yolo")


def test_yolo_face_adapter_runs_a_real_ultralytics_model(tmp_path, no_network):
    ultralytics = pytest.importorskip("ultralytics")
    model = ultralytics.YOLO("yolov8n.yaml")  # architecture only, random weights
    weights = tmp_path / "face.pt"
    model.save(str(weights))
    detector = YoloFaces(str(weights), min_score=0.0001, imgsz=320)  # loaded through the path, as configured
    image = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    faces = detector.detect(image)
    assert faces, "random weights at a tiny threshold give some boxes"
    for f in faces:
        x1, y1, x2, y2 = f.box
        assert 0 <= x1 < x2 <= 320 and 0 <= y1 < y2 <= 240 and 0 <= f.score <= 1
    assert Perceiver(detector, None, Sort()).process(image).faces
    assert no_network == []


def test_yolo_pose_adapter_converts_coco17_to_coco18(no_network):
    ultralytics = pytest.importorskip("ultralytics")
    model = ultralytics.YOLO("yolov8n-pose.yaml")
    estimator = YoloPose(model, min_score=0.0001, min_visibility=0.0, imgsz=320)
    image = np.random.default_rng(2).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    poses = estimator.estimate(image, [])
    raw = model.predict(np.ascontiguousarray(image[:, :, ::-1]), verbose=False, conf=0.0001, imgsz=320)[0]
    expected = raw.keypoints.data.cpu().numpy()
    assert len(poses) == len(expected) > 0
    for pose, k17 in zip(poses, expected):
        assert pose.joints.shape == (18, 3)
        want = kp.clean(kp.to_coco18(k17, "coco17"), 320, 240, 0.0)
        assert pose.joints == pytest.approx(want)
        vec = kp.to_vector(pose.joints, 320, 240)
        assert np.abs(vec.reshape(18, 3)[:, :2]).max() <= 1.0
    assert no_network == []


# -- the perceive command ------------------------------------------------------------------------------------------
def perceive(*args: str) -> tuple[int, list[dict], str]:
    out, err = io.StringIO(), io.StringIO()
    code = main(["perceive", *args], out=out, err=err)
    return code, [json.loads(line) for line in out.getvalue().splitlines()], err.getvalue()


@needs_data
def test_perceive_image_prints_one_json_line():
    code, lines, _ = perceive(str(ASTRONAUT))
    assert code == 0 and len(lines) == 1
    (line,) = lines
    assert set(line) >= {"faces", "poses", "tracks"}
    assert len(line["faces"]) == 1 and len(line["poses"]) == 1 and len(line["poses"][0]) == 54
    assert line["tracks"][0]["id"] == 1 and line["tracks"][0]["pose"] == 0


@needs_data
def test_perceive_video_one_line_per_frame():
    code, lines, _ = perceive(str(CLIP), "--max-frames", "4", "--every", "2", "--detector", "haar")
    assert code == 0 and [line["frame"] for line in lines] == [0, 2, 4, 6]
    assert all(len(line["faces"]) == 1 for line in lines)


@needs_data
def test_perceive_reads_a_whole_video_to_its_end():
    code, lines, err = perceive(str(CLIP), "--every", "100", "--detector", "haar", "--pose", "off")
    assert code == 0 and [line["frame"] for line in lines] == [0, 100, 200], err


@needs_data
def test_perceive_reports_a_video_cut_mid_stream_as_the_file_source_does(tmp_path):
    import av

    whole, cut = tmp_path / "faststart.mp4", tmp_path / "halftrunc.mp4"  # the index first, so it survives the cut
    with av.open(str(CLIP)) as src, av.open(str(whole), "w", options={"movflags": "faststart"}) as out:
        stream = out.add_stream_from_template(src.streams.video[0])
        for packet in src.demux(src.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                out.mux(packet)
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    code, lines, err = perceive(str(cut), "--every", "100", "--detector", "haar", "--pose", "off")
    assert code == 2 and [line["frame"] for line in lines] == [0, 100]  # the frames before the cut are printed
    assert err.startswith(f"robot-runtime: error: {cut}: truncated video: ") and err.count("\n") == 1


def test_perceive_bad_input_is_one_line_and_exit_code_2(tmp_path):
    code, _, err = perceive(str(tmp_path / "none.png"))
    assert code == 2 and "no such file" in err and err.count("\n") == 1
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    code, _, err = perceive(str(junk))
    assert code == 2 and "junk.mp4: not an image, and not a readable video" in err and err.count("\n") == 1
    folder = tmp_path / "adir.mp4"
    folder.mkdir()
    code, _, err = perceive(str(folder))
    assert code == 2 and err == f"robot-runtime: error: {folder}: is a directory, not an image or a video\n"
    if ASTRONAUT.exists():
        code, _, err = perceive(str(ASTRONAUT), "--detector", "yolo")
        assert code == 2 and "yolo_face_weights" in err and err.count("\n") == 1


@needs_data
def test_perceive_through_the_installed_cli():
    exe = Path(sys.executable).parent / "robot-runtime"
    if not exe.exists():
        pytest.skip("robot-runtime is not installed in this environment")
    r = subprocess.run([str(exe), "perceive", str(ASTRONAUT)], capture_output=True, text=True, timeout=300)
    if "invalid choice: 'perceive'" in r.stderr:
        pytest.skip("the vision plugin's entry point is not installed yet")
    assert r.returncode == 0, r.stderr
    (line,) = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(line["faces"]) == 1 and len(line["poses"][0]) == 54
    bad = subprocess.run([str(exe), "perceive", "/no/such/image.png"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
