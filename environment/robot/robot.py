"""The four-wheeled skid-steering robot of Section 6.2, with its actions (Section 6.8).

Section 6.2 describes a LEGO Mindstorms EV3 with "four large servo motors,
attached to each wheel", a colour sensor on the bottom and a bumper on the
front. Section 6.8 maps the action set {forward, backward, left, right} to
motor torques; the 2016 client's mapping (README, the 2016 code) gives each action a
duty cycle per motor, in the order front-left, front-right, rear-left,
rear-right, with the rear motors mounted mirrored:

==========  ==================  =====================================
action      duty (FL,FR,RL,RR)  wheel surface speeds (FL,FR,RL,RR)
==========  ==================  =====================================
forward     ( 80,  80, -80, -80)  ( 80,  80,  80,  80) straight ahead
backward    (-80, -80,  30,  30)  (-80, -80, -30, -30) slower reverse
left        (-80,  80,  80, -80)  (-80,  80, -80,  80) spin in place
right       ( 80, -80, -80,  80)  ( 80, -80,  80, -80) spin in place
==========  ==================  =====================================

Kinematic model (skid steering). A wheel's surface speed is its signed duty
(mirrored for the rear) times ``RobotConfig.speed_per_duty``. The wheels on
one side are coupled through the floor, so the side moves at the mean of its
two wheels' speeds; when they disagree (backward: front -80, rear -30) the
wheels scrub, which the model represents by extra speed noise
(``RobotConfig.scrub_noise`` per unit of disagreement). So "backward" drives in
reverse at 69 % (55/80) of forward speed and wanders more. Side speeds follow their
targets with a first-order motor lag; body speed is the mean of the sides and
the yaw rate their difference over the effective track width (track width
times ``skid_factor``, the usual correction for skid steering). Each frame the
side speeds get multiplicative Gaussian noise (``slip_noise``), seeded by the
caller's generator, so one action does not always give one motion.

Walls stop the body: a frame's motion that would overlap a wall is cut back by
bisection to the largest collision-free fraction, so the robot can never pass
through a wall; of the rest, the component along a wall is kept (times
``wall_slide``) when that is collision-free, so a robot meeting a wall at an
angle scrapes along it instead of sticking. The bumper is a thin strip in front of the body; it is pressed
whenever that strip touches a wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from environment.robot.arena import Arena

ACTIONS = ("forward", "backward", "left", "right")
"""Section 6.8: the action set, in the index order of ``Discrete(4)``; the one definition
the learners and the datasets use too."""
ACTION_NAMES = ACTIONS
"""The same names, under the name :mod:`thesis_lib` uses."""
N_ACTIONS = len(ACTIONS)
"""Number of robot actions (4): the Q-network's outputs and the valid action ids."""

DUTY_CYCLES = np.array(
    [(80, 80, -80, -80), (-80, -80, 30, 30), (-80, 80, 80, -80), (80, -80, -80, 80)],
    dtype=np.float64,
)
"""Motor duty cycles per action, columns FL, FR, RL, RR (the 2016 client)."""

MOTOR_MOUNT = np.array([1.0, 1.0, -1.0, -1.0])
"""+1 for a motor whose positive duty drives its wheel forward; the rear are mirrored."""


@dataclass(frozen=True)
class RobotConfig:
    """Physical parameters of the robot (Section 6.2); SI units. Not in the thesis:
    values are those of an EV3 with four large motors and 56 mm wheels."""

    length: float = 0.20
    """Body length, front to back."""
    width: float = 0.15
    """Body width."""
    track_width: float = 0.13
    """Distance between the left and right wheel centres."""
    speed_per_duty: float = 0.30 / 80
    """Wheel surface speed per unit duty cycle, m/s (80 -> 0.30 m/s, about half
    an EV3 large motor's no-load speed on 56 mm wheels, for the load of skid steering)."""
    motor_time_constant: float = 0.08
    """First-order lag of the side speeds behind their targets, seconds."""
    skid_factor: float = 1.6
    """Effective track width / geometric track width for skid steering turns."""
    slip_noise: float = 0.05
    """Std of the multiplicative noise on each side's speed, per frame."""
    scrub_noise: float = 0.15
    """Extra noise std per unit of front/rear speed disagreement on a side,
    relative to the side's speed (only "backward" has such disagreement)."""
    bumper_depth: float = 0.006
    """Travel of the front bumper: pressed when a wall is this close to the front."""
    sensor_offset: float = 0.06
    """Distance of the downward colour sensor ahead of the body centre."""
    collision_bisections: int = 7
    """Bisection steps when cutting back a motion that would hit a wall."""
    wall_slide: float = 0.5
    """Fraction of a blocked motion's remaining x or y component kept as sliding
    along the (axis-aligned) wall; 0 makes a wall stop the robot dead."""


@dataclass
class RobotState:
    """Pose and motor state of the robot."""

    x: float
    y: float
    heading: float
    v_left: float = 0.0
    v_right: float = 0.0

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.heading])


