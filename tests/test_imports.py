"""Imports inside ``jitgym/`` run one way: no module import cycle, and packages in layers.

Every module under ``jitgym/`` is parsed (not imported) and each ``import`` / ``from ... import``
anywhere in it, at module level or inside a function, absolute or relative, becomes an edge to
the ``jitgym`` module(s) it names: ``from a.b import c`` gives ``a.b`` and, when ``a.b.c`` is a
module, ``a.b.c``. The root package ``jitgym`` is left out of the graph as a target: it is the
parent of every module, so it is imported before any of them whether named or not (it imports
only :mod:`jitgym.envs.registration`).

Cycles: no strongly connected component of that graph may hold more than one module.

Layers, lowest first; a module may import from its own unit and from units in lower layers only
(a unit is a top-level module or a subpackage of ``jitgym``):

0. ``errors`` (the user-error exception): nothing from ``jitgym``;
1. ``outputs`` (atomic writes, the output-folder lock), on ``errors``;
2. ``types`` (shared records and box operations), ``airframe`` (the quadrotor's numbers),
   ``viz`` (drawing, videos, plots), ``scaling`` (Ray tasks and Tune sweeps: it runs the
   callers' functions, imports none of them);
3. ``control``: the PX4-style cascade and mixer, on the airframe;
4. ``sim``: dynamics, world, people, scenarios, the simulator (which drives ``control``);
5. ``sensors``: camera (with the ray-cast ground), LiDAR, odometry, reading ``sim``;
6. ``tracking``: the trackers, data sets (the synthetic one flies ``sim`` and ``sensors``);
7. ``perception``: env-side backends (the oracle, the trackers), target lock, fusion;
8. ``planning``: the local planner (LiDAR association from ``perception``);
9. ``envs``: the Gymnasium env;
10. ``policies``: the follow policies (the planner's, scripted, trained SB3 ones) and their
    loader, on ``envs`` and ``planning``;
11. ``rl``, ``bench``, ``rllib`` (the env ids in Ray's registry); 12. ``demo`` (on ``bench``);
13. ``cli``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "jitgym"
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),
    ("outputs",),
    ("types", "airframe", "viz", "scaling"),
    ("control",),
    ("sim",),
    ("sensors",),
    ("tracking",),
    ("perception",),
    ("planning",),
    ("envs",),
    ("policies",),
    ("rl", "bench", "rllib"),
    ("demo",),
    ("cli",),
)
RANK = {unit: rank for rank, units in enumerate(LAYERS) for unit in units}


def _modules() -> dict[str, Path]:
    """Dotted name → file of every module under ``jitgym/`` (packages by their ``__init__``)."""
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The ``jitgym`` modules that module ``name`` (at ``path``) imports anywhere in its body."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def add(target: str) -> None:
        # ``import a.b.c`` / ``from a.b.c import x`` of a name that is not a module: the
        # deepest enclosing module.
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target:
            found.add(target)

    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "jitgym":
                    add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "jitgym":
                continue
            add(target)
            for alias in node.names:
                if f"{target}.{alias.name}" in modules:
                    found.add(f"{target}.{alias.name}")
    found.discard(name)
    found.discard("jitgym")
    return found


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of ``graph``, iteratively (no recursion limit)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
    return components


def _cycle(component: list[str], graph: dict[str, set[str]]) -> list[str]:
    """A shortest closed path from the component's first module back to it, for the message."""
    members = set(component)
    start = component[0]
    came_from: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child in sorted(graph[node] & members):
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(came_from[path[-1]])
                    return [start, *reversed(path[:-1]), start] if node != start else [start, start]
                if child not in came_from:
                    came_from[child] = node
                    nxt.append(child)
        frontier = nxt
    return component


def test_the_scc_finder_finds_cycles() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"e"}}
    components = strongly_connected(graph)
    assert sorted(c for c in components if len(c) > 1) == [["a", "b", "c"]]
    assert _cycle(["a", "b", "c"], graph) == ["a", "b", "c", "a"]


def test_relative_and_function_level_imports_are_edges(tmp_path) -> None:
    (tmp_path / "pkg").mkdir()
    module = tmp_path / "pkg" / "mod.py"
    module.write_text(
        "from . import other\nfrom .sub import thing\n\n\ndef f():\n    import jitgym.demo\n"
    )
    modules = {
        "jitgym.pkg": tmp_path / "pkg" / "__init__.py",
        "jitgym.pkg.mod": module,
        "jitgym.pkg.other": module,
        "jitgym.pkg.sub": module,
        "jitgym.demo": module,
    }
    assert _imported("jitgym.pkg.mod", module, modules) == {
        "jitgym.pkg",
        "jitgym.pkg.other",
        "jitgym.pkg.sub",
        "jitgym.demo",
    }


def test_no_import_cycle_between_modules() -> None:
    graph = import_graph()
    assert len(graph) > 50, "the parser should see the whole package"
    cycles = [c for c in strongly_connected(graph) if len(c) > 1]
    assert not cycles, "import cycles (each component, then one cycle through it):\n" + "\n".join(
        f"{', '.join(c)}: {' -> '.join(_cycle(c, graph))}" for c in cycles
    )


def _unit(module: str) -> str:
    return module.split(".")[1]


def test_packages_import_in_layers() -> None:
    graph = import_graph()
    units = {_unit(m) for m in graph if m != "jitgym"}
    unplaced = sorted(units - set(RANK))
    assert not unplaced, f"place {unplaced} in LAYERS (tests/test_imports.py)"
    wrong = sorted(
        f"{m} -> {t}  ({_unit(m)} may not import {_unit(t)})"
        for m, targets in graph.items()
        if m != "jitgym"
        for t in targets
        if _unit(t) != _unit(m) and RANK[_unit(t)] >= RANK[_unit(m)]
    )
    assert not wrong, "imports against the layering:\n" + "\n".join(wrong)
