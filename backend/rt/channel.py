"""Command channel between the server and the RT process, and the RT → server event queue.

* Commands: a duplex ``multiprocessing`` Pipe. The server sends ``("cmd", id, dict)`` and waits,
  with a timeout, for ``("resp", id, dict)`` with the same id; answers to requests that already
  timed out are recognised by their id and discarded. The RT side polls without blocking
  (``poll(0)``) between ticks.
* Start-up handshake on the same pipe: the RT side announces ``("ready", info)`` once its loop
  runs, or ``("failed", text)`` when building the tick raised.
* Events: a bounded ``multiprocessing`` Queue. The RT side never blocks on it: when it is full
  the event is dropped and counted (:attr:`RtChannel.events_dropped`).

When the server process dies, the RT side's end of the pipe reports end-of-file: :meth:`RtChannel.poll`
raises :class:`ChannelClosed`, which is the RT process's cue to go safe and exit.

Build both ends with :func:`make_channel`; pass the :class:`RtChannel` to the spawned process as
an argument (it pickles only while spawning) and call :meth:`ServerChannel.close_rt_end` in the
parent afterwards, so the pipe's EOF reaches the child when the parent dies.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import queue
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from core.errors import DeviceError

__all__ = [
    "DEADLINE_KEY",
    "ChannelClosed",
    "ChannelError",
    "CommandTimeout",
    "RtChannel",
    "ServerChannel",
    "make_channel",
]


#: Key of the absolute deadline (``time.monotonic()`` s, a system-wide clock on Linux) that
#: :meth:`ServerChannel.request` adds to every command: the RT side drops a command that reaches
#: it after its deadline, so a command whose answer timed out never runs later.
DEADLINE_KEY = "_deadline_monotonic_s"


class ChannelError(DeviceError, RuntimeError):
    """The command channel failed (closed peer, broken handshake)."""


class ChannelClosed(ChannelError):
    """The other end of the channel is gone (its process exited or closed it)."""


class CommandTimeout(DeviceError, TimeoutError):
    """No answer to a command within its timeout."""


def _check_timeout(timeout_s: Any, name: str = "timeout_s") -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, int | float) or not (
        math.isfinite(timeout_s) and timeout_s > 0
    ):
        raise ValueError(f"{name} must be a finite number of seconds > 0, got {timeout_s!r}")
    return float(timeout_s)


class RtChannel:
    """The RT process's end: non-blocking command poll, responses, non-blocking events."""

    def __init__(self, conn: Connection, events: Any) -> None:
        self._conn = conn
        self._events = events
        self.events_dropped = 0
        self.events_sent = 0

    def __getstate__(self) -> dict[str, Any]:
        return {"conn": self._conn, "events": self._events}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["conn"], state["events"])  # type: ignore[misc]

    def poll(self) -> tuple[int, dict[str, Any]] | None:
        """The next pending command ``(id, cmd)``, or None. Never blocks.

        Raises :class:`ChannelClosed` when the server's end is gone.
        """
        try:
            if not self._conn.poll(0):
                return None
            msg = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise ChannelClosed("the server end of the command pipe is closed") from exc
        if isinstance(msg, tuple) and len(msg) == 3 and msg[0] == "cmd":
            return int(msg[1]), msg[2]
        return None  # unknown frames are ignored: the RT loop must not fail on them

    def respond(self, request_id: int, result: dict[str, Any]) -> None:
        """Answer request ``request_id``. Raises :class:`ChannelClosed` if the server is gone."""
        try:
            self._conn.send(("resp", request_id, result))
        except (OSError, EOFError, BrokenPipeError) as exc:
            raise ChannelClosed("the server end of the command pipe is closed") from exc

    def announce_ready(self, info: dict[str, Any]) -> None:
        """Tell the server the loop runs (``info``: what the RT process wants it to know)."""
        self._conn.send(("ready", info))

    def announce_failure(self, text: str) -> None:
        """Tell the server start-up failed (``text``: the exception and traceback)."""
        with contextlib.suppress(OSError, EOFError):
            self._conn.send(("failed", text))

    def emit(self, event: dict[str, Any]) -> bool:
        """Queue an event for the server without blocking; False (and counted) when full."""
        try:
            self._events.put_nowait(event)
        except queue.Full:
            self.events_dropped += 1
            return False
        self.events_sent += 1
        return True

    def close(self, flush: bool = True) -> None:
        """Close this end. ``flush=False`` abandons queued events (use when the server is dead,
        so exiting does not wait on a pipe nobody reads)."""
        if not flush:
            self._events.cancel_join_thread()
        self._events.close()
        if flush:
            self._events.join_thread()
        self._conn.close()


