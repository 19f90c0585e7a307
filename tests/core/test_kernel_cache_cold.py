"""``backend.kernels.cache_cold``: whether the RT process's start will compile the kernels (a fresh
clone) rather than load them, so that ``RtClient.start`` waits long enough for it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from backend import kernels
from core import jit


def test_an_empty_cache_directory_is_cold_and_a_complete_one_warm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit, "ENABLED", True)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernels.cache_cold()
    # numba's index file of every kernel module but one: still cold
    stems = [m.rsplit(".", 1)[1] for m in kernels._MODULES]
    for stem in stems[:-1]:
        (tmp_path / "some" / "dir").mkdir(parents=True, exist_ok=True)
        (tmp_path / "some" / "dir" / f"{stem}.f-10.py311.nbi").write_bytes(b"")
    assert kernels.cache_cold()
    (tmp_path / f"{stems[-1]}.g-3.py311.nbi").write_bytes(b"")
    assert not kernels.cache_cold()


def test_every_listed_module_exists_and_warm_up_fills_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = Path(kernels.__file__).resolve().parents[1]
    for name in kernels._MODULES:
        assert (root / (name.replace(".", "/") + ".py")).is_file(), name
    monkeypatch.setattr(jit, "ENABLED", False)
    assert not kernels.cache_cold()  # the kernels off: nothing to compile
    if importlib.util.find_spec("numba") is None:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(jit, "ENABLED", True)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    kernels.warm_up()  # loads (or compiles into) the cache beside the modules
    assert not kernels.cache_cold()
