"""The HTTP error edge (backend/api/errors.py): domain errors answered by their own code or their
branch of core.errors, in the body shapes the console reads."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from backend.api.errors import install_error_handlers
from backend.api.live import ApiError, Conflict, FieldError, Forbidden, NotFound, Unavailable
from backend.api.run_manager import InvalidInput
from backend.protocols.engine import RunAbort
from backend.protocols.schema import ProtocolError
from core.errors import ConfigurationError, DeviceError, InputError, MyoSeekError


class _Bad(InputError, ValueError):
    pass


class _Broken(ConfigurationError):
    pass


class _Gone(DeviceError, RuntimeError):
    pass


CASES: list[tuple[Exception, int, Any]] = [
    (NotFound("no trial with id 7"), 404, "no trial with id 7"),
    (Forbidden("needs the admin role"), 403, "needs the admin role"),
    (Conflict("trial 3 is running; stop it first"), 409, "trial 3 is running; stop it first"),
    (Unavailable("the real-time process is not running"), 503, "the real-time process is not running"),
    (ApiError("built-in protocol 'x' is invalid"), 400, "built-in protocol 'x' is invalid"),
    (FieldError("no subject with id 9", "subject_id"), 422,
     [{"loc": ["body", "subject_id"], "msg": "no subject with id 9", "type": "value_error"}]),
    (FieldError("must be > 0", "esc.k"), 422,
     [{"loc": ["body", "esc", "k"], "msg": "must be > 0", "type": "value_error"}]),
    (FieldError("not a field"), 422, "not a field"),
    (InvalidInput("a", ("protocol_yaml", "steps[2].set.weights"), [(("protocol_yaml", "steps[0]"), "b")]), 422,
     [{"loc": ["body", "protocol_yaml", "steps[2].set.weights"], "msg": "a", "type": "value_error"},
      {"loc": ["body", "protocol_yaml", "steps[0]"], "msg": "b", "type": "value_error"}]),
    (_Bad("weights: need 4 values"), 422, "weights: need 4 values"),
    (ProtocolError("must be > 0", "steps[0].warmup.duration_s"), 422,
     "steps[0].warmup.duration_s: must be > 0"),
    (_Broken("rig file: no robot"), 500, "rig file: no robot"),
    (_Gone("amplifier stopped answering"), 503, "amplifier stopped answering"),
    (RunAbort("the loop is gone"), 503, "the loop is gone"),
    (MyoSeekError("something"), 500, "something"),
]


@pytest.fixture(scope="module")
def client() -> TestClient:
    app = FastAPI()
    install_error_handlers(app)

    @app.get("/raise/{i}")
    def _raise(i: int) -> None:
        raise CASES[i][0]

    return TestClient(app, raise_server_exceptions=False)


@pytest.mark.parametrize("i", range(len(CASES)), ids=[type(c[0]).__name__ for c in CASES])
def test_domain_errors_map_to_their_code_and_body(client: TestClient, i: int) -> None:
    _, code, detail = CASES[i]
    r = client.get(f"/raise/{i}")
    assert r.status_code == code, r.text
    assert r.json() == {"detail": detail}


def test_branches() -> None:
    """The server's own errors sit on the branches of the project's root."""
    assert issubclass(FieldError, InputError) and issubclass(NotFound, InputError)
    assert issubclass(InvalidInput, FieldError)
    assert issubclass(Unavailable, DeviceError) and issubclass(RunAbort, DeviceError)
    assert issubclass(ProtocolError, InputError) and issubclass(ProtocolError, ValueError)
    assert all(issubclass(c, MyoSeekError) for c in (ApiError, Conflict, Forbidden))
