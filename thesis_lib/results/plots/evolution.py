"""Figures of the neuroevolution experiments (Section 7.6).

* :func:`fitness_by_mutation` -- Figure 7.2: (a) maximum and (b) mean fitness
  per generation, one line per mutation probability.
* :func:`feature_scatter` -- Figure 7.3: the 40 normalised CNN feature vectors
  in 3-D at several generations of a run.
* :func:`fitness_panels` -- a grid of max/mean-per-generation panels, one per
  configuration (Figure 7.4 uses it for the 2x2 RNN grid).
* :func:`image_grid` and :func:`image_row` -- grayscale images with their names.

Every function takes logbooks as DataFrames indexed by generation with ``max``
and ``mean`` columns (``NeuroevolutionResult.logbook_frame()``) and returns a
matplotlib ``Figure``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator


def _check_frame(name: object, frame: pd.DataFrame, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(
            f"logbook for {name!r} lacks column(s) {missing}; pass "
            "NeuroevolutionResult.logbook_frame() (indexed by generation)"
        )


def fitness_by_mutation(
    runs: Mapping[float, pd.DataFrame | Sequence[pd.DataFrame]],
    thesis_best: float | None = 1.30,
    title: str = "Figure 7.2",
    ceiling: float | None = None,
) -> Figure:
    """Figure 7.2: max (a) and mean (b) fitness per generation for each mutation probability.

    ``runs`` maps the mutation probability α3 to that run's logbook frame, or to a
    list of frames, one per seed: the line is then the mean over the seeds and the
    shaded band runs from the lowest to the highest seed.
    ``thesis_best`` draws the thesis's best fitness as a dashed reference line
    in panel (a) (``None`` to omit it); ``ceiling`` (e.g. from
    :func:`thesis_lib.neuroevolution.compressor.fitness_ceiling`) a dotted line for the best
    fitness any network could reach.
    """
    if not runs:
        raise ValueError("fitness_by_mutation needs at least one run")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(runs)))
    n_seeds = 1
    for colour, (mutpb, frames) in zip(colours, sorted(runs.items())):
        frames = [frames] if isinstance(frames, pd.DataFrame) else list(frames)
        n_seeds = max(n_seeds, len(frames))
        for frame in frames:
            _check_frame(mutpb, frame, ("max", "mean"))
        for ax, column in zip(axes, ("max", "mean")):
            values = pd.concat([f[column] for f in frames], axis=1)
            ax.plot(values.index, values.mean(axis=1), color=colour, label=f"{mutpb:.2f}")
            if len(frames) > 1:
                ax.fill_between(
                    values.index, values.min(axis=1), values.max(axis=1), color=colour, alpha=0.15
                )
    if thesis_best is not None:
        axes[0].axhline(
            thesis_best, color="grey", ls="--", lw=1, label=f"thesis best {thesis_best}"
        )
    if ceiling is not None:
        axes[0].axhline(ceiling, color="black", ls=":", lw=1, label=f"ceiling ≈ {ceiling:.2f}")
    for ax, panel in zip(axes, ("(a) maximum fitness", "(b) mean fitness")):
        ax.set_title(panel)
        ax.set_xlabel("generation")
        ax.set_ylabel("fitness")
        ax.grid(alpha=0.3)
    seeds = f" (mean of {n_seeds} seeds, band: lowest to highest)" if n_seeds > 1 else ""
    fig.suptitle(f"{title}: fitness per generation by mutation probability{seeds}")
    fig.tight_layout()
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(
        handles,
        names,
        title="mutation probability",
        fontsize=8,
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        ncol=len(names),
    )
    return fig


def feature_scatter(
    features_by_generation: Mapping[int, np.ndarray],
    labels: Sequence[int] | np.ndarray | None = None,
    fitness_by_generation: Mapping[int, float] | None = None,
    label_names: Sequence[str] = ("track A", "track B"),
    title: str = "Figure 7.3",
) -> Figure:
    """Figure 7.3: 3-D scatter of the image features at several generations.

    ``features_by_generation`` maps a generation to the ``(n_images, 3)``
    L2-normalised features of that generation's best individual. ``labels``
    (0/1 per image, e.g. from :func:`thesis_lib.data.images.track_labels`)
    colours the points by track.
    """
    if not features_by_generation:
        raise ValueError("feature_scatter needs features for at least one generation")
    gens = sorted(features_by_generation)
    fig = plt.figure(figsize=(3.6 * len(gens), 3.8))
    for k, gen in enumerate(gens):
        feats = np.asarray(features_by_generation[gen])
        if feats.ndim != 2 or feats.shape[1] != 3:
            raise ValueError(f"generation {gen}: features must be (n_images, 3), got {feats.shape}")
        ax = fig.add_subplot(1, len(gens), k + 1, projection="3d")
        if labels is None:
            ax.scatter(feats[:, 0], feats[:, 1], feats[:, 2], s=14)
        else:
            labels_arr = np.asarray(labels)
            for value, marker in ((0, "o"), (1, "^")):
                sel = labels_arr == value
                name = label_names[value] if value < len(label_names) else str(value)
                ax.scatter(
                    feats[sel, 0], feats[sel, 1], feats[sel, 2], s=14, marker=marker, label=name
                )
        heading = f"generation {gen}"
        if fitness_by_generation is not None and gen in fitness_by_generation:
            heading += f"\nfitness {fitness_by_generation[gen]:.3f}"
        ax.set_title(heading, fontsize=9)
        for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            setter(0, 1)
        ax.tick_params(labelsize=6)
    if labels is not None:
        fig.axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{title}: normalised feature vectors of the 40 training images", y=1.03)
    fig.tight_layout()
    return fig


def fitness_panels(
    panels: Mapping[str, pd.DataFrame],
    ncols: int = 2,
    title: str = "",
    reference: Mapping[str, float] | None = None,
) -> Figure:
    """A grid with one max/mean-per-generation panel per configuration.

    ``panels`` maps a panel title (e.g. ``"(a) mutpb 0.02, tournament 2"``) to a
    logbook frame. ``reference`` optionally maps a panel title to a thesis value
    drawn as a dashed line. Figure 7.4 is this with four RNN configurations.
    """
    if not panels:
        raise ValueError("fitness_panels needs at least one panel")
    ncols = min(ncols, len(panels))  # one run (notebook 04's) gets one panel, not half a grid
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.4 * nrows), squeeze=False)
    for ax, (name, frame) in zip(axes.flat, panels.items()):
        _check_frame(name, frame, ("max", "mean"))
        ax.plot(frame.index, frame["max"], label="max")
        ax.plot(frame.index, frame["mean"], label="mean")
        if reference and name in reference:
            ax.axhline(reference[name], color="grey", ls="--", lw=1, label="thesis")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("generation")
        ax.xaxis.set_major_locator(  # the default ticks, less generation 2.5
            MaxNLocator(nbins="auto", steps=[1, 2, 2.5, 5, 10], integer=True)
        )
        ax.set_ylabel("fitness")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def image_grid(
    images: np.ndarray,
    names: Sequence[str] | None = None,
    ncols: int = 10,
    title: str = "",
    inches: float = 1.1,
    fontsize: float = 6,
) -> Figure:
    """The training images (Section 7.2) as a grid of grayscale thumbnails, ``inches`` wide."""
    images = np.asarray(images)
    nrows = int(np.ceil(len(images) / ncols))
    size = (inches * ncols, (inches + 0.15) * nrows)
    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k < len(images):
            ax.imshow(images[k], cmap="gray", vmin=0, vmax=255)
            if names is not None:
                ax.set_title(str(names[k]).removesuffix(".png"), fontsize=fontsize)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def image_row(frames: Mapping[str, np.ndarray], inches: float = 2.4) -> Figure:
    """Grayscale frames side by side, each titled by its key (notebook 00: what the race
    servers stream, a robot's next states, a view beside its mirror image)."""
    if not frames:
        raise ValueError("image_row: no frames to show; pass {title: (H, W) uint8 frame}")
    return image_grid(np.stack(list(frames.values())), list(frames), len(frames), "", inches, 9)
