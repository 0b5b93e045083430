"""Extra dashboard panels contributed by plugins through the ``robot_runtime_dashboard_panels`` hook.

A plugin adds a panel by returning :class:`Panel` objects::

    from robot_runtime import hookimpl
    from robot_runtime_plugins.dashboard import Panel
    from .topics import BATTERY  # Topic("robot.battery", Battery, latest())

    @hookimpl
    def robot_runtime_dashboard_panels():
        return [Panel(
            id="battery",
            title="Battery",
            html='<div class="big" data-role="level">?</div>',
            script="panel.on('robot.battery', (msg) => { panel.q('[data-role=level]').textContent = msg.percent + ' %'; });",
            topics=(BATTERY,),  # a Topic object; names of the standard topics work too
        )]

* ``html`` is the panel body, written by the plugin author (it is code, not data: it is placed in the page as is).
* ``script`` runs once in the page as the body of ``function (panel) {...}``. ``panel.el`` is the panel's element,
  ``panel.q(selector)`` queries inside it, ``panel.on(topic, fn)`` calls ``fn(msg)`` with each forwarded message.
  Show data with ``textContent`` (never ``innerHTML``): messages carry text typed or spoken by people.
* ``topics`` are the bus topics forwarded to the page (``Topic`` objects, or names of the standard topics in
  :mod:`robot_runtime.topics`); ``panel.on`` takes the topic's name. A message reaches the page as a JSON object of its
  dataclass fields (numpy arrays of up to 256 numbers as lists, bigger ones as ``{"shape": [...]}``). Each topic
  is forwarded latest-only, at most ``max_fps`` times a second: a slow page sees the newest message, not all of them.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from robot_runtime.bus import Topic
from robot_runtime.topics import STANDARD_TOPICS

_ID = re.compile(r"^[a-z][a-z0-9_-]{0,39}$")
BUILTIN_IDS = frozenset({"camera", "attention", "memory", "architecture", "inputs", "log", "operator"})


class PanelError(ValueError):
    """A panel a plugin returned is unusable; the message names it."""


@dataclass(frozen=True)
class Panel:
    """One extra section of the dashboard page (see the module docstring for how each field is used)."""

    id: str
    title: str
    html: str = ""
    script: str = ""
    topics: tuple[Topic[Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not _ID.match(self.id):
            raise PanelError(f"dashboard panel id {self.id!r} must be lowercase letters, digits, '-' or '_' (max 40)")
        if self.id in BUILTIN_IDS:
            raise PanelError(f"dashboard panel id {self.id!r} is taken by a built-in panel")
        standard = {t.name: t for t in STANDARD_TOPICS}
        resolved = []
        for t in self.topics:
            if isinstance(t, str):
                if t not in standard:
                    raise PanelError(f"dashboard panel {self.id!r}: topic {t!r} is not a standard topic; pass its Topic")
                t = standard[t]
            if not isinstance(t, Topic):
                raise PanelError(f"dashboard panel {self.id!r}: {t!r} is not a Topic")
            resolved.append(t)
        object.__setattr__(self, "topics", tuple(resolved))


def collect_panels(hook: Any) -> list[Panel]:
    """Every panel the loaded plugins offer, in plugin order, from a pluggy hook relay (``plugin_manager.hook``).

    A hook result that is not a Panel, or a repeated id, raises :class:`PanelError` naming it.
    """
    out: list[Panel] = []
    seen: set[str] = set()
    results: Iterable[Any] = hook.robot_runtime_dashboard_panels()
    for result in results:
        for panel in result or []:
            if not isinstance(panel, Panel):
                raise PanelError(f"robot_runtime_dashboard_panels returned {panel!r}: expected a dashboard Panel")
            if panel.id in seen:
                raise PanelError(f"dashboard panel id {panel.id!r} is offered twice")
            seen.add(panel.id)
            out.append(panel)
    return out
