"""Client of a race server: a remote server presented as the same Gymnasium env (Section 5.3.1).

:class:`RemotePixelRaceEnv` has the spaces and the ``reset``/``step``/
``render`` behaviour of :class:`~environment.race.env.PixelRaceEnv`, but the
simulation runs in a :mod:`environment.race.zeromq.server` process. Every wait is
bounded (:mod:`environment.race.zeromq.transport`): on a timeout
:class:`~environment.race.zeromq.transport.ServerTimeout` is raised. If the client
knows the server's process (as from
:meth:`~environment.race.zeromq.server.RaceServer.client`) it notices a dead server
within a slice and raises :class:`~environment.race.zeromq.transport.ServerError`
with its exit code.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np

from environment.race.env import action_space, observation_space
from environment.race.simulator import RaceConfig
from environment.race.zeromq.transport import (  # noqa: F401  (ServerTimeout, request: importable from here)
    Connection,
    ServerError,
    ServerTimeout,
    request,
)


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
        self._conn = Connection(endpoint, timeout, process)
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

    def served_config(self) -> dict:
        """The server's :class:`~environment.race.simulator.RaceConfig`, as JSON values."""
        reply, _ = self._conn.request({"cmd": "config"})
        return reply["config"]

    def ping(self) -> int:
        """The server's pid (raises if it does not answer)."""
        reply, _ = self._conn.request({"cmd": "ping"})
        return int(reply["pid"])

    def close(self) -> None:
        self._conn.close()
        super().close()
