"""The request/reply transport between a race client and a race server (Section 5.3.1).

Both sides use it: :mod:`environment.race.zeromq.client` for every request, and
:mod:`environment.race.zeromq.server` to ask a server to close. Every wait is bounded:
a request polls the REQ socket in short slices up to ``timeout`` seconds; on a
timeout the socket is closed and recreated (a REQ socket that missed its reply
cannot be reused) and :class:`ServerTimeout` is raised. A connection that knows
the server's process notices a dead server within a slice and raises
:class:`ServerError` with its exit code.
"""

from __future__ import annotations

import time

import zmq

from environment.plumbing.wire import decode, encode

POLL_SLICE_MS = 100


class ServerError(RuntimeError):
    """A race server failed to start, died, or stopped answering."""


class ServerTimeout(ServerError, TimeoutError):
    """A race server did not answer within the timeout."""


class Connection:
    """A REQ socket to one race server, with bounded waits (see the module docstring)."""

    def __init__(self, endpoint: str, timeout: float, process=None) -> None:
        self.endpoint = endpoint
        self.timeout = timeout
        self.process = process
        self.ctx = zmq.Context.instance()
        self.sock = None
        self._connect()

    def _connect(self) -> None:
        if self.sock is not None:
            self.sock.close(0)
        self.sock = self.ctx.socket(zmq.REQ)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(self.endpoint)

    def request(self, header: dict, arrays: dict | None = None, timeout: float | None = None):
        """Send one request and wait for its reply; returns ``(header, arrays)``."""
        timeout = self.timeout if timeout is None else timeout
        self.sock.send_multipart(encode(header, arrays))
        deadline = time.monotonic() + timeout
        while True:
            if self.sock.poll(POLL_SLICE_MS):
                reply, out = decode(self.sock.recv_multipart())
                if not reply.get("ok", False):
                    raise ServerError(
                        f"race server at {self.endpoint} refused {header.get('cmd')!r}: {reply.get('error')}"
                    )
                return reply, out
            if self.process is not None and self.process.poll() is not None:
                self._connect()
                raise ServerError(
                    f"race server at {self.endpoint} (pid {self.process.pid}) died with exit code "
                    f"{self.process.returncode} while handling {header.get('cmd')!r}; restart it "
                    "(RaceServer.restart() or RaceServerPool.ensure_alive())"
                )
            if time.monotonic() >= deadline:
                self._connect()
                raise ServerTimeout(
                    f"race server at {self.endpoint} did not answer {header.get('cmd')!r} within "
                    f"{timeout:.1f} s; it may have died or hung. Restart it, or raise `timeout`."
                )

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None


def request(endpoint: str, header: dict, arrays: dict | None = None, timeout: float = 5.0):
    """One request/reply with a fresh socket; returns ``(header, arrays)``."""
    conn = Connection(endpoint, timeout)
    try:
        return conn.request(header, arrays)
    finally:
        conn.close()
