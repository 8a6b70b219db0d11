"""One robot, real or simulated, as episodes of (frame, reward, info) steps (Section 6.3).

The RC-NFQ loop (:mod:`thesis_lib.rcnfq.online`) drives the robot through one
interface, :class:`Transport`, with two implementations:

* :class:`InProcessTransport` -- ``gymnasium.make("RobotTrack-v0")`` in this process;
* :class:`ZmqTransport` -- this process is the RC-NFQ *server* of Section 6.3: it
  binds a :class:`~environment.robot.link.RobotLink` and drives a
  :class:`~environment.robot.link.SimulatedRobot` client process over the robot's
  ZeroMQ protocol (``environment/robot/README.md``); the same server code drives a
  real robot that speaks it.

Both seed an episode from the seed given to ``start_episode`` and, with the
default ``jpeg_quality=90``, pass each frame through the same JPEG round trip, so
the two give the same kind of data.
"""

from __future__ import annotations

import subprocess
from typing import Any, Protocol

import gymnasium as gym  # RobotTrack-v0 is registered by the `environment` package, imported first
import numpy as np

from environment.robot.link import RobotLink, SimulatedRobot
from environment.robot.reward import RewardConfig

ROBOT_STARTUP_TIMEOUT_S = 60.0
"""Seconds the ZeroMQ transport waits for the robot's first step (its process imports first)."""


class Transport(Protocol):
    """One robot, real or simulated: episodes of (frame, reward, info) steps."""

    def start_episode(self, seed: int) -> np.ndarray:
        """Put the robot at its start; return the first frame s_0 (uint8 64x64)."""

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        """Hold ``action`` for one time step; return (s', r, info)."""

    def end_episode(self) -> None:
        """Stop the robot (it waits while the server fits)."""

    def close(self) -> None: ...


class InProcessTransport:
    """The simulated robot in this process: ``gymnasium.make("RobotTrack-v0")``."""

    def __init__(
        self,
        episode_length: int,
        rewards: RewardConfig | str = "thesis",
        jpeg_quality: int | None = 90,
        random_start: bool = False,
    ) -> None:
        self.env = gym.make(
            "RobotTrack-v0",
            max_episode_steps=episode_length,
            rewards=rewards,
            jpeg_quality=jpeg_quality,
            random_start=random_start,
        )

    def start_episode(self, seed: int) -> np.ndarray:
        frame, _ = self.env.reset(seed=seed)
        return frame

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        frame, reward, _, _, info = self.env.step(action)
        return frame, float(reward), info

    def end_episode(self) -> None:
        pass

    def close(self) -> None:
        self.env.close()


class ZmqTransport:
    """This process as the RC-NFQ server of Section 6.3, the simulated robot as its
    client process, over the robot's ZeroMQ protocol (environment/robot/README.md).

    Each episode binds a fresh :class:`RobotLink` on free 127.0.0.1 ports and starts
    a :class:`SimulatedRobot` seeded with the episode's seed; ``end_episode``
    replies "stop" and waits for the robot to exit (a real robot would stay and
    wait). Waits time out after ``step_timeout`` seconds with
    :class:`environment.robot.link.RobotSilentError`.
    """

    def __init__(
        self,
        rewards: RewardConfig | str = "thesis",
        jpeg_quality: int | None = 90,
        random_start: bool = False,
        step_timeout: float = 30.0,
    ) -> None:
        self.rewards, self.jpeg_quality, self.random_start = rewards, jpeg_quality, random_start
        self.step_timeout = step_timeout
        self.link = None
        self.robot = None

    def start_episode(self, seed: int) -> np.ndarray:
        self.end_episode()
        self.link = RobotLink.bind("tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
        self.robot = SimulatedRobot(
            self.link,
            seed=seed,
            rewards=self.rewards,
            jpeg_quality=self.jpeg_quality,
            random_start=self.random_start,
            server_timeout=max(10.0, 2 * self.step_timeout),
        ).start()
        # the first step also waits for the process to start (imports), slow on a busy machine;
        # a robot that dies meanwhile is still reported at once (RobotSilentError)
        first = self.link.next_step(max(ROBOT_STARTUP_TIMEOUT_S, self.step_timeout))
        return first.s_prime

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        step = self.link.act(int(action), self.step_timeout)
        return step.s_prime, float(step.reward), step.info["robot"]

    def end_episode(self) -> None:
        if self.link is not None and self.link.awaiting_reply:
            self.link.send_stop()
        if self.robot is not None:
            try:
                status = self.robot.wait(10.0)
            except subprocess.TimeoutExpired:
                status = None  # close() below terminates it
            self.robot.close()
            if status not in (0, None):
                raise RuntimeError(f"simulated robot exited with status {status} after the episode")
        if self.link is not None:
            self.link.close()
        self.link, self.robot = None, None

    def close(self) -> None:
        if self.robot is not None:
            self.robot.close()
        if self.link is not None:
            self.link.close()
        self.link, self.robot = None, None
