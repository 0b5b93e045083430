"""The README stays true: its example plugin and test run as written, and its commands exist."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def python_block(first_line: str) -> str:
    for block in re.findall(r"```python\n(.*?)```", README, flags=re.S):
        if block.startswith(first_line):
            return block
    raise AssertionError(f"README has no python block starting with {first_line!r}")


def test_readme_plugin_example_and_its_test_pass(tmp_path: Path):
    plugin = python_block("# greeter.py")
    (tmp_path / "greeter.py").write_text(plugin)
    (tmp_path / "test_greeter.py").write_text(python_block("# test_greeter.py"))
    assert len([line for line in plugin.splitlines() if line.strip() and not line.startswith("#")]) <= 30
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed" in r.stdout


def test_readme_names_the_ci_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "README.md" in ci
    assert re.search(r"^bash tools/install.sh && .*-m pytest", README, flags=re.M)


def test_readme_architecture_diagram_is_current():
    import importlib.util

    spec = importlib.util.spec_from_file_location("diagram", ROOT / "tools" / "diagram.py")
    diagram = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(diagram)
    assert diagram.readme_block(ROOT / "config.toml") in README, "run: python tools/diagram.py --update-readme"


def test_readme_shows_the_controller_transition_table():
    from robot_runtime_plugins.controller.table import markdown

    assert markdown().strip() in README
