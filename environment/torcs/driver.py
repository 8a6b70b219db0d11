"""A simple SCR driver: steering from ``angle`` and ``trackPos``, a target speed, a gearbox.

This is the "built-in car controller" of the kit's TORCS work: it drives the
car around the track for the training images (Section 7.2,
:mod:`environment.torcs.capture`) and is one of the drivers whose race signals
:mod:`environment.torcs.scale` measures. It reads only the sensor fields.

- steering: ``(angle - 0.5 trackPos) / 0.366519``, clipped to [-1, 1] (0.366519 rad is
  TORCS's full steering lock): it turns the car towards the track axis and onto it;
- throttle: 1 below ``target_kmh``, else 0; no brake;
- gears: the kit client's gearbox (:func:`environment.race.scr.client.shift_gear`).
"""

from __future__ import annotations

from dataclasses import dataclass

from environment.race.scr.client import shift_gear
from environment.race.scr.protocol import RESTART, SHUTDOWN
from environment.torcs.scr_client import ScrClient, parse_message

STEER_LOCK = 0.366519
"""Radians at the front wheels for steer = 1 (TORCS's ``steer lock`` of the car)."""


@dataclass
class SimpleDriver:
    """Lane keeping at a target speed; :meth:`act` maps parsed sensors to an action."""

    target_kmh: float = 60.0
    """Throttle is full below this speed and off above it."""
    steer_gain: float = 1.0
    axis_gain: float = 0.5
    """Weight of ``trackPos`` (distance from the axis) against ``angle``."""
    gear: int = 1

    def reset(self) -> None:
        self.gear = 1

    def act(self, fields: dict) -> tuple[float, float, int]:
        """(steer in [-1, 1], accel in [0, 1], gear) for one message's fields."""
        angle, pos = fields["angle"][0], fields["trackPos"][0]
        steer = self.steer_gain * (angle - self.axis_gain * pos) / STEER_LOCK
        steer = max(-1.0, min(1.0, steer))
        self.gear = shift_gear(self.gear, fields["rpm"][0])
        accel = 1.0 if fields["speedX"][0] < self.target_kmh else 0.0
        return steer, accel, self.gear


def drive(client: ScrClient, ticks: int, driver: SimpleDriver | None = None) -> dict:
    """Identify, then drive ``ticks`` robot steps with ``driver``; the last parsed sensors."""
    driver = driver or SimpleDriver()
    driver.reset()
    fields = parse_message(client.identify())
    for _ in range(int(ticks)):
        steer, accel, gear = driver.act(fields)
        reply = client.step(accel=accel, gear=gear, steer=steer)
        if reply in (RESTART, SHUTDOWN):
            break
        fields = parse_message(reply)
    return fields
