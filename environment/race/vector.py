"""Vectorised ``PixelRace-v0``: many cars in one array step (Section 7.5 at population scale).

A population of 96 controllers raced on both mirror tracks is one batch of
192 cars. Physics and rendering run as batched array operations in
:class:`~environment.race.simulator.RaceBatch`; there is no Python loop over
single environments.

Make it with::

    gymnasium.make_vec("PixelRace-v0", num_envs=192, vectorization_mode="vector_entry_point",
                       tracks=["track_a", "track_b"] * 96)

``tracks`` lists one track per car (default: alternating ``track_a`` and
``track_b``). Spaces are the single-car spaces batched: observations
``(num_envs, 64, 64)`` uint8, actions ``(num_envs, 2)`` float32. All cars start
together and their episodes end together, after ``episode_steps`` control
steps; autoreset is ``NEXT_STEP`` (the step after the end resets every car
and ignores its actions). ``infos`` holds the race signals as arrays.

The GA need not go through Gymnasium at all: :attr:`PixelRaceVectorEnv.batch`
is the :class:`RaceBatch` with ``reset(seed)``, ``step(actions) -> (obs,
signals)`` and ``signals()``; rewards are the change of
:func:`environment.race.reward.race_score`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from environment.race.env import action_space, make_config, observation_space
from environment.race.reward import race_score
from environment.race.simulator import RaceBatch, RaceConfig


class PixelRaceVectorEnv(VectorEnv):
    """``num_envs`` race cars stepping in one batched call (vector entry point of PixelRace-v0)."""

    metadata: ClassVar[dict] = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 2,
        tracks=None,
        render_mode: str | None = None,
        config: RaceConfig | None = None,
        render_size: int = 256,
        **config_overrides,
    ) -> None:
        config_overrides.pop("max_episode_steps", None)  # lengths come from RaceConfig
        self.config = make_config(config, config_overrides)
        if tracks is None:
            tracks = [("track_a", "track_b")[i % 2] for i in range(num_envs)]
        tracks = list(tracks)
        if len(tracks) != num_envs:
            raise ValueError(
                f"tracks lists {len(tracks)} tracks but num_envs is {num_envs}; give one per car"
            )
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.render_size = render_size
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.batch = RaceBatch(tracks, self.config)
        self._last_fitness = np.zeros(num_envs)
        self._needs_reset = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.action_space.seed(seed)
        backwards = (options or {}).get("backwards", False)
        obs = self.batch.reset(seed=seed, backwards=backwards)
        self._last_fitness = np.zeros(self.num_envs)
        self._needs_reset = False
        return obs, self._infos()

    def step(self, actions):
        if self._needs_reset:
            obs, infos = self.reset()
            zeros = np.zeros(self.num_envs, dtype=bool)
            return obs, np.zeros(self.num_envs), zeros, zeros.copy(), infos
        obs, _ = self.batch.step(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2))
        infos = self._infos()
        rewards = infos["fitness"] - self._last_fitness
        self._last_fitness = infos["fitness"]
        done = self.batch.control_steps >= self.config.episode_control_steps
        self._needs_reset = done
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.full(self.num_envs, done, dtype=bool)
        return obs, rewards, terminated, truncated, infos

    def _infos(self) -> dict:
        sig = self.batch.signals()
        sig["fitness"] = race_score(sig)
        return sig

    def render(self):
        if self.render_mode == "rgb_array":
            return self.batch.render_full(self.render_size)
        return None
