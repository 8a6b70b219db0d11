"""``PixelRace-v0``: one race car seen through its driver's camera (Chapter 5).

The Gymnasium face of :class:`~environment.race.simulator.RaceBatch` with a
single car. One ``step`` is one control step (5 Hz, Section 7.4): the action
is held for ``physics_steps_per_control`` physics steps of 0.022 s.

* Observation: ``Box(0, 255, (64, 64), uint8)``, the luminance of the driver's
  view downsampled to 64x64 (Figure 5.1b). No channel axis.
* Action: ``Box([-1, 0], [1, 1], float32)`` = (steering, acceleration),
  steering positive to the left (Section 7.4).
* Reward: the world's documented default (:mod:`environment.race.reward`), the
  change of the race score over the step, so the return of an episode is its
  score ``info["fitness"]``; with the default weights that is the Section 7.5
  fitness (the GA's objective itself is :mod:`thesis_lib.policy_search.race_objective`).
* ``terminated`` is always False (the car cannot finish or die); ``truncated``
  becomes True after ``episode_steps`` (default 500 control steps = 99 s).
* ``info``: ``distance`` (m), ``damage``, ``speed`` and ``max_velocity`` (km/h),
  ``control_change`` (c of Section 7.5), ``off_track``, ``fitness``, ``track``.
* ``render_mode="rgb_array"``: :meth:`render` returns the full-resolution
  colour view (Figure 5.1a), 256x256x3 uint8.

``reset(options={"track": "track_b"})`` switches the track for that episode
(Section 5.3.1), ``options={"backwards": True}`` starts facing backwards.
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar

import gymnasium as gym
import numpy as np

from environment.race.reward import race_score
from environment.race.simulator import RaceBatch, RaceConfig
from environment.race.tracks import Track, get_track


def observation_space(config: RaceConfig) -> gym.spaces.Box:
    """The 64x64 uint8 luminance observation space (Figure 5.1b)."""
    n = config.image_size
    return gym.spaces.Box(0, 255, (n, n), dtype=np.uint8)


def action_space() -> gym.spaces.Box:
    """(steering in [-1, 1], acceleration in [0, 1]) of Section 7.4."""
    return gym.spaces.Box(
        np.array([-1.0, 0.0], dtype=np.float32),
        np.array([1.0, 1.0], dtype=np.float32),
        dtype=np.float32,
    )


def make_config(config: RaceConfig | None, overrides: dict) -> RaceConfig:
    """``config`` (or the default) with keyword overrides, naming unknown keys."""
    config = config or RaceConfig()
    unknown = set(overrides) - set(RaceConfig.__dataclass_fields__)
    if unknown:
        raise TypeError(
            f"unknown PixelRace option(s) {sorted(unknown)}; RaceConfig fields are "
            f"{sorted(RaceConfig.__dataclass_fields__)}"
        )
    return replace(config, **overrides)


class PixelRaceEnv(gym.Env):
    """Single-car pixel race environment (Chapter 5, Sections 7.4-7.5)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        track: str | Track = "track_a",
        render_mode: str | None = None,
        config: RaceConfig | None = None,
        render_size: int = 256,
        **config_overrides,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = make_config(config, config_overrides)
        self.render_mode = render_mode
        self.render_size = render_size
        self.observation_space = observation_space(self.config)
        self.action_space = action_space()
        self.metadata = dict(self.metadata, render_fps=round(1 / self.config.control_dt, 3))
        self._track = get_track(track)
        self._batch = RaceBatch([self._track], self.config)
        self._last_fitness = 0.0

    @property
    def track(self) -> str:
        """The name of the track the next episode runs on (as ``RemotePixelRaceEnv.track``)."""
        return self._track.name

    @property
    def batch(self) -> RaceBatch:
        """The underlying one-car :class:`RaceBatch`."""
        return self._batch

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        track = options.pop("track", None)
        backwards = bool(options.pop("backwards", False))
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; known: track, backwards")
        if track is not None and get_track(track).name != self._track.name:
            self._track = get_track(track)
            self._batch = RaceBatch([self._track], self.config)
        obs = self._batch.reset(seed=seed, backwards=backwards)[0]
        self._last_fitness = 0.0
        return obs, self._info()

    def step(self, action):
        obs, _ = self._batch.step(np.asarray(action, dtype=np.float64).reshape(1, 2))
        info = self._info()
        reward = info["fitness"] - self._last_fitness
        self._last_fitness = info["fitness"]
        truncated = self._batch.control_steps >= self.config.episode_control_steps
        return obs[0], float(reward), False, bool(truncated), info

    def _info(self) -> dict:
        sig = self._batch.signals()
        info = {k: (v[0].item() if hasattr(v[0], "item") else v[0]) for k, v in sig.items()}
        info["fitness"] = float(race_score(sig)[0])
        info["track"] = self._track.name
        info["control_step"] = self._batch.control_steps
        return info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._batch.render_full(self.render_size)[0]
        return None
