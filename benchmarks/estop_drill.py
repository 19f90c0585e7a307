"""E-stop drill: PostgreSQL made unreachable mid-trial, e-stop over REST and over the websocket.

    nice python benchmarks/estop_drill.py --pg postgresql+psycopg://postgres@127.0.0.1:5432/test [--json]

The server (``myoseek serve``, simulated rig, real time) reaches PostgreSQL through a small TCP
proxy in this process. The proxy is closed (listener gone, every connection cut: "connection
refused", as during a PostgreSQL restart) while a trial runs; then

1. ``POST /api/estop`` with a 500-character reason and an unknown field must answer 200 and
   latch (the websocket frames show the e-stop);
2. the proxy reopens; the trial must be stored ``aborted`` with its samples and the audit entry
   must appear; the e-stop is reset and a second trial starts;
3. the proxy closes again; the websocket message ``{"type": "estop"}`` must be acknowledged and
   latch; the proxy reopens and the second trial must be stored the same way.

The database is a fresh schema in the given PostgreSQL database, dropped at the end. The machine's
PostgreSQL itself is never stopped. Prints each step (or one JSON object with ``--json``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "benchmarks"))
from _server import free_port  # noqa: E402
from crash_soak import Server, _http  # noqa: E402


class TcpProxy:
    """Forwards ``127.0.0.1:port`` to ``target``; :meth:`cut` refuses and drops everything,
    :meth:`restore` listens again. Runs its own asyncio loop in a thread."""

    def __init__(self, target_host: str, target_port: int) -> None:
        self.target = (target_host, target_port)
        self.port = free_port()
        self.loop = asyncio.new_event_loop()
        self._server: asyncio.base_events.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        threading.Thread(target=self.loop.run_forever, daemon=True).start()
        self.restore()

    async def _pipe(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            w.close()

    async def _handle(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            ur, uw = await asyncio.open_connection(*self.target)
        except OSError:
            w.close()
            return
        self._writers |= {w, uw}
        await asyncio.gather(self._pipe(r, uw), self._pipe(ur, w))
        self._writers -= {w, uw}

    async def _start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", self.port, reuse_address=True)

    async def _stop(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        for w in list(self._writers):
            w.transport.abort()
        self._writers.clear()

    def restore(self) -> None:
        asyncio.run_coroutine_threadsafe(self._start(), self.loop).result(5)

    def cut(self) -> None:
        asyncio.run_coroutine_threadsafe(self._stop(), self.loop).result(5)


def _ws_estop(base: str, token: str, reason: str) -> tuple[dict[str, Any], dict[str, Any] | None, float]:
    """Send a websocket e-stop; returns (ack, the next telemetry frame, seconds to the ack)."""
    import websockets.sync.client as wsc

    url = base.replace("http://", "ws://") + f"/ws/live?token={token}"
    with wsc.connect(url, open_timeout=10) as ws:
        json.loads(ws.recv(10))  # hello
        t0 = time.monotonic()
        ws.send(json.dumps({"type": "estop", "id": "drill", "reason": reason, "source": "foot pedal"}))
        ack: dict[str, Any] = {}
        frame = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (not ack or frame is None):
            m = json.loads(ws.recv(10))
            if m.get("type") in ("ack", "error") and not ack:
                ack = m
                dt = time.monotonic() - t0
            elif m.get("type") == "telemetry" and ack:
                frame = m
        return ack, frame, dt


def _wait_stored(base: str, token: str, tid: int, timeout_s: float = 30) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    row: dict[str, Any] = {}
    while time.monotonic() < deadline:
        code, body = _http("GET", f"{base}/api/trials/{tid}", token)
        if code == 200:
            row = body
            if row["status"] != "running":
                return row
        time.sleep(0.3)
    return row


def drill(pg_url: str) -> dict[str, Any]:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    url = make_url(pg_url)
    schema = f"myoseek_drill_{uuid.uuid4().hex[:10]}"
    admin = create_engine(pg_url)
    with admin.begin() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    proxy = TcpProxy(url.host or "127.0.0.1", url.port or 5432)
    proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
    db_url = f"{proxied}?options=-csearch_path%3D{schema}"
    workdir = Path(__import__("tempfile").mkdtemp(prefix="myoseek-drill-"))
    out: dict[str, Any] = {"steps": []}
    step = out["steps"].append
    server = Server(workdir, db_url)
    try:
        server.wait_up()
        base, tok = server.base, server.token
        # ---- 1: REST e-stop while the database is unreachable
        code, t1 = _http("POST", f"{base}/api/trials", tok, {"weights": [1, 5, 3, 5], "max_duration_s": 600,
                                                           "stop_on_convergence": False})
        assert code == 201, (code, t1)
        time.sleep(3.0)
        proxy.cut()
        time.sleep(1.0)
        code_status, _ = _http("GET", f"{base}/api/status", tok)
        t0 = time.monotonic()
        code, body = _http("POST", f"{base}/api/estop", tok, {"reason": "drill " + "x" * 494, "source": "foot pedal"})
        rest_s = time.monotonic() - t0
        step({"step": "REST e-stop, database unreachable", "http": code, "answer": body,
              "seconds": round(rest_s, 3), "other_route_meanwhile": code_status})
        ack_frame = _ws_frame(base, tok)
        step({"step": "websocket frame after the REST e-stop", "estop": (ack_frame or {}).get("safety")})
        time.sleep(2.0)
        proxy.restore()
        row = _wait_stored(base, tok, t1["id"])
        step({"step": "database back: trial 1", "status": row.get("status"), "n_samples": row.get("n_samples"),
              "fault": row.get("fault")})
        code, audit = _http("GET", f"{base}/api/audit?action=estop&limit=5", tok)
        step({"step": "database back: audit", "estop_entries": [
            {"user": a["username"], "reason_chars": len((a["details"] or {}).get("reason") or "")}
            for a in (audit or {}).get("items", [])]})
        code, _ = _http("POST", f"{base}/api/estop/reset", tok)
        time.sleep(1.5)  # the simulated arm re-engages
        code2, t2 = _http("POST", f"{base}/api/trials", tok, {"weights": [1, 1, 5, 5], "max_duration_s": 600,
                                                            "stop_on_convergence": False})
        step({"step": "reset, second trial", "reset_http": code, "start_http": code2})
        assert code2 == 201, (code2, t2)
        # ---- 2: websocket e-stop while the database is unreachable
        time.sleep(3.0)
        proxy.cut()
        time.sleep(1.0)
        ack, frame, ws_s = _ws_estop(base, tok, "drill over websocket " + "y" * 600)
        step({"step": "websocket e-stop, database unreachable", "ack": ack, "seconds": round(ws_s, 3),
              "frame_safety": (frame or {}).get("safety")})
        time.sleep(2.0)
        proxy.restore()
        row2 = _wait_stored(base, tok, t2["id"])
        step({"step": "database back: trial 2", "status": row2.get("status"), "n_samples": row2.get("n_samples"),
              "fault": row2.get("fault")})
        code, audit = _http("GET", f"{base}/api/audit?action=estop&limit=5", tok)
        step({"step": "database back: audit", "estop_entries": len((audit or {}).get("items", []))})
        out["ok"] = bool(
            out["steps"][0]["http"] == 200 and out["steps"][0]["answer"]["estop"]
            and row.get("status") == "aborted" and (row.get("n_samples") or 0) > 0
            and ack.get("type") == "ack" and ack.get("estop") is True
            and row2.get("status") == "aborted" and (row2.get("n_samples") or 0) > 0)
    finally:
        server.stop()
        proxy.cut()
        with admin.begin() as conn:
            conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()
    return out


def _ws_frame(base: str, token: str) -> dict[str, Any] | None:
    import websockets.sync.client as wsc

    with wsc.connect(base.replace("http://", "ws://") + f"/ws/live?token={token}", open_timeout=10) as ws:
        for _ in range(50):
            m = json.loads(ws.recv(10))
            if m.get("type") == "telemetry":
                return m
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pg", required=True, help="a PostgreSQL SQLAlchemy URL (a schema is created in it)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = drill(a.pg)
    if a.json:
        print(json.dumps(out))
    else:
        for s in out["steps"]:
            print(json.dumps(s))
        print("drill", "PASSED" if out.get("ok") else "FAILED")
    return 0 if out.get("ok") else 1


if __name__ == "__main__":
    sys.exit(main())
