"""Every hook a plugin can implement. This file is the plugin author's reference.

A plugin is any Python object (usually a module) with functions marked ``@robot_runtime.hookimpl``, registered in
the ``robot_runtime.plugins`` entry-point group of its package::

    [project.entry-points."robot_runtime.plugins"]
    greeter = "my_package.greeter"

Installed plugins are *discovered*, but only those named in ``[runtime] plugins`` of the config are *loaded*
(a dotted module path there works too, for plugins that are not packaged). All hooks are optional and are called
once, at load time; they describe what the plugin contributes. Running behaviour lives in :class:`Module` classes:

* the runtime builds each module with its validated config table (``[<module name>]`` in ``config.toml``), whose
  schema is the module's ``Config`` dataclass (see :func:`robot_runtime.config.setting`);
* ``await module.start()`` subscribes and starts timers through its :class:`Context`;
* a crash in any of its handlers or tasks restarts it (``stop`` then a fresh instance) with backoff; too many crashes
  in a window stop it for good, without stopping the runtime;
* ``await module.stop()`` on shutdown, after the sources have stopped and the reliable queues have drained.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from .bus import Topic
    from .cli import Command
    from .hardware.interfaces import Backend
    from .module import Module

PROJECT = "robot_runtime"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def robot_runtime_modules() -> list[type[Module]]:
    """The module classes this plugin provides.

    Each class has a unique ``name`` (its config table), a ``Config`` dataclass, and the ``publishes`` /
    ``subscribes`` topics it uses (listed by ``robot-runtime plugins`` and drawn in the dashboard's architecture view).
    """


@hookspec
def robot_runtime_topics() -> list[Topic]:
    """Topics this plugin defines beyond :mod:`robot_runtime.topics`, so the bus knows their policies up front.

    Define a topic once, at module level, as ``Topic(name, MessageClass, policy)`` and import it where used.
    Topics a module lists in ``publishes`` are registered too; this hook is for topics with no module behind them.
    """


@hookspec
def robot_runtime_backends() -> list[type[Backend]]:
    """Hardware backends (``[runtime] source = "<name>"``): classes implementing
    :class:`robot_runtime.hardware.interfaces.Backend`. Their settings live in ``[source.<name>]``."""


@hookspec
def robot_runtime_commands() -> list[Command]:
    """Sub-commands for the ``robot-runtime`` CLI (``robot-runtime vad AUDIO`` comes from the hearing plugin).

    Contributed by every *installed* plugin, enabled or not, so tools work without editing the config.
    """


@hookspec
def robot_runtime_dashboard_panels() -> list[object]:
    """Panels for the web dashboard: ``robot_runtime_plugins.dashboard.Panel`` objects (id, title, HTML, script,
    topics to forward). See the dashboard section of the README."""
