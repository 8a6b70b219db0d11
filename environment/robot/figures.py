"""Figures of the robot testbed (Chapter 6) for notebooks/00_environments.ipynb.

* :func:`plot_arena` -- Figure 6.1b: the racetrack map (floor markings, walls,
  marker pairs, the correct direction) with a robot's path drawn on it.
* :func:`plot_camera_views` -- Figure 6.2: 64 x 64 grayscale camera frames, with
  :func:`camera_views` making a set that includes the view while turning right.
* :func:`plot_reward_machine` -- Section 6.5's reward machine as a state diagram.

Each returns a matplotlib ``Figure``; nothing is saved here (notebooks save
through ``thesis_lib.results.artefacts.save_figure``).
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle, FancyArrowPatch

from environment.robot.arena import WALL_RGB, Arena
from environment.robot.camera import to_grayscale
from environment.robot.reward import THESIS_REWARDS, RewardConfig
from environment.robot.robot import ACTIONS
from environment.robot.sim import RobotSim, centreline_action

RIGHT = ACTIONS.index("right")


def drive_path(
    n_steps: int = 300, seed: int = 0, driver: str = "centreline", epsilon: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(n_steps + 1, 3)`` and actions of a drive on the simulated track.

    ``driver="centreline"`` follows the centreline the correct way
    (:func:`environment.robot.sim.centreline_action`), taking a random action
    with probability ``epsilon``; ``driver="random"`` takes random actions."""
    if driver not in ("centreline", "random"):
        raise ValueError(f"driver={driver!r}; use 'centreline' or 'random'")
    sim = RobotSim()
    rng = np.random.default_rng(seed)
    sim.reset(rng)
    poses, actions = [sim.pose()], []
    for _ in range(n_steps):
        if driver == "random" or rng.random() < epsilon:
            action = int(rng.integers(len(ACTIONS)))
        else:
            action = centreline_action(sim)
        sim.step(action)
        poses.append(sim.pose())
        actions.append(action)
    return np.array(poses), np.array(actions)


def plot_arena(
    path: np.ndarray | None = None, arena: Arena | None = None, ax=None, title: str | None = None
):
    """Figure 6.1b: the arena map, optionally with a path of poses ``(N, >=2)``."""
    arena = arena or Arena()
    c = arena.config
    if ax is None:
        fig, ax = plt.subplots(figsize=(4.2, 6.0))
    else:
        fig = ax.figure
    ax.imshow(
        arena.texture, origin="lower", extent=(0, c.width, 0, c.length), interpolation="nearest"
    )
    wall_colour = WALL_RGB / 255
    for x0, y0, x1, y1 in arena.wall_segments():
        ax.plot([x0, x1], [y0, y1], color=wall_colour, lw=4, solid_capstyle="round")
    isl = arena.island
    ax.fill(
        [isl.x0, isl.x1, isl.x1, isl.x0], [isl.y0, isl.y0, isl.y1, isl.y1], color="0.85", zorder=1
    )
    ax.text(
        (isl.x0 + isl.x1) / 2,
        (isl.y0 + isl.y1) / 2,
        "inner\nwalls",
        ha="center",
        va="center",
        fontsize=8,
    )
    for frac in (0.07, 0.32, 0.57, 0.82):
        x, y, h = arena.centreline_pose(arena.lap_length * frac)
        ax.annotate(
            "",
            xy=(x + 0.12 * math.cos(h), y + 0.12 * math.sin(h)),
            xytext=(x, y),
            arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 2},
            zorder=4,
        )
    ax.plot([], [], color="tab:blue", lw=2, label="correct direction")
    if path is not None:
        path = np.asarray(path)
        ax.plot(path[:, 0], path[:, 1], color="tab:green", lw=1.2, label="robot path")
        ax.plot(path[0, 0], path[0, 1], "o", color="tab:green", ms=6, label="start")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    ax.set_xlim(-0.03, c.width + 0.03)
    ax.set_ylim(-0.03, c.length + 0.03)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)  [48 in]")
    ax.set_ylabel("y (m)  [72 in]")
    ax.set_title(title or "Figure 6.1b: the simulated racetrack")
    return fig


