"""The runtime's own contributions, registered through the same hooks as any plugin: the ``hardware`` module and
the built-in hardware backends (demo, file, webcam, replay)."""

from __future__ import annotations

from .hookspec import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .hardware.module import HardwareModule

    return [HardwareModule]


@hookimpl
def robot_runtime_backends() -> list[type]:
    from .hardware.backends import BUILTIN

    return list(BUILTIN.values())
