"""The layers hold: core <- hardware <- backend (docs/ARCHITECTURE.md, "Layers").

The import graph of the three packages is read from their source with :mod:`ast` (every
``import`` statement, including the ones inside functions and under ``TYPE_CHECKING``: a lazy
import is still a dependency). The test fails on

* an import from ``hardware`` or ``core`` into ``backend``,
* an import from ``core`` into ``hardware``,
* an import cycle between modules of ``backend`` (each cycle is named in the message),

except for the cycles listed in :data:`KNOWN_CYCLES`, each with its reason.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "hardware", "backend")
#: package -> the packages it must not import from
FORBIDDEN: dict[str, tuple[str, ...]] = {"core": ("hardware", "backend"), "hardware": ("backend",)}
#: packages whose modules must not import each other in a circle
ACYCLIC = ("backend",)

#: Cycles tolerated for now, by name: (modules, reason). Each must still exist (a stale entry
#: fails), and a cycle found must lie within one entry. Delete an entry once its cycle is gone.
KNOWN_CYCLES: dict[str, tuple[frozenset[str], str]] = {}


def module_files(root: Path, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` file of the packages under ``root``."""
    out: dict[str, Path] = {}
    for pkg in packages:
        base = root / pkg
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module ``name`` refers to (its longest dotted prefix that is a module)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> dict[str, int]:
    """Project modules ``module`` imports -> line of the first such import."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    here = module.split(".") if is_pkg else module.split(".")[:-1]
    found: dict[str, int] = {}

    def add(name: str, line: int) -> None:
        target = _resolve(name, modules)
        if target is not None and target != module:
            found.setdefault(target, line)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                # ``from pkg import sub`` imports the module pkg.sub when there is one
                full = f"{base}.{alias.name}"
                add(full if full in modules else base, node.lineno)
    return found


def import_graph(root: Path) -> dict[str, dict[str, int]]:
    modules = module_files(root)
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def layer_violations(graph: dict[str, dict[str, int]]) -> list[str]:
    out = []
    for mod, deps in sorted(graph.items()):
        banned = FORBIDDEN.get(mod.split(".")[0], ())
        for dep, line in sorted(deps.items()):
            if dep.split(".")[0] in banned:
                out.append(f"{mod} (line {line}) imports {dep}")
    return out


def cycles(graph: dict[str, dict[str, int]], packages: Iterable[str] = ACYCLIC) -> list[frozenset[str]]:
    """Strongly connected components with more than one module (Tarjan), among the modules of
    ``packages``."""
    pk = tuple(packages)
    nodes = [m for m in graph if m.split(".")[0] in pk]
    edges = {m: [d for d in graph[m] if d.split(".")[0] in pk] for m in nodes}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[frozenset[str]] = []
    counter = 0

    def visit(v: str) -> None:  # iterative Tarjan: the graph is small, but recursion depth isn't ours to spend
        nonlocal counter
        work = [(v, iter(edges[v]))]
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        while work:
            node, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(edges[w])))
                    advanced = True
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == node:
                        break
                if len(comp) > 1:
                    out.append(frozenset(comp))

    for n in sorted(nodes):
        if n not in index:
            visit(n)
    return out


def cycle_path(graph: dict[str, dict[str, int]], comp: frozenset[str]) -> list[str]:
    """One closed path through a cycle's modules, for the message (shortest from its first module)."""
    start = min(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    seen = {start}
    while frontier:
        nxt = []
        for m in frontier:
            for d in sorted(graph[m]):
                if d == start:
                    path = [m]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if d in comp and d not in seen:
                    seen.add(d)
                    prev[d] = m
                    nxt.append(d)
        frontier = nxt
    return sorted(comp)


def unexplained_cycles(graph: dict[str, dict[str, int]],
                       known: dict[str, tuple[frozenset[str], str]]) -> list[str]:
    out = []
    for comp in cycles(graph):
        if not any(comp <= mods for mods, _ in known.values()):
            out.append(" -> ".join(cycle_path(graph, comp)) + f"  (all of: {sorted(comp)})")
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, dict[str, int]]:
    return import_graph(ROOT)


def test_the_walk_sees_the_packages(graph) -> None:
    assert {"core.errors", "hardware.interfaces", "backend.rt.tick"} <= set(graph)
    # a known top-level and a known function-level (lazy) import are both seen
    assert "core.telemetry" in graph["backend.rt.tick"]
    assert "hardware.registry" in graph["backend.rt.tick"]


def test_no_import_runs_up_the_layers(graph) -> None:
    assert layer_violations(graph) == []


def test_no_import_cycles_in_backend(graph) -> None:
    assert unexplained_cycles(graph, KNOWN_CYCLES) == []


def test_known_cycles_still_exist(graph) -> None:
    found = cycles(graph)
    stale = [name for name, (mods, _) in KNOWN_CYCLES.items() if not any(c <= mods for c in found)]
    assert stale == [], f"these cycles are gone; delete their KNOWN_CYCLES entries: {stale}"


# --- the checker itself, on a synthetic tree ---------------------------------------------------
def _tree(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


CLEAN = {
    "core/__init__.py": "",
    "core/clock.py": "import math\n",
    "hardware/__init__.py": "",
    "hardware/rig.py": "from core.clock import math\nfrom core import clock\n",
    "backend/__init__.py": "",
    "backend/a.py": "from backend import b\nfrom hardware.rig import x\n",
    "backend/b.py": "from core.clock import math\n",
    "backend/sub/__init__.py": "",
    "backend/sub/c.py": "from . import d\n",
    "backend/sub/d.py": "from ..b import y\n",
}


def test_checker_passes_a_clean_tree(tmp_path) -> None:
    _tree(tmp_path, CLEAN)
    g = import_graph(tmp_path)
    assert g["backend.sub.c"] == {"backend.sub.d": 1}  # relative imports resolved
    assert g["backend.sub.d"] == {"backend.b": 1}
    assert g["hardware.rig"] == {"core.clock": 1}
    assert layer_violations(g) == [] and cycles(g) == []


@pytest.mark.parametrize(("rel", "text", "expected"), [
    ("hardware/rig.py", "def f():\n    from backend.a import z\n", "hardware.rig (line 2) imports backend.a"),
    ("core/clock.py", "if False:\n    import hardware.rig\n", "core.clock (line 2) imports hardware.rig"),
    ("core/clock.py", "from backend import b\n", "core.clock (line 1) imports backend.b"),
])
def test_checker_fails_on_a_new_upward_import(tmp_path, rel: str, text: str, expected: str) -> None:
    _tree(tmp_path, {**CLEAN, rel: text})
    assert layer_violations(import_graph(tmp_path)) == [expected]


def test_checker_fails_on_a_new_cycle_and_names_it(tmp_path) -> None:
    # b -> sub.c (lazy, inside a function) -> sub.d -> b: a cycle of three
    _tree(tmp_path, {**CLEAN, "backend/b.py": "def f():\n    import backend.sub.c\n"})
    g = import_graph(tmp_path)
    assert cycles(g) == [frozenset({"backend.b", "backend.sub.c", "backend.sub.d"})]
    msg = unexplained_cycles(g, {})
    assert len(msg) == 1 and msg[0].startswith("backend.b -> backend.sub.c -> backend.sub.d -> backend.b")
    # an allow-list entry covering it silences it; one for other modules does not
    assert unexplained_cycles(g, {"x": (frozenset({"backend.b", "backend.sub.c", "backend.sub.d"}), "")}) == []
    assert len(unexplained_cycles(g, {"x": (frozenset({"backend.a", "backend.b"}), "")})) == 1
