"""The protocol engine stands below the web: nothing in backend.protocols imports backend.api or
FastAPI (the import walk of tests/test_architecture.py, which also proves there is no import
circle in backend at all, deferred imports included)."""

from __future__ import annotations

import ast

from tests.test_architecture import ROOT, import_graph


def test_the_walk_sees_the_engine_from_the_web() -> None:
    g = import_graph(ROOT)
    assert "backend.protocols.engine" in g["backend.api.run_manager"]
    assert "backend.protocols.engine" in g["backend.api.live"]  # a deferred import, in a function


def test_protocols_do_not_import_the_web() -> None:
    g = import_graph(ROOT)
    offenders = {m: sorted(d for d in deps if d.startswith("backend.api"))
                 for m, deps in g.items() if m.startswith("backend.protocols")}
    assert {m: d for m, d in offenders.items() if d} == {}
    for path in (ROOT / "backend" / "protocols").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                assert not any(m.split(".")[0] in ("fastapi", "starlette") for m in mods), (path, mods)
