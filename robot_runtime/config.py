"""Configuration: ``config.toml`` read with :mod:`tomllib`, validated against each module's ``Config`` dataclass.

Every section is checked before anything starts: an unknown key, a wrong type or an out-of-range value is a
:class:`ConfigError` whose one-line message names the file and the key, e.g.
``config.toml: [vad] unknown key 'silense_s' (did you mean 'silence_s'?)``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .errors import UserError

DEFAULT_CONFIG = Path(__file__).resolve().parent / "default_config.toml"


class ConfigError(UserError):
    """A config problem, worded for the user: one line naming the file and key."""


def setting(
    default: Any,
    *,
    min: float | None = None,
    max: float | None = None,
    choices: tuple[Any, ...] | None = None,
    help: str = "",
) -> Any:
    """A config field with a default, an optional range or set of choices, and a one-line help text."""
    meta = {"min": min, "max": max, "choices": choices, "help": help}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class RuntimeSettings:
    """The ``[runtime]`` table."""

    source: str = setting("demo", help="hardware backend: demo, file, webcam, replay, icub, ...")
    plugins: list[str] = setting([], help="plugins to load, by entry-point name or dotted module path")
    clock: str = setting("real", choices=("real", "fake"), help="fake: as fast as the computation allows")
    dashboard: str = setting("auto", choices=("auto", "on", "off"), help="auto: on for the webcam and demo sources")
    log_level: str = setting("info", choices=("debug", "info", "warning", "error"))
    max_restarts: int = setting(5, min=0, help="crashes within restart_window_s before a module is stopped for good")
    restart_window_s: float = setting(60.0, min=0.0)
    restart_backoff_s: float = setting(0.5, min=0.0, help="first restart delay; doubles on each crash, up to 10 s")
    shutdown_timeout_s: float = setting(1.5, min=0.1, max=10.0, help="on a signal: time to drain reliable queues")
    end_linger_s: float = setting(3.0, min=0.0, help="after a finite source ends: clock time for pending decisions")
    end_drain_s: float = setting(120.0, min=0.1, help="after a finite source ends: wall time to finish queued work")


# -- type checking of one value ----------------------------------------------------------------------------------------
def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is not None:
        return f"{origin.__name__}[{', '.join(_type_name(a) for a in typing.get_args(tp))}]"
    return "none" if tp is type(None) else getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any) -> Any:
    """Return ``value`` as ``tp`` or raise TypeError. ints are accepted for floats; nothing else is converted."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is Literal:
        if value in typing.get_args(tp):
            return value
        raise TypeError
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(value, arg)
            except TypeError:
                pass
        raise TypeError
    if tp is type(None):
        if value is None:
            return None
        raise TypeError
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise TypeError
        args = typing.get_args(tp)
        item = args[0] if args else Any
        items = [_coerce(v, item) for v in value]
        return items if origin is list else tuple(items)
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise TypeError
        return dict(value)
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise TypeError
    if tp is int or tp is str or tp is bool:
        if type(value) is tp:
            return value
        raise TypeError
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise TypeError


def build_section(schema: type, table: Mapping[str, Any], where: str) -> Any:
    """Validate ``table`` against the dataclass ``schema`` and build it. ``where`` is ``"file: [section]"``."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table")
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (known keys: {', '.join(fields) or 'none'})"
            raise ConfigError(f"{where} unknown key '{key}'{hint}")
        f = fields[key]
        try:
            v = _coerce(value, hints[key])
        except TypeError:
            raise ConfigError(f"{where} {key} must be {_type_name(hints[key])}, got {value!r}") from None
        meta = f.metadata
        if isinstance(v, float) and math.isnan(v):  # it would pass every min/max comparison below
            raise ConfigError(f"{where} {key} must be a number, got nan")
        if meta.get("choices") and v not in meta["choices"]:
            raise ConfigError(f"{where} {key} must be one of {', '.join(map(repr, meta['choices']))}, got {v!r}")
        if meta.get("min") is not None and isinstance(v, int | float) and v < meta["min"]:
            raise ConfigError(f"{where} {key} must be >= {meta['min']}, got {v!r}")
        if meta.get("max") is not None and isinstance(v, int | float) and v > meta["max"]:
            raise ConfigError(f"{where} {key} must be <= {meta['max']}, got {v!r}")
        kwargs[key] = v
    return schema(**kwargs)


# -- the whole file ---------------------------------------------------------------------------------------------------
def read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a config file") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it ({e.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def parse_override(item: str) -> tuple[list[str], Any]:
    """``vad.silence_s=0.3`` -> (["vad", "silence_s"], 0.3). The value is read as TOML, else kept as a string."""
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [p.strip() for p in key.strip().split(".")], value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    for item in overrides:
        path, value = parse_override(item)
        if len(path) < 2:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item!r}: {part} is not a table")
        node[path[-1]] = value
    return data


@dataclass
class Config:
    """A validated configuration: the ``[runtime]`` table plus one validated object per section."""

    path: str
    runtime: RuntimeSettings
    raw: dict[str, Any]
    sections: dict[str, Any] = field(default_factory=dict)

    def section(self, name: str) -> Any:
        """The validated object for ``[name]`` (dotted for nested tables, e.g. ``source.file``)."""
        return self.sections[name]

    def table(self, name: str) -> dict[str, Any]:
        node: Any = self.raw
        for part in name.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else {}
        return node if isinstance(node, dict) else {}


def load(path: str | Path | None = None, overrides: list[str] | None = None,
         data: dict[str, Any] | None = None) -> Config:
    """Read and partly validate a config: ``[runtime]`` now; module sections when the plugins are known
    (:meth:`robot_runtime.plugins.PluginSet.validate`)."""
    p = Path(path) if path is not None else DEFAULT_CONFIG
    raw = dict(data) if data is not None else read_toml(p)
    raw = apply_overrides(raw, list(overrides or []))
    where = p.name if data is None else "<config>"
    runtime = build_section(RuntimeSettings, raw.get("runtime", {}), f"{where}: [runtime]")
    return Config(path=where, runtime=runtime, raw=raw)
