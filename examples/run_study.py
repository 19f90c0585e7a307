#!/usr/bin/env python3
"""Run a whole study protocol on a MyoSeek server through its REST API, and print the results.

    python examples/run_study.py --url http://127.0.0.1:8000 --token TOKEN \\
        [--protocol paper-2021 | --protocol my-protocol.yaml] [--subject-code S001] [--json]

Uses only the documented REST API (httpx):

1. the protocol is checked first, so a refused one leaves nothing behind: ``POST
   /api/protocols/validate {"protocol_yaml": TEXT}`` when ``--protocol`` is a YAML file (a 422
   names every bad field), else the name must be one of ``GET /api/protocols``;
2. ``GET /api/subjects?q=CODE`` — the subject with that pseudonymous code, else
   ``POST /api/subjects {"code": CODE}``; then ``POST /api/protocol-runs {"protocol": NAME,
   "subject_id": ID}`` (or ``{"protocol_yaml": TEXT, ...}``);
3. ``GET /api/protocol-runs/{id}`` every ``--poll-s`` until the run ends, printing one line per
   finished step (unless ``--json``);
4. the results table (weight factor, trial, solution, convergence time), or with ``--json`` a
   list of trial objects with ``weights``, ``trial``, ``solution_deg``, ``convergence_time_s``,
   ``converged`` (and ``set``, ``trial_id``, ``status``, ``rms_tracking_error_cm``).

Exit status: 0 when the run completed; 1 when it ended otherwise (aborted, interrupted) or a
server call failed; 2 for bad arguments or input the server refused (message on stderr).
Ctrl-C leaves the run going on the server (it survives clients) and says how to abort it.

The token is a login token (``POST /api/auth/token``) or an API token (``POST /api/tokens``)
of a therapist or admin.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import httpx

FINAL = ("completed", "aborted", "interrupted")
TRIAL_KEYS = ("set", "weights", "trial", "solution_deg", "convergence_time_s", "converged",
              "trial_id", "status", "rms_tracking_error_cm")


class StudyError(Exception):
    """A failure with an exit status: 2 for input the server refused, 1 otherwise."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def _detail(r: httpx.Response) -> str:
    try:
        d = r.json().get("detail")
    except (ValueError, AttributeError):
        return r.text[:300]
    if isinstance(d, list):
        return "; ".join(f"{'.'.join(str(x) for x in e.get('loc', []) if x != 'body')}: {e.get('msg')}"
                         for e in d if isinstance(e, dict))
    return str(d)


def _call(client: httpx.Client, method: str, path: str, **kw: Any) -> Any:
    try:
        r = client.request(method, path, **kw)
    except httpx.HTTPError as exc:
        raise StudyError(f"{method} {path}: {exc}") from None
    if r.status_code >= 400:
        code = 2 if r.status_code in (400, 401, 403, 404, 409, 422) else 1
        raise StudyError(f"{method} {path} -> HTTP {r.status_code}: {_detail(r)}", code)
    return r.json()


def find_or_create_subject(client: httpx.Client, code: str) -> int:
    """The id of the subject with pseudonymous ``code``, created if new."""
    wanted = code.strip().upper()
    page = _call(client, "GET", "/api/subjects", params={"q": wanted, "limit": 1000})
    for s in page.get("items", []):
        if s.get("code") == wanted:
            return int(s["id"])
    return int(_call(client, "POST", "/api/subjects", json={"code": wanted})["id"])


def protocol_body(client: httpx.Client, protocol: str) -> dict[str, Any]:
    """The protocol part of the run request, checked by the server before anything is created:
    a YAML file goes through ``POST /api/protocols/validate`` (422 names every bad field), a
    built-in name must be one of ``GET /api/protocols``."""
    path = Path(protocol)
    if path.suffix.lower() in (".yaml", ".yml") or path.is_file():
        try:
            body = {"protocol_yaml": path.read_text()}
        except OSError as exc:
            raise StudyError(f"--protocol: cannot read {protocol}: {exc}", 2) from None
        _call(client, "POST", "/api/protocols/validate", json=body)
        return body
    names = [str(p.get("name")) for p in _call(client, "GET", "/api/protocols")]
    if protocol not in names:
        raise StudyError(f"--protocol: no built-in protocol {protocol!r}; accepted: "
                         f"{', '.join(names) or 'none'}, or a .yaml file", 2)
    return {"protocol": protocol}


def start_run(client: httpx.Client, protocol: dict[str, Any], subject_id: int) -> dict[str, Any]:
    return dict(_call(client, "POST", "/api/protocol-runs", json={**protocol, "subject_id": subject_id}))


