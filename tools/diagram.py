"""Draw the modules and topics of a configuration as a Mermaid flowchart (GitHub renders it).

    .venv/bin/python tools/diagram.py [CONFIG]            # print the diagram
    .venv/bin/python tools/diagram.py --update-readme     # rewrite the diagram block in README.md

The diagram is computed from what the modules declare (``publishes`` / ``subscribes``), so it cannot drift from
the code; a test checks that the README's copy is current.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from robot_runtime import config as cfg
from robot_runtime import plugins as pl

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- diagram:begin -->", "<!-- diagram:end -->"


def graph(config_path: Path) -> dict[str, dict[str, list[str]]]:
    config = cfg.load(config_path)
    ps = pl.load(config.runtime.plugins)
    return {n: {"publishes": [t.name for t in c.publishes], "subscribes": [t.name for t in c.subscribes]}
            for n, c in ps.modules.items()}


def mermaid(g: dict[str, dict[str, list[str]]]) -> str:
    def node(name: str) -> str:
        return re.sub(r"\W", "_", name)

    lines = ["```mermaid", "flowchart LR"]
    topics = sorted({t for m in g.values() for t in m["publishes"] + m["subscribes"]})
    for m in g:
        lines.append(f"  {node('m_' + m)}[{m}]")
    for t in topics:
        lines.append(f"  {node('t_' + t)}([{t}])")
    for m, io in g.items():
        for t in io["publishes"]:
            lines.append(f"  {node('m_' + m)} --> {node('t_' + t)}")
        for t in io["subscribes"]:
            lines.append(f"  {node('t_' + t)} --> {node('m_' + m)}")
    lines.append("```")
    return "\n".join(lines)


def readme_block(config_path: Path) -> str:
    return f"{BEGIN}\n{mermaid(graph(config_path))}\n{END}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default=str(ROOT / "config.toml"))
    p.add_argument("--update-readme", action="store_true")
    a = p.parse_args()
    block = readme_block(Path(a.config))
    if not a.update_readme:
        print(block)
        return 0
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    if BEGIN not in text:
        print("README.md has no diagram markers", file=sys.stderr)
        return 1
    text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, text, flags=re.S)
    readme.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
