"""Figures of the evolved RNN controller (Sections 7.6.2-7.7).

* :func:`figure_7_4` -- max and mean fitness per generation, one panel per
  (mutation probability, tournament size) configuration, with the thesis's
  best and the built-in driver's fitness as reference lines.
* :func:`controller_paths` -- the controller's paths on the track maps (Figure 5.2 layout).
* :func:`frame_strip` -- a strip of the 64x64 frames the controller saw.
* :func:`control_signals` -- steering and acceleration over time, per track.
* :func:`drive_animation` -- a matplotlib animation of the frames of both races.

All take a :class:`thesis_lib.policy_search.controller.ControllerRun` (from ``evaluate_single``)
or logbook frames (``NeuroevolutionResult.logbook_frame()``) and return a
matplotlib ``Figure`` (or ``FuncAnimation``).
"""

from __future__ import annotations

from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib import animation
from matplotlib.figure import Figure

from environment.race.figures import figure_5_2
from thesis_lib.results.plots.evolution import fitness_panels


def figure_7_4(
    runs: Mapping[tuple[float, int], pd.DataFrame],
    thesis_best: Mapping[tuple[float, int], float] | None = None,
    driver_fitness: float | None = None,
    threshold: float | None = 250.0,
    title: str = "Figure 7.4",
) -> Figure:
    """Figure 7.4: one max/mean panel per (α3, α1) configuration of Section 7.6.2."""
    names = {key: f"mutpb {key[0]:.2f}, tournament {key[1]}" for key in runs}
    reference = {names[k]: v for k, v in (thesis_best or {}).items() if k in names}
    fig = fitness_panels(
        {names[k]: frame for k, frame in runs.items()},
        title=f"{title}: RNN controller fitness per generation",
        reference=reference,
    )
    for ax in fig.axes:
        if driver_fitness is not None:
            ax.axhline(driver_fitness, color="tab:green", ls=":", lw=1, label="built-in driver")
        if threshold is not None:
            ax.axhline(
                threshold, color="tab:red", ls="-.", lw=0.8, label=f"milestone {threshold:.1f}"
            )
        ax.legend(fontsize=7, loc="lower right")
    return fig


def controller_paths(run, title: str = "Evolved controller's paths") -> Figure:
    """The controller's path on each track map (Figure 5.2's drawing, with paths)."""

    fig = figure_5_2(run.tracks, paths=run.paths)
    for ax, track in zip(fig.axes, run.tracks):
        terms = run.terms[track]
        ax.set_title(
            f"{track}: fitness {run.track_fitness[track]:.1f}, {terms['distance']:.0f} m, "
            f"{int(terms['ever_off_track'])} steps off track",
            fontsize=9,
        )
    fig.suptitle(title)
    return fig


def frame_strip(run, n_frames: int = 10, title: str = "What the controller sees") -> Figure:
    """``n_frames`` evenly spaced 64x64 frames of each race, one row per track."""
    rows = len(run.tracks)
    fig, axes = plt.subplots(rows, n_frames, figsize=(1.2 * n_frames, 1.65 * rows), squeeze=False)
    for r, track in enumerate(run.tracks):
        frames = run.frames[track]
        picks = np.linspace(0, len(frames) - 1, n_frames).round().astype(int)
        for ax, k in zip(axes[r], picks):
            ax.imshow(frames[k], cmap="gray", vmin=0, vmax=255)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"step {k}", fontsize=6)
        axes[r, 0].set_ylabel(track, fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def control_signals(run, control_dt: float = 0.198, title: str = "Control signals") -> Figure:
    """Steering (a) and acceleration (b) over time on each track (Section 7.4's outputs)."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 4.6), sharex=True)
    for track in run.tracks:
        actions = run.actions[track]
        t = np.arange(len(actions)) * control_dt
        axes[0].plot(t, actions[:, 0], lw=0.9, label=track)
        axes[1].plot(t, actions[:, 1], lw=0.9, label=track)
    axes[0].set_ylabel("steering\n(+ = left)")
    axes[0].set_ylim(-1.05, 1.05)
    axes[1].set_ylabel("acceleration")
    axes[1].set_ylim(-0.05, 1.05)
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def drive_animation(run, every: int = 1, interval_ms: int = 100) -> animation.FuncAnimation:
    """The frames of every race side by side, one animation frame per ``every`` control steps."""
    fig, axes = plt.subplots(1, len(run.tracks), figsize=(2.4 * len(run.tracks), 2.6))
    axes = np.atleast_1d(axes)
    images = []
    for ax, track in zip(axes, run.tracks):
        images.append(ax.imshow(run.frames[track][0], cmap="gray", vmin=0, vmax=255))
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(track, fontsize=9)
    steps = range(0, len(run.frames[run.tracks[0]]), every)
    label = fig.suptitle("step 0", fontsize=9)

    def draw(k: int):
        for image, track in zip(images, run.tracks):
            image.set_data(run.frames[track][k])
        label.set_text(f"control step {k}")
        return [*images, label]

    anim = animation.FuncAnimation(fig, draw, frames=list(steps), interval=interval_ms, blit=False)
    plt.close(fig)
    return anim