def camera_views(seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """Grayscale camera frames at instructive moments of a drive: on the
    straight, approaching a marker pair, entering a corner, and turning right
    (spinning clockwise in place, the view of Figure 6.2)."""
    sim = RobotSim()
    sim.reset(np.random.default_rng(seed))
    a = sim.arena
    lx, ly = a.island.x1 - a.island.x0, a.island.y1 - a.island.y0
    right_straight = lx + 0.5 * math.pi * a.radius  # start of the right-hand long straight
    views = []
    for title, s in [
        ("straight", right_straight + 0.36),
        ("marker pair ahead", a.marker_positions[1] - 0.30),
        ("corner ahead", right_straight + ly - 0.35),
    ]:
        sim.robot.place(*a.centreline_pose(s))
        views.append((title, to_grayscale(sim.render_rgb())))
    sim.robot.place(*a.centreline_pose(right_straight + 0.36))
    for k in range(3):
        sim.step(RIGHT)
        views.append((f"turning right, step {k + 1}", to_grayscale(sim.render_rgb())))
    return views


def plot_camera_views(views: list[tuple[str, np.ndarray]] | None = None, title: str | None = None):
    """Figure 6.2: camera frames as the server sees them (64 x 64 grayscale)."""
    views = views if views is not None else camera_views()
    n = len(views)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.3 * cols, 2.5 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (name, gray) in zip(axes.ravel(), views, strict=False):
        ax.imshow(gray, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title(name, fontsize=9)
    fig.suptitle(
        title or "Figure 6.2: views from the simulated robot camera (64 x 64 grayscale)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def plot_reward_machine(config: RewardConfig = THESIS_REWARDS):
    """Section 6.5's reward machine: states, marker transitions and their rewards,
    with the per-step bumper and reverse terms listed beside it."""
    fig, ax = plt.subplots(figsize=(7.4, 3.2))
    pos = {"none": (0.0, 0.0), "yellow": (-2.2, -1.6), "red": (2.2, -1.6)}
    face = {"none": "white", "yellow": "#f0c814", "red": "#c8201f"}
    for name, (x, y) in pos.items():
        ax.add_patch(
            Circle((x, y), 0.45, facecolor=face[name], edgecolor="black", lw=1.5, zorder=2)
        )
        ax.text(
            x,
            y,
            name,
            ha="center",
            va="center",
            fontsize=10,
            color="white" if name == "red" else "black",
            zorder=3,
        )

    def arrow(a, b, text, rad, at, ha):
        (x0, y0), (x1, y1) = pos[a], pos[b]
        ax.add_patch(
            FancyArrowPatch(
                (x0, y0),
                (x1, y1),
                connectionstyle=f"arc3,rad={rad}",
                arrowstyle="-|>",
                mutation_scale=14,
                lw=1.3,
                shrinkA=24,
                shrinkB=24,
                zorder=1,
            )
        )
        ax.text(*at, text, ha=ha, va="center", fontsize=8)

    arrow("none", "yellow", "see yellow", 0.3, (-1.6, -0.35), "right")
    arrow("none", "red", "see red", -0.3, (1.6, -0.35), "left")
    arrow(
        "yellow",
        "none",
        f"see red\nreward {config.yellow_then_red:+g}",
        0.3,
        (-0.8, -1.45),
        "center",
    )
    arrow(
        "red",
        "none",
        f"see yellow\nreward {config.red_then_yellow:+g}",
        -0.3,
        (0.8, -1.45),
        "center",
    )
    ax.text(
        0,
        -2.55,
        f"same colour again: stay; any state -> none after {config.marker_memory_frames} frames without a marker",
        ha="center",
        fontsize=8,
    )
    bumper = "per press" if config.bumper_mode == "on_press" else "per step while pressed"
    ax.text(
        3.1,
        -0.2,
        f"every time step:\n  bumper {config.bumper:+g} ({bumper})\n  reverse {config.reverse:+g} (action backward)",
        fontsize=8,
        va="center",
    )
    ax.set_xlim(-3.2, 6.2)
    ax.set_ylim(-2.8, 0.7)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title("Section 6.5: the reward machine over the colour sensor", fontsize=10)
    return fig
