"""The ``icub`` backend: ``[runtime] source = "icub"``, settings in ``[source.icub]``.

Every port name is a setting, so the simulator (``/icubSim/cam/left``) or a renamed module is a config change; an
empty name leaves that device out (the runtime then uses a virtual one). Everything named must exist at start: a
missing name server or port is a one-line :class:`ModuleError` naming it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any, ClassVar

from robot_runtime.config import setting
from robot_runtime.hardware.interfaces import Backend, Devices
from robot_runtime.module import ModuleError

from .devices import ICubCamera, ICubFace, ICubHead, ICubMicrophone, ICubVoice
from .input_port import InputPort
from .names import NameClient, YarpError
from .text_port import TextPort


@dataclass(frozen=True)
class ICubConfig:
    transport: str = setting("python", choices=("python", "yarp"),
                             help="python: the built-in YARP client; yarp: the official bindings (import yarp)")
    nameserver_host: str = setting("127.0.0.1", help="machine running `yarp server`")
    nameserver_port: int = setting(10000, min=1, max=65535)
    local_prefix: str = setting("/robot_runtime/icub", help="prefix of the ports this runtime registers")
    local_host: str = setting("", help="our address as the robot sees it; empty: the one used to reach the name server")
    camera_port: str = setting("/icub/cam/left", help="/icub/cam/right, /icubSim/cam/left ...; empty: no camera")
    camera_side: str = setting("left", choices=("left", "right"), help="which eye camera_port is (image-point gaze)")
    audio_port: str = setting("/audioRecorder_nws/audio:o", help="a yarp::sig::Sound stream; empty: no microphone")
    audio_channels: int = setting(2, min=1, max=8)
    gaze_rpc: str = setting("/iKinGazeCtrl/rpc", help="iKinGazeCtrl RPC port; empty: no head")
    head_state_port: str = setting("/iKinGazeCtrl/angles:o", help="azimuth, elevation, vergence stream")
    gaze_vergence_deg: float = setting(5.0, min=0.0, max=50.0, help="vergence sent with each gaze command")
    fov_h_deg: float = setting(72.0, min=1.0, max=180.0, help="camera field of view, for image points -> angles")
    fov_v_deg: float = setting(57.0, min=1.0, max=180.0)
    face_port: str = setting("/icub/face/emotions/in", help="emotionInterface port; empty: no face")
    led_green: str = setting("set col green", help="command for the green LED (robot speaking)")
    led_red: str = setting("set col red", help="command for the red LED (robot addressed)")
    led_white: str = setting("set col white", help="command for the white LED (otherwise)")
    led_off: str = setting("", help="command for LED off; empty: send nothing")
    speech_port: str = setting("/iSpeak", help="iSpeak text input; empty: no voice")
    speech_rpc: str = setting("/iSpeak/rpc", help="iSpeak status RPC (stat -> speaking/quiet); empty: estimate")
    timeout_s: float = setting(2.0, min=0.05, max=30.0, help="network timeout for replies and connections")
    backoff_max_s: float = setting(8.0, min=0.1, max=120.0, help="longest wait between reconnection attempts")


class ICubBackend(Backend):
    name: ClassVar[str] = "icub"
    Config: ClassVar[type] = ICubConfig

    async def open(self, config: Any, clock: Any, log: Any) -> Devices:
        if config.transport == "yarp":
            from .bindings import open_with_bindings

            return await open_with_bindings(config, clock, log)
        opened: list[Any] = []
        try:
            return await self._open(config, clock, log, opened)
        except (YarpError, OSError) as e:
            for port in reversed(opened):
                with contextlib.suppress(Exception):
                    await port.close()
            raise ModuleError(f"[source.icub] {e}") from None

    async def _open(self, c: ICubConfig, clock: Any, log: Any, opened: list[Any]) -> Devices:
        names = NameClient(c.nameserver_host, c.nameserver_port, c.timeout_s, me=c.local_prefix)
        await names.command("query /root")  # the name server itself: fails first, with its own message
        backoff = (min(0.25, c.backoff_max_s), c.backoff_max_s)
        t0 = clock.now()
        me = c.local_prefix.rstrip("/")

        async def stream(source: str, suffix: str, keep: str) -> InputPort:
            port = InputPort(names, f"{me}/{suffix}", source, clock, log, keep=keep, host=c.local_host,
                             connect_timeout=max(c.timeout_s, 0.5), backoff=backoff)
            await port.open()
            opened.append(port)
            return port

        async def commands(target: str, suffix: str, replies_optional: bool = False) -> TextPort:
            port = TextPort(names, target, f"{me}/{suffix}", clock, log, reply_timeout=c.timeout_s, backoff=backoff,
                            replies_optional=replies_optional)
            await port.open()
            opened.append(port)
            return port

        devices = Devices(finite=False, camera_on_head=True)
        if c.camera_port:
            devices.camera = ICubCamera(await stream(c.camera_port, "cam:i", "latest"), t0)
        if c.audio_port:
            devices.microphone = ICubMicrophone(await stream(c.audio_port, "audio:i", "all"), c.audio_channels, t0)
        if c.gaze_rpc:
            angles = await stream(c.head_state_port, "angles:i", "latest") if c.head_state_port else None
            devices.head = ICubHead(await commands(c.gaze_rpc, "gaze:rpc", True), angles, vergence=c.gaze_vergence_deg,
                                    camera=c.camera_side, fov=(c.fov_h_deg, c.fov_v_deg))
        if c.face_port:
            leds = {"green": c.led_green, "red": c.led_red, "white": c.led_white, "off": c.led_off}
            devices.face = ICubFace(await commands(c.face_port, "face:o", True), leds)
        if c.speech_port:
            rpc = await commands(c.speech_rpc, "speech:rpc") if c.speech_rpc else None
            devices.voice = ICubVoice(await commands(c.speech_port, "speech:o"), rpc, clock)
        devices.extra["yarp_nameserver"] = names.where
        log.info("icub_opened", nameserver=names.where,
                 devices=[k for k in ("camera", "microphone", "head", "face", "voice") if getattr(devices, k)])
        return devices
