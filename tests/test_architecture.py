"""Layering and import graph: firmware_py imports nothing from drivers/, tools/ or bench/, drivers/
nothing from tools/ or bench/, bench/ nothing from tests/, and there are no import cycles among
the four packages (every import counts, also the ones inside functions)."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("firmware_py", "drivers", "tools", "bench")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported_names(mod: str, path: Path) -> list[str]:
    """Every module name ``path`` imports (absolute; ``from a import b`` gives ``a`` and ``a.b``)."""
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out += [base] + [f"{base}.{a.name}" for a in node.names]
    return out


def _files(packages=PACKAGES) -> dict[str, Path]:
    return {(_module_name(p)): p for pkg in packages for p in (ROOT / pkg).rglob("*.py")}


def _graph() -> dict[str, set[str]]:
    files = _files()
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        for n in _imported_names(mod, path):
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
                assert dtop in ("firmware_py", "drivers"), f"{mod} imports {d}: drivers/ must not depend on {dtop}/"
            if top == "tools":
                assert dtop != "bench" or mod == "tools.bench", f"{mod} imports {d}: only the bench command loads bench/"


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {sorted(map(sorted, cycles))}"


def test_bench_imports_nothing_from_tests():
    # tests/ is not a package: its modules are imported by their bare names once it is on sys.path
    test_modules = {p.stem for p in (ROOT / "tests").glob("*.py")} | {"tests"}
    for mod, path in _files(("bench",)).items():
        for n in _imported_names(mod, path):
            assert n.split(".")[0] not in test_modules, f"{mod} imports {n} from tests/"
        assert "tests" not in {c.value for c in ast.walk(ast.parse(path.read_text()))
                               if isinstance(c, ast.Constant) and isinstance(c.value, str)}, \
            f"{mod} names the tests/ directory (a sys.path entry?): move what it needs out of tests/"


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]
