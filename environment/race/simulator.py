"""Batched car physics and race signals (Sections 5.2, 7.4 and 7.5).

:class:`RaceBatch` simulates N cars at once, each on its own track, with numpy
array operations (no Python loop over cars). It is the fast API the genetic
algorithm uses directly::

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

from dataclasses import dataclass, field

import numpy as np

from environment.race.render import CameraConfig, Renderer
from environment.race.tracks import Track, get_track

KMH = 3.6  # km/h per m/s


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
        self._lengths = np.array([t.length for t in unique])[self.track_index]
        self._half_width = np.array([t.width / 2 for t in unique])[self.track_index]
        self._wall = np.array([t.wall_offset for t in unique])[self.track_index]
        self._groups = [np.nonzero(self.track_index == k)[0] for k in range(len(unique))]
        # All centrelines concatenated, so one projection serves every car whatever its track.
        sizes = np.array([len(t.points) for t in unique])
        bases = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self._all_points = np.concatenate([t.points for t in unique])
        self._all_tangents = np.concatenate([t.tangents for t in unique])
        self._n_points = sizes[self.track_index][:, None]
        self._point_base = bases[self.track_index][:, None]
        self._spacing = np.array([t.spacing for t in unique])[self.track_index]
        self.pose = np.zeros((self.num_cars, 3))
        self.reset()

    # ------------------------------------------------------------------ state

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
            for k, t in enumerate(self.tracks):
                x, y, h = t.start_pose
                self.pose[self._groups[k]] = (x, y, h)
        else:
            self.pose = np.array(poses, dtype=np.float64).reshape(self.num_cars, 3)
        self.pose[back, 2] += np.pi
        self.pose[:, 2] = np.angle(np.exp(1j * self.pose[:, 2]))
        self.speed = np.zeros(self.num_cars)  # m/s along the heading (negative = rolling back)
        self.distance = np.zeros(self.num_cars)
        self.damage = np.zeros(self.num_cars)
        self.max_speed = np.zeros(self.num_cars)
        self.control_change = np.zeros(self.num_cars)
        self.last_action = None
        self.control_steps = 0
        self.collisions = np.zeros(self.num_cars, dtype=np.int64)
        self._s, self._d, self._seg = self._project(self.pose[:, :2], None)
        return self.observe()

    def _project(self, xy: np.ndarray, hint, window: int = 3, cars=None):
        """Arc length, lateral offset and segment of every car; sets ``self._normal``.

        With ``hint`` (the segments of the previous physics step) only the
        segments within ``window`` of it are searched: a car moves at most
        about 1 m (two segments) per physics step even without speed limit.
        """
        if hint is None:
            s = np.empty(self.num_cars)
            d = np.empty(self.num_cars)
            seg = np.empty(self.num_cars, dtype=np.int64)
            self._normal = np.empty((self.num_cars, 2))
            for k, t in enumerate(self.tracks):
                g = self._groups[k]
                s[g], d[g], seg[g], self._normal[g] = t.project(xy[g])
            return s, d, seg
        s, d, seg, self._normal = self._project_near(xy, hint, window, slice(None))
        return s, d, seg

    def _project_near(self, xy: np.ndarray, hint: np.ndarray, window: int, cars):
        """:meth:`_project` with a hint, for the cars ``cars`` (an index) only; returns the normal.

        Each car's projection reads only its own row, so a subset gives the
        same values as projecting every car and keeping that subset.
        """
        offsets = np.arange(-window, window + 1)[None, :]
        local = (hint[:, None] + offsets) % self._n_points[cars]
        cand = local + self._point_base[cars]
        a = self._all_points[cand]
        t = self._all_tangents[cand]
        rel = xy[:, None, :] - a
        along = np.clip((rel * t).sum(-1), 0.0, self._spacing[cars][:, None])
        err = rel - along[..., None] * t
        best = (err * err).sum(-1).argmin(axis=1)
        rows = np.arange(len(xy))
        tb = t[rows, best]
        normal = np.stack([-tb[:, 1], tb[:, 0]], axis=1)
        d = (rel[rows, best] * normal).sum(-1)
        seg = local[rows, best]
        s = np.mod(seg * self._spacing[cars] + along[rows, best], self._lengths[cars])
        return s, d, seg, normal

    # ------------------------------------------------------------------ stepping

    def step(self, actions: np.ndarray, observe: bool = True) -> tuple[np.ndarray | None, dict]:
        """One control step: ``actions`` (N, 2) = (steering in [-1, 1], acceleration in [0, 1]).

        Values outside the ranges are clipped (as the thesis clips the RNN
        outputs, Section 7.4); NaN is refused. Returns ``(observations,
        signals)``; with ``observe=False`` no frame is drawn and the
        observations are ``None`` (for drivers that use the true state).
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
        for _ in range(self.config.physics_steps_per_control):
            self._physics_step(a[:, 0], a[:, 1])
        self.control_steps += 1
        return (self.observe() if observe else None), self.signals()

    def _physics_step(self, steer: np.ndarray, accel: np.ndarray) -> None:
        cfg, car = self.config, self.config.car
        dt = cfg.physics_dt
        v = self.speed
        on_grass = np.abs(self._d) > self._half_width
        crr = np.where(on_grass, car.grass_resistance, car.rolling_resistance)
        v = v + accel * (car.engine_force / car.mass) * dt
        runoff = np.where(on_grass, car.runoff_drag, 0.0)
        resist = (crr * 9.81 + car.drag * v * v / car.mass + runoff * np.abs(v)) * dt
        v = np.sign(v) * np.maximum(np.abs(v) - resist, 0.0)
        if cfg.speed_limit_kmh is not None:
            limit = cfg.speed_limit_kmh / KMH
            v = np.clip(v, -limit, limit)
        delta = steer * np.radians(car.max_steer_deg)
        yaw_rate = v * np.tan(delta) / car.wheelbase
        max_yaw = car.max_lateral_accel / np.maximum(np.abs(v), 1e-3)
        yaw_rate = np.clip(yaw_rate, -max_yaw, max_yaw)
        heading = self.pose[:, 2]
        mid = heading + 0.5 * yaw_rate * dt
        x = self.pose[:, 0] + v * np.cos(mid) * dt
        y = self.pose[:, 1] + v * np.sin(mid) * dt
        heading = np.angle(np.exp(1j * (heading + yaw_rate * dt)))
        s, d, seg = self._project(np.stack([x, y], axis=1), self._seg)
        # Walls: put the car back against the wall and bounce the normal component.
        limit_d = self._wall - car.radius
        hit = np.abs(d) > limit_d
        if hit.any():
            out = np.sign(d[hit])[:, None] * self._normal[hit]  # unit normal pointing into the wall
            push = (np.abs(d[hit]) - limit_d[hit])[:, None] * out
            x[hit] -= push[:, 0]
            y[hit] -= push[:, 1]
            h = np.stack([np.cos(heading[hit]), np.sin(heading[hit])], axis=1)
            v_normal = v[hit] * (h * out).sum(1)  # speed into the wall (>0)
            into = np.maximum(v_normal, 0.0)
            self.damage[hit] += car.damage_per_joule * 0.5 * car.mass * into**2
            self.collisions[hit] += into > 0
            cos2 = (h * out).sum(1) ** 2
            v[hit] = np.where(v_normal > 0, v[hit] * (1 - (1 + car.restitution) * cos2), v[hit])
            # Only the cars put back against the wall moved: project those again.
            xy_hit = np.stack([x[hit], y[hit]], axis=1)
            s[hit], d[hit], seg[hit], self._normal[hit] = self._project_near(
                xy_hit, seg[hit], 3, hit
            )
        ds = s - self._s
        half = self._lengths / 2
        ds = np.where(ds > half, ds - self._lengths, np.where(ds < -half, ds + self._lengths, ds))
        self.distance += ds
        self._s, self._d, self._seg = s, d, seg
        self.pose = np.stack([x, y, heading], axis=1)
        self.speed = v
        self.max_speed = np.maximum(self.max_speed, np.abs(v))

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
            "off_track": np.abs(self._d) > self._half_width,
            "lateral_offset": self._d.copy(),
            "arc_length": self._s.copy(),
            "collisions": self.collisions.copy(),
        }
