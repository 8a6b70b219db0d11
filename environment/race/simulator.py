"""Batched car physics and race signals (Sections 5.2, 7.4 and 7.5).

:class:`RaceBatch` simulates N cars at once, each on its own track: a control
step is one compiled loop over the cars for the physics
(:mod:`environment.race.physics`) and one for the frames
(:mod:`environment.race.draw`), with no Python loop over cars. It is the fast
API the genetic algorithm uses directly::

    batch = RaceBatch(["track_a", "track_b"] * 96)
    obs = batch.reset(seed=0)                      # (N, 64, 64) uint8
    obs, signals = batch.step(actions)             # actions (N, 2): steering, acceleration
    signals = batch.signals()                      # measurements, (N,) each

The world reports measurements only; the GA's Section 7.5 objective made from
them is :func:`thesis_lib.policy_search.race_objective.race_fitness`, and the envs' default reward
is :mod:`environment.race.reward`.

Timing (Section 7.4): the physics step is ``physics_dt = 0.022`` s; one
control step repeats the action for ``physics_steps_per_control = 9`` physics
steps (0.198 s, i.e. the 5 Hz control rate rounded to whole physics steps).

Car model: a kinematic bicycle with mass, engine force, rolling resistance and
aerodynamic drag, a grip limit on lateral acceleration and a speed governor
(10 km/h by default, Section 7.4). There is no brake and no reverse gear
(acceleration lies in [0, 1]); the car slows by friction.

Walls stand on both sides of the track at ``Track.wall_offset``. After every
physics step a car whose body would cross a wall is put back against it, its
velocity component into the wall is reversed with restitution, and its
``damage`` grows with the kinetic energy of that normal component (TORCS-like:
a harder hit costs more). A car therefore never passes through a wall.

Signals per car (:meth:`RaceBatch.signals`):

* ``distance`` -- metres travelled along the centreline in the driving
  direction (negative when driving backwards), summed over physics steps;
* ``damage`` -- accumulated collision damage (points);
* ``max_velocity`` -- highest speed reached, in km/h;
* ``control_change`` -- ``c`` of Section 7.5, the cumulative difference of
  successive control signals *per control step*:
  ``c = (1/K) sum_{k=1}^{K-1} (|steer_k - steer_{k-1}| + |accel_k - accel_{k-1}|) / 2``
  over the K control steps so far (actions after clipping). The plain sum
  (``control_change_sum``) is also reported; with weight 100 the plain sum
  would cost a smooth lap-driving controller hundreds of points (steering
  alone varies by several units per lap), making the thesis's ~300 fitness
  unreachable, so the fitness uses the per-step mean;
* ``off_track`` -- whether the car centre is off the asphalt now;
* ``speed`` -- current speed in km/h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from environment.race.physics import CarConstants, physics_steps
from environment.race.render import CameraConfig, Renderer
from environment.race.tracks import Track, get_track

KMH = 3.6  # km/h per m/s

STATE = (
    "x",
    "y",
    "heading",
    "speed",
    "distance",
    "damage",
    "max_speed",
    "arc_length",
    "lateral_offset",
    "segment",
)
"""Columns of a :class:`RaceBatch`'s per-car state (the layout
:func:`environment.race.physics.physics_steps` steps)."""


@dataclass(frozen=True)
class CarParams:
    """Physical constants of the car (Section 5.2)."""

    mass: float = 1000.0
    """Mass in kg."""
    engine_force: float = 4000.0
    """Driving force at full acceleration (action 1.0), in newtons."""
    rolling_resistance: float = 0.015
    """Rolling-resistance coefficient on asphalt (force = coefficient * m * g)."""
    grass_resistance: float = 0.08
    """Rolling-resistance coefficient off the asphalt."""
    runoff_drag: float = 2.3
    """Extra speed-proportional drag off the asphalt, in 1/s (deceleration = runoff_drag * v).

    The run-off between the asphalt and the walls (grass, and gravel on the outside
    of turns) works like a gravel trap: at full throttle the car tops out near
    5 km/h there instead of the 10 km/h governor, so leaving the track costs
    distance. TORCS's run-off surfaces slow a car down too; without this term a
    governed car would lose nothing off the asphalt (its 4 m/s^2 engine beats any
    plain rolling resistance), and evolution would have no reason to keep a car on
    the road. ``0`` makes the run-off cost nothing at the governor speed."""
    drag: float = 2.0
    """Aerodynamic drag in N / (m/s)^2."""
    wheelbase: float = 2.6
    """Distance between the axles in metres."""
    max_steer_deg: float = 25.0
    """Front-wheel angle at steering +-1, in degrees (positive steering turns left)."""
    max_lateral_accel: float = 9.0
    """Grip limit on lateral acceleration in m/s^2 (friction circle of the tyres)."""
    radius: float = 1.0
    """Collision radius of the car body in metres (half its width plus clearance)."""
    restitution: float = 0.3
    """Fraction of the normal speed kept (reversed) when bouncing off a wall."""
    damage_per_joule: float = 0.05
    """Damage points per joule of kinetic energy in the velocity normal to the wall."""


@dataclass(frozen=True)
class RaceConfig:
    """Timing and limits of a race (Sections 7.4 and 7.5)."""

    physics_dt: float = 0.022
    """Physics time step in seconds (TORCS's 0.022 s, Section 7.4)."""
    physics_steps_per_control: int = 9
    """Physics steps per control step; 9 x 0.022 s = 0.198 s, the 5 Hz control rate."""
    speed_limit_kmh: float | None = 10.0
    """Velocity limit in km/h (Section 7.4); ``None`` turns it off."""
    episode_steps: int = 500
    """Episode length, counted in ``episode_unit``."""
    episode_unit: str = "control"
    """``"control"`` (5 Hz steps, the default) or ``"physics"`` (0.022 s steps).

    Section 7.5 says 500 steps of 0.022 s (11 s), but at 10 km/h that allows at
    most ~31 m, while the thesis's fitness values (~300) need ~300 m: 500
    control steps at 5 Hz (99 s, up to ~275 m at 10 km/h) fit them
    (the 2016 code; README). Hence the default.
    """
    image_size: int = 64
    """Side of the observation in pixels (Figure 5.1b)."""
    supersample: int = 1
    """Supersampling factor of the fast observation renderer (1 = one ray per pixel)."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera of the driver's view."""
    car: CarParams = field(default_factory=CarParams)
    """Car constants."""

    @property
    def control_dt(self) -> float:
        """Seconds per control step."""
        return self.physics_dt * self.physics_steps_per_control

    @property
    def episode_control_steps(self) -> int:
        """Episode length in control steps (physics-unit lengths are rounded up)."""
        if self.episode_unit == "control":
            return int(self.episode_steps)
        if self.episode_unit == "physics":
            return -(-int(self.episode_steps) // self.physics_steps_per_control)
        raise ValueError(f"episode_unit must be 'control' or 'physics', got {self.episode_unit!r}")


class RaceBatch:
    """N cars racing at once, each on its own track (Chapter 5; the GA's fast path).

    ``tracks`` lists a track (name or :class:`Track`) per car. ``reset`` puts
    every car exactly on its starting line (no countdown, Section 5.3.1);
    ``step`` applies one control step.
    """

    def __init__(self, tracks, config: RaceConfig | None = None) -> None:
        self.config = config or RaceConfig()
        track_objs = [get_track(t) for t in tracks]
        if not track_objs:
            raise ValueError("RaceBatch needs at least one car (an empty track list was given)")
        names: list[str] = []
        unique: list[Track] = []
        for t in track_objs:
            if t.name not in names:
                names.append(t.name)
                unique.append(t)
        self.tracks = unique
        self.track_index = np.array([names.index(t.name) for t in track_objs], dtype=np.int64)
        self.num_cars = len(track_objs)
        self.renderer = Renderer(unique, self.config.camera)
        self._groups = [np.nonzero(self.track_index == k)[0] for k in range(len(unique))]
        # All centrelines concatenated, so one projection serves every car whatever its track.
        sizes = np.array([len(t.points) for t in unique])
        bases = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._centrelines = (
            np.ascontiguousarray(np.concatenate([t.points for t in unique])),
            np.ascontiguousarray(np.concatenate([t.tangents for t in unique])),
        )
        per_track = [
            (base, size, t.spacing, t.length, t.width / 2, t.wall_offset)
            for base, size, t in zip(bases, sizes, unique)
        ]
        self._lanes = np.array(per_track, dtype=np.float64)[self.track_index]
        self._constants = car_constants(self.config)
        self.reset()

    # ------------------------------------------------------------------ state

    pose = property(lambda self: self._state[:, 0:3], doc="(N, 3) x, y (m) and heading (rad).")
    speed = property(lambda self: self._state[:, 3], doc="(N,) m/s along the heading.")
    distance = property(lambda self: self._state[:, 4], doc="(N,) m along the centreline.")
    damage = property(lambda self: self._state[:, 5], doc="(N,) collision damage (points).")
    max_speed = property(lambda self: self._state[:, 6], doc="(N,) highest speed, m/s.")
    _s = property(lambda self: self._state[:, 7])  # arc length (m)
    _d = property(lambda self: self._state[:, 8])  # lateral offset (m, left positive)
    _seg = property(lambda self: self._state[:, 9].astype(np.int64))  # nearest segment

    def reset(
        self, seed: int | None = None, backwards=False, poses: np.ndarray | None = None
    ) -> np.ndarray:
        """All cars to their starting lines at rest; returns the first observations.

        The start is deterministic, so ``seed`` only exists for API symmetry
        (it is accepted and recorded). ``backwards`` (bool or (N,) bools)
        turns a car around on the line, facing against the driving direction;
        that is how a car drives backwards, since there is no reverse gear.
        ``poses`` (N, 3) of x, y, heading starts the cars there instead (a car
        aimed at a wall, or beside the asphalt), still at rest.
        """
        self.seed = seed
        back = np.broadcast_to(np.asarray(backwards, dtype=bool), (self.num_cars,))
        if poses is None:
            pose = np.zeros((self.num_cars, 3))
            for k, t in enumerate(self.tracks):
                pose[self._groups[k]] = t.start_pose
        else:
            pose = np.array(poses, dtype=np.float64).reshape(self.num_cars, 3)
        pose[back, 2] += np.pi
        pose[:, 2] = np.angle(np.exp(1j * pose[:, 2]))
        # One row per car, the columns of STATE; the physics kernel steps it in place.
        self._state = np.zeros((self.num_cars, len(STATE)))
        self._state[:, 0:3] = pose
        for k, t in enumerate(self.tracks):
            g = self._groups[k]
            s, d, seg, _ = t.project(pose[g, :2])
            self._state[g, 7], self._state[g, 8], self._state[g, 9] = s, d, seg
        self.control_change = np.zeros(self.num_cars)
        self.last_action = None
        self.control_steps = 0
        self.collisions = np.zeros(self.num_cars, dtype=np.int64)
        return self.observe()

    # ------------------------------------------------------------------ stepping

    def step(self, actions: np.ndarray, observe: bool = True) -> tuple[np.ndarray | None, dict]:
        """One control step: ``actions`` (N, 2) = (steering in [-1, 1], acceleration in [0, 1]).

        Values outside the ranges are clipped (as the thesis clips the RNN
        outputs, Section 7.4); NaN is refused. Returns ``(observations,
        signals)``; with ``observe=False`` no frame is drawn and the
        observations are ``None`` (for drivers that use the true state).
        The physics steps are :func:`environment.race.physics.physics_steps`.
        """
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_cars, 2):
            raise ValueError(
                f"actions must have shape ({self.num_cars}, 2) (steering, acceleration), got {a.shape}"
            )
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"action of car {bad[0]} is not finite: {a[bad[0]].tolist()}")
        a = np.stack([np.clip(a[:, 0], -1.0, 1.0), np.clip(a[:, 1], 0.0, 1.0)], axis=1)
        if self.last_action is not None:
            self.control_change += np.abs(a - self.last_action).mean(axis=1)
        self.last_action = a
        # The front wheels' angle is held for the control step, so its tangent is too.
        tan_delta = np.tan(a[:, 0] * np.radians(self.config.car.max_steer_deg))
        controls = np.ascontiguousarray(np.stack([a[:, 1], tan_delta], axis=1))
        # A copy: arrays handed out before (``pose``, ``speed``) keep the previous state.
        state = self._state.copy()
        physics_steps(
            state, self.collisions, self._lanes, self._centrelines, controls, self._constants
        )
        self._state = state
        self.control_steps += 1
        return (self.observe() if observe else None), self.signals()

    # ------------------------------------------------------------------ outputs

    def observe(self) -> np.ndarray:
        """(N, 64, 64) uint8 luminance frames of the driver's view (Figure 5.1b)."""
        cfg = self.config
        return self.renderer.render(
            self.pose, self.track_index, size=cfg.image_size, supersample=cfg.supersample
        )

    def render_full(self, size: int = 256) -> np.ndarray:
        """(N, size, size, 3) uint8 colour views at full resolution (Figure 5.1a)."""
        return self.renderer.render(self.pose, self.track_index, size=size, channels="rgb")

    def signals(self) -> dict:
        """Per-car race signals (see the module docstring for units)."""
        return {
            "distance": self.distance.copy(),
            "damage": self.damage.copy(),
            "max_velocity": self.max_speed * KMH,
            "speed": np.abs(self.speed) * KMH,
            "control_change": self.control_change / max(self.control_steps, 1),
            "control_change_sum": self.control_change.copy(),
            "off_track": np.abs(self._d) > self._lanes[:, 4],
            "lateral_offset": self._d.copy(),
            "arc_length": self._s.copy(),
            "collisions": self.collisions.copy(),
        }


def car_constants(config: RaceConfig) -> CarConstants:
    """The constants of :func:`environment.race.physics.physics_steps` for ``config``."""
    car = config.car
    limit = math.inf if config.speed_limit_kmh is None else config.speed_limit_kmh / KMH
    return CarConstants(
        dt=float(config.physics_dt),
        steps=int(config.physics_steps_per_control),
        thrust=float(car.engine_force / car.mass),
        road_resistance=float(car.rolling_resistance),
        grass_resistance=float(car.grass_resistance),
        runoff_drag=float(car.runoff_drag),
        drag=float(car.drag),
        mass=float(car.mass),
        wheelbase=float(car.wheelbase),
        max_lateral_accel=float(car.max_lateral_accel),
        radius=float(car.radius),
        bounce=float(1 + car.restitution),
        damage_gain=float(car.damage_per_joule * 0.5 * car.mass),
        speed_limit=float(limit),
    )
