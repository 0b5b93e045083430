"""Entry point of the state controller plugin."""

from __future__ import annotations

from robot_runtime.hookspec import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .module import ControllerModule

    return [ControllerModule]


@hookimpl
def robot_runtime_commands() -> list[object]:
    import argparse

    from robot_runtime.cli import Command

    def run(a: argparse.Namespace) -> int:
        from .table import markdown

        print(markdown())
        return 0

    return [Command("controller-table", "print the state controller's transition table (markdown)",
                    lambda p: None, run)]
