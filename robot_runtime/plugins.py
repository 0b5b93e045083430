"""Finding and loading plugins with pluggy.

Installed plugins are *discovered* through the ``robot_runtime.plugins`` entry-point group (the built-ins register
there too); a plugin is *loaded* only when the config names it, by entry-point name or by dotted module path.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pluggy

from . import hookspec
from .bus import Topic
from .config import Config, ConfigError, build_section
from .errors import UserError
from .hardware.interfaces import Backend
from .module import Module

GROUP = "robot_runtime.plugins"


class PluginError(UserError):
    """A plugin that cannot be found, imported or used; the message names it."""


def discovered() -> dict[str, importlib.metadata.EntryPoint]:
    """Every installed plugin, by entry-point name."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=GROUP)}


def _import(name: str, eps: dict[str, importlib.metadata.EntryPoint]) -> object:
    if name in eps:
        try:
            return eps[name].load()
        except Exception as e:  # a broken plugin must name itself
            raise PluginError(f"plugin {name!r} ({eps[name].value}) failed to import: {type(e).__name__}: {e}") from e
    mod, _, attr = name.partition(":")
    try:
        obj: object = importlib.import_module(mod)  # a module path named in the config
    except ModuleNotFoundError as e:
        if e.name != mod.split(".")[0] and e.name != mod:
            raise PluginError(f"plugin {name!r}: cannot import module {mod!r}: {e}") from e
        known = ", ".join(sorted(eps)) or "none installed"
        raise PluginError(f"unknown plugin {name!r} (installed: {known}; or give a module path)") from None
    except Exception as e:
        raise PluginError(f"plugin {name!r} failed to import: {type(e).__name__}: {e}") from e
    return getattr(obj, attr) if attr else obj


@dataclass
class PluginSet:
    """The loaded plugins and what their hooks contribute."""

    pm: pluggy.PluginManager
    names: list[str]
    modules: dict[str, type[Module]] = field(default_factory=dict)
    owners: dict[str, str] = field(default_factory=dict)  # module name -> plugin name
    topics: dict[str, Topic[Any]] = field(default_factory=dict)
    backends: dict[str, type[Backend]] = field(default_factory=dict)

    @property
    def hook(self) -> Any:
        return self.pm.hook

    def validate(self, config: Config) -> Config:
        """Validate every section the loaded modules and backends own; anything unclaimed is an error."""
        claimed = {"runtime", "source"}
        for name, cls in self.modules.items():
            claimed.add(name)
            config.sections[name] = build_section(cls.Config, config.table(name), f"{config.path}: [{name}]")
        source_tables = config.raw.get("source", {})
        if not isinstance(source_tables, dict):
            raise ConfigError(f"{config.path}: [source] must be a table of [source.<backend>] tables")
        for bname, table in source_tables.items():
            if bname not in self.backends:
                raise ConfigError(
                    f"{config.path}: [source.{bname}] is not a known source (known: {', '.join(sorted(self.backends))})"
                )
            config.sections[f"source.{bname}"] = build_section(
                self.backends[bname].Config, table, f"{config.path}: [source.{bname}]"
            )
        for bname, cls in self.backends.items():
            config.sections.setdefault(f"source.{bname}", build_section(cls.Config, {}, f"[source.{bname}]"))
        if self.backends and config.runtime.source not in self.backends:
            raise ConfigError(
                f"{config.path}: [runtime] source {config.runtime.source!r} is not a known source "
                f"(known: {', '.join(sorted(self.backends))})"
            )
        for key in config.raw:
            if key not in claimed:
                close = [n for n in self.modules if n.startswith(key[:3])]
                hint = f" (did you mean [{close[0]}]?)" if close else ""
                raise ConfigError(
                    f"{config.path}: [{key}] belongs to no loaded plugin{hint}; loaded modules: "
                    f"{', '.join(sorted(self.modules))}"
                )
        return config


