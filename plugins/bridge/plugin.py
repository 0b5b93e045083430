"""Plugin entry point: the ``bridge`` module, its ``bridge.peer`` topic and the ``remote`` source."""

from __future__ import annotations

from robot_runtime import hookimpl


@hookimpl
def robot_runtime_modules() -> list[type]:
    from .module import Bridge

    return [Bridge]


@hookimpl
def robot_runtime_topics() -> list[object]:
    from .topics import PEER

    return [PEER]


@hookimpl
def robot_runtime_backends() -> list[type]:
    from .remote import RemoteBackend

    return [RemoteBackend]
