"""The one place where errors become HTTP answers.

Domain errors are mapped by the project's exception tree (:mod:`core.errors`):

* an :class:`~backend.api.live.ApiError` carries its own code (``NotFound`` 404, ``Conflict`` 409,
  ``Unavailable`` 503, ``FieldError`` 422, ``Forbidden`` 403, else 400);
* any other :class:`~core.errors.MyoSeekError` by its branch: :class:`~core.errors.InputError`
  422, :class:`~core.errors.DeviceError` 503, :class:`~core.errors.ConfigurationError` 500, the
  root itself 500.

The body is ``{"detail": "<message>"}``, or for an error naming input fields FastAPI's validation
shape ``{"detail": [{"loc": ["body", ...], "msg": ..., "type": "value_error"}, ...]}``: one entry
per problem when the error lists them (``problems``: ``(loc, message)`` pairs, e.g. every mistake
of an uploaded protocol), else one for its ``field`` (dots split into the path).

The infrastructure's failures are answered here too: request validation (422, without echoing
the input), an integer beyond the database's range (422), the password-hash cap (503 with
Retry-After), the database unreachable (503 with Retry-After).
"""

from __future__ import annotations

import logging
import re
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, DBAPIError, OperationalError

from backend.api.auth import HashBusy
from backend.api.live import ApiError
from core.errors import ConfigurationError, DeviceError, InputError, MyoSeekError

log = logging.getLogger("backend.api.app")

#: Integers the database stores (ids and counts are 32-bit INTEGER columns on PostgreSQL).
DB_INT_MIN, DB_INT_MAX = -(2**31), 2**31 - 1

#: HTTP code of a domain error by its branch (the first match wins).
STATUS_BY_BRANCH: tuple[tuple[type[MyoSeekError], int], ...] = (
    (InputError, 422), (DeviceError, 503), (ConfigurationError, 500))


def http_status(exc: MyoSeekError) -> int:
    """The HTTP code of a domain error (module docstring)."""
    if isinstance(exc, ApiError):
        return int(exc.status)
    for branch, code in STATUS_BY_BRANCH:
        if isinstance(exc, branch):
            return code
    return 500


def error_body(exc: MyoSeekError) -> dict[str, Any]:
    """The JSON body of a domain error (module docstring)."""
    # an ApiError's message is the answer; any other error's text is (it names its field)
    message = exc.message if isinstance(exc, ApiError) else str(exc)
    problems = getattr(exc, "problems", None)
    if problems:
        return {"detail": [{"loc": ["body", *loc], "msg": msg, "type": "value_error"}
                           for loc, msg in problems]}
    fld = getattr(exc, "field", None)
    if isinstance(exc, InputError) and isinstance(fld, str) and fld:
        return {"detail": [{"loc": ["body", *fld.split(".")], "msg": message, "type": "value_error"}]}
    return {"detail": message}


def is_db_range_error(exc: BaseException) -> bool:
    """An integer the database cannot hold (SQLite: OverflowError on bind; PostgreSQL:
    NumericValueOutOfRange)."""
    if isinstance(exc, OverflowError):
        return True
    orig = getattr(exc, "orig", None)
    return isinstance(exc, DataError) and ("out of range" in str(orig) or isinstance(orig, OverflowError))


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers of this module on ``app``."""

    @app.exception_handler(MyoSeekError)
    async def _domain_error(_: Request, exc: MyoSeekError) -> JSONResponse:
        code = http_status(exc)
        if code >= 500 and not isinstance(exc, ApiError | DeviceError):
            log.error("request failed: %s: %s", type(exc).__name__, exc)
        return JSONResponse(error_body(exc), status_code=code)

    @app.exception_handler(OverflowError)
    @app.exception_handler(DataError)
    async def _out_of_range(_: Request, exc: Exception) -> JSONResponse:
        if not is_db_range_error(exc):
            log.error("database refused a value: %s", exc)
            return JSONResponse({"detail": "the database refused a value of this request"}, status_code=422)
        return JSONResponse({"detail": f"a number in this request is beyond the database's integer "
                             f"range ({DB_INT_MIN} to {DB_INT_MAX})"}, status_code=422)

    @app.exception_handler(HashBusy)
    async def _hash_busy(_: Request, exc: HashBusy) -> JSONResponse:
        # every route that hashes a password (user create/update, login) shares the cap
        return JSONResponse({"detail": str(exc)}, status_code=503,
                            headers={"Retry-After": str(HashBusy.retry_after_s)})

    @app.exception_handler(OperationalError)
    async def _db_down(_: Request, exc: DBAPIError) -> JSONResponse:
        log.warning("database unavailable: %s", str(exc).splitlines()[0][:200])
        return JSONResponse({"detail": "the database is unavailable; the e-stop still works, "
                             "retry the rest shortly"}, status_code=503, headers={"Retry-After": "2"})

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, exc: RequestValidationError) -> JSONResponse:
        # loc/msg/type only: the echoed input may hold a password or a non-JSON NaN.
        body = exc.body if isinstance(exc.body, dict) else {}
        detail = []
        for e in exc.errors():
            loc, msg = list(e.get("loc", ())), str(e.get("msg", ""))
            detail.append({"loc": _field_loc(loc, msg, body), "msg": msg,
                           "type": str(e.get("type", "value_error"))})
        return JSONResponse({"detail": detail}, status_code=422)


_NAMED = re.compile(r"^(?:Value error, )?([A-Za-z_]\w*(?:\.\w+)*): ")


def _field_loc(loc: list[Any], msg: str, body: dict[str, Any]) -> list[Any]:
    """A whole-body check's error (``loc == ["body"]``: a model validator, e.g. an objective's,
    exercise's or seeker's setting) whose message starts with the path of a field the request
    gave (``objective_params.lambda: ...``) is located at that field, so a form shows it there;
    any other location is left as pydantic gave it."""
    if loc != ["body"]:
        return loc
    m = _NAMED.match(msg)
    if m is None or m.group(1).split(".")[0] not in body:
        return loc
    return ["body", *m.group(1).split(".")]
