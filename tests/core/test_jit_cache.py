"""core.jit.guard_cache: a kernel module's numba cache goes when a module it compiles in changes."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from core.jit import guard_cache

pytest.importorskip("numba")


def test_the_cache_is_dropped_only_when_a_dependency_changes(tmp_path: Path) -> None:
    mod = tmp_path / "kern.py"
    dep = tmp_path / "dep.py"
    mod.write_text("x = 1\n")
    dep.write_text("A = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    stale = [cache / "kern.f-3.py311.nbi", cache / "kern.f-3.py311.nbc"]
    other = cache / "other.f-3.py311.nbi"
    for f in (*stale, other):
        f.write_bytes(b"x")
    assert guard_cache(str(mod), "dep.py") is True  # no stamp yet: unknown, dropped
    assert not any(f.exists() for f in stale) and other.exists()
    for f in stale:
        f.write_bytes(b"x")
    assert guard_cache(str(mod), "dep.py") is False  # unchanged: kept
    assert all(f.exists() for f in stale)
    dep.write_text("A = 2\n")
    assert guard_cache(str(mod), "dep.py") is True
    assert not any(f.exists() for f in stale)


def test_an_edited_dependency_is_recompiled_into_the_caller(tmp_path: Path) -> None:
    """The failure it prevents, end to end: numba alone would keep returning the old constant."""
    pkg = tmp_path / "pkgk"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "leaf.py").write_text("from numba import njit\n\n@njit(cache=True)\ndef f():\n    return 1.0\n")
    (pkg / "top.py").write_text(textwrap.dedent("""
        from core.jit import guard_cache
        guard_cache(__file__, "leaf.py")
        from numba import njit
        from pkgk.leaf import f

        @njit(cache=True)
        def g():
            return f() + 10.0
        """))
    root = Path(__file__).resolve().parents[2]
    env_path = f"{tmp_path}:{root}"

    def run() -> str:
        out = subprocess.run([sys.executable, "-c", "from pkgk.top import g; print(g())"],
                             cwd=tmp_path, env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"},
                             capture_output=True, text=True, timeout=120, check=True)
        return out.stdout.strip()

    assert run() == "11.0"
    leaf = pkg / "leaf.py"
    before = leaf.stat().st_mtime
    leaf.write_text("from numba import njit\n\n@njit(cache=True)\ndef f():\n    return 2.0\n")
    # numba's own check of leaf.py is its mtime and size: the same size within the same second
    # would look unchanged to it (not what this test is about), so the edit is dated later
    os.utime(leaf, (before + 10.0, before + 10.0))
    assert run() == "12.0"
