"""The module architecture as a graph: modules are nodes, a topic one publishes and another subscribes is an edge.

Laid out in columns by the longest path from the sources (modules that subscribe to nothing), feedback edges
(the controller turning the head that feeds the camera) left out of the layering, so the page draws it left to
right without a layout library.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from typing import Any


def graph_of(modules: Iterable[Any]) -> dict[str, Any]:
    """``{"nodes": [{id, col, row, publishes, subscribes}], "edges": [{source, target, topics}]}`` for module classes
    (anything with ``name``, ``publishes`` and ``subscribes`` attributes)."""
    mods: dict[str, tuple[list[str], list[str], bool]] = {}
    for m in modules:
        pubs = sorted({str(getattr(t, "name", t)) for t in getattr(m, "publishes", ())})
        subs = sorted({str(getattr(t, "name", t)) for t in getattr(m, "subscribes", ())})
        mods[str(m.name)] = (pubs, subs, bool(getattr(m, "is_source", False)))
    publishers: dict[str, list[str]] = defaultdict(list)
    for name, (pubs, _, _) in mods.items():
        for t in pubs:
            publishers[t].append(name)
    links: dict[tuple[str, str], list[str]] = defaultdict(list)
    for name, (_, subs, _) in mods.items():
        for t in subs:
            for src in publishers.get(t, ()):
                if src != name:
                    links[(src, name)].append(t)
    col = _columns(mods, links)
    rows: dict[int, int] = defaultdict(int)
    nodes = []
    for name in sorted(mods, key=lambda n: (col[n], n)):
        pubs, subs, _ = mods[name]
        nodes.append({"id": name, "col": col[name], "row": rows[col[name]], "publishes": pubs, "subscribes": subs})
        rows[col[name]] += 1
    edges = [{"source": s, "target": t, "topics": sorted(ts)} for (s, t), ts in sorted(links.items())]
    return {"nodes": nodes, "edges": edges}


def _columns(mods: dict[str, tuple[list[str], list[str], bool]], links: dict[tuple[str, str], list[str]]) -> dict[str, int]:
    succ: dict[str, list[str]] = defaultdict(list)
    has_pred: set[str] = set()
    for s, t in links:
        succ[s].append(t)
        has_pred.add(t)
    roots = [n for n, (_, _, is_source) in mods.items() if is_source or n not in has_pred] or sorted(mods)[:1]
    # depth-first from the roots: an edge back to a node still on the stack closes a cycle and is not layered
    back: set[tuple[str, str]] = set()
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    for root in sorted(mods, key=lambda n: (n not in roots, n)):
        if root in state:
            continue
        stack = [(root, iter(sorted(succ[root])))]
        state[root] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                back.add((node, nxt))
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(sorted(succ[nxt]))))
    col = {n: 0 for n in mods}
    for _ in range(len(mods)):  # longest path over the remaining acyclic edges
        changed = False
        for s, t in links:
            if (s, t) not in back and col[t] < col[s] + 1:
                col[t] = col[s] + 1
                changed = True
        if not changed:
            break
    return col
