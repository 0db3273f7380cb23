"""The package's layering (README "Layout") holds: every import, lazy ones inside functions
included, goes from a layer to one below it, and no modules import each other in a circle.

    options, body < motion, imu, model, sensors, outputs, viewer < train, server < commands < cli

``train`` and ``server`` are side by side and never import each other; neither do the
layers of one rank. Within a layer, modules may import each other but never in a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import fip_bridge

ROOT = Path(fip_bridge.__file__).parent
RANK = {"options": 0, "body": 0, "motion": 1, "imu": 1, "model": 1, "sensors": 1, "outputs": 1, "viewer": 1,
        "train": 2, "server": 2, "commands": 3, "cli": 4}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _exists(mod: str) -> bool:
    p = ROOT.parent.joinpath(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def import_graph() -> dict[str, set[str]]:
    """module -> the package's modules it imports (``from pkg import sub`` names ``pkg.sub``)."""
    graph: dict[str, set[str]] = {}
    for f in sorted(ROOT.rglob("*.py")):
        mod = _module(f)
        pkg = mod if f.name == "__init__.py" else mod.rpartition(".")[0]
        out = graph.setdefault(mod, set())
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names if a.name.split(".")[0] == "fip_bridge")
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] != "fip_bridge":
                    continue
                subs = [f"{target}.{a.name}" for a in node.names if _exists(f"{target}.{a.name}")]
                out.update(subs if subs else [target])
        out.discard(mod)
    return graph


def _layer(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else None   # None: the package root (__version__)


def test_no_import_reaches_up_or_across():
    bad = []
    for mod, targets in import_graph().items():
        a = _layer(mod)
        for t in targets:
            b = _layer(t)
            if a is None or b is None or a == b:
                continue
            if not RANK[b] < RANK[a]:
                bad.append(f"{mod} -> {t} ({a} may not import {b})")
    assert not bad, "layer violations:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = import_graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_walker_sees_lazy_and_relative_imports():
    g = import_graph()
    assert "fip_bridge.model.onnx_export" in g["fip_bridge.model"]          # from . import x
    assert "fip_bridge.model.fast" in g["fip_bridge.model.onnx_export"]     # from .fast import
    assert "fip_bridge.motion.translation" in g["fip_bridge.server.engine"]
    assert any(t.startswith("fip_bridge.train") for t in g["fip_bridge.commands.evaluate"])
