"""ZeroMQ race servers, the features the thesis added to TORCS (Section 5.3.1).

* Raw pixel frames are streamed over ZeroMQ (:mod:`environment.plumbing.wire`: a JSON
  header plus raw array bytes; nothing is pickled).
* Several servers run in parallel, one process each (:class:`RaceServerPool`).
* Servers are started and stopped from Python (:class:`RaceServer` is a
  context manager), headless, with no start screen; the car starts exactly on
  the starting line and the client picks the track for every episode.

A server is ``python -m environment.race.zeromq.server --parent PID``. It binds a
REP socket to ``tcp://127.0.0.1:*`` (loopback by default), prints one line
``READY <endpoint>`` on stdout, and answers requests until told to close. It
never outlives its parent: Linux delivers SIGTERM when the parent dies
(``PR_SET_PDEATHSIG``), and the server also checks every half second that its
parent pid is still its parent. :class:`RaceServer` kills its process on
``__exit__`` and at interpreter exit.

The messages are documented in ``environment/race/README.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from dataclasses import asdict
from typing import Self

import numpy as np
import zmq

from environment.plumbing.lifecycle import (
    ChildRegistry,
    die_with_parent,
    end_process,
    read_ready_line,
    spawn_module,
)
from environment.plumbing.wire import WireError, decode, encode
from environment.race.env import PixelRaceEnv
from environment.race.tracks import builtin_tracks
from environment.race.zeromq.client import RemotePixelRaceEnv
from environment.race.zeromq.transport import ServerError, request

PARENT_CHECK_SECONDS = 0.5


def _jsonable(info: dict) -> dict:
    out = {}
    for k, v in info.items():
        if isinstance(v, (np.generic,)):
            v = v.item()
        out[k] = v
    return out


def serve(parent_pid: int, host: str = "127.0.0.1", config_json: str = "{}") -> None:
    """Run one race server until a ``close`` request or the parent's death."""

    die_with_parent()
    if os.getppid() != parent_pid:
        return  # the parent died before we got going
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    overrides = json.loads(config_json)
    envs: dict[str, PixelRaceEnv] = {}

    def env_for(track: str) -> PixelRaceEnv:
        if track not in envs:
            envs[track] = PixelRaceEnv(track=track, render_mode="rgb_array", **overrides)
        return envs[track]

    for name in builtin_tracks():  # bake before READY, so requests never wait on it
        env_for(name)
    current = env_for("track_a")

    ctx = zmq.Context()
    sock = ctx.socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(f"tcp://{host}:*")
    endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)
    print(f"READY {endpoint}", flush=True)
    try:
        while True:
            if not sock.poll(int(PARENT_CHECK_SECONDS * 1000)):
                if os.getppid() != parent_pid:
                    return
                continue
            frames = sock.recv_multipart()
            try:
                header, arrays = decode(frames)
                reply, reply_arrays, current, stop = _handle(header, arrays, current, env_for)
            except (WireError, ValueError, KeyError, TypeError) as exc:
                reply, reply_arrays, stop = (
                    {"ok": False, "error": f"{type(exc).__name__}: {exc}"},
                    {},
                    False,
                )
            sock.send_multipart(encode(reply, reply_arrays))
            if stop:
                return
    finally:
        sock.close(0)
        ctx.term()


def _handle(header, arrays, current, env_for):
    cmd = header.get("cmd")
    if cmd == "ping":
        return {"ok": True, "pid": os.getpid()}, {}, current, False
    if cmd == "reset":
        track = header.get("track") or current.track
        env = env_for(str(track))
        obs, info = env.reset(
            seed=header.get("seed"), options={"backwards": bool(header.get("backwards", False))}
        )
        return {"ok": True, "info": _jsonable(info)}, {"obs": obs}, env, False
    if cmd == "step":
        if "action" not in arrays:
            raise ValueError("step needs an array named 'action' of shape (2,)")
        action = np.asarray(arrays["action"], dtype=np.float64).reshape(-1)
        if action.shape != (2,):
            raise ValueError(
                f"action must have 2 values (steering, acceleration), got shape {action.shape}"
            )
        obs, reward, terminated, truncated, info = current.step(action)
        reply = {
            "ok": True,
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "info": _jsonable(info),
        }
        return reply, {"obs": obs}, current, False
    if cmd == "render":
        return {"ok": True}, {"rgb": current.render()}, current, False
    if cmd == "config":
        return {"ok": True, "config": _config_dict(current)}, {}, current, False
    if cmd == "close":
        return {"ok": True}, {}, current, True
    raise ValueError(f"unknown cmd {cmd!r}; known: ping, reset, step, render, config, close")


