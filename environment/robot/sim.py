"""The robot's continuous control loop (Section 6.6), shared by the Gymnasium
environment and the simulated robot process.

Section 6.6: "The robot runs a continuous control loop. Within this loop, time
is discretized by incrementing the time step every 5 iterations, at which
point a reward and a new state are generated. Between time steps, the previous
action is maintained."

One loop iteration is one camera frame (30 fps, Section 6.7): the physics
advances by 1/30 s, the colour sensor and bumper are read and fed to the
reward machine. Every ``frames_per_step`` iterations a time step ends: the
reward parts are summed and the frame of that iteration is the new state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from environment.robot.arena import LABELS, Arena, ArenaConfig
from environment.robot.camera import Camera, CameraConfig
from environment.robot.reward import THESIS_REWARDS, RewardConfig, RewardMachine
from environment.robot.robot import ACTIONS, Robot, RobotConfig

BACKWARD = ACTIONS.index("backward")


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines the simulated testbed (Chapter 6)."""

    arena: ArenaConfig = field(default_factory=ArenaConfig)
    """The racetrack (Section 6.4)."""
    robot: RobotConfig = field(default_factory=RobotConfig)
    """The robot body and motors (Section 6.2)."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """The forward camera (Section 6.7)."""
    rewards: RewardConfig = THESIS_REWARDS
    """The reward machine's constants (Section 6.5)."""
    frames_per_step: int = 5
    """Loop iterations (camera frames) per time step (Section 6.6: 5)."""
    start_s: float = 0.55
    """Arc length of the default start pose on the centreline (lower straight)."""


@dataclass
class StepResult:
    """One time step of the control loop."""

    reward: float
    parts: dict[str, float]
    bumper: bool
    collided: bool
    colour: str
    frames: int


class RobotSim:
    """The simulated testbed: arena, robot, camera and reward machine (Chapter 6)."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.arena = Arena(self.config.arena)
        self.robot = Robot(self.arena, self.config.robot)
        self.camera = Camera(self.arena, self.config.camera)
        self.rewards = RewardMachine(self.config.rewards)
        self.frame_count = 0
        self.rng = np.random.default_rng(0)
        self.reset(self.rng)

    @property
    def dt(self) -> float:
        """Seconds per loop iteration (one camera frame)."""
        return 1.0 / self.config.camera.fps

    def start_pose(
        self, rng: np.random.Generator, random_start: bool
    ) -> tuple[float, float, float]:
        """Default start pose, or a random one on the lane (random arc length,
        lateral offset and heading) that does not touch a wall."""
        if not random_start:
            return self.arena.centreline_pose(self.config.start_s)
        for _ in range(1000):
            s = rng.uniform(0, self.arena.lap_length)
            x, y, heading = self.arena.centreline_pose(s)
            off = rng.uniform(-0.06, 0.06)
            x, y = x - off * math.sin(heading), y + off * math.cos(heading)
            heading = rng.uniform(-math.pi, math.pi)
            if not self.arena.polygon_hits_wall(self.robot.body_corners(x, y, heading, 0.01)):
                return x, y, heading
        raise RuntimeError(
            "found no free start pose in 1000 tries; is the lane narrower than the robot?"
        )

    def reset(self, rng: np.random.Generator, random_start: bool = False) -> None:
        """Place the robot at its start pose and clear the reward machine."""
        self.rng = rng
        self.robot.place(*self.start_pose(rng, random_start))
        self.rewards.reset()
        self.rewards.observe_frame(self.sensor_label(), self.robot.bumper_pressed())
        self.rewards.end_step(False)

    def sensor_label(self) -> int:
        """Section 6.2: the downward colour sensor's reading (a floor class)."""
        return self.arena.floor_label(*self.robot.sensor_point())

    def frame(self, action: int) -> tuple[float, bool]:
        """One loop iteration holding ``action``; returns (marker reward, collided)."""
        collided = self.robot.advance(action, self.dt, self.rng)
        self.frame_count += 1
        reward = self.rewards.observe_frame(self.sensor_label(), self.robot.bumper_pressed())
        return reward, collided

    def step(self, action: int, on_frame=None) -> StepResult:
        """Section 6.6: run ``frames_per_step`` iterations holding ``action``.

        ``on_frame(sim)`` is called after each iteration (the robot process
        uses it to publish every frame in real-time mode)."""
        if not 0 <= int(action) < len(ACTIONS):
            raise ValueError(
                f"action {action!r} is not one of 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})"
            )
        action = int(action)
        collided = bumper = False
        for _ in range(self.config.frames_per_step):
            _, hit = self.frame(action)
            collided |= hit
            bumper |= self.robot.bumper_pressed()
            if on_frame is not None:
                on_frame(self)
        parts = self.rewards.end_step(action == BACKWARD)
        return StepResult(
            reward=float(sum(parts.values())),
            parts=parts,
            bumper=bumper,
            collided=collided,
            colour=LABELS[self.sensor_label()],
            frames=self.config.frames_per_step,
        )

    def render_rgb(self) -> np.ndarray:
        """The camera's current view, (64, 64, 3) uint8 RGB."""
        st = self.robot.state
        return self.camera.render_rgb(st.x, st.y, st.heading)

    def pose(self) -> np.ndarray:
        """The robot's pose ``(x, y, heading)`` in metres and radians."""
        return self.robot.state.pose


def centreline_action(
    sim: RobotSim, direction: int = +1, lookahead: float = 0.2, tolerance: float = 0.3
) -> int:
    """A scripted driver (not a learned policy): steer towards the centreline point
    ``lookahead`` metres ahead (``direction`` +1: the correct, counter-clockwise
    way; -1: the reverse way) using the true pose; "forward" when the heading
    error is below ``tolerance`` radians, else "left" or "right". Used by the
    tests' scripted laps and the figures' example path (Figure 6.1b)."""
    st = sim.robot.state
    s = float(sim.arena.track_coordinates(st.x, st.y)[0])
    tx, ty, _ = sim.arena.centreline_pose(s + direction * lookahead)
    err = (math.atan2(ty - st.y, tx - st.x) - st.heading + math.pi) % (2 * math.pi) - math.pi
    if abs(err) < tolerance:
        return ACTIONS.index("forward")
    return ACTIONS.index("left") if err > 0 else ACTIONS.index("right")
