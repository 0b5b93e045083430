"""Entry point of the spatial memory plugin."""

from __future__ import annotations

from robot_runtime.hookspec import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .module import MemoryModule

    return [MemoryModule]
