"""Every exception class MyoSeek defines derives from :class:`core.errors.MyoSeekError` (through one
of its branches) and keeps its historical built-in base, so ``except ValueError`` still works."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from core.errors import ConfigurationError, DeviceError, InputError, MyoSeekError

PACKAGES = ("core", "backend", "hardware")
#: Alembic's migration scripts run only inside alembic (``env.py`` reads its context on import).
SCRIPTS = ("backend.db.migrations",)

#: Exception classes allowed outside the tree, with the reason. The test fails on an entry whose
#: class has joined the tree or no longer exists.
_SIGNAL = ("a signal of the protocol engine's loop port (raised by an adapter, caught by the engine, "
           "never reaching a caller): flow control, not an error")
NOT_YET: dict[str, str] = {
    "backend.protocols.engine.StepWait": _SIGNAL,
    "backend.protocols.engine.RunPause": _SIGNAL,
}
#: Abstract bases on the root, not on a branch: each concrete subclass is on exactly one branch.
ON_THE_ROOT: dict[str, str] = {
    "backend.api.live.ApiError": "the HTTP edge's base (carries the status code); its subclasses "
                                 "choose the branch",
}


def _modules() -> list[str]:
    names: list[str] = []
    for pkg in PACKAGES:
        mod = importlib.import_module(pkg)
        names.append(pkg)
        names.extend(m.name for m in pkgutil.walk_packages(mod.__path__, prefix=f"{pkg}.")
                     if not m.name.startswith(SCRIPTS))
    return names


def exception_classes(module_names: list[str]) -> dict[str, type[BaseException]]:
    """``module.Class`` -> class for every public exception class defined (not imported) in the
    modules. Left out: warnings (not errors), and module-private classes (``_Stop``, ``_Wait``):
    control-flow signals caught inside their own module, never raised to a caller. A module that cannot be imported fails the test
    (a missing optional dependency of this build is named in the message)."""
    out: dict[str, type[BaseException]] = {}
    for name in module_names:
        mod = importlib.import_module(name)
        for obj in vars(mod).values():
            if (inspect.isclass(obj) and issubclass(obj, BaseException)
                    and not issubclass(obj, Warning) and obj.__module__ == name
                    and not obj.__name__.startswith("_")):
                out[f"{name}.{obj.__qualname__}"] = obj
    return out


@pytest.fixture(scope="module")
def classes() -> dict[str, type[BaseException]]:
    return exception_classes(_modules())


def test_every_project_exception_derives_from_the_root(classes) -> None:
    assert len(classes) >= 40  # the walk found the modules (43 classes when this was written)
    outside = sorted(n for n, c in classes.items() if not issubclass(c, MyoSeekError) and n not in NOT_YET)
    assert outside == [], f"exception classes outside core.errors.MyoSeekError: {outside}"


def test_each_class_is_on_exactly_one_branch(classes) -> None:
    branches = (InputError, ConfigurationError, DeviceError)
    wrong = {n: [b.__name__ for b in branches if issubclass(c, b)]
             for n, c in classes.items()
             if c not in (MyoSeekError, *branches) and issubclass(c, MyoSeekError)
             and n not in ON_THE_ROOT and sum(issubclass(c, b) for b in branches) != 1}
    assert wrong == {}


def test_the_allow_list_names_classes_that_exist(classes) -> None:
    # An entry for a class that was renamed or moved would silently allow nothing; an entry for a
    # class that has joined the tree is done and must go.
    stale = sorted(n for n in NOT_YET if n not in classes or issubclass(classes[n], MyoSeekError))
    assert stale == []


@pytest.mark.parametrize(("name", "builtin"), [
    ("backend.rt.trial.TrialConfigError", ValueError),
    ("backend.control.objective.WeightsError", ValueError),
    ("backend.rt.process.RtStartError", RuntimeError),
    ("hardware.sim.myoarm.MyoArmUnavailable", ImportError),
    ("hardware.wam.can_protocol.UnsupportedFirmwareError", ValueError),
    ("core.clock.ClockError", ValueError),
])
def test_historical_builtin_bases_are_kept(classes, name: str, builtin: type) -> None:
    assert issubclass(classes[name], builtin)


def test_device_protocol_errors_are_device_errors(classes) -> None:
    # A device answering wrongly (a Trigno reply, a CAN frame) is a run-time device failure.
    for name in ("hardware.trigno.protocol.TrignoProtocolError", "hardware.wam.can_protocol.CanProtocolError"):
        assert issubclass(classes[name], DeviceError), name


def test_the_walk_sees_a_class_outside_the_tree(tmp_path, monkeypatch) -> None:
    (tmp_path / "stray_pkg").mkdir()
    (tmp_path / "stray_pkg" / "__init__.py").write_text(
        "from core.errors import InputError\n"
        "class Good(InputError, ValueError): ...\n"
        "class Stray(ValueError): ...\n"
        "class Note(UserWarning): ...\n"
        "class _Signal(Exception): ...\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    found = exception_classes(["stray_pkg"])
    assert set(found) == {"stray_pkg.Good", "stray_pkg.Stray"}
    assert [n for n, c in found.items() if not issubclass(c, MyoSeekError)] == ["stray_pkg.Stray"]
