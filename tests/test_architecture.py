"""Layering and import graph: firmware_py imports nothing from drivers/ or tools/, drivers/
nothing from tools/, and there are no import cycles among the three packages (every import
counts, also the ones inside functions)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("firmware_py", "drivers", "tools")
# cycles in tools/ that issue 12's tools part removes (report/plots data model, simulator split);
# listed so that a new cycle anywhere fails, and a removed one must be taken off this list
KNOWN_TOOLS_CYCLES = {frozenset({"tools.plots", "tools.report"}),
                      frozenset({"tools.sim.importer", "tools.sim.run"})}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _graph() -> dict[str, set[str]]:
    files = {(_module_name(p)): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                while n and n not in files:
                    n = n.rpartition(".")[0]
                if n and n != mod:
                    graph[mod].add(n)
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_layers_only_import_downwards():
    g = _graph()
    assert len(g) > 40
    for mod, deps in g.items():
        top = mod.split(".")[0]
        for d in deps:
            dtop = d.split(".")[0]
            if top == "firmware_py":
                assert dtop == "firmware_py", f"{mod} imports {d}: firmware_py/ must stay pure"
            if top == "drivers":
                assert dtop != "tools", f"{mod} imports {d}: drivers/ must not depend on tools/"


def test_no_import_cycles():
    cycles = set(_cycles(_graph()))
    assert cycles <= KNOWN_TOOLS_CYCLES, f"import cycles: {sorted(map(sorted, cycles - KNOWN_TOOLS_CYCLES))}"
    assert not any(m.startswith(("firmware_py", "drivers")) for c in cycles for m in c)


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]
