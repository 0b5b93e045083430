"""The iCub backend against a loopback YARP network playing the iCub's ports (tests/yarp_fake_server.py).

These are I/O tests: they use real sockets and the real clock with bounded waits, and take well under a second.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from yarp_fake_server import FakeYarp, image_blocks, sound_blocks, vector_blocks
from yarp_helpers import Log

from robot_runtime.clock import RealClock
from robot_runtime.module import ModuleError
from robot_runtime_plugins.icub.backend import ICubBackend, ICubConfig
from robot_runtime_plugins.icub.devices import ICubHead

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"


class Robot:
    """The iCub's ports: cameras, microphones, iKinGazeCtrl, emotionInterface, iSpeak."""

    def __init__(self, net: FakeYarp) -> None:
        self.net = net
        self.speaking_polls = 3  # iSpeak answers "speaking" this many times per utterance, then "quiet"

    async def start(self, cam: str = "/icub/cam/left") -> Robot:
        n = self.net
        self.cam = await n.add_output(cam)
        self.audio = await n.add_output("/audioRecorder_nws/audio:o")
        self.angles = await n.add_output("/iKinGazeCtrl/angles:o")
        self.gaze = await n.add_input("/iKinGazeCtrl/rpc", reply=lambda line: "[ack]")
        self.face = await n.add_input("/icub/face/emotions/in", reply=lambda line: "[ok]")
        self.speech = await n.add_input("/iSpeak")
        self._polls = 0
        self.speech_rpc = await n.add_input("/iSpeak/rpc", reply=self._stat)
        return self

    def _stat(self, line: str) -> str:
        assert line == "stat"
        self._polls += 1
        if self._polls <= self.speaking_polls:
            return '"speaking"'
        self._polls = 0
        return '"quiet"'


@contextlib.asynccontextmanager
async def robot() -> AsyncIterator[tuple[Robot, ICubConfig]]:
    net = await FakeYarp().start()
    try:
        r = await Robot(net).start()
        yield r, ICubConfig(nameserver_port=net.port, timeout_s=1.0, backoff_max_s=0.1)
    finally:
        await net.stop()


async def close_all(devices) -> None:  # noqa: ANN001
    for d in (devices.camera, devices.microphone, devices.head, devices.face, devices.voice):
        if d is not None:
            await d.close()


async def test_frames_stream_through_yarp_unchanged_and_newest_first() -> None:
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        try:
            rng = np.random.default_rng(1)
            frames = [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(5)]
            images = aiter(devices.camera.images())
            await r.cam.write(image_blocks(frames[0]), envelope="0 1700000000.0")
            first = await asyncio.wait_for(anext(images), 2.0)
            assert np.array_equal(first.image, frames[0]) and first.time >= 0
            for f in frames[1:]:  # four more while nobody reads: only the newest is kept
                await r.cam.write(image_blocks(f))
            latest = await asyncio.wait_for(anext(images), 2.0)
            assert np.array_equal(latest.image, frames[-1]) and latest.time >= first.time
            assert devices.camera.dropped == 3
        finally:
            await close_all(devices)


async def test_a_real_photo_survives_the_bgr_path() -> None:
    path = TESTDATA / "images" / "skimage_astronaut.png"
    if not path.exists():
        pytest.skip(f"test data missing: {path}")
    import cv2

    rgb = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(replace(cfg, audio_port=""), RealClock(), Log())
        try:
            await r.cam.write(image_blocks(np.ascontiguousarray(rgb[:, :, ::-1]), "bgr"))
            got = await asyncio.wait_for(anext(aiter(devices.camera.images())), 2.0)
            assert got.image.shape == (512, 512, 3) and np.array_equal(got.image, rgb)
        finally:
            await close_all(devices)


async def test_face_commands_are_the_emotion_interface_text_protocol() -> None:
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        try:
            await devices.face.express("happy", "left", "red")
            await devices.face.express("happy", "left", "red")  # no change: nothing sent
            await devices.face.express("neutral", "right", "green")
            await devices.face.express("sad", "up", "white")
            await devices.face.express("surprised", "neutral", "off")  # led_off is empty: LED left as is
            await devices.face.close()
            for _ in range(100):  # the closing "q" travels after the last reply
                if r.face.raw[0].endswith(b"q\n"):
                    break
                await asyncio.sleep(0.01)
            assert bytes(r.face.raw[0]) == (
                b"CONNECT /robot_runtime/icub/face:o\n"
                b"d\nset mou hap\nd\nset leb sur\nd\nset reb neu\nd\nset col red\n"
                b"d\nset mou neu\nd\nset leb neu\nd\nset reb sur\nd\nset col green\n"
                b"d\nset mou sad\nd\nset leb sur\nd\nset col white\n"
                b"d\nset mou sur\nd\nset leb neu\nd\nset reb neu\n"
                b"q\n")
            devices.face = None
        finally:
            await close_all(devices)


