"""The reward signal of the robot testbed (Section 6.5).

Section 6.5: "A finite state machine monitors detection of the yellow and red
marker lines. If they are detected in the order 'yellow, red' then a positive
reward of +5 is administered. If they are detected in the order 'red, yellow'
then a negative reward of -0.1 is administered. The front bumper sensor
administers a negative reward of -2 when triggered. Driving in reverse is
penalized by a negative reward of -1 per timestep."

The machine (:class:`RewardMachine`), as the kit implements it:

* It is fed the colour sensor every camera frame (the sensor is far faster
  than the 5-frame time step, so no 2 cm marker line is missed).
* States: ``none``, ``yellow`` (the last marker seen was yellow), ``red``.
  Entering a yellow line from ``red`` pays ``red_then_yellow``; entering a red
  line from ``yellow`` pays ``yellow_then_red``; either scoring transition
  returns the machine to ``none`` (the pair is consumed), any other marker
  entry moves to that colour's state.
* The memory of the last marker expires after ``marker_memory_frames`` frames
  without a marker, so a pair is only recognised when its two lines follow
  each other closely (the pair gap, not the long stretch between pairs).
  Without expiry the pattern Y R . . . Y R would score -0.1 between pairs and a
  reversed lap R Y . . . R Y would score +5 between pairs: the direction signal
  would cancel.
* Bumper: ``bumper`` is paid once per press, in the time step in which the
  bumper goes down (``bumper_mode="on_press"``, the default: the thesis says
  "when triggered", an event), or for every time step during which the bumper
  was pressed at any frame (``bumper_mode="while_pressed"``: what a client
  polling the touch sensor's state at each step would pay while the robot
  keeps pushing against a wall). With random actions the robot spends about a
  quarter of its steps pressed against a wall, so the choice matters: over a
  5000-step random episode the average reward per step is about -0.40 with
  "on_press" and -0.78 with "while_pressed" (thesis episode 1: -0.476).
* Reverse: ``reverse`` is paid for every time step whose action is
  "backward".

:data:`THESIS_REWARDS` follows the thesis text and is the default;
:data:`CLIENT_2016_REWARDS` is the 2016 client code (red then yellow -2, no
reverse penalty; the 2016 code, README).
"""

from __future__ import annotations

from dataclasses import dataclass

from environment.robot.arena import RED, YELLOW

NONE_STATE, YELLOW_STATE, RED_STATE = "none", "yellow", "red"


@dataclass(frozen=True)
class RewardConfig:
    """Reward constants of Section 6.5."""

    yellow_then_red: float = 5.0
    """Reward for detecting yellow then red (correct direction): +5."""
    red_then_yellow: float = -0.1
    """Reward for detecting red then yellow (wrong direction): -0.1."""
    bumper: float = -2.0
    """Reward when the front bumper is triggered: -2."""
    reverse: float = -1.0
    """Reward per time step spent driving in reverse: -1."""
    bumper_mode: str = "on_press"
    """"on_press" (once per press, default) or "while_pressed" (every step with the bumper down)."""
    marker_memory_frames: int = 30
    """Frames (at 30 fps) after which the machine forgets the last marker seen."""

    def __post_init__(self) -> None:
        if self.bumper_mode not in ("while_pressed", "on_press"):
            raise ValueError(
                f"RewardConfig.bumper_mode={self.bumper_mode!r}; use 'while_pressed' or 'on_press'"
            )


THESIS_REWARDS = RewardConfig()
"""Section 6.5's constants (the default)."""

CLIENT_2016_REWARDS = RewardConfig(red_then_yellow=-2.0, reverse=0.0)
"""The 2016 robot client's constants: red then yellow -2, no reverse penalty."""

REWARD_PRESETS = {"thesis": THESIS_REWARDS, "client2016": CLIENT_2016_REWARDS}

REWARD_PARTS = ("markers", "bumper", "reverse")
"""The parts a time step's reward is the sum of (:meth:`RewardMachine.end_step`)."""


def no_reward_parts() -> dict[str, float]:
    """Every reward part at zero (a start, or a total to add steps' parts to)."""
    return dict.fromkeys(REWARD_PARTS, 0.0)


class RewardMachine:
    """Section 6.5's finite state machine over the colour sensor, bumper and action."""

    def __init__(self, config: RewardConfig = THESIS_REWARDS) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget everything (start of an episode)."""
        self.state = NONE_STATE
        self._frames_since_marker = 0
        self._last_label: int | None = None
        self._bumper_was_pressed = False
        self._begin_step()

    def _begin_step(self) -> None:
        self._markers = 0.0
        self._bumper_seen = False
        self._bumper_press_began = False

    def observe_frame(self, label: int, bumper_pressed: bool) -> float:
        """Feed one frame's colour-sensor label and bumper; returns the marker reward."""
        reward = 0.0
        entered = label != self._last_label
        self._last_label = label
        if label in (YELLOW, RED):
            self._frames_since_marker = 0
            if entered:
                reward = self._enter(label)
        else:
            self._frames_since_marker += 1
            if self._frames_since_marker > self.config.marker_memory_frames:
                self.state = NONE_STATE
        if bumper_pressed:
            self._bumper_seen = True
            if not self._bumper_was_pressed:
                self._bumper_press_began = True
        self._bumper_was_pressed = bumper_pressed
        self._markers += reward
        return reward

    def _enter(self, label: int) -> float:
        c = self.config
        if label == RED and self.state == YELLOW_STATE:
            self.state = NONE_STATE
            return c.yellow_then_red
        if label == YELLOW and self.state == RED_STATE:
            self.state = NONE_STATE
            return c.red_then_yellow
        self.state = YELLOW_STATE if label == YELLOW else RED_STATE
        return 0.0

    def end_step(self, action_was_reverse: bool) -> dict[str, float]:
        """Close a time step; returns its reward parts ``markers``, ``bumper``, ``reverse``."""
        c = self.config
        fired = self._bumper_seen if c.bumper_mode == "while_pressed" else self._bumper_press_began
        parts = {
            "markers": self._markers,
            "bumper": c.bumper if fired else 0.0,
            "reverse": c.reverse if action_was_reverse else 0.0,
        }
        self._begin_step()
        return parts
