"""The runtime with ``source = "icub"``: the hardware module on the iCub backend, over a loopback YARP network.

Frames streamed by the fake robot come out on ``camera.frame``; ``face.expression``, ``head.look`` and ``voice.say``
published on the bus reach the fake robot's ports as YARP text-protocol bytes.
"""

from __future__ import annotations

import asyncio

import numpy as np
from test_icub_backend import Robot
from yarp_fake_server import FakeYarp, image_blocks, vector_blocks

from robot_runtime.testing import running
from robot_runtime.topics import (
    FACE, FRAME, HEAD_STATE, LOOK_AT, SAY, VOICE_STATE, FaceExpression, LookAt, Say,
)

PLUGIN = "robot_runtime_plugins.icub.plugin"


async def until(cond, timeout: float = 3.0) -> bool:  # noqa: ANN001
    for _ in range(int(timeout / 0.01)):
        if cond():
            return True
        await asyncio.sleep(0.01)
    return cond()


async def test_runtime_with_source_icub_streams_frames_and_drives_the_robot() -> None:
    net = await FakeYarp().start()
    try:
        r = await Robot(net).start()
        r.speaking_polls = 1
        config = {"runtime": {"source": "icub"},
                  "source": {"icub": {"nameserver_port": net.port, "audio_port": "", "timeout_s": 1.0}}}
        async with running([PLUGIN], config, core=True) as h:
            rng = np.random.default_rng(3)
            sent = [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(3)]
            for i, img in enumerate(sent):  # one at a time: a live camera keeps only the newest frame
                await r.cam.write(image_blocks(img))
                assert await until(lambda i=i: len(h.recorder.of(FRAME)) > i)
            frames = h.recorder.of(FRAME)
            assert [f.index for f in frames] == [0, 1, 2]
            assert all(np.array_equal(f.image, s) for f, s in zip(frames, sent, strict=True))

            await r.angles.write(vector_blocks([-30.0, 10.0, 5.0]))
            await asyncio.sleep(0.05)
            await h.advance(0.1)
            assert h.recorder.of(HEAD_STATE)[-1].azimuth == 30.0  # iKinGazeCtrl -30 (right-positive) = our 30 left

            await h.publish(FACE, FaceExpression(mouth="happy", eyebrows="right", led="red"))
            await h.publish(LOOK_AT, LookAt(azimuth=-12.5, elevation=4.0, reason="test"))
            await h.publish(SAY, Say(text="I think you were talking to me."))
            for _ in range(40):  # iSpeak polls on the runtime clock
                await h.advance(0.1)
                if len(h.recorder.of(VOICE_STATE)) >= 2:
                    break
            assert await until(lambda: len(r.face.lines) == 4 and len(r.gaze.lines) == 1 and r.speech.lines)
            assert r.face.lines == ["set mou hap", "set leb neu", "set reb sur", "set col red"]
            assert r.gaze.lines == ["look ang (abs 12.5 4.0 5.0)"]
            assert bytes(r.speech.raw[0]).endswith(b'do\n"I think you were talking to me."\n')
            assert [v.speaking for v in h.recorder.of(VOICE_STATE)] == [True, False]
        assert not [n for n in net.registry if n.startswith("/robot_runtime")]  # unregistered at shutdown
    finally:
        await net.stop()


async def test_perception_sees_a_face_in_a_photo_streamed_over_yarp() -> None:
    """Camera -> YARP tcp carrier -> iCub backend -> hardware -> vision: a real photo, real face detector weights."""
    from pathlib import Path

    import pytest

    photo = Path(__file__).resolve().parents[1].parent / "shared" / "testdata" / "images" / "skimage_astronaut.png"
    if not photo.exists():
        pytest.skip(f"test data missing: {photo}")
    pytest.importorskip("mediapipe")
    import cv2

    from robot_runtime.topics import PERCEPTION

    rgb = np.ascontiguousarray(cv2.cvtColor(cv2.imread(str(photo)), cv2.COLOR_BGR2RGB))
    net = await FakeYarp().start()
    try:
        r = await Robot(net).start()
        config = {"runtime": {"source": "icub"},
                  "source": {"icub": {"nameserver_port": net.port, "audio_port": "", "timeout_s": 1.0}},
                  "perception": {"pose": "off"}}
        async with running([PLUGIN, "robot_runtime_plugins.vision.plugin"], config, core=True) as h:
            for _ in range(30):
                await r.cam.write(image_blocks(rgb))
                await asyncio.sleep(0.02)
                await h.advance(0.08)
                if any(p.faces for p in h.recorder.of(PERCEPTION)):
                    break
            seen = [p for p in h.recorder.of(PERCEPTION) if p.faces]
            assert seen, "no face perceived in frames streamed over YARP"
            assert seen[0].image_size == (512, 512) and len(seen[0].faces) == 1
    finally:
        await net.stop()
