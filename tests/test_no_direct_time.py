"""No module reads the time or sleeps on its own: everything goes through the injected clock.

A line that must measure the machine itself (a wall-clock timeout on a network call, a profiling figure) says so
with a ``# wall-clock:`` comment giving the reason.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = re.compile(
    r"\btime\.(time|monotonic|perf_counter|sleep)(_ns)?\(|\basyncio\.sleep\(|\bdatetime\.now\(|\bloop\.time\("
)
ALLOWED_FILES = {
    "robot_runtime/clock.py",  # the clocks themselves
}


def sources() -> list[Path]:
    return sorted(p for d in ("robot_runtime", "plugins") for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_uses_the_clock(path: Path):
    rel = str(path.relative_to(ROOT))
    if rel in ALLOWED_FILES:
        return
    bad = [
        f"{rel}:{i}: {line.strip()}"
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if FORBIDDEN.search(line) and "# wall-clock:" not in line and not line.lstrip().startswith("#")
    ]
    assert not bad, "read the time through the clock (or mark why not with '# wall-clock:'):\n" + "\n".join(bad)
