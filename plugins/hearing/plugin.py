"""The hearing plugin: modules ``vad``, ``sound_direction`` and ``stt``, and the ``vad`` / ``transcribe`` commands."""

from __future__ import annotations

from robot_runtime import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .direction import SoundDirectionModule
    from .stt import SttModule
    from .vad import VadModule

    return [VadModule, SoundDirectionModule, SttModule]


@hookimpl
def robot_runtime_commands() -> list[object]:
    from .cli import COMMANDS

    return list(COMMANDS)
