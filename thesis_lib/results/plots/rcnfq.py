"""Figures 8.1-8.7 of Chapter 8 (RC-NFQ on the robot).

The learning-curve figures take :class:`thesis_lib.rcnfq.fit.FitHistory` objects
(anything with ``train_loss``, ``validation_loss``, ``target_updates`` and
``best_iteration``). The thesis's colours are kept: training loss blue,
validation loss green, lowest validation loss yellow; in the enlarged view of
Figure 8.1b the last iteration before each target update is green and the first
after it red. Every function returns the matplotlib ``Figure``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib import animation
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from environment.robot.figures import plot_arena
from environment.robot.robot import ACTION_NAMES
from thesis_lib.rcnfq.online import replay_poses
from thesis_lib.results.registry import item, thesis_q_frame

TRAIN_COLOR = "tab:blue"
VALIDATION_COLOR = "tab:green"
BEST_COLOR = "gold"
AFTER_UPDATE_COLOR = "tab:red"


def _curves(history: Any) -> tuple[np.ndarray, np.ndarray, list[int], int]:
    train = np.asarray(history.train_loss, dtype=float)
    val = np.asarray(history.validation_loss, dtype=float)
    if len(train) == 0:
        raise ValueError("the fit history is empty; run FittedQ.fit first")
    return train, val, list(history.target_updates), int(history.best_iteration)


def _mark_best(ax: Axes, val: np.ndarray, best: int) -> None:
    if 0 <= best < len(val):
        ax.scatter(
            [best],
            [val[best]],
            s=90,
            color=BEST_COLOR,
            edgecolor="black",
            zorder=5,
            label=f"lowest validation {val[best]:.4g} (iteration {best})",
        )


def _legend_below(ax: Axes) -> None:
    """The legend under the axes, not over the curves' last iterations (where an
    'upper right' box hid the curves after a fit's last target update)."""
    entries = len(ax.get_legend_handles_labels()[0])
    ax.legend(
        fontsize=7,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.17),
        ncol=4 if entries <= 4 else 3,
        frameon=False,
    )


def _focus(ax: Axes, *curves: np.ndarray, skip_fraction: float = 0.02) -> None:
    """Fit the y-axis to the curves after their first ``skip_fraction`` of iterations.

    A fit's first iterations can sit orders of magnitude above the rest (the initial
    Q-network's outputs are far from the targets); drawn to scale they flatten every
    later curve. Values cut off are named in a note on the axes, not hidden.
    """
    n = max(len(c) for c in curves)
    start = min(max(2, round(skip_fraction * n)), n - 1)
    rest = np.concatenate([c[start:] for c in curves if len(c) > start])
    rest = rest[np.isfinite(rest)]
    if rest.size == 0:
        return
    low, high = float(rest.min()), float(rest.max())
    pad = 0.05 * (high - low or abs(high) or 1.0)
    peak = max(float(np.nanmax(c)) for c in curves)
    if peak > 2 * high + pad:  # only a spike that would flatten the rest
        ax.set_ylim(low - pad, high + pad)
        ax.annotate(
            f"first iterations up to {peak:.3g}, above the axis",
            xy=(0.01, 0.98),
            xycoords="axes fraction",
            va="top",
            fontsize=7,
            color="0.35",
        )


def plot_learning_curves(
    history: Any,
    ax: Axes | None = None,
    title: str | None = None,
    log_scale: bool = False,
    legend: bool = True,
) -> Axes:
    """Training (blue) and validation (green) loss per iteration, lowest validation
    loss in yellow, target-network updates as dotted lines (Figure 8.1a style)."""
    train, val, updates, best = _curves(history)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    it = np.arange(len(train))
    ax.plot(it, train, color=TRAIN_COLOR, lw=1, label="training loss")
    ax.plot(it, val, color=VALIDATION_COLOR, lw=1, label="validation loss")
    for k, update in enumerate(u for u in updates if u > 0):
        ax.axvline(update, color="0.6", ls=":", lw=1, label="target update" if k == 0 else None)
    _mark_best(ax, val, best)
    ax.set_xlabel("iteration (epoch)")
    ax.set_ylabel("MSE loss")
    if log_scale:
        ax.set_yscale("log")
    else:
        _focus(ax, train, val)
    if title:
        ax.set_title(title)
    if legend:
        _legend_below(ax)
    return ax