async def test_gaze_commands_flip_azimuth_to_ikingazectrl_convention() -> None:
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        try:
            head = devices.head
            assert isinstance(head, ICubHead)
            assert head.orientation() == (0.0, 0.0)  # nothing from angles:o yet
            await head.look(20.0, -5.0)  # 20 degrees to the robot's LEFT
            await head.look_at_pixel(320, 240.5)
            await r.gaze.wait_lines(2)
            assert r.gaze.lines == ["look ang (abs -20.0 -5.0 5.0)", "look mono (left 320.0 240.5 ver 5.0)"]
            assert bytes(r.gaze.raw[0]).startswith(b"CONNECT /robot_runtime/icub/gaze:rpc\nd\nlook ang (abs -20.0 ")
            await r.angles.write(vector_blocks([-15.0, 3.0, 5.0]))  # iKinGazeCtrl: 15 degrees to the robot's left
            for _ in range(100):
                if head.orientation() != (20.0, -5.0):
                    break
                await asyncio.sleep(0.01)
            assert head.orientation() == (15.0, 3.0)
            assert head.field_of_view() == (72.0, 57.0)
        finally:
            await close_all(devices)


async def test_speech_is_a_string_bottle_and_say_waits_for_quiet() -> None:
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        try:
            voice = devices.voice
            task = asyncio.ensure_future(voice.say('Hello, I am "iCub".'))
            await asyncio.sleep(0.05)
            assert voice.speaking and not task.done()
            await asyncio.wait_for(task, 3.0)
            assert not voice.speaking
            assert bytes(r.speech.raw[0]) == b'CONNECT /robot_runtime/icub/speech:o\ndo\n"Hello, I am \\"iCub\\"."\n'
            assert r.speech_rpc.lines == ["stat"] * 4  # speaking x3, then quiet
        finally:
            await close_all(devices)


async def test_audio_is_resampled_and_cut_into_20_ms_blocks() -> None:
    async with robot() as (r, cfg):
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        try:
            t = np.arange(4800) / 48000.0  # 100 ms of 440 Hz at 48 kHz, left loud, right quiet
            stereo = np.stack([10000 * np.sin(2 * np.pi * 440 * t), 1000 * np.sin(2 * np.pi * 440 * t)], 1)
            await r.audio.write(sound_blocks(stereo.astype(np.int16), 48000))
            await r.audio.write(sound_blocks(stereo.astype(np.int16), 48000))
            blocks = aiter(devices.microphone.blocks())
            got = [await asyncio.wait_for(anext(blocks), 2.0) for _ in range(10)]  # 200 ms at 16 kHz
            assert all(b.samples.shape == (320, 2) and b.samples.dtype == np.int16 for b in got)
            assert [round(b.time - got[0].time, 3) for b in got] == [round(0.02 * i, 3) for i in range(10)]
            whole = np.concatenate([b.samples for b in got[1:4]])
            peak_l, peak_r = np.abs(whole).max(axis=0)
            assert 9000 < peak_l < 10500 and 800 < peak_r < 1100
        finally:
            await close_all(devices)


async def test_missing_name_server_is_one_clear_error() -> None:
    net = await FakeYarp().start()
    port = net.port
    await net.stop()
    with pytest.raises(ModuleError, match=rf"YARP name server not reachable at 127\.0\.0\.1:{port}"):
        await ICubBackend().open(ICubConfig(nameserver_port=port, timeout_s=0.5), RealClock(), Log())


async def test_missing_port_is_one_clear_error_naming_it() -> None:
    async with robot() as (r, cfg):
        await r.face.stop()
        with pytest.raises(ModuleError, match="YARP port /icub/face/emotions/in is not registered") as e:
            await ICubBackend().open(cfg, RealClock(), Log())
        assert "\n" not in str(e.value)
        # what was opened before the failure was closed again: our ports left the name server
        assert not [n for n in r.net.registry if n.startswith("/robot_runtime")]


async def test_simulator_port_names_are_config() -> None:
    net = await FakeYarp().start()
    try:
        sim = await net.add_output("/icubSim/cam/left")
        cfg = ICubConfig(nameserver_port=net.port, camera_port="/icubSim/cam/left", audio_port="", gaze_rpc="",
                         face_port="", speech_port="")
        devices = await ICubBackend().open(cfg, RealClock(), Log())
        assert devices.microphone is None and devices.head is None and devices.face is None
        await sim.write(image_blocks(np.full((240, 320, 3), 7, np.uint8)))
        got = await asyncio.wait_for(anext(aiter(devices.camera.images())), 2.0)
        assert got.image.shape == (240, 320, 3) and int(got.image[0, 0, 0]) == 7
        await close_all(devices)
    finally:
        await net.stop()


