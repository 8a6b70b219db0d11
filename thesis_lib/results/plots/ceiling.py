"""The ceiling of Section 7.2's objective, drawn (notebook 01, "How high can the fitness go?").

The objective sees only non-negative unit vectors, so the best arrangement of free points
on the positive octant of the unit sphere bounds what any compressor can score
(:func:`thesis_lib.neuroevolution.compressor.ceiling_arrangements`). This figure shows that
arrangement and sets its fitness beside the GA's runs and the thesis's reported best.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from thesis_lib.neuroevolution.compressor import normalise_features


def _octant_arcs(ax) -> None:
    """The three quarter circles that bound the positive octant of the unit sphere."""
    t = np.linspace(0.0, np.pi / 2, 50)
    c, s, z = np.cos(t), np.sin(t), np.zeros_like(t)
    for x, y, w in ((c, s, z), (c, z, s), (z, c, s)):
        ax.plot(x, y, w, color="0.7", lw=0.8)


def _pair_distances(unit: np.ndarray) -> np.ndarray:
    rows, cols = np.triu_indices(len(unit), k=1)
    return np.linalg.norm(unit[rows] - unit[cols], axis=1)


def corner_arrangement(n_images: int) -> np.ndarray:
    """The "corner" arrangement: the images in three groups as equal as can be, one on each
    axis. Every pair across groups is sqrt(2) apart and pairs within a group 0 apart, so
    the mean distance is high and the minimum 0."""
    return np.eye(3)[np.arange(n_images) % 3]


def _group_sizes(n_images: int) -> list[int]:
    """How many images :func:`corner_arrangement` puts on each axis."""
    return np.bincount(np.arange(n_images) % 3, minlength=3).tolist()


def _arrangement_panel(ax, points: np.ndarray, heading: str) -> float:
    """One arrangement as unit vectors on the octant, titled with its mean + min = fitness."""
    unit = normalise_features(torch.as_tensor(points, dtype=torch.float64)).numpy()
    distances = _pair_distances(unit)
    _octant_arcs(ax)
    ax.scatter(unit[:, 0], unit[:, 1], unit[:, 2], s=16, color="C3", depthshade=False)
    ax.view_init(elev=25, azim=45)
    for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setter(0, 1)
    ax.tick_params(labelsize=6)
    fitness = float(distances.mean() + distances.min())
    ax.set_title(
        f"{heading}\nmean distance {distances.mean():.3f} + min {distances.min():.3f}"
        f" = {fitness:.3f}",
        fontsize=9,
    )
    return fitness


def ceiling_figure(
    arrangement: np.ndarray,
    runs_best: Mapping[str, Sequence[float]],
    thesis_best: float,
) -> Figure:
    """(a) The corner arrangement (:func:`corner_arrangement`); (b) the best arrangement the
    ceiling search found (``arrangement``, ``(n_images, 3)``, normalised here as the
    objective does), whose fitness is the ceiling; (c) the ceiling beside each group of
    ``runs_best`` (a label -> the best fitness of each of its runs, e.g. the GA's runs per
    mutation probability) and the thesis's ``thesis_best``."""
    points = np.asarray(arrangement, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"the arrangement must be (n_images, 3) points, got {points.shape}")
    fig = plt.figure(figsize=(14.0, 4.2))
    n = len(points)
    _arrangement_panel(
        fig.add_subplot(1, 3, 1, projection="3d"),
        corner_arrangement(n),
        f"(a) three corners ({', '.join(map(str, _group_sizes(n)))} images)",
    )
    ceiling = _arrangement_panel(
        fig.add_subplot(1, 3, 2, projection="3d"),
        points,
        f"(b) the best arrangement found of {n} points",
    )
    _fitness_strip(fig.add_subplot(1, 3, 3), ceiling, runs_best, thesis_best)
    fig.tight_layout()
    return fig


def _fitness_strip(ax, ceiling: float, runs_best: Mapping[str, Sequence[float]], thesis: float):
    """Panel (b): one row of dots per group of runs, the ceiling and the thesis as lines."""
    names = list(runs_best)
    for row, name in enumerate(names):
        values = np.asarray(runs_best[name], dtype=np.float64)
        ax.plot(values, np.full(len(values), row), "o", color="C0", alpha=0.7)
    ax.axvline(ceiling, color="C3", ls="--", label=f"ceiling (b) {ceiling:.3f}")
    ax.axvline(thesis, color="k", ls=":", label=f"thesis's best {thesis:g}")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.invert_yaxis()
    ax.set_xlabel("best Section 7.2 fitness of a run")
    ax.set_title("(c) every run's best against the ceiling", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
