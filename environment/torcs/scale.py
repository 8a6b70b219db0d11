"""Section 7.5's scale question on the real TORCS: the race signals over the first N robot steps.

The thesis scores a race by ``distance - 0.003 damage + 0.2 max_velocity - 100 c``
over "500 time steps, or approximately 11 seconds", with the car limited to
10 km/h (Section 7.4), and reports a best of 330.7. This module measures the
terms on TORCS 1.3.7, for N = 500 robot steps (10 s at TORCS's 0.02 s robot
period; 10.5 s of simulated time, as about 5 % of periods are 11 physics
steps) and N = 550 ("approximately 11 seconds"), with and without a client-side
10 km/h limit. It returns plain dicts and computes no fitness.

Drivers:

- ``"simple"``: the kit's :class:`~environment.torcs.driver.SimpleDriver` over SCR (60 km/h
  target). The limit is the one of ``ScrRaceEnv(speed_limit_kmh=10)``: no
  throttle at or above 10 km/h.
- ``"MODULE:INDEX"``, e.g. ``"inferno:3"`` or ``"bt:2"``: TORCS's own robot drives the
  kit's car (the same car1-trb1) through the kit robot's pass-through mode: the
  robot module is loaded and called as the race engine would call it, and the
  kit's robot sends the car's state and the robot's commands over SCR at every
  robot step. A race driven so is the race the robot drives alone (the same
  lap time to 1 ms: ``tests/test_torcs.py``). The limit caps the robot's
  throttle (SCR ``accelmax 0``) at or above 10 km/h.

Per step N, the summary holds ``distance`` (distRaced(N) - distRaced(0), m),
``dist_raced`` and ``dist_from_start`` (TORCS's own, m; the grid is 25 m before
the line), ``damage`` (TORCS's damage points), ``max_speed_kmh`` / ``max_speed_ms``
(largest ``|speedX|`` over messages 0..N), ``time`` (s), ``off_track`` and the
control change of the (steering, throttle) commands: ``control_change_sum`` (the sum
over steps of the mean absolute change of the two), ``control_change_mean``
(that sum / N, as ``ScrRaceEnv``'s ``info["control_change"]``) and the same
sampled every 10 robot steps, the thesis's 5 Hz control rate (``..._5hz``). The
driver's commands are used (before the limit), as ``ScrRaceEnv`` uses the
policy's action; ``applied_control_change_mean`` is that of the commands after it.

    python -m environment.torcs.scale [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from environment.race.scr.protocol import RESTART, SHUTDOWN
from environment.torcs.driver import SimpleDriver
from environment.torcs.installation import DEFAULT_TRACK, MIRROR_TRACK
from environment.torcs.instance import TorcsInstance
from environment.torcs.race_file import GRID_DISTANCE
from environment.torcs.runs import TorcsSettings
from environment.torcs.scr_client import ScrClient, parse_message

SIMPLE = "simple"
DRIVERS = (SIMPLE, "inferno:3", "bt:2")
"""The kit's simple driver and two TORCS robots whose index drives the kit's car (car1-trb1)."""
TRACKS = (DEFAULT_TRACK[0], MIRROR_TRACK)
STEPS = (500, 550)
"""500 robot steps (10 s at 0.02 s) and 550 (about 11 s)."""
SPEED_LIMIT_KMH = 10.0
"""The thesis's velocity limit (Section 7.4)."""
CONTROL_EVERY = 10
"""Robot steps per control step at 5 Hz (0.2 s / 0.02 s)."""
BASE_PORT = 3950

_RECORDED = ("time", "distRaced", "distFromStart", "damage", "speedX", "trackPos")


def _robot_commands(fields: dict) -> tuple[float, float]:
    """A TORCS robot's (steer, throttle) as the simulator applies them (clipped)."""
    steer = min(max(fields["steerCmd"][0], -1.0), 1.0)
    return steer, min(max(fields["accelCmd"][0], 0.0), 1.0)


def _drive_and_record(
    client: ScrClient, driver: str, steps: int, limit: float | None, target_kmh: float
) -> dict[str, list[float]]:
    record: dict[str, list[float]] = {k: [] for k in (*_RECORDED, "steer", "accel", "applied")}
    simple = SimpleDriver(target_kmh=target_kmh) if driver == SIMPLE else None
    fields = parse_message(client.identify())
    for k in range(steps + 1):
        for name in _RECORDED:
            record[name].append(fields[name][0])
        if k == steps:
            break
        limited = limit is not None and fields["speedX"][0] >= limit
        if simple is not None:
            steer, accel, gear = simple.act(fields)
            applied = 0.0 if limited else accel
            reply = client.step(accel=applied, gear=gear, steer=steer)
        else:
            steer, accel = _robot_commands(fields)
            applied = 0.0 if limited else accel
            reply = client.step(accelmax=0.0 if limited else 1.0)
        record["steer"].append(steer)
        record["accel"].append(accel)
        record["applied"].append(applied)
        if reply in (RESTART, SHUTDOWN):
            raise RuntimeError(f"the race ended after {k + 1} of {steps} steps: {reply}")
        fields = parse_message(reply)
    return record


