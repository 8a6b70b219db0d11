"""``RobotTrack-v0``: the robot-car testbed of Chapter 6 as a Gymnasium environment.

* Observation: the camera frame at the end of the time step, 64 x 64 uint8
  grayscale (Section 6.7; BT.601 luma, :func:`environment.robot.camera.to_grayscale`).
* Action: ``Discrete(4)``, in the order forward, backward, left, right
  (Section 6.8), each held for 5 camera frames (Section 6.6).
* Reward: Section 6.5's reward machine (:mod:`environment.robot.reward`).
* Episodes: continuing task, no terminal state; truncated after
  ``max_episode_steps`` time steps (Chapter 8 used 5000 per episode).

``info`` carries ``colour`` (the colour sensor's floor class at the end of the
step), ``bumper`` (pressed at any frame of the step), ``collided`` (a wall cut
the motion short), ``pose`` (x, y, heading), ``reward_parts`` (``markers``,
``bumper``, ``reverse``), ``track_s`` (arc length along the centreline) and
``frame`` (loop iterations since the reset).

``jpeg_quality`` passes each frame through the JPEG round trip the real video
path applies (robot encodes, server decodes); ``None`` (default) skips it.
"""

from __future__ import annotations

import dataclasses
import io
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from PIL import Image

from environment.robot.arena import LABELS
from environment.robot.camera import to_grayscale
from environment.robot.reward import REWARD_PRESETS, RewardConfig, no_reward_parts
from environment.robot.robot import ACTIONS
from environment.robot.sim import RobotSim, SimConfig


class RobotTrackEnv(gym.Env):
    """Gymnasium environment of the simulated robot testbed (Chapter 6)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 6}

    def __init__(
        self,
        config: SimConfig | None = None,
        rewards: RewardConfig | str | None = None,
        max_episode_steps: int = 5000,
        random_start: bool = False,
        jpeg_quality: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        config = config or SimConfig()
        if isinstance(rewards, str):
            if rewards not in REWARD_PRESETS:
                raise ValueError(
                    f"rewards={rewards!r} is not a preset; use one of {sorted(REWARD_PRESETS)}"
                )
            rewards = REWARD_PRESETS[rewards]
        if rewards is not None:
            config = dataclasses.replace(config, rewards=rewards)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode={render_mode!r}; RobotTrack-v0 supports None or 'rgb_array'"
            )
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps={max_episode_steps} must be at least 1")
        self.sim = RobotSim(config)
        self.max_episode_steps = int(max_episode_steps)
        self.random_start = bool(random_start)
        self.jpeg_quality = jpeg_quality
        self.render_mode = render_mode
        size = config.camera.size
        self.observation_space = spaces.Box(0, 255, shape=(size, size), dtype=np.uint8)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self._t = 0
        self._rgb: np.ndarray | None = None

    def _observe(self) -> np.ndarray:
        rgb = self.sim.render_rgb()
        if self.jpeg_quality is not None:
            buf = io.BytesIO()
            Image.fromarray(rgb).save(buf, format="JPEG", quality=int(self.jpeg_quality))
            rgb = np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))
        self._rgb = rgb
        return to_grayscale(rgb)

    def _info(self, parts: dict[str, float], bumper: bool, collided: bool) -> dict[str, Any]:
        pose = self.sim.pose()
        s, _ = self.sim.arena.track_coordinates(pose[0], pose[1])
        return {
            "colour": LABELS[self.sim.sensor_label()],
            "bumper": bool(bumper),
            "collided": bool(collided),
            "pose": pose,
            "reward_parts": dict(parts),
            "track_s": float(s),
            "frame": self._t * self.sim.config.frames_per_step,
            "t": self._t,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        random_start = self.random_start
        if options and "random_start" in options:
            random_start = bool(options["random_start"])
        self.sim.reset(self.np_random, random_start=random_start)
        self._t = 0
        parts = no_reward_parts()
        return self._observe(), self._info(parts, self.sim.robot.bumper_pressed(), False)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in Discrete(4) ({', '.join(ACTIONS)})")
        result = self.sim.step(int(action))
        self._t += 1
        truncated = self._t >= self.max_episode_steps
        obs = self._observe()
        return (
            obs,
            result.reward,
            False,
            truncated,
            self._info(result.parts, result.bumper, result.collided),
        )

    def render(self):
        if self.render_mode == "rgb_array":
            return self._rgb if self._rgb is not None else self.sim.render_rgb()
        return None


def random_episode(
    n_steps: int = 5000, seed: int = 0, rewards: RewardConfig | str | None = None
) -> dict[str, Any]:
    """One episode of uniformly random actions (epsilon = 1, as in Chapter 8's
    first episode, Table 8.4): average and total reward, the total of each
    reward part, action counts and the fraction of steps with the bumper down."""
    env = RobotTrackEnv(rewards=rewards, max_episode_steps=n_steps)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    parts = no_reward_parts()
    counts = np.zeros(len(ACTIONS), dtype=np.int64)
    total, pressed, truncated = 0.0, 0, False
    while not truncated:
        action = int(env.action_space.sample())
        _, reward, _, truncated, info = env.step(action)
        counts[action] += 1
        total += reward
        pressed += info["bumper"]
        for key in parts:
            parts[key] += info["reward_parts"][key]
    return {
        "steps": n_steps,
        "average_reward": total / n_steps,
        "total_reward": total,
        "parts": parts,
        "action_counts": dict(zip(ACTIONS, counts.tolist(), strict=True)),
        "bumper_step_fraction": pressed / n_steps,
    }
