"""Entry point of the speech-generation plugin."""

from __future__ import annotations

from robot_runtime.hookspec import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .module import SpeechModule

    return [SpeechModule]


@hookimpl
def robot_runtime_commands() -> list[object]:
    from robot_runtime.cli import Command

    from . import cli

    return [Command("llm-addressee", "the paper's LLM-only addressee baseline: ROBOT / NOT-ROBOT per sentence",
                    cli.add_arguments, cli.run)]