def load(names: Iterable[str], extra: Iterable[object] = (), core: bool = True) -> PluginSet:
    """Load the named plugins (and ``extra`` plugin objects, for tests) and collect their contributions.

    With ``core``, the runtime's own contributions (the ``hardware`` module and the built-in backends) come first;
    they register through the same hooks as everyone else.
    """
    pm = pluggy.PluginManager(hookspec.PROJECT)
    pm.add_hookspecs(hookspec)
    if core:
        from . import core_plugin

        pm.register(core_plugin, name="core")
    eps = discovered()
    loaded: list[str] = []
    def add(obj: object, name: str) -> None:
        if name in loaded or pm.is_registered(obj):  # named twice, or by name and as an object
            return
        pm.register(obj, name=name)
        loaded.append(name)

    for name in names:
        add(_import(name, eps), name)
    for i, obj in enumerate(extra):
        add(obj, str(getattr(obj, "name", None) or getattr(obj, "__name__", None) or f"extra{i}"))
    ps = PluginSet(pm=pm, names=loaded)
    for pname, cls in _each(pm, "robot_runtime_modules"):
        if not (isinstance(cls, type) and issubclass(cls, Module)) or not cls.name:
            raise PluginError(f"plugin {pname!r} returned {cls!r}: expected a Module subclass with a name")
        if cls.name in ps.modules and ps.modules[cls.name] is not cls:
            raise PluginError(f"module name {cls.name!r} is provided by both {ps.owners[cls.name]!r} and {pname!r}")
        ps.modules[cls.name] = cls
        ps.owners[cls.name] = pname
    for _, t in _each(pm, "robot_runtime_topics"):
        ps.topics[t.name] = t
    for cls in ps.modules.values():
        for t in (*cls.publishes, *cls.subscribes):
            ps.topics.setdefault(t.name, t)
    backend_owners: dict[str, str] = {}
    for pname, b in _each(pm, "robot_runtime_backends"):
        if b.name in ps.backends and ps.backends[b.name] is not b:
            raise PluginError(f"source {b.name!r} is provided by both {backend_owners[b.name]!r} and {pname!r}")
        ps.backends[b.name] = b
        backend_owners[b.name] = pname
    return ps


def _each(pm: pluggy.PluginManager, hook: str) -> Iterator[tuple[str, Any]]:
    """Every item each plugin's ``hook`` returns, with the plugin's name, in registration order (the config's)."""
    for pname, plugin in pm.list_name_plugin():
        for item in _contribution(pm, hook, pname, plugin):
            yield pname, item


def _contribution(pm: pluggy.PluginManager, hook: str, pname: str, plugin: object) -> list[Any]:
    """What one plugin's ``hook`` returns.

    The built-in plugins import their libraries inside these hooks, so this is where a missing dependency shows:
    the error names the plugin and the package instead of ending in a traceback.
    """
    items: list[Any] = []
    for impl in getattr(pm.hook, hook).get_hookimpls():
        if impl.plugin is not plugin:
            continue
        try:
            items.extend(impl.function() or [])
        except ModuleNotFoundError as e:
            raise PluginError(
                f"plugin {pname!r} needs the package {e.name!r}, which is not installed "
                f"(the built-in plugins' packages: pip install 'robot-runtime[all]')"
            ) from e
        except Exception as e:  # a broken plugin must name itself
            raise PluginError(f"plugin {pname!r} failed in {hook}: {type(e).__name__}: {e}") from e
    return items


def commands() -> list[Any]:
    """CLI commands from every installed plugin (enabled or not): tools should work without editing the config."""
    pm = pluggy.PluginManager(hookspec.PROJECT)
    pm.add_hookspecs(hookspec)
    out: list[Any] = []
    for name, ep in sorted(discovered().items()):
        try:
            plugin = ep.load()
            pm.register(plugin, name=name)
            out.extend(_contribution(pm, "robot_runtime_commands", name, plugin))
        except Exception:  # a broken plugin must not take the whole CLI down; `plugins` reports it
            continue
    return out
