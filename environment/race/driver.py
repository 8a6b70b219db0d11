"""Built-in driver steering from the true car state (Section 7.2).

Like the TORCS robot the thesis used to capture its CNN training images, this
driver knows where the car is: it follows the centreline by pure pursuit
(steer towards the centreline point ``lookahead`` metres ahead) and holds a
target speed. It works on a whole :class:`RaceBatch` at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from environment.race.simulator import KMH, CarParams, RaceBatch
from environment.race.tracks import Track


@dataclass(frozen=True)
class PurePursuitDriver:
    """Pure-pursuit centreline follower (the built-in robot of Section 7.2)."""

    lookahead: float = 5.0
    """Distance ahead along the centreline of the point steered at, in metres."""
    target_speed_kmh: float = 12.0
    """Speed the driver asks for, in km/h (above the 10 km/h governor: full throttle)."""
    speed_gain: float = 0.5
    """Acceleration per km/h below the target speed."""

    def act(self, batch: RaceBatch) -> np.ndarray:
        """(N, 2) actions (steering, acceleration) for every car of ``batch``."""
        actions = np.empty((batch.num_cars, 2))
        s = batch.signals()["arc_length"]
        speed_kmh = np.abs(batch.speed) * KMH
        for k, track in enumerate(batch.tracks):
            g = batch._groups[k]
            actions[g] = self.act_on(track, batch.pose[g], s[g], speed_kmh[g], batch.config.car)
        return actions

    def act_on(
        self,
        track: Track,
        pose: np.ndarray,
        arc_length: np.ndarray,
        speed_kmh: np.ndarray,
        car: CarParams | None = None,
    ) -> np.ndarray:
        """(N, 2) actions of cars on ``track`` at ``pose`` (N, 3), arc length and speed (N,).

        The state need not come from a :class:`RaceBatch`: through SCR it is
        :func:`environment.race.scr.sensors.pose_from_sensors`."""
        car = car or CarParams()
        pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
        target, _ = track.point_at(np.asarray(arc_length, dtype=np.float64) + self.lookahead)
        rel = target - pose[:, :2]
        h = pose[:, 2]
        fwd = rel[:, 0] * np.cos(h) + rel[:, 1] * np.sin(h)
        left = -rel[:, 0] * np.sin(h) + rel[:, 1] * np.cos(h)
        alpha = np.arctan2(left, fwd)
        dist = np.hypot(fwd, left)
        delta = np.arctan2(2 * car.wheelbase * np.sin(alpha), dist)
        steer = delta / np.radians(car.max_steer_deg)
        speed_kmh = np.asarray(speed_kmh, dtype=np.float64)
        accel = np.clip(self.speed_gain * (self.target_speed_kmh - speed_kmh), 0.0, 1.0)
        return np.stack([np.clip(steer, -1.0, 1.0), accel], axis=1)