class ServerChannel:
    """The server's end: thread-safe request/response with timeouts, event polling."""

    def __init__(self, conn: Connection, events: Any, rt_end: RtChannel) -> None:
        self._conn = conn
        self._events = events
        self._rt_end: RtChannel | None = rt_end
        self._lock = threading.Lock()
        self._next_id = 1
        self._closed = False

    @property
    def rt_end(self) -> RtChannel:
        """The RT-side end, to hand to the child process (before :meth:`close_rt_end`)."""
        if self._rt_end is None:
            raise ChannelError("the RT end has already been handed over and closed here")
        return self._rt_end

    def close_rt_end(self) -> None:
        """Close this process's copy of the RT end (after the child has started)."""
        if self._rt_end is not None:
            self._rt_end._conn.close()
            self._rt_end = None

    def wait_ready(self, timeout_s: float, is_alive: Callable[[], bool] | None = None,
                   poll_s: float = 0.05) -> dict[str, Any]:
        """Wait for the RT side's start-up announcement.

        Returns the ready ``info``. Raises :class:`ChannelError` with the child's text when it
        announced a failure or died (``is_alive`` false) without announcing anything, and
        :class:`CommandTimeout` after ``timeout_s``.
        """
        timeout_s = _check_timeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise CommandTimeout(f"the RT process did not start within {timeout_s:g} s")
                try:
                    has = self._conn.poll(min(poll_s, remaining))
                    msg = self._conn.recv() if has else None
                except (EOFError, OSError) as exc:
                    raise ChannelClosed(
                        "the RT process closed the command pipe before it was ready"
                    ) from exc
                if msg is None:
                    if is_alive is not None and not is_alive():
                        raise ChannelClosed("the RT process exited before it was ready")
                    continue
                if isinstance(msg, tuple) and msg and msg[0] == "ready":
                    return dict(msg[1])
                if isinstance(msg, tuple) and msg and msg[0] == "failed":
                    raise ChannelError(str(msg[1]))

    def request(self, cmd: dict[str, Any], timeout_s: float = 2.0) -> dict[str, Any]:
        """Send ``cmd`` and return the RT side's answer.

        The command carries its deadline (:data:`DEADLINE_KEY`): the RT side drops it, answering
        ``{"ok": False, "late": True, ...}``, when it arrives too late to be answered in time.

        Raises :class:`CommandTimeout` after ``timeout_s`` without the matching answer and
        :class:`ChannelClosed` when the RT side is gone.
        """
        if not isinstance(cmd, dict) or not isinstance(cmd.get("type"), str):
            raise ValueError(
                f"cmd must be a dict with a string 'type' (e.g. {{'type': 'status'}}), got {cmd!r}"
            )
        timeout_s = _check_timeout(timeout_s)
        with self._lock:
            if self._closed:
                raise ChannelClosed("the command channel is closed")
            req_id = self._next_id
            self._next_id += 1
            deadline = time.monotonic() + timeout_s
            try:
                self._conn.send(("cmd", req_id, {**cmd, DEADLINE_KEY: deadline}))
                while True:
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or not self._conn.poll(remaining):
                        raise CommandTimeout(
                            f"no answer to command {cmd['type']!r} within {timeout_s:g} s"
                        )
                    msg = self._conn.recv()
                    # Anything else is the late answer to a request that already timed out.
                    if (isinstance(msg, tuple) and len(msg) == 3 and msg[0] == "resp"
                            and msg[1] == req_id):
                        return dict(msg[2])
            except CommandTimeout:
                raise  # a TimeoutError is an OSError too: keep it apart from a closed pipe
            except (EOFError, OSError) as exc:
                raise ChannelClosed("the RT process's end of the command pipe is closed") from exc

    def poll_events(self, max_events: int | None = None) -> list[dict[str, Any]]:
        """Events queued by the RT side, oldest first. Never blocks."""
        out: list[dict[str, Any]] = []
        while max_events is None or len(out) < max_events:
            try:
                out.append(self._events.get_nowait())
            except queue.Empty:
                break
            except (EOFError, OSError):
                break
        return out

    def close(self) -> None:
        """Close the server's ends. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.close_rt_end()
            self._conn.close()
            self._events.close()
            # The server only reads the queue; nothing of ours is buffered in it.
            self._events.cancel_join_thread()


def make_channel(ctx: Any = None, events_maxsize: int = 1024) -> ServerChannel:
    """Create a channel; ``ctx`` is a multiprocessing context (default: spawn).

    Returns the server end; its :attr:`ServerChannel.rt_end` goes to the RT process.
    """
    if isinstance(events_maxsize, bool) or not isinstance(events_maxsize, int) or events_maxsize < 1:
        raise ValueError(f"events_maxsize must be an integer >= 1, got {events_maxsize!r}")
    ctx = ctx or mp.get_context("spawn")
    server_conn, rt_conn = ctx.Pipe(duplex=True)
    events = ctx.Queue(maxsize=events_maxsize)
    return ServerChannel(server_conn, events, RtChannel(rt_conn, events))
