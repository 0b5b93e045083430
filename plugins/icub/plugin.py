"""Registers the ``icub`` hardware backend and the ``yarp-ports`` command."""

from __future__ import annotations

from robot_runtime import hookimpl

from .backend import ICubBackend


@hookimpl
def robot_runtime_backends() -> list[type]:
    return [ICubBackend]


@hookimpl
def robot_runtime_commands() -> list[object]:
    from robot_runtime.cli import Command

    from . import cli

    return [Command("yarp-ports", "check that the iCub's YARP ports are registered with the name server",
                    cli.add_arguments, cli.run)]