async def test_camera_stream_recovers_while_commands_keep_flowing() -> None:
    async with robot() as (r, cfg):
        log = Log()
        devices = await ICubBackend().open(cfg, RealClock(), log)
        try:
            images = aiter(devices.camera.images())
            r.cam.drop_readers()  # the network drops the stream
            await devices.face.express("happy", "neutral", "white")  # the rest keeps running meanwhile
            await r.face.wait_lines(1)
            for _ in range(200):
                if r.cam.readers:
                    break
                await asyncio.sleep(0.01)
            assert r.cam.readers and "yarp_connection_lost" in log.names()
            await r.cam.write(image_blocks(np.zeros((4, 4, 3), np.uint8)))
            got = await asyncio.wait_for(anext(images), 2.0)
            assert got.image.shape == (4, 4, 3)
        finally:
            await close_all(devices)


async def test_official_bindings_transport_says_what_is_missing() -> None:
    try:
        import yarp  # type: ignore[import-not-found]  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("the official YARP bindings are installed here; this checks the message when they are not")
    with pytest.raises(ModuleError, match="transport = 'yarp' needs the official YARP Python bindings"):
        await ICubBackend().open(ICubConfig(transport="yarp"), RealClock(), Log())


def test_yarp_ports_command_lists_found_and_missing_ports(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    import argparse
    import threading
    from functools import partial

    from robot_runtime.errors import UserError
    from robot_runtime_plugins.icub import cli

    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        net = asyncio.run_coroutine_threadsafe(FakeYarp().start(), loop).result(5)
        asyncio.run_coroutine_threadsafe(net.add_output("/icubSim/cam/left"), loop).result(5)
        asyncio.run_coroutine_threadsafe(net.add_input("/iSpeak"), loop).result(5)
        args = partial(argparse.Namespace, config=None, nameserver=f"127.0.0.1:{net.port}", sim=False, ports=[])
        ns = args(sim=True)
        assert cli.run(ns) == 1
        out = capsys.readouterr().out.splitlines()
        assert out[0].startswith("ok      /icubSim/cam/left  at 127.0.0.1:")
        assert "MISSING /iKinGazeCtrl/rpc" in out and out[-1].startswith("5 of 7 ports missing")
        assert cli.run(args(ports=["/iSpeak"])) == 0
        # Without ports or --nameserver: the ports and the name server of the config's [source.icub], as a run has them
        mine = tmp_path / "robot.toml"
        mine.write_text(f'[source.icub]\nnameserver_port = {net.port}\ncamera_port = "/icubSim/cam/left"\n'
                        'audio_port = ""\ngaze_rpc = ""\nhead_state_port = ""\nface_port = ""\nspeech_rpc = ""\n')
        capsys.readouterr()
        assert cli.run(args(config=str(mine), nameserver=None)) == 0
        assert [line.split()[1] for line in capsys.readouterr().out.splitlines()] == ["/icubSim/cam/left", "/iSpeak"]
        mine.write_text('[source.icub]\ncamera_prot = "/x"\n')
        with pytest.raises(UserError, match=r"robot.toml: \[source.icub\] unknown key 'camera_prot'"):
            cli.run(args(config=str(mine)))
        asyncio.run_coroutine_threadsafe(net.stop(), loop).result(5)
        with pytest.raises(UserError, match="name server not reachable"):
            cli.run(ns)
        with pytest.raises(UserError, match="expected HOST:PORT"):
            cli.run(args(nameserver="localhost"))
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5)


async def test_a_bad_payload_is_skipped_counted_and_logged_once(logs) -> None:
    from types import SimpleNamespace

    import structlog

    from robot_runtime_plugins.icub.devices import decoded

    class Port:
        source, log = "/icub/cam/left", structlog.get_logger("icub")

        def __init__(self) -> None:
            self.items = [SimpleNamespace(time=1.0, payload=b"bad"), SimpleNamespace(time=2.0, payload=b"bad"),
                          SimpleNamespace(time=3.0, payload=b"ok")]

        async def next(self):  # noqa: ANN201
            if not self.items:
                raise EOFError
            return self.items.pop(0)

    def decode(payload: bytes) -> str:
        if payload == b"bad":
            raise ValueError("not an image")
        return payload.decode()

    owner = SimpleNamespace(decode_errors=0)
    got = [x async for x in decoded(Port(), decode, "yarp_bad_image", owner)]
    assert got == [(3.0, "ok")]
    assert owner.decode_errors == 2
    assert [r["event"] for r in logs].count("yarp_bad_image") == 1
