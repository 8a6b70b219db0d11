"""The compiled physics substeps of the pixel race (Sections 5.2 and 7.4), with numba.

:meth:`environment.race.simulator.RaceBatch.step` holds one action for
``physics_steps_per_control`` physics steps; :func:`physics_steps` runs them all
for every car in one call: the kinematic bicycle with its resistances, grip
limit and governor, the projection onto the centreline, the walls' bounce and
damage, and the distance along the track. As numpy array operations the 9
substeps of a control step cost about 1.2 ms whatever the batch, spent
launching a few hundred small operations, plus 8 us per car; here about
50 us (mostly the Python of :meth:`~environment.race.simulator.RaceBatch.step`)
plus 1.7 us per car (2-core AMD EPYC, ``benchmarks/race.py``).

**The same bits as the numpy code it replaces** (the kit up to commit
f1c319d): every value is computed with the same float64 operations in the same
order (no fused multiply-add: numba contracts none without ``fastmath``), the
ties of the nearest-segment search go to the first candidate as ``argmin``'s
do, and the cosine, sine and ``atan2`` are the C library's, which numpy's
float64 ``cos``, ``sin`` and ``angle(exp(1j * h))`` equal on this kit's CPUs
(checked on 2 million headings at numpy's AVX2 and baseline dispatch; a numpy
that dispatched other trigonometric kernels, e.g. SVML on AVX-512, could
differ from them in the last bit, as it could from itself across CPUs). The
steering's tangent is computed by numpy, once per control step.

**Row invariance**: a car's substeps read and write only its own row, and the
loop over cars is serial, so a car's race is the same whatever other cars
share its batch and whatever the thread count.

Compiled on first use and cached next to this file (``__pycache__``; numba's
user cache when that is read-only): in a fresh checkout the first step costs
about 1.5 s of compilation; a later process loads the machine code in a
fraction of a second.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit


class CarConstants(NamedTuple):
    """The constants of :func:`physics_steps`, from :class:`~environment.race.simulator.RaceConfig`."""

    dt: float
    """Physics step in seconds."""
    steps: int
    """Physics steps per control step."""
    thrust: float
    """Acceleration at action 1, m/s^2 (engine force / mass)."""
    road_resistance: float
    grass_resistance: float
    runoff_drag: float
    drag: float
    mass: float
    wheelbase: float
    max_lateral_accel: float
    radius: float
    bounce: float
    """1 + restitution: the share of the normal velocity taken away by a hit."""
    damage_gain: float
    """Damage per (m/s)^2 of normal velocity: damage per joule * m / 2."""
    speed_limit: float
    """Governor in m/s (``inf``: none)."""


@njit(cache=True)
def project_near(x, y, hint, window, track, car):
    """Arc length, lateral offset, segment and left normal of a position near segment ``hint``.

    The segments within ``window`` of the hint are searched; the nearest
    (the first of equals) wins. ``track`` = (points, tangents) of every
    track concatenated; ``car`` = (point base, point count, spacing, length).
    """
    points, tangents = track
    base, count, spacing, length = car
    best, best_err = -1, 0.0
    best_along = 0.0
    for offset in range(-window, window + 1):
        local = (hint + offset) % count
        k = local + base
        rx, ry = x - points[k, 0], y - points[k, 1]
        along = min(max(rx * tangents[k, 0] + ry * tangents[k, 1], 0.0), spacing)
        ex, ey = rx - along * tangents[k, 0], ry - along * tangents[k, 1]
        err = ex * ex + ey * ey
        if best < 0 or err < best_err:
            best, best_err, best_along = local, err, along
    k = best + base
    nx, ny = -tangents[k, 1], tangents[k, 0]
    d = (x - points[k, 0]) * nx + (y - points[k, 1]) * ny
    return _floor_mod(best * spacing + best_along, length), d, best, nx, ny


@njit(cache=True)
def _floor_mod(a, b):
    """``a mod b`` with the divisor's sign, as numpy's float ``mod``."""
    m = np.fmod(a, b)
    if m != 0:
        if (b < 0) != (m < 0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@njit(cache=True)
def _sign(v):
    """numpy's ``sign`` of a float: -1, 0 or 1 (0 for both zeros)."""
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)


