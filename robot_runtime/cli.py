"""The ``robot-runtime`` command line.

``run``, ``plugins`` and ``config check`` are the core's; plugins add the rest (``vad``, ``perceive``, ``models``,
``train`` ...) through the ``robot_runtime_commands`` hook. User errors print one line to stderr and exit 2.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import config as cfg
from . import log as logsetup
from .errors import UserError
from .plugins import PluginError


@dataclass(frozen=True)
class Command:
    """A sub-command contributed by a plugin."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class UsageError(UserError):
    """Bad command-line input."""


def find_config(path: str | None) -> Path:
    """``--config`` if given, else ``./config.toml`` if present, else the packaged default."""
    if path:
        return Path(path)
    local = Path("config.toml")
    return local if local.exists() else cfg.DEFAULT_CONFIG


# -- run -------------------------------------------------------------------------------------------------------------
def _add_run(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config file (default: ./config.toml, else the packaged default)")
    p.add_argument("--source", help="hardware backend: demo (default), file, webcam, replay, icub")
    p.add_argument("--video", help="video file, for --source file")
    p.add_argument("--audio", help="audio file (WAV/FLAC/...), for --source file")
    p.add_argument("--camera", type=int, help="camera index, for --source webcam")
    p.add_argument("dir", nargs="?", help="recording folder, for --source replay")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a config value")
    p.add_argument("--events", metavar="PATH", help="write every bus message as a JSON line")
    p.add_argument("--record", metavar="DIR", help="record video, audio and all messages to DIR")
    p.add_argument("--fast", action="store_true", help="run on a fake clock, as fast as the computation allows")
    p.add_argument("--duration", type=positive_seconds, help="stop after this many seconds of clock time")
    p.add_argument("--dashboard", action=argparse.BooleanOptionalAction, default=None,
                   help="serve the web dashboard (default: on for webcam and demo)")
    p.add_argument("--quiet", action="store_true", help="do not print utterances and estimates")


# -- option values, for every command (plugins' commands too) ---------------------------------------------------------
def positive_seconds(text: str) -> float:
    """An argparse ``type=``: a finite number of seconds above 0 (nan, inf, 0 and negatives are usage errors)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number of seconds > 0, got {text!r}")
    return value


def in_range(settings: type, name: str, cast: Callable[[str], float] = float) -> Callable[[str], float]:
    """An argparse ``type=`` taking a finite number within the ``min``/``max`` of the config field ``settings.name``,
    so an option and the setting it stands for accept the same values."""
    meta = next(f.metadata for f in dataclasses.fields(settings) if f.name == name)
    low, high = meta["min"], meta["max"]

    def parse(text: str) -> float:
        try:
            value = cast(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and low <= value <= high):
            kind = "an integer" if cast is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind} from {low:g} to {high:g}, got {text!r}")
        return value

    return parse


def _run_overrides(a: argparse.Namespace) -> list[str]:
    sets = list(a.set)

    def q(v: str) -> str:
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'

    if a.source is not None:  # an empty value too (`--source ""`): the config check names it
        sets.append(f"runtime.source={q(a.source)}")
    if a.video is not None:
        sets.append(f"source.file.video={q(a.video)}")
    if a.audio is not None:
        sets.append(f"source.file.audio={q(a.audio)}")
    if a.camera is not None:
        sets.append(f"source.webcam.camera={a.camera}")
    if a.dir is not None:
        sets.append(f"source.replay.dir={q(a.dir)}")
    if a.fast:
        sets.append('runtime.clock="fake"')
    if a.dashboard is not None:
        sets.append(f'runtime.dashboard="{"on" if a.dashboard else "off"}"')
    return sets


def cmd_run(a: argparse.Namespace) -> int:
    from .app import build_runtime, run_app

    config = cfg.load(find_config(a.config), _run_overrides(a))
    logsetup.configure(a.log_level or config.runtime.log_level, json=a.log_json, debug=a.debug)
    rt = build_runtime(config)
    code = asyncio.run(run_app(rt, events=a.events, record=a.record, duration=a.duration, echo=not a.quiet))
    if rt.fatal_error:
        print(f"robot-runtime: error: {rt.fatal_error}", file=sys.stderr)
    return code


# -- plugins ---------------------------------------------------------------------------------------------------------
def cmd_plugins(a: argparse.Namespace) -> int:
    from . import plugins as pl

    config = cfg.load(find_config(a.config))
    enabled = set(config.runtime.plugins)
    eps = pl.discovered()
    names = sorted(set(eps) | enabled)
    for name in names:
        state = "enabled " if name in enabled else "disabled"
        try:
            ps = pl.load([name], core=False)
        except PluginError as e:
            print(f"{name:<16} {state}  BROKEN: {e}")
            continue
        hooks = sorted({impl.function.__name__ for h in ps.pm.hook.__dict__.values()
                        if hasattr(h, "get_hookimpls") for impl in h.get_hookimpls()})
        origin = eps[name].value if name in eps else name
        print(f"{name:<16} {state}  {origin}")
        print(f"    hooks: {', '.join(h.removeprefix('robot_runtime_') for h in hooks)}")
        for mname, cls in ps.modules.items():
            pubs = ", ".join(t.name for t in cls.publishes) or "-"
            subs = ", ".join(t.name for t in cls.subscribes) or "-"
            print(f"    module {mname}: publishes {pubs}; subscribes {subs}")
        for bname in ps.backends:
            print(f"    source {bname}")
    return 0


# -- config check ----------------------------------------------------------------------------------------------------
def cmd_config_check(a: argparse.Namespace) -> int:
    from . import plugins as pl

    path = find_config(a.path)
    config = cfg.load(path, a.set)
    pl.load(config.runtime.plugins).validate(config)
    print(f"{path}: ok ({len(config.runtime.plugins)} plugins, source {config.runtime.source!r})")
    return 0


def _add_config(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="config_cmd", required=True)
    c = sub.add_parser("check", help="validate a config file against the plugins it enables")
    c.add_argument("path", nargs="?", help="config file (default: ./config.toml, else the packaged default)")
    c.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    c.set_defaults(func=cmd_config_check)


def build_parser() -> argparse.ArgumentParser:
    from . import plugins as pl

    parser = argparse.ArgumentParser(prog="robot-runtime", description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--log-json", action="store_true", help="log JSON lines instead of text")
    parser.add_argument("--log-level", default=None, choices=["debug", "info", "warning", "error"])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the runtime with the configured plugins and source")
    _add_run(r)
    r.set_defaults(func=cmd_run)
    pp = sub.add_parser("plugins", help="list plugins, their hooks and topics, and whether they are enabled")
    pp.add_argument("--config")
    pp.set_defaults(func=cmd_plugins)
    _add_config(sub.add_parser("config", help="configuration tools"))
    for c in pl.commands():
        if c.name in sub.choices:
            continue
        cp = sub.add_parser(c.name, help=c.help)
        c.add_arguments(cp)
        cp.set_defaults(func=c.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    default_level = "info" if a.command == "run" else "warning"
    logsetup.configure(a.log_level or default_level, json=a.log_json, debug=a.debug)
    try:
        return int(a.func(a) or 0)
    except (UserError, OSError) as e:  # the user's to fix: a bad file, key, device
        if a.debug:
            raise
        print(f"robot-runtime: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as e:
        if a.debug:
            raise
        print(f"robot-runtime: internal error: {type(e).__name__}: {e} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
