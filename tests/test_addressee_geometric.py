"""The training-free estimator: head yaw from the face joints, mapped to the robot's ROBOT / LEFT / RIGHT."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robot_runtime_plugins.addressee.geometric import (
    L_EAR, L_EYE, NOSE, R_EAR, R_EYE, GeometricEstimator, head_yaw, yaw_probs,
)

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"


def sphere_pose(yaw_deg: float, ears: tuple[bool, bool] = (True, True), eyes: bool = True,
                cx: float = 0.1, radius: float = 0.08) -> np.ndarray:
    """A head seen from the camera, turned ``yaw_deg`` towards the image's right: joint at angle a around the
    vertical axis lands at x = cx + R sin(a + yaw). The speaker's right ear (a = -90) is on the image's left."""
    j = np.zeros((18, 3), np.float32)
    y = math.radians(yaw_deg)
    place = {NOSE: 0.0, R_EYE: -30.0, L_EYE: 30.0, R_EAR: -90.0, L_EAR: 90.0}
    shown = {NOSE: True, R_EYE: eyes, L_EYE: eyes, R_EAR: ears[0], L_EAR: ears[1]}
    for joint, a in place.items():
        if shown[joint]:
            j[joint] = (cx + radius * math.sin(math.radians(a) + y), -0.5, 0.9)
    return j.ravel()


@pytest.mark.parametrize("yaw", [-50.0, -20.0, 0.0, 12.0, 45.0])
def test_yaw_from_ears_and_from_eyes(yaw: float) -> None:
    assert head_yaw(sphere_pose(yaw)) == pytest.approx(yaw, abs=1e-3)
    assert head_yaw(sphere_pose(yaw, ears=(False, False))) == pytest.approx(yaw, abs=1e-3)


def test_one_ear_hidden_means_turned_far_towards_the_nose() -> None:
    assert head_yaw(sphere_pose(70, ears=(True, False), eyes=False)) == 60.0  # left ear hidden: turned image-right
    assert head_yaw(sphere_pose(-70, ears=(False, True), eyes=False)) == -60.0
    assert head_yaw(np.zeros(54)) is None  # no nose
    assert head_yaw(sphere_pose(0, ears=(False, False), eyes=False)) is None


def test_turning_to_the_image_right_is_the_robots_right() -> None:
    # the speaker turns to their own left, which the camera sees as the image's right: the robot's RIGHT side
    p = yaw_probs(35.0)
    assert np.argmax(p) == 2 and p.sum() == pytest.approx(1.0)
    assert np.argmax(yaw_probs(-35.0)) == 1
    assert np.argmax(yaw_probs(5.0)) == 0 and yaw_probs(0.0)[0] > 0.9
    assert np.argmax(yaw_probs(35.0, mirrored=True)) == 1  # a selfie-style flipped camera swaps the sides
    assert all((yaw_probs(y) > 0).all() for y in np.linspace(-90, 90, 37))


def test_thresholds_are_configurable() -> None:
    assert np.argmax(yaw_probs(25.0, threshold=20.0)) == 2
    assert np.argmax(yaw_probs(25.0, threshold=30.0)) == 0


def test_estimator_uses_the_median_and_words_it() -> None:
    est = GeometricEstimator()
    for yaw in (30.0, 32.0, -80.0, 31.0, 29.0):  # one outlier frame
        est.add_frame(None, sphere_pose(yaw))
    r = est.estimate()
    assert r.n_frames == 5 and np.argmax(r.probs) == 2
    assert r.sentence == f"The speaker's head is turned 30° to the robot's right, so the addressee is on the right ({round(100 * r.probs[2])} %)."
    assert est.estimate(1).sentence.startswith("The speaker's head is turned 30°")
    est.reset()
    est.add_frame(None, np.zeros(54))
    assert np.allclose(est.estimate().probs, 1 / 3) and "could not see" in est.estimate().sentence


def test_real_portrait_faces_the_robot_and_its_mirror_turns_the_other_way() -> None:
    cv2 = pytest.importorskip("cv2")
    mp = pytest.importorskip("mediapipe")
    path = TESTDATA / "images" / "skimage_astronaut.png"
    if not path.is_file():
        pytest.skip(f"test data not found: {path}")
    image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    blazepose = {NOSE: 0, R_EYE: 5, L_EYE: 2, R_EAR: 8, L_EAR: 7}  # the subject's own sides in both layouts
    yaws = []
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        for im in (image, np.ascontiguousarray(image[:, ::-1])):
            lm = pose.process(im).pose_landmarks.landmark
            v = np.zeros((18, 3), np.float32)
            for joint, i in blazepose.items():
                v[joint] = (lm[i].x * 2 - 1, lm[i].y * 2 - 1, lm[i].visibility)
            yaws.append(head_yaw(v.ravel()))
    assert abs(yaws[0]) < 15 and np.argmax(yaw_probs(yaws[0])) == 0  # a portrait looks into the camera
    # she turns a little to her own right (the image's left); the mirror image turns the other way
    assert yaws[0] < 0 < yaws[1] and abs(yaws[0] + yaws[1]) < 6.0
