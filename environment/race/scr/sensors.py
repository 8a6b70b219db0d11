"""The SCR sensor readings of one kit car, from the kit's car model and track geometry.

:func:`car_sensors` turns the state of a one-car
:class:`~environment.race.simulator.RaceBatch` into the fields of an SCR
sensor message; :func:`pose_from_sensors` goes back from ``distFromStart``,
``trackPos`` and ``angle`` to the car's pose on a known kit track (how the
built-in driver drives through SCR). Which fields are measured and which are
constants of :class:`ScrCarModel` is listed in ``environment/race/README.md``
(section "SCR protocol").

Conventions (TORCS's): angles of rangefinders are degrees, positive to the
right of the car's axis; ``angle`` is the track axis's direction minus the
car's heading, so it is positive when the car points to the right of the
axis; ``trackPos`` is +1 at the left edge and -1 at the right edge.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from environment.race.simulator import KMH, RaceBatch
from environment.race.tracks import Track

FOCUS_OFFSETS = (-2.0, -1.0, 0.0, 1.0, 2.0)
"""Directions of the five focus rays around the focus direction, degrees."""


@dataclass(frozen=True)
class ScrCarModel:
    """What SCR reports that the kit's car model does not have: a drivetrain and constants."""

    wheel_radius: float = 0.3
    """Wheel radius in metres (``wheelSpinVel`` = speed / radius: the model has no slip)."""
    gear_ratios: tuple[float, ...] = (3.6, 2.2, 1.6, 1.25, 1.0, 0.85)
    """Ratios of gears 1-6 of the automatic gearbox (``gear`` and ``rpm``)."""
    final_drive: float = 4.0
    """Final drive ratio."""
    idle_rpm: float = 1000.0
    """Engine speed at rest, rpm."""
    shift_rpm: float = 7000.0
    """The automatic gearbox picks the lowest gear whose engine speed stays below this."""
    redline_rpm: float = 8000.0
    """Highest reported rpm."""
    fuel: float = 50.0
    """Litres in the tank (constant: the kit's car burns none)."""
    z: float = 0.35
    """Height of the centre of mass above the track, m (constant: flat track, no suspension)."""
    max_range: float = 200.0
    """Range of the rangefinders, m; also ``opponents`` when there is none."""


def automatic_gear(speed_ms: float, model: ScrCarModel = ScrCarModel()) -> int:
    """Gear 1-6 of the automatic gearbox at ``speed_ms`` (forward speed, m/s)."""
    wheel_rpm = abs(speed_ms) / model.wheel_radius * 60 / (2 * np.pi)
    for gear, ratio in enumerate(model.gear_ratios, start=1):
        if wheel_rpm * ratio * model.final_drive < model.shift_rpm:
            return gear
    return len(model.gear_ratios)


def engine_rpm(speed_ms: float, gear: int, model: ScrCarModel = ScrCarModel()) -> float:
    """Engine speed in gear ``gear`` (idle when not in a forward gear), rpm."""
    if gear < 1:
        return model.idle_rpm
    wheel_rpm = abs(speed_ms) / model.wheel_radius * 60 / (2 * np.pi)
    rpm = wheel_rpm * model.gear_ratios[gear - 1] * model.final_drive
    return float(min(max(rpm, model.idle_rpm), model.redline_rpm))


def rangefinders(
    track: Track, pose: np.ndarray, angles_deg: Sequence[float], max_range: float = 200.0
) -> np.ndarray:
    """Distances (m) from the car to the asphalt edge along ``angles_deg`` (positive right)."""
    directions = pose[2] - np.radians(np.asarray(angles_deg, dtype=np.float64))
    unit = np.stack([np.cos(directions), np.sin(directions)], axis=1)
    return track.edge_distances(pose[:2], unit, max_range)


@dataclass(frozen=True)
class LapClock:
    """Lap count and lap times of a race, in seconds of simulated time."""

    laps: int = 0
    """Laps completed."""
    current_lap_time: float = 0.0
    last_lap_time: float = 0.0


def car_sensors(
    batch: RaceBatch,
    clock: LapClock,
    angles_deg: Sequence[float],
    focus_deg: float = 0.0,
    drive: bool = True,
    model: ScrCarModel = ScrCarModel(),
) -> dict[str, object]:
    """The SCR sensor fields of car 0 of ``batch`` (a one-car race), in message order.

    ``drive`` is False while the client asks for neutral or reverse (the
    reported gear is then 0). The extra field ``lap`` is the number of laps
    completed."""
    track = batch.tracks[batch.track_index[0]]
    pose = batch.pose[0]
    sig = batch.signals()
    s = float(sig["arc_length"][0])
    half_width = track.width / 2
    track_pos = float(sig["lateral_offset"][0]) / half_width
    _, tangent = track.point_at(np.array([s]))
    axis = np.arctan2(tangent[0, 1], tangent[0, 0])
    speed = float(batch.speed[0])
    on_track = abs(track_pos) <= 1.0
    if on_track:
        rays = np.concatenate([angles_deg, np.asarray(FOCUS_OFFSETS) + focus_deg])
        track_rays, focus_rays = np.split(
            rangefinders(track, pose, rays, model.max_range), [len(angles_deg)]
        )
    else:
        track_rays = np.full(len(angles_deg), -1.0)
        focus_rays = np.full(len(FOCUS_OFFSETS), -1.0)
    gear = automatic_gear(speed, model) if drive else 0
    return {
        "angle": float(np.angle(np.exp(1j * (axis - pose[2])))),
        "curLapTime": clock.current_lap_time,
        "damage": float(sig["damage"][0]),
        "distFromStart": s,
        "distRaced": float(sig["distance"][0]),
        "focus": focus_rays,
        "fuel": model.fuel,
        "gear": gear,
        "lastLapTime": clock.last_lap_time,
        "opponents": np.full(36, model.max_range),
        "racePos": 1,
        "rpm": engine_rpm(speed, gear, model),
        "speedX": speed * KMH,
        "speedY": 0.0,
        "speedZ": 0.0,
        "track": track_rays,
        "trackPos": track_pos,
        "wheelSpinVel": np.full(4, speed / model.wheel_radius),
        "z": model.z,
        "lap": clock.laps,
    }


def pose_from_sensors(track: Track, sensors: Mapping[str, object]) -> np.ndarray:
    """The car's pose ``(x, y, heading)`` on kit track ``track`` from its SCR sensors.

    The inverse of :func:`car_sensors` for ``distFromStart``, ``trackPos`` and
    ``angle`` (exact up to float rounding)."""
    s = np.array([float(sensors["distFromStart"])])
    point, tangent = track.point_at(s)
    normal = np.array([-tangent[0, 1], tangent[0, 0]])
    xy = point[0] + float(sensors["trackPos"]) * track.width / 2 * normal
    heading = np.arctan2(tangent[0, 1], tangent[0, 0]) - float(sensors["angle"])
    return np.array([xy[0], xy[1], np.angle(np.exp(1j * heading))])
