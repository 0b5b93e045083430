"""The built wheel carries every file the runtime reads at run time.

The editable install the tests run on reads files straight from the source tree, so a data file missing from the
wheel (the demo clip, the dashboard page, the shipped checkpoint) would pass every other test and break only a
user's `pip install robot-runtime`. This builds the real wheel and compares it with the tree.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Source folder -> where pyproject.toml's package-dir puts it in the wheel.
TREES = {"robot_runtime": "robot_runtime", "plugins": "robot_runtime_plugins"}


def _source_files() -> set[str]:
    files = set()
    for folder, package in TREES.items():
        for path in (ROOT / folder).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                files.add(f"{package}/{path.relative_to(ROOT / folder).as_posix()}")
    return files


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> tuple[zipfile.ZipFile, str]:
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w", str(out), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    (path,) = out.glob("robot_runtime-*.whl")
    return zipfile.ZipFile(path), build.stdout + build.stderr


def test_wheel_holds_every_source_and_data_file(wheel):
    archive, _ = wheel
    names = set(archive.namelist())
    missing = sorted(_source_files() - names)
    assert not missing, f"not in the wheel: {missing}"
    # The files the demo and the dashboard open by path, named so a regression says which.
    for name in ("robot_runtime/hardware/demo_scene/scene.mp4", "robot_runtime/default_config.toml",
                 "robot_runtime_plugins/dashboard/static/index.html",
                 "robot_runtime_plugins/addressee/default_checkpoint.pt"):
        assert name in names


def test_wheel_registers_every_builtin_plugin(wheel):
    archive, _ = wheel
    (entry_points,) = [n for n in archive.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = archive.read(entry_points).decode()
    plugins = text.split("[robot_runtime.plugins]")[1].split("[")[0]
    registered = {line.split("=")[0].strip() for line in plugins.splitlines() if "=" in line}
    # Every plugin package with a plugin.py is registered, so none ships without being discovered.
    shipped = {p.parent.name for p in (ROOT / "plugins").glob("*/plugin.py")}
    assert registered == shipped


def test_setuptools_sees_no_unlisted_package(wheel):
    _, log = wheel
    assert "Package would be ignored" not in log