def wheel_speeds(action: int, config: RobotConfig) -> np.ndarray:
    """Surface speed of each wheel (FL, FR, RL, RR) in m/s for an action index."""
    return DUTY_CYCLES[action] * MOTOR_MOUNT * config.speed_per_duty


@dataclass
class Robot:
    """The simulated robot body on an :class:`Arena` (Section 6.2)."""

    arena: Arena
    config: RobotConfig = field(default_factory=RobotConfig)

    def __post_init__(self) -> None:
        self.state = RobotState(0.0, 0.0, 0.0)
        self._targets = [self._side_targets(a) for a in range(len(ACTIONS))]

    def _side_targets(self, action: int) -> tuple[float, float, float, float]:
        fl, fr, rl, rr = wheel_speeds(action, self.config)
        scrub_l, scrub_r = abs(fl - rl) / 2, abs(fr - rr) / 2
        return (fl + rl) / 2, (fr + rr) / 2, scrub_l, scrub_r

    def place(self, x: float, y: float, heading: float) -> None:
        """Put the robot at rest at a pose; raises if the pose overlaps a wall."""
        if self.arena.polygon_hits_wall(self.body_corners(x, y, heading)):
            raise ValueError(
                f"robot pose ({x:.3f}, {y:.3f}, {heading:.3f}) overlaps a wall; "
                "choose a pose on the lane (Arena.centreline_pose gives one)"
            )
        self.state = RobotState(x, y, heading)

    def body_corners(self, x: float, y: float, heading: float, front_extra: float = 0.0):
        """Corners of the body rectangle (optionally extended forward) at a pose."""
        c, s = math.cos(heading), math.sin(heading)
        hl, hw = self.config.length / 2, self.config.width / 2
        pts = ((hl + front_extra, hw), (-hl, hw), (-hl, -hw), (hl + front_extra, -hw))
        return [(x + c * px - s * py, y + s * px + c * py) for px, py in pts]

    def bumper_pressed(self) -> bool:
        """Section 6.2: the front bumper touches a wall."""
        st, c = self.state, self.config
        hl, hw = c.length / 2, c.width / 2
        cos, sin = math.cos(st.heading), math.sin(st.heading)
        strip = ((hl, hw), (hl + c.bumper_depth, hw), (hl + c.bumper_depth, -hw), (hl, -hw))
        pts = [(st.x + cos * px - sin * py, st.y + sin * px + cos * py) for px, py in strip]
        return self.arena.polygon_hits_wall(pts)

    def sensor_point(self) -> tuple[float, float]:
        """Floor point under the downward colour sensor."""
        st = self.state
        o = self.config.sensor_offset
        return st.x + o * math.cos(st.heading), st.y + o * math.sin(st.heading)

    def advance(self, action: int, dt: float, rng: np.random.Generator) -> bool:
        """Drive one physics frame of ``dt`` seconds holding ``action``.

        Returns True if a wall cut the motion short (a collision)."""
        c, st = self.config, self.state
        target_l, target_r, scrub_l, scrub_r = self._targets[action]
        k = 1.0 - math.exp(-dt / c.motor_time_constant)
        st.v_left += (target_l - st.v_left) * k
        st.v_right += (target_r - st.v_right) * k
        z = rng.standard_normal(2)
        v_l = st.v_left * (1.0 + c.slip_noise * z[0]) + c.scrub_noise * scrub_l * z[0]
        v_r = st.v_right * (1.0 + c.slip_noise * z[1]) + c.scrub_noise * scrub_r * z[1]
        v = 0.5 * (v_l + v_r)
        omega = (v_r - v_l) / (c.track_width * c.skid_factor)
        dtheta = omega * dt
        mid = st.heading + 0.5 * dtheta
        dx, dy = v * dt * math.cos(mid), v * dt * math.sin(mid)
        if not self._blocked(1.0, dx, dy, dtheta):
            self._move(1.0, dx, dy, dtheta)
            return False
        lo, hi = 0.0, 1.0
        for _ in range(c.collision_bisections):
            m = 0.5 * (lo + hi)
            if self._blocked(m, dx, dy, dtheta):
                hi = m
            else:
                lo = m
        self._move(lo, dx, dy, dtheta)
        rest = (1.0 - lo) * c.wall_slide
        if rest > 0:
            for sx, sy in ((dx, 0.0), (0.0, dy)):  # slide along whichever wall allows it
                if not self._blocked(rest, sx, sy, 0.0):
                    self._move(rest, sx, sy, 0.0)
        return True

    def _blocked(self, f: float, dx: float, dy: float, dtheta: float) -> bool:
        st = self.state
        corners = self.body_corners(st.x + f * dx, st.y + f * dy, st.heading + f * dtheta)
        return self.arena.polygon_hits_wall(corners)

    def _move(self, f: float, dx: float, dy: float, dtheta: float) -> None:
        st = self.state
        st.x += f * dx
        st.y += f * dy
        st.heading = (st.heading + f * dtheta + math.pi) % (2 * math.pi) - math.pi