def record_race(
    driver: str = SIMPLE,
    track: str = DEFAULT_TRACK[0],
    steps: int = max(STEPS),
    speed_limit_kmh: float | None = None,
    port: int = BASE_PORT,
    target_kmh: float = 60.0,
    grid_distance: float = GRID_DISTANCE,
) -> dict:
    """One race of ``steps`` robot steps on TORCS (text mode); the per-step record.

    ``driver`` is ``"simple"`` or ``"MODULE:INDEX"`` (a TORCS robot, pass-through).
    Returns ``{"driver", "track", "speed_limit_kmh", "steps", "signals"}``, where
    ``signals`` maps ``time``, ``distRaced``, ``distFromStart``, ``damage``, ``speedX``
    and ``trackPos`` to lists of ``steps + 1`` values (message 0 at t = 0, message k
    after k robot steps), and ``steer``, ``accel`` (the driver's commands) and
    ``applied`` (the throttle after the limit) to lists of ``steps`` values."""
    settings = TorcsSettings(
        track=track,
        driver=None if driver == SIMPLE else driver,
        grid_distance=grid_distance,
        action_timeout=5.0,
    )
    with TorcsInstance(port, settings), ScrClient(port, timeout=20) as client:
        signals = _drive_and_record(client, driver, int(steps), speed_limit_kmh, target_kmh)
        client.step(meta=1)
    return {
        "driver": driver,
        "track": track,
        "speed_limit_kmh": speed_limit_kmh,
        "steps": int(steps),
        "signals": signals,
    }


def _change(steer: np.ndarray, accel: np.ndarray) -> float:
    """Sum over successive commands of the mean absolute change of (steer, throttle)."""
    if steer.size < 2:
        return 0.0
    return float(((np.abs(np.diff(steer)) + np.abs(np.diff(accel))) / 2).sum())


def summarise(record: dict, n: int) -> dict:
    """The race signals after the first ``n`` robot steps of a :func:`record_race` record."""
    s = record["signals"]
    if not 1 <= n <= len(s["steer"]):
        raise ValueError(f"n must be in [1, {len(s['steer'])}] (the steps recorded), got {n}")
    dist = np.asarray(s["distRaced"][: n + 1])
    steer, accel = np.asarray(s["steer"][:n]), np.asarray(s["accel"][:n])
    applied = np.asarray(s["applied"][:n])
    sampled = slice(0, n, CONTROL_EVERY)
    change, change_5hz = _change(steer, accel), _change(steer[sampled], accel[sampled])
    max_speed = float(np.abs(s["speedX"][: n + 1]).max())
    return {
        "driver": record["driver"],
        "track": record["track"],
        "speed_limit_kmh": record["speed_limit_kmh"],
        "steps": n,
        "time": float(s["time"][n]),
        "distance": float(dist[-1] - dist[0]),
        "dist_raced": float(dist[-1]),
        "dist_from_start": float(s["distFromStart"][n]),
        "damage": float(s["damage"][n]),
        "max_speed_kmh": max_speed,
        "max_speed_ms": max_speed / 3.6,
        "off_track": bool(np.any(np.abs(s["trackPos"][: n + 1]) > 1.0)),
        "control_change_sum": change,
        "control_change_mean": change / n,
        "control_change_sum_5hz": change_5hz,
        "control_change_mean_5hz": change_5hz / len(range(0, n, CONTROL_EVERY)),
        "applied_control_change_mean": _change(steer, applied) / n,
    }


def measure_scale(
    drivers: Sequence[str] = DRIVERS,
    tracks: Sequence[str] = TRACKS,
    steps: Sequence[int] = STEPS,
    speed_limits: Sequence[float | None] = (None, SPEED_LIMIT_KMH),
    port: int = BASE_PORT,
) -> list[dict]:
    """:func:`summarise` rows for every driver, track, speed limit and N (Section 7.5).

    One text-mode race per (driver, track, limit), ``max(steps)`` robot steps
    long, about 0.1 s each; the rows are in that order, then by N."""
    rows = []
    for driver in drivers:
        for track in tracks:
            for limit in speed_limits:
                record = record_race(driver, track, max(steps), limit, port)
                rows += [summarise(record, n) for n in steps]
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Section 7.5's race signals on TORCS.")
    p.add_argument("--json", type=Path, help="also write the rows to this file")
    p.add_argument("--port", type=int, default=BASE_PORT)
    args = p.parse_args(argv)
    rows = measure_scale(port=args.port)
    print(
        f"{'driver':10} {'track':17} {'limit':>5} {'N':>4} {'time':>6} {'distance':>9} "
        f"{'damage':>6} {'vmax km/h':>9} {'c mean':>8} {'c 5Hz':>7}"
    )
    for r in rows:
        limit = "-" if r["speed_limit_kmh"] is None else f"{r['speed_limit_kmh']:g}"
        print(
            f"{r['driver']:10} {r['track']:17} {limit:>5} {r['steps']:4d} {r['time']:6.2f} "
            f"{r['distance']:9.2f} {r['damage']:6.0f} {r['max_speed_kmh']:9.2f} "
            f"{r['control_change_mean']:8.4f} {r['control_change_mean_5hz']:7.4f}"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
