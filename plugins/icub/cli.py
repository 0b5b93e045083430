"""``robot-runtime yarp-ports``: which of the iCub ports the backend needs are registered, before a run."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses

from robot_runtime import config as cfg
from robot_runtime.cli import find_config
from robot_runtime.errors import UserError

from .backend import ICubConfig
from .names import NameClient, YarpError

PORT_FIELDS = ("camera_port", "audio_port", "gaze_rpc", "head_state_port", "face_port", "speech_port", "speech_rpc")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config whose [source.icub] names the ports (default: ./config.toml, else the "
                                    "packaged default)")
    p.add_argument("--nameserver", metavar="HOST:PORT", help="the YARP name server (default: the config's)")
    p.add_argument("--sim", action="store_true", help="check the simulator's camera (/icubSim/cam/left)")
    p.add_argument("ports", nargs="*", help="port names to check instead of the config's")


def _where(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--nameserver {text!r}: expected HOST:PORT, e.g. 127.0.0.1:10000")
    return host, int(port)


async def check(host: str, port: int, names: list[str]) -> list[tuple[str, str | None]]:
    client = NameClient(host, port, timeout=2.0)
    out: list[tuple[str, str | None]] = []
    for name in names:
        c = await client.query(name)
        out.append((name, None if c is None else f"{c.host}:{c.port} ({c.carrier})"))
    return out


def _icub_config(path: str | None) -> ICubConfig:
    """The ``[source.icub]`` table a ``run`` with this config would use, validated the same way."""
    config = cfg.load(find_config(path))
    table = config.raw.get("source", {}).get("icub", {})
    return cfg.build_section(ICubConfig, table, f"{config.path}: [source.icub]")


def run(a: argparse.Namespace) -> int:
    icub = _icub_config(a.config)
    host, port = _where(a.nameserver or f"{icub.nameserver_host}:{icub.nameserver_port}")
    names = list(a.ports)
    if not names:
        if a.sim:
            icub = dataclasses.replace(icub, camera_port="/icubSim/cam/left")
        names = [getattr(icub, f) for f in PORT_FIELDS if getattr(icub, f)]
    try:
        found = asyncio.run(check(host, port, names))
    except YarpError as e:
        raise UserError(str(e)) from None
    for name, where in found:
        print(f"{'ok     ' if where else 'MISSING'} {name}" + (f"  at {where}" if where else ""))
    missing = [n for n, w in found if w is None]
    if missing:
        print(f"{len(missing)} of {len(found)} ports missing: start their modules or rename them in [source.icub]")
    return 1 if missing else 0