@njit(cache=True)
def _speed(v, accel, on_grass, k):
    """Speed after one physics step of engine, resistances and governor."""
    crr = k.grass_resistance if on_grass else k.road_resistance
    v = v + accel * k.thrust * k.dt
    runoff = k.runoff_drag if on_grass else 0.0
    resist = (crr * 9.81 + k.drag * v * v / k.mass + runoff * abs(v)) * k.dt
    v = _sign(v) * max(abs(v) - resist, 0.0)
    return min(max(v, -k.speed_limit), k.speed_limit)


@njit(cache=True)
def _bounce(x, y, heading, v, d, nx, ny, wall, k):
    """A car beyond its wall: put back against it, normal speed reversed with restitution.

    Returns the new x, y, speed and the normal speed into the wall (> 0 on a hit).
    """
    side = _sign(d)
    out_x, out_y = side * nx, side * ny  # unit normal pointing into the wall
    excess = abs(d) - wall
    x -= excess * out_x
    y -= excess * out_y
    facing = math.cos(heading) * out_x + math.sin(heading) * out_y
    v_normal = v * facing
    if v_normal > 0:
        v = v * (1.0 - k.bounce * (facing * facing))
    return x, y, v, v_normal


@njit(cache=True)
def physics_steps(state, hits, lanes, track, controls, k):
    """``k.steps`` physics steps of every car, in place (Sections 5.2 and 7.4).

    ``state`` (N, 10) float64 per car: x, y, heading, speed, distance, damage,
    max speed, arc length, lateral offset, segment. ``hits`` (N,) int64 counts
    the physics steps with a wall impact. ``lanes`` (N, 6) float64 per car:
    point base, point count, spacing, lap length, half width, wall offset of
    its track. ``controls`` (N, 2): acceleration and the tangent of the front
    wheels' angle.
    """
    for n in range(state.shape[0]):
        row, lane = state[n], lanes[n]
        car = (int(lane[0]), int(lane[1]), lane[2], lane[3])
        for _ in range(k.steps):
            hits[n] += _step_car(row, lane, car, track, controls[n, 0], controls[n, 1], k)


@njit(cache=True)
def _step_car(row, lane, car, track, accel, tan_delta, k):
    """One physics step of one car (a row of :func:`physics_steps`' state); 1 on an impact."""
    x, y, heading, v = row[0], row[1], row[2], row[3]
    length, half_width, wall = lane[3], lane[4], lane[5] - k.radius
    v = _speed(v, accel, abs(row[8]) > half_width, k)
    yaw_rate = v * tan_delta / k.wheelbase
    max_yaw = k.max_lateral_accel / max(abs(v), 1e-3)
    yaw_rate = min(max(yaw_rate, -max_yaw), max_yaw)
    mid = heading + 0.5 * yaw_rate * k.dt
    x = x + v * math.cos(mid) * k.dt
    y = y + v * math.sin(mid) * k.dt
    heading = heading + yaw_rate * k.dt
    heading = math.atan2(math.sin(heading), math.cos(heading))
    s, d, seg, nx, ny = project_near(x, y, int(row[9]), 3, track, car)
    hit = 0
    if abs(d) > wall:
        x, y, v, v_normal = _bounce(x, y, heading, v, d, nx, ny, wall, k)
        into = max(v_normal, 0.0)
        row[5] += k.damage_gain * (into * into)
        hit = 1 if into > 0 else 0
        s, d, seg, nx, ny = project_near(x, y, seg, 3, track, car)
    ds = s - row[7]
    if ds > length / 2:
        ds -= length
    elif ds < -length / 2:
        ds += length
    row[0], row[1], row[2], row[3] = x, y, heading, v
    row[4] += ds
    row[6] = max(row[6], abs(v))
    row[7], row[8], row[9] = s, d, seg
    return hit