def _step_line(step: dict[str, Any]) -> str:
    r = step.get("result") or {}
    text = f"step {step['index']:>2} {step['kind']:<11} {step['label']:<30} {step['status']}"
    if step["kind"] == "trial" and r:
        if r.get("converged"):
            text += (f"  trial {step.get('trial_id')}: solution {r.get('solution_deg'):.2f} deg "
                     f"at {r.get('convergence_time_s'):.1f} s")
        else:
            text += f"  trial {step.get('trial_id')}: {r.get('status')}, not converged"
    elif r.get("error"):
        text += f"  ({r['error']})"
    return text


def trial_objects(run: dict[str, Any]) -> list[dict[str, Any]]:
    return [{k: t.get(k) for k in TRIAL_KEYS} for t in run.get("trials", [])]


def results_table(trials: list[dict[str, Any]]) -> str:
    def num(x: Any, fmt: str) -> str:
        return "-" if x is None else fmt.format(x)

    lines = [f"{'Weight factor':<16}{'Trial':>6}{'Solution (deg)':>16}{'Convergence time (s)':>22}",
             "-" * 60]
    for t in trials:
        w = "[" + ", ".join(f"{x:g}" for x in t["weights"]) + "]"
        lines.append(f"{w:<16}{t['trial']:>6}{num(t['solution_deg'], '{:.2f}'):>16}"
                     f"{num(t['convergence_time_s'], '{:.1f}'):>22}")
    return "\n".join(lines)


def run_study(client: httpx.Client, protocol: str = "paper-2021", subject_code: str = "S001",
              as_json: bool = False, poll_s: float = 1.0,
              sleep: Callable[[float], None] = time.sleep, out: TextIO | None = None,
              err: TextIO | None = None) -> int:
    """Run ``protocol`` for the subject ``subject_code`` on the server behind ``client`` (an
    ``httpx.Client`` whose base URL is the server and whose headers carry the token); returns
    the exit status (module docstring)."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    run_id: int | None = None
    try:
        body = protocol_body(client, protocol)  # first: a refused protocol creates no subject
        subject_id = find_or_create_subject(client, subject_code)
        run = start_run(client, body, subject_id)
        run_id = int(run["id"])
        if not as_json:
            print(f"protocol run {run_id}: {run['protocol']}, {run['n_steps']} steps, subject "
                  f"{subject_code.upper()} (id {subject_id}), session {run['session_id']}", file=out)
        reported: set[int] = set()
        while True:
            for st in run["steps"]:
                if st["status"] not in ("pending", "running") and st["index"] not in reported:
                    reported.add(st["index"])
                    if not as_json:
                        print(_step_line(st), file=out, flush=True)
            if run["status"] in FINAL:
                break
            sleep(poll_s)
            run = _call(client, "GET", f"/api/protocol-runs/{run_id}")
    except KeyboardInterrupt:
        if run_id is not None:
            print(f"interrupted: protocol run {run_id} goes on on the server; abort it with "
                  f"POST /api/protocol-runs/{run_id}/abort", file=err)
        return 130
    except StudyError as exc:
        print(f"run_study: {exc}", file=err)
        return exc.code
    trials = trial_objects(run)
    if as_json:
        print(json.dumps(trials, indent=2), file=out)
    else:
        print("", file=out)
        print(results_table(trials), file=out)
    if run["status"] != "completed":
        print(f"run_study: protocol run {run_id} ended {run['status']}"
              + (f": {run['error']}" if run.get("error") else ""), file=err)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--url", required=True, help="server base URL, e.g. http://127.0.0.1:8000")
    ap.add_argument("--token", required=True, help="bearer token (login or API token)")
    ap.add_argument("--protocol", default="paper-2021", help="built-in protocol name or a YAML file")
    ap.add_argument("--subject-code", default="S001", help="pseudonymous subject code (created if new)")
    ap.add_argument("--json", action="store_true", help="print the trials as JSON")
    ap.add_argument("--poll-s", type=float, default=1.0, help="progress poll period, s")
    args = ap.parse_args(argv)
    if not args.poll_s > 0:
        print("run_study: --poll-s must be > 0", file=sys.stderr)
        return 2
    with httpx.Client(base_url=args.url.rstrip("/"), timeout=30.0,
                      headers={"Authorization": f"Bearer {args.token}"}) as client:
        return run_study(client, args.protocol, args.subject_code, args.json, args.poll_s)


if __name__ == "__main__":
    sys.exit(main())
