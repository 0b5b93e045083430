"""Entry point of the vision plugin: the ``perception`` and ``speaker`` modules, the ``vision.mouth`` topic and the
``perceive`` and ``track-mot`` commands. Heavy libraries load only when a module starts or a command runs."""

from __future__ import annotations

from robot_runtime.hookspec import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .perception import PerceptionModule
    from .speaker import SpeakerModule

    return [PerceptionModule, SpeakerModule]


@hookimpl
def robot_runtime_topics() -> list[object]:
    from .messages import MOUTH

    return [MOUTH]


@hookimpl
def robot_runtime_commands() -> list[object]:
    from robot_runtime.cli import Command

    from .commands import COMMANDS

    return [Command(name, help_text, add, run) for name, (help_text, add, run) in COMMANDS.items()]
