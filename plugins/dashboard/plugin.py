"""Entry point of the ``dashboard`` plugin."""

from __future__ import annotations

from robot_runtime import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .module import Dashboard

    return [Dashboard]