def _config_dict(env) -> dict:
    cfg = asdict(env.config)
    return json.loads(json.dumps(cfg, default=str))


# --------------------------------------------------------------------------- parent side

_LIVE = ChildRegistry(lambda server: server.stop(timeout=1.0))


class RaceServer:
    """One race server process (Section 5.3.1), started and stopped from Python.

    ``with RaceServer() as server: env = server.client()``. ``overrides`` are
    :class:`~environment.race.simulator.RaceConfig` fields for the server's
    environments (e.g. ``speed_limit_kmh=None``), sent as JSON.
    """

    def __init__(
        self, host: str = "127.0.0.1", startup_timeout: float = 120.0, **overrides
    ) -> None:
        self.host = host
        self.startup_timeout = startup_timeout
        self.overrides = overrides
        self.process: subprocess.Popen | None = None
        self.endpoint: str | None = None

    def start(self) -> RaceServer:
        """Start the process and wait (at most ``startup_timeout`` s) for its READY line."""
        if self.alive() and self.endpoint is not None:
            return self
        self._spawn()
        return self._wait_ready()

    def _spawn(self) -> None:
        args = ["--parent", str(os.getpid()), "--host", self.host]
        self.process = spawn_module(
            "environment.race.zeromq.server",
            [*args, "--config", json.dumps(self.overrides)],
            env_defaults={"OMP_NUM_THREADS": "1"},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        self.endpoint = None
        _LIVE.add(self)

    def _wait_ready(self) -> RaceServer:
        try:
            self.endpoint = read_ready_line(
                self.process, self.startup_timeout, "race server", self._stderr_text, ServerError
            )
        except ServerError:
            self.stop()
            raise
        return self

    def _stderr_text(self) -> str:
        if self.process.poll() is None:
            return ""  # still running: reading its pipe would block
        return self.process.stderr.read().decode(errors="replace")

    def alive(self) -> bool:
        """Whether the server process is running."""
        return self.process is not None and self.process.poll() is None

    def stop(self, timeout: float = 3.0) -> None:
        """Ask the server to close, then terminate and kill it; never leaves it running."""
        proc = self.process
        if proc is None:
            return
        if proc.poll() is None and self.endpoint is not None:
            try:
                request(self.endpoint, {"cmd": "close"}, timeout=min(timeout, 1.0))
            except (ServerError, OSError, zmq.ZMQError):
                pass  # it may already be dead or stuck: terminated and killed below
        end_process(proc, timeout)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
        _LIVE.discard(self)

    def restart(self) -> RaceServer:
        """Stop (if needed) and start again; the endpoint changes."""
        self.stop()
        self.process = None
        return self.start()

    def client(self, timeout: float = 5.0, **kwargs):
        """A :class:`~environment.race.zeromq.client.RemotePixelRaceEnv` talking to this server."""

        if self.endpoint is None:
            raise ServerError("server not started; use `with RaceServer() as s:` or call start()")
        return RemotePixelRaceEnv(self.endpoint, timeout=timeout, process=self.process, **kwargs)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class RaceServerPool:
    """``n`` race servers in parallel, one process each (Section 5.3.1; 12 in the thesis).

    Use as a context manager; :meth:`ensure_alive` restarts servers that died.
    """

    def __init__(self, n: int, **server_kwargs) -> None:
        if n < 1:
            raise ValueError(f"a pool needs at least one server, got n={n}")
        self.servers = [RaceServer(**server_kwargs) for _ in range(n)]

    def start(self) -> RaceServerPool:
        """Start all servers (their startups overlap)."""
        try:
            for s in self.servers:
                s._spawn()
            for s in self.servers:
                s._wait_ready()
        except Exception:
            self.stop()
            raise
        return self

    @property
    def endpoints(self) -> list[str]:
        """The servers' endpoints, in order."""
        return [s.endpoint for s in self.servers]

    def ensure_alive(self) -> list[int]:
        """Restart every dead server; returns the indices restarted."""
        restarted = []
        for i, s in enumerate(self.servers):
            if not s.alive():
                s.restart()
                restarted.append(i)
        return restarted

    def clients(self, timeout: float = 5.0) -> list:
        """One remote env per server."""
        return [s.client(timeout=timeout) for s in self.servers]

    def stop(self) -> None:
        """Stop every server."""
        for s in self.servers:
            s.stop()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Pixel race server (Section 5.3.1)")
    parser.add_argument("--parent", type=int, required=True, help="pid to watch; exit when it dies")
    parser.add_argument("--host", default="127.0.0.1", help="interface to bind (default loopback)")
    parser.add_argument("--config", default="{}", help="JSON RaceConfig overrides")
    args = parser.parse_args(argv)
    serve(args.parent, args.host, args.config)


if __name__ == "__main__":
    main()
