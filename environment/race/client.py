"""Client of a race server: a remote server presented as the same Gymnasium env (Section 5.3.1).

:class:`RemotePixelRaceEnv` has the spaces and the ``reset``/``step``/
``render`` behaviour of :class:`~environment.race.env.PixelRaceEnv`, but the
simulation runs in a :mod:`environment.race.server` process. Every wait is
bounded: a request polls the REQ socket in short slices up to ``timeout``
seconds; on a timeout the socket is closed and recreated (a REQ socket that
missed its reply cannot be reused) and :class:`ServerTimeout` is raised. If
the client knows the server's process (as from
:meth:`~environment.race.server.RaceServer.client`) it notices a dead server
within a slice and raises :class:`~environment.race.server.ServerError` with
its exit code.
"""

from __future__ import annotations

import time
from typing import ClassVar

import gymnasium as gym
import numpy as np
import zmq

from environment.race.env import action_space, observation_space
from environment.race.server import ServerError
from environment.race.simulator import RaceConfig
from environment.wire import decode, encode

POLL_SLICE_MS = 100


class ServerTimeout(ServerError, TimeoutError):
    """A race server did not answer within the timeout."""


class _Connection:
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
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None


def request(endpoint: str, header: dict, arrays: dict | None = None, timeout: float = 5.0):
    """One request/reply with a fresh socket; returns ``(header, arrays)``."""
    conn = _Connection(endpoint, timeout)
    try:
        return conn.request(header, arrays)
    finally:
        conn.close()


class RemotePixelRaceEnv(gym.Env):
    """``PixelRace-v0`` served by a remote race server (Section 5.3.1).

    ``reset(options={"track": "track_b"})`` picks the track per episode, as
    the thesis's modified TORCS allowed.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        endpoint: str,
        track: str = "track_a",
        timeout: float = 5.0,
        render_mode: str | None = None,
        process=None,
    ) -> None:
        self.endpoint = endpoint
        self.track = track
        self.render_mode = render_mode
        self._conn = _Connection(endpoint, timeout, process)
        self.observation_space = observation_space(RaceConfig())
        self.action_space = action_space()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        self.track = options.pop("track", self.track)
        backwards = bool(options.pop("backwards", False))
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; known: track, backwards")
        reply, arrays = self._conn.request(
            {"cmd": "reset", "track": self.track, "seed": seed, "backwards": backwards}
        )
        return arrays["obs"].copy(), reply["info"]

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(2)
        reply, arrays = self._conn.request({"cmd": "step"}, {"action": action})
        return (
            arrays["obs"].copy(),
            float(reply["reward"]),
            bool(reply["terminated"]),
            bool(reply["truncated"]),
            reply["info"],
        )

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        _, arrays = self._conn.request({"cmd": "render"})
        return arrays["rgb"].copy()

    def ping(self) -> int:
        """The server's pid (raises if it does not answer)."""
        reply, _ = self._conn.request({"cmd": "ping"})
        return int(reply["pid"])

    def close(self) -> None:
        self._conn.close()
        super().close()
