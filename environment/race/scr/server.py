"""An SCR server for the kit's car: TORCS's Simulated Car Racing protocol over UDP.

Any SCR client (the championship's Java, C++ and Python clients, the Python
gym wrappers of TORCS, or the kit's own :mod:`environment.race.scr.client`)
can drive the kit's car::

    python -m environment.race.scr.server --port 3001 --track track_a [--vision]

or, from Python, as a context manager like the ZeroMQ servers::

    with ScrServer(track="track_a", port=0) as server:   # port 0: a free port
        env = server.client()                           # ScrRaceEnv on that port

The server binds 127.0.0.1 unless told otherwise. A race: the client sends
``ID(init a1 ... a19)``, the server answers ``***identified***`` and the
first sensor message; then, every tick, the client answers one action and
the server steps the car one physics step (0.022 s, the thesis's step) and
sends the next sensor message. ``(meta 1)`` restarts (``***restart***``; the
client identifies itself again), and after ``max_ticks`` ticks or
``max_laps`` laps the server ends the race with ``***shutdown***`` and waits
for the next client. Timing modes, the fields and their units, and what the
kit's car cannot do (brake, gears, reverse) are in
``environment/race/README.md`` (section "SCR protocol").

Every wait on the socket is bounded; malformed datagrams, unknown fields and
out-of-range values are ignored or clipped and logged once (stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from environment.plumbing.lifecycle import (
    ChildRegistry,
    die_with_parent,
    end_process,
    read_ready_line,
    spawn_module,
)
from environment.race.env import make_config
from environment.race.scr.client import ScrRaceEnv
from environment.race.scr.protocol import (
    DEFAULT_ANGLES,
    IDENTIFIED,
    MAX_DATAGRAM,
    RESTART,
    SHUTDOWN,
    Action,
    OnceLog,
    decode_datagram,
    format_message,
    init_problems,
    parse_action,
    parse_init,
)
from environment.race.scr.sensors import LapClock, ScrCarModel, car_sensors
from environment.race.simulator import RaceBatch, RaceConfig
from environment.race.zeromq.transport import ServerError

log = logging.getLogger("environment.race.scr.server")

TIMINGS = ("synchronous", "realtime")
REALTIME_HZ = 50.0
"""Ticks per second of wall time in ``realtime`` mode (TORCS's 20 ms robot step)."""
WAIT_SLICE = 0.5
"""Longest single wait on the socket, s (the parent is checked between waits)."""


@dataclass(frozen=True)
class ScrSettings:
    """How an SCR server runs (its command-line options)."""

    host: str = "127.0.0.1"
    """Interface to bind; loopback unless you mean to serve other machines."""
    port: int = 3001
    """UDP port (0: a free one, reported on the READY line)."""
    track: str = "track_a"
    """The kit track raced (SCR has no way to choose one per race)."""
    vision: bool = False
    """Send the 64x64 colour driver's view as the ``img`` field."""
    timing: str = "synchronous"
    """``synchronous``: wait for each action (up to ``action_timeout``); ``realtime``: 50 Hz."""
    action_timeout: float = 1.0
    """Synchronous mode: seconds to wait for an action before keeping the previous one."""
    client_timeout: float = 30.0
    """Seconds of silence after which a client is dropped and the server waits for another."""
    max_ticks: int | None = None
    """End the race with ``***shutdown***`` after this many ticks (physics steps)."""
    max_laps: int | None = None
    """End the race with ``***shutdown***`` once this many laps are completed."""
    races: int | None = None
    """Exit after this many races ended by ``***shutdown***`` (None: serve until stopped)."""
    race_overrides: dict[str, Any] = field(default_factory=dict)
    """:class:`~environment.race.simulator.RaceConfig` fields (e.g. ``speed_limit_kmh``)."""

    def __post_init__(self) -> None:
        if self.timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, got {self.timing!r}")
        make_config(None, self.race_overrides)  # names unknown RaceConfig fields


class ScrRace:
    """One car's SCR race on a kit track: the simulation side of the server, no sockets.

    Each :meth:`tick` is one physics step of the kit's car
    (``RaceConfig.physics_dt`` = 0.022 s by default) under one SCR action.
    """

    def __init__(
        self,
        track: str = "track_a",
        config: RaceConfig | None = None,
        vision: bool = False,
        model: ScrCarModel | None = None,
    ) -> None:
        config = config or RaceConfig()
        self.config = dataclasses.replace(config, physics_steps_per_control=1)
        self.batch = RaceBatch([track], self.config)
        self.track = self.batch.tracks[0]
        self.vision = vision
        self.model = model or ScrCarModel()
        self.start()

    def start(self, angles: Sequence[float] = DEFAULT_ANGLES) -> None:
        """A new race from the starting line, with the client's rangefinder angles."""
        self.angles = tuple(float(a) for a in angles)
        self.batch.reset()
        self.action = Action()
        self.ticks = 0
        self.lap_start_tick = 0
        self.clock = LapClock()

    def tick(self, action: Action) -> None:
        """One physics step under ``action`` (see the README for how each field acts)."""
        self.action = action
        drive = action.gear >= 1  # neutral and reverse (which the car lacks) give no drive
        accel = action.accel * (1.0 - action.brake) if drive else 0.0
        self.batch.step(np.array([[action.steer, accel]]), observe=False)
        self.ticks += 1
        laps = int(np.floor(self.batch.distance[0] / self.track.length))
        dt = self.config.physics_dt
        if laps > self.clock.laps:
            lap_time = (self.ticks - self.lap_start_tick) * dt
            self.lap_start_tick = self.ticks
            self.clock = LapClock(laps=laps, last_lap_time=lap_time)
        else:
            self.clock = dataclasses.replace(
                self.clock, current_lap_time=(self.ticks - self.lap_start_tick) * dt
            )

    def finished(self, max_ticks: int | None, max_laps: int | None) -> bool:
        """Whether the race is over (``***shutdown***`` is due)."""
        return (max_ticks is not None and self.ticks >= max_ticks) or (
            max_laps is not None and self.clock.laps >= max_laps
        )

    def sensors(self) -> dict[str, object]:
        """The sensor fields now (with ``img`` when vision is on)."""
        fields = car_sensors(
            self.batch,
            self.clock,
            self.angles,
            focus_deg=self.action.focus,
            drive=self.action.gear >= 1,
            model=self.model,
        )
        if self.vision:
            fields["img"] = self.frame().reshape(-1)
        return fields

    def frame(self) -> np.ndarray:
        """(64, 64, 3) uint8 colour driver's view, top row first (the env's ``render``)."""
        return self.batch.render_full(self.config.image_size)[0]

    def message(self) -> str:
        """The sensor message now."""
        return format_message(self.sensors())


class _Serve:
    """The server loop: one UDP socket, one client at a time (see the module docstring)."""

    def __init__(self, settings: ScrSettings, parent_pid: int | None = None) -> None:
        self.settings = settings
        self.parent_pid = parent_pid
        config = make_config(None, settings.race_overrides)
        self.race = ScrRace(settings.track, config, settings.vision)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((settings.host, settings.port))
        self.address = self.sock.getsockname()
        self.problems = OnceLog(log)
        self.client: tuple | None = None
        self.last_heard = 0.0
        self.races_ended = 0

    def run(self) -> None:
        print(f"READY udp://{self.address[0]}:{self.address[1]}", flush=True)
        log.info("SCR server on udp://%s:%d, track %s", *self.address, self.settings.track)
        try:
            while self._parent_alive():
                if self.settings.races is not None and self.races_ended >= self.settings.races:
                    return
                if self.client is None:
                    self._receive(time.monotonic() + WAIT_SLICE, stop_at_action=True)
                elif self.settings.timing == "synchronous":
                    self._synchronous_tick()
                else:
                    self._realtime_tick()
        finally:
            self.sock.close()

    def _parent_alive(self) -> bool:
        return self.parent_pid is None or os.getppid() == self.parent_pid

    # ------------------------------------------------------------------ receiving

    def _receive(self, deadline: float, stop_at_action: bool) -> Action | None:
        """Handle datagrams until ``deadline``; the last action of the client (or None).

        An init from anyone starts a new race for its sender; a meta restart
        ends the wait at once."""
        latest = None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return latest
            self.sock.settimeout(min(left, WAIT_SLICE))
            try:
                data, sender = self.sock.recvfrom(MAX_DATAGRAM)
            except TimeoutError:
                if not self._parent_alive():
                    return latest
                continue
            text, problems = decode_datagram(data)
            self.problems.report(problems)
            init = parse_init(text)
            if init is not None:
                self.problems.report(init_problems(text))
                self._identify(sender, init[1])
                return None
            if sender != self.client:
                self.problems.report([("stranger", "a datagram from no identified client ignored")])
                continue
            self.last_heard = time.monotonic()
            action, problems = parse_action(text, latest or self.race.action)
            self.problems.report(problems)
            if action.meta:
                self._restart()
                return None
            latest = action
            if stop_at_action:
                return latest

    def _identify(self, sender: tuple, angles: Sequence[float]) -> None:
        self.client = sender
        self.last_heard = time.monotonic()
        self.race.start(angles)
        self._send(IDENTIFIED)
        self._send(self.race.message())
        self.next_tick = time.monotonic() + 1.0 / REALTIME_HZ

    def _restart(self) -> None:
        self._send(RESTART)
        self.race.start(self.race.angles)
        self.client = None  # the client identifies itself again

    def _send(self, text: str) -> None:
        try:
            self.sock.sendto(text.encode("ascii"), self.client)
        except OSError as exc:  # e.g. the client's port closed: it will re-identify
            self.problems.report([("send", f"could not send to {self.client}: {exc}")])

    # ------------------------------------------------------------------ ticking

    def _synchronous_tick(self) -> None:
        client = self.client
        action = self._receive(time.monotonic() + self.settings.action_timeout, True)
        if self.client is not client or self.client is None:
            return  # a restart or a new identification
        self._advance(action)

    def _realtime_tick(self) -> None:
        client = self.client
        action = self._receive(self.next_tick, stop_at_action=False)
        if self.client is not client or self.client is None:
            return
        self.next_tick = max(self.next_tick + 1.0 / REALTIME_HZ, time.monotonic())
        self._advance(action)

    def _advance(self, action: Action | None) -> None:
        """Step with ``action`` (None: keep the previous one) or end the race."""
        if time.monotonic() - self.last_heard > self.settings.client_timeout:
            log.warning(
                "client %s silent for %.0f s: dropped", self.client, self.settings.client_timeout
            )
            self.client = None
            return
        if self.race.finished(self.settings.max_ticks, self.settings.max_laps):
            self._send(SHUTDOWN)
            self.client = None
            self.races_ended += 1
            return
        self.race.tick(action or self.race.action)
        self._send(self.race.message())


def serve(settings: ScrSettings, parent_pid: int | None = None) -> None:
    """Run an SCR server until stopped (or the parent ``parent_pid`` dies)."""
    if parent_pid is not None:
        die_with_parent()
        if os.getppid() != parent_pid:
            return  # the parent died before we got going
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    _Serve(settings, parent_pid).run()


# --------------------------------------------------------------------------- parent side

_LIVE = ChildRegistry(lambda server: server.stop(timeout=1.0))


class ScrServer:
    """An SCR server process for the kit's car, started and stopped from Python.

    ``with ScrServer(track="track_b", port=0, vision=True) as s: env = s.client()``.
    Keywords are :class:`ScrSettings` fields; unknown ones are
    :class:`~environment.race.simulator.RaceConfig` fields
    (``speed_limit_kmh=None``). ``port=0`` picks a free port (:attr:`port`).
    """

    def __init__(self, startup_timeout: float = 120.0, **settings: Any) -> None:
        names = {f.name for f in dataclasses.fields(ScrSettings)}
        overrides = {k: settings.pop(k) for k in list(settings) if k not in names}
        overrides = {**settings.pop("race_overrides", {}), **overrides}
        self.settings = ScrSettings(**settings, race_overrides=overrides)
        self.startup_timeout = startup_timeout
        self.process: subprocess.Popen | None = None
        self.port: int | None = None
        self._log = None

    @property
    def host(self) -> str:
        return self.settings.host

    def start(self) -> ScrServer:
        """Start the process and wait (at most ``startup_timeout`` s) for its READY line."""
        if self.alive():
            return self
        # Kept open after stop() so log_text() still reads it; closed with the object.
        self._log = tempfile.TemporaryFile()  # noqa: SIM115
        self.process = spawn_module(
            "environment.race.scr.server",
            [*_arguments(self.settings), "--parent", str(os.getpid())],
            env_defaults={"OMP_NUM_THREADS": "1"},
            stdout=subprocess.PIPE,
            stderr=self._log,
        )
        _LIVE.add(self)
        try:
            line = read_ready_line(
                self.process, self.startup_timeout, "SCR server", self.log_text, ServerError
            )
        except ServerError:
            self.stop()
            raise
        self.port = int(line.rsplit(":", 1)[1])
        return self

    def alive(self) -> bool:
        """Whether the server process is running."""
        return self.process is not None and self.process.poll() is None

    def log_text(self) -> str:
        """What the server has logged (its stderr) so far."""
        if self._log is None:
            return ""
        self._log.flush()
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def stop(self, timeout: float = 3.0) -> None:
        """Terminate the server (kill it if it does not exit); never leaves it running."""
        if self.process is None:
            return
        if self.process.poll() is None:
            end_process(self.process, timeout, wait_first=False)
        if self.process.stdout is not None:
            self.process.stdout.close()
        _LIVE.discard(self)

    def client(self, **kwargs: Any):
        """A :class:`~environment.race.scr.client.ScrRaceEnv` on this server (vision as served)."""

        if self.port is None:
            raise ServerError("SCR server not started; use `with ScrServer() as s:` or start()")
        kwargs.setdefault("vision", self.settings.vision)
        return ScrRaceEnv(host=self.host, port=self.port, **kwargs)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ScrServerPool:
    """SCR servers side by side, one per entry of ``tracks``, on consecutive ports.

    The first binds ``port`` (3001 as in TORCS), the next ``port + 1``, and so
    on; ``port=0`` gives each a free port instead (for tests)."""

    def __init__(self, tracks: Sequence[str], port: int = 3001, **settings: Any) -> None:
        if not tracks:
            raise ValueError("an SCR server pool needs at least one track")
        self.servers = [
            ScrServer(track=t, port=port + i if port else 0, **settings)
            for i, t in enumerate(tracks)
        ]

    def start(self) -> ScrServerPool:
        try:
            for s in self.servers:
                s.start()
        except Exception:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for s in self.servers:
            s.stop()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _arguments(settings: ScrSettings) -> list[str]:
    args = ["--host", settings.host, "--port", str(settings.port), "--track", settings.track]
    args += ["--timing", settings.timing, "--action-timeout", str(settings.action_timeout)]
    args += ["--client-timeout", str(settings.client_timeout)]
    args += ["--config", json.dumps(settings.race_overrides)]
    for flag, value in (
        ("--max-ticks", settings.max_ticks),
        ("--max-laps", settings.max_laps),
        ("--races", settings.races),
    ):
        if value is not None:
            args += [flag, str(value)]
    return args + (["--vision"] if settings.vision else [])


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="SCR (TORCS) server for the kit's race car")
    defaults = ScrSettings()
    parser.add_argument("--host", default=defaults.host, help="interface to bind (loopback)")
    parser.add_argument("--port", type=int, default=defaults.port, help="UDP port (0: free)")
    parser.add_argument("--track", default=defaults.track, help="kit track to race on")
    parser.add_argument("--vision", action="store_true", help="send the 64x64 view as img")
    parser.add_argument("--timing", choices=TIMINGS, default=defaults.timing)
    parser.add_argument("--action-timeout", type=float, default=defaults.action_timeout)
    parser.add_argument("--client-timeout", type=float, default=defaults.client_timeout)
    parser.add_argument("--max-ticks", type=int, default=None, help="end a race after N ticks")
    parser.add_argument("--max-laps", type=int, default=None, help="end a race after N laps")
    parser.add_argument("--races", type=int, default=None, help="exit after N races")
    parser.add_argument("--config", default="{}", help="JSON RaceConfig overrides")
    parser.add_argument("--parent", type=int, default=None, help="exit when this pid dies")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="scr %(levelname)s: %(message)s")
    settings = ScrSettings(
        host=args.host,
        port=args.port,
        track=args.track,
        vision=args.vision,
        timing=args.timing,
        action_timeout=args.action_timeout,
        client_timeout=args.client_timeout,
        max_ticks=args.max_ticks,
        max_laps=args.max_laps,
        races=args.races,
        race_overrides=json.loads(args.config),
    )
    serve(settings, args.parent)


if __name__ == "__main__":
    main()