def plot_validation_detail(history: Any, ax: Axes | None = None, title: str | None = None) -> Axes:
    """Validation loss only (Figure 8.1b): the last iteration before each target
    update in green, the first after it in red, the lowest in yellow."""
    _, val, updates, best = _curves(history)
    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4))
    ax.plot(np.arange(len(val)), val, color="0.3", lw=1, label="validation loss")
    later = [u for u in updates if 0 < u < len(val)]
    if later:
        before = [u - 1 for u in later]
        ax.scatter(
            before, val[before], color=VALIDATION_COLOR, zorder=4, label="last before update"
        )
        ax.scatter(
            later, val[later], color=AFTER_UPDATE_COLOR, zorder=4, label="first after update"
        )
    _mark_best(ax, val, best)
    _focus(ax, val)
    ax.set_xlabel("iteration (epoch)")
    ax.set_ylabel("validation MSE")
    if title:
        ax.set_title(title)
    _legend_below(ax)
    return ax


def figure_8_1(history: Any) -> Figure:
    """Figure 8.1: (a) training and validation loss of batch 1, (b) validation enlarged."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.5))
    plot_learning_curves(history, a, title="(a) training and validation loss")
    plot_validation_detail(history, b, title="(b) validation loss around target updates")
    fig.suptitle("Figure 8.1: NFQ losses between target-network updates, batch 1")
    fig.tight_layout()
    return fig


def _lr_label(lr: float) -> str:
    return f"η = {lr:.2g}"


def _recorded(history: Any) -> dict[str, Any]:
    """The hyperparameters a FitHistory recorded (none for a bare history)."""
    return getattr(history, "hyperparameters", None) or {}


def _fit_settings(history: Any) -> str:
    """ "η = …, target every …, " of the fit behind ``history`` (its recorded
    hyperparameters, so a quick-budget figure names its own, not the thesis's), or ""."""
    hp = _recorded(history)
    if "learning_rate" not in hp or "target_update_every" not in hp:
        return ""
    rate = _lr_label(hp["learning_rate"]).replace("e-0", "e-")  # "η = 2.5e-5", as the thesis
    return f"{rate}, target every {hp['target_update_every']}, "


def figure_8_2(histories: Mapping[tuple[float, bool], Any]) -> Figure:
    """Figure 8.2: learning curves in a grid, one row per learning rate η, columns
    full batch and mini batch. ``histories[(lr, full_batch)]`` is a FitHistory."""
    if not histories:
        raise ValueError("no histories to plot")
    rates = sorted({lr for lr, _ in histories}, reverse=True)
    fig, axes = plt.subplots(len(rates), 2, figsize=(12, 3.4 * len(rates)), squeeze=False)
    for row, lr in enumerate(rates):
        for col, full in enumerate((True, False)):
            ax = axes[row, col]
            kind = "full batch" if full else "mini batch"
            if (lr, full) in histories:
                plot_learning_curves(histories[(lr, full)], ax, title=f"{_lr_label(lr)}, {kind}")
            else:
                ax.set_axis_off()
                ax.set_title(f"{_lr_label(lr)}, {kind}: not run")
    every = {_recorded(h).get("target_update_every") for h in histories.values()} - {None}
    period = f" (target every {every.pop()})" if len(every) == 1 else ""
    fig.suptitle(f"Figure 8.2: RMSprop learning rate and full vs mini batch{period}")
    fig.tight_layout(rect=(0, 0, 1, 0.99))
    return fig


def figure_full_vs_mini(
    full: Any, mini: Any, title: str, full_seeds: Sequence[Any] = (), mini_seeds: Sequence[Any] = ()
) -> Figure:
    """Figures 8.3 and 8.4: the same fit with full-batch (left) and mini-batch (right) RMSprop;
    the validation curves of further fit seeds (``*_seeds``) in grey beside seed 0's."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.5), sharey=True)
    for ax, first, others, kind in ((a, full, full_seeds, "full"), (b, mini, mini_seeds, "mini")):
        for n, other in enumerate(others):
            label = f"validation loss, {len(others)} other seed(s)" if n == 0 else None
            ax.plot(other.validation_loss, color="0.6", lw=0.8, alpha=0.8, label=label)
        plot_learning_curves(first, ax, title=f"{kind} batch" + (", seed 0" if others else ""))
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def figure_8_3(
    full: Any, mini: Any, full_seeds: Sequence[Any] = (), mini_seeds: Sequence[Any] = ()
) -> Figure:
    """Figure 8.3: η = 2.5e-5, 400 iterations between target updates (the thesis's; the
    title gives the fits' own), after episode 2."""
    title = f"Figure 8.3: {_fit_settings(full)}episode 2"
    return figure_full_vs_mini(full, mini, title, full_seeds, mini_seeds)


def figure_8_4(
    full: Any, mini: Any, full_seeds: Sequence[Any] = (), mini_seeds: Sequence[Any] = ()
) -> Figure:
    """Figure 8.4: the same after episode 3."""
    title = f"Figure 8.4: {_fit_settings(full)}episode 3"
    return figure_full_vs_mini(full, mini, title, full_seeds, mini_seeds)


def figure_8_5(
    kit_average_rewards: Sequence[float], label: str = "kit (simulated robot)"
) -> Figure:
    """Figure 8.5: average reward per episode, the kit's beside the thesis's (Table 8.4)."""
    thesis = item("Figure 8.5").thesis_values["average_reward"]
    kit = np.asarray(kit_average_rewards, dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.arange(1, len(thesis) + 1), thesis, "o--", color="0.4", label="thesis (real robot)")
    ax.plot(np.arange(1, len(kit) + 1), kit, "o-", color=TRAIN_COLOR, label=label)
    ax.axhline(0, color="0.8", lw=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("average reward per step")
    ax.set_xticks(np.arange(1, max(len(kit), len(thesis)) + 1))
    ax.set_title("Figure 8.5: average reward per episode")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _q_panel(ax: Axes, frame: pd.DataFrame, title: str) -> None:
    """One panel of Figure 8.6; each action keeps its colour and place in every panel."""
    width = 0.18
    for k, action in enumerate(ACTION_NAMES):
        rows = frame[frame["action"] == action].dropna(subset=["mean"])
        x = rows["episode"].to_numpy() + (k - (len(ACTION_NAMES) - 1) / 2) * width
        mean = rows["mean"].to_numpy()
        err = np.vstack([mean - rows["min"].to_numpy(), rows["max"].to_numpy() - mean])
        if len(rows):
            ax.errorbar(x, mean, yerr=err, fmt="o", capsize=3, label=action, color=f"C{k}")
    ax.set_xticks(sorted(set(frame["episode"])))
    ax.set_xlabel("episode")
    ax.set_ylabel("predicted Q of the action taken")
    ax.set_title(title, fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no predicted Q recorded", ha="center", transform=ax.transAxes)


def figure_8_6(kit_summary: pd.DataFrame, label: str = "kit (simulated robot)") -> Figure:
    """Figure 8.6: mean (dot) and min-max (bar) of the predicted Q per action and episode.

    Left, the kit's Q of the action taken over all steps
    (:func:`thesis_lib.rcnfq.summaries.q_prediction_summary`'s ``mean``/``min``/``max``),
    the statistic the thesis drew; middle, the kit's greedy steps only (``greedy_*``:
    an action never chosen greedily has no bar); right, the thesis (Table 8.5). An
    episode whose network did not run (ε = 1) has no bar, as in the thesis."""
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2), sharey=True)
    greedy = kit_summary.drop(columns=["mean", "min", "max"]).rename(
        columns={f"greedy_{s}": s for s in ("mean", "min", "max")}
    )
    _q_panel(axes[0], kit_summary, f"{label}: all steps")
    _q_panel(axes[1], greedy, f"{label}: greedy steps only")
    _q_panel(axes[2], thesis_q_frame(), "thesis (real robot, Table 8.5): all steps")
    fig.suptitle("Figure 8.6: predicted Q-values (mean, minimum, maximum) per action taken")
    fig.tight_layout()
    return fig


def figure_8_7(history: Any, with_dropout: Any | None = None) -> Figure:
    """Figure 8.7: NFQ without dropout, mini-batch RMSprop, η = 2.5e-4 (overfitting).

    ``with_dropout``, the same fit (data, start, budget) with dropout on, is drawn
    beside it on the same axes scale, so the difference dropout makes is visible.
    """
    panels = 1 if with_dropout is None else 2
    fig, axes = plt.subplots(1, panels, figsize=(7 * panels, 4.5), squeeze=False, sharey=True)
    plot_learning_curves(history, axes[0, 0], log_scale=True)
    axes[0, 0].set_title("Figure 8.7: no dropout, mini batch, η = 2.5e-4")
    if with_dropout is not None:
        plot_learning_curves(with_dropout, axes[0, 1], log_scale=True)
        axes[0, 1].set_title("the same fit with dropout 0.25 (kit addition)")
    fig.tight_layout()
    return fig


def robot_drive_animation(
    drives: Mapping[str, tuple[np.ndarray, np.ndarray]], every: int = 3, interval_ms: int = 150
) -> animation.FuncAnimation:
    """The robot's camera view (top) and its path on the arena map so far (bottom),
    one column per drive. ``drives[label] = (frames, poses)``: uint8 ``(N + 1, 64, 64)``
    frames and ``(N + 1, >=2)`` poses of the same steps (e.g. from
    :func:`thesis_lib.rcnfq.online.replay_poses`); one animation frame per ``every`` steps."""
    labels = list(drives)
    n = min(len(frames) for frames, _ in drives.values())
    fig, axes = plt.subplots(
        2, len(labels), figsize=(3.2 * len(labels), 6.4), height_ratios=[1, 1.5], squeeze=False
    )
    images, paths, heads = [], [], []
    for col, label in enumerate(labels):
        frames = drives[label][0]
        cam, arena = axes[0, col], axes[1, col]
        images.append(cam.imshow(frames[0], cmap="gray", vmin=0, vmax=255))
        cam.set_xticks([])
        cam.set_yticks([])
        cam.set_title(label, fontsize=9)
        plot_arena(None, ax=arena, title="path so far")
        arena.title.set_fontsize(9)
        arena.legend().remove()
        arena.tick_params(labelsize=7)
        arena.set_xlabel("x (m)", fontsize=8)
        arena.set_ylabel("y (m)", fontsize=8)
        (line,) = arena.plot([], [], color="tab:green", lw=1.2)
        (head,) = arena.plot([], [], "o", color="tab:red", ms=5)
        paths.append(line)
        heads.append(head)
    caption = fig.suptitle("step 0", fontsize=9)
    fig.tight_layout()

    def draw(k: int) -> list[Any]:
        for col, label in enumerate(labels):
            frames, poses = drives[label]
            images[col].set_data(frames[k])
            paths[col].set_data(poses[: k + 1, 0], poses[: k + 1, 1])
            heads[col].set_data([poses[k, 0]], [poses[k, 1]])
        caption.set_text(f"time step {k}")
        return [*images, *paths, *heads, caption]

    anim = animation.FuncAnimation(
        fig, draw, frames=list(range(0, n, every)), interval=interval_ms, blit=False
    )
    plt.close(fig)
    return anim


def save_robot_drive(config: Any, experience: Any, path: str | Path, steps: int = 600) -> Path:
    """Save :func:`robot_drive_animation` of the first ``steps`` steps of the first and the
    last episode of an ``experience`` recorded by :func:`thesis_lib.rcnfq.online.run_online`
    with ``config``, as a GIF at ``path`` (6 frames a second, one every ``steps // 40``
    steps; notebook 03). Each drive is titled by its episode and ε; the poses are replayed
    (:func:`thesis_lib.rcnfq.online.replay_poses`), so the data must be the kit's own.
    Returns ``path``."""

    shown = min(config.episode_length, steps)
    drives = {
        f"episode {i + 1} (ε = {config.epsilon_schedule[i]:g})": (
            experience.episodes[i].frames[: shown + 1],
            replay_poses(config, i, experience.episodes[i], shown),
        )
        for i in (0, config.episodes - 1)
    }
    anim = robot_drive_animation(drives, every=max(1, shown // 40))
    anim.save(path, writer="pillow", fps=6, dpi=60)
    return Path(path)
