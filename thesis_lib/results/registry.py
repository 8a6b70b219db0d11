"""Registry of every table and figure in the thesis.

Each :class:`Item` names the thesis number and caption, the notebook that
regenerates it, the artefact file stem, and the thesis's own values where it
reports numbers. Notebooks save artefacts through :mod:`thesis_lib.results.artefacts`
using these keys, so file names cannot drift, and the report lists every item,
marking the ones a run did not produce as missing.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

NB_ENVIRONMENTS = "00_environments.ipynb"
NB_CNN = "01_cnn_compressor_evolution.ipynb"
NB_RNN = "02_rnn_controller_evolution.ipynb"
NB_RCNFQ = "03_rcnfq.ipynb"
NB_TORCS = "04_chapter7_on_torcs.ipynb"


@dataclass(frozen=True)
class Item:
    """One thesis table or figure."""

    key: str
    """Thesis number, e.g. ``"Table 7.1"`` or ``"Figure 8.1"``; a kit item made another way
    names it after the number, e.g. ``"Figure 7.4 (TORCS)"``, and an item the thesis has no
    number for starts with "Kit table" or "Kit figure"."""
    caption: str
    notebook: str
    """The notebook in ``notebooks/`` that regenerates it."""
    thesis_values: dict[str, Any] = field(default_factory=dict)
    """Numbers the thesis reports for this item (empty where it reports none)."""

    @property
    def kind(self) -> Literal["table", "figure"]:
        return "table" if "table" in re.findall(r"[a-z]+", self.key.lower())[:2] else "figure"

    @property
    def artefact(self) -> str:
        """File stem, e.g. ``table_7_1`` -> ``table_7_1.csv`` / ``.md``; ``figure_7_2`` -> ``.png``;
        ``"Figure 7.4 (TORCS)"`` -> ``figure_7_4_torcs``; ``"Kit table: transfer (TORCS)"`` ->
        ``kit_table_transfer_torcs``."""
        return "_".join(re.findall(r"[a-z0-9]+", self.key.lower()))

    @property
    def files(self) -> tuple[str, ...]:
        if self.kind == "table":
            return (f"{self.artefact}.csv", f"{self.artefact}.md")
        return (f"{self.artefact}.png",)


_ITEMS = [
    Item("Table 4.1", "Hyperparameters for the NEUROEVOLUTION algorithm", NB_CNN),
    Item("Table 4.2", "Hyperparameters for the RC-NFQ algorithm", NB_RCNFQ),
    Item(
        "Figure 5.1",
        "Sample input images from the race-car simulator (full view, 64x64 grayscale)",
        NB_ENVIRONMENTS,
    ),
    Item("Figure 5.2", "The two mirror-image training tracks", NB_ENVIRONMENTS),
    Item(
        "Figure 6.1",
        "The robot and its environment (arena map with the robot's path)",
        NB_ENVIRONMENTS,
    ),
    Item("Figure 6.2", "View from the robot camera as it turns right", NB_ENVIRONMENTS),
    Item(
        "Table 7.1", "Convolutional neural network configuration", NB_CNN, {"total_parameters": 993}
    ),
    Item("Figure 7.1", "Architecture of the convolutional neural network", NB_CNN),
    Item(
        "Figure 7.2",
        "Fitness per generation by mutation probability (a: max, b: mean)",
        NB_CNN,
        {"best_fitness": 1.30, "best_mutpb": 0.20},
    ),
    Item(
        "Figure 7.3", "Feature vectors as evolution advances, separating the input images", NB_CNN
    ),
    Item(
        "Figure 7.4",
        "Comparison of hyperparameter choices for evolving the RNN controller",
        NB_RNN,
        {
            "mutpb=0.20,tournament=10": {
                "best": 330.7,
                "best_generation": 39,
                "note": "330.1 already at generation 12",
                "near_best": 330.1,
                "near_best_generation": 12,
            },
            "mutpb=0.02,tournament=2": {"best": 319.7, "fitness_at_generation_10": 283.1},
            "mutpb=0.20,tournament=2": {
                "best": 308.3,
                "best_generation": 8,
                "note": "collapsed to a max of 78.7 at generation 23",
                "collapsed_max": 78.7,
                "collapse_generation": 23,
            },
            "mutpb=0.02,tournament=10": {
                "note": "slightly below 0.02/2; its average never approached its maximum"
            },
            "all": {
                "first_generation_above_250": "<= 10",
                "threshold": 250.0,
                "within_generations": 10,
            },
        },
    ),
    Item(
        "Table 8.1",
        "Convolutional neural network architecture (Q-network trunk)",
        NB_RCNFQ,
        {"trunk_parameters": 9264},
    ),
    Item("Table 8.2", "Q-network architecture", NB_RCNFQ, {"total_parameters": 305713}),
    Item(
        "Figure 8.1",
        "NFQ training and validation loss between target updates, batch 1",
        NB_RCNFQ,
        {"iterations": 1000, "learning_rate": 1e-3, "target_update_every": 200},
    ),
    Item(
        "Figure 8.2",
        "Learning curves by RMSprop learning rate, mini- vs full-batch",
        NB_RCNFQ,
        # Section 8.3.2: "The smoothest validation set learning curve was obtained with an
        # RMSprop learning rate of 2.5e-5, which reached a validation loss of 1.07 at epoch
        # number 396" (the batch mode is not named; both 2.5e-5 curves are compared).
        {"smoothest_learning_rate": 2.5e-5, "validation_loss": 1.07, "epoch": 396},
    ),
    Item(
        "Table 8.3",
        "Best validation loss for different RMSprop hyperparameters (batch 2)",
        NB_RCNFQ,
        {
            "full_batch": {1e-3: 1.07, 2.5e-4: 1.03, 1e-4: 1.03, 2.5e-5: 1.00},
            "mini_batch": {1e-3: 1.06, 2.5e-4: 1.06, 1e-4: 1.05, 2.5e-5: 1.07},
        },
    ),
    Item(
        "Figure 8.3",
        "Learning curves, lr 2.5e-5, 400 iterations between updates, after episode 2",
        NB_RCNFQ,
        {"full_batch_best": (1.05, 759), "mini_batch_best": (1.02, 717)},
    ),
    Item(
        "Figure 8.4",
        "Learning curves, lr 2.5e-5, 400 iterations between updates, after episode 3",
        NB_RCNFQ,
        {"full_batch_best": (1.20, 770), "mini_batch_best": (1.12, 356)},
    ),
    Item(
        "Table 8.4",
        "Reward per episode",
        NB_RCNFQ,
        {
            "average_reward": [-0.476, -0.226, -0.234, -0.122],
            "total_reward": [-2381.5, -1131.1, -1171.7, -609.3],
            "epsilon": [1.0, 0.5, 0.5, 0.2],
        },
    ),
    Item(
        "Figure 8.5",
        "Average reward per episode",
        NB_RCNFQ,
        {"average_reward": [-0.476, -0.226, -0.234, -0.122]},
    ),
    Item(
        "Table 8.5",
        "Predicted action-values per episode",
        NB_RCNFQ,
        {
            "action_count": {
                1: [1296, 1214, 1214, 1276],
                2: [629, 617, 3109, 645],
                3: [648, 661, 3087, 604],
                4: [286, 230, 4231, 253],
            },
            "mean_q": {
                2: [-0.43, -0.47, -0.46, -0.49],
                3: [-1.00, -1.05, -1.02, -1.09],
                4: [-1.14, -1.13, -1.18, -1.20],
            },
            "min_q": {
                2: [-1.72, -1.97, -1.76, -1.55],
                3: [-1.81, -1.67, -1.72, -1.54],
                4: [-1.75, -1.62, -2.19, -1.89],
            },
            "max_q": {
                2: [1.12, 1.32, 1.23, 0.84],
                3: [0.51, 0.27, 0.61, 0.01],
                4: [0.65, 0.32, 0.62, 0.09],
            },
            "actions": ["forward", "backward", "left", "right"],
        },
    ),
    Item("Figure 8.6", "Predicted Q-values (mean, minimum and maximum) per action taken", NB_RCNFQ),
    Item("Figure 8.7", "NFQ without dropout, mini-batch RMSprop, lr 2.5e-4: overfitting", NB_RCNFQ),
    # Chapter 7 on the real TORCS 1.3.7 (notebook 04; environment/torcs/README.md)
    Item(
        "Figure 5.1 (TORCS)",
        "A driver's-view frame from TORCS's renderer before and after preprocessing",
        NB_TORCS,
    ),
    Item("Figure 5.2 (TORCS)", "The two mirror-image training tracks on TORCS", NB_TORCS),
    Item(
        "Figure 7.2 (TORCS)",
        "Compressor fitness per generation by mutation probability, on 40 TORCS frames",
        NB_TORCS,
        {"best_fitness": 1.30, "best_mutpb": 0.20},
    ),
    Item("Figure 7.3 (TORCS)", "Feature vectors separating the 40 TORCS frames", NB_TORCS),
    Item(
        "Figure 7.4 (TORCS)",
        "RNN controller evolved on TORCS: fitness per generation",
        NB_TORCS,
        {"mutpb=0.20,tournament=10": {"best": 330.7, "best_generation": 39}},
    ),
    Item(
        "Kit table: transfer (TORCS)",
        "Controllers evolved in one world, raced in the other (kit simulator and TORCS)",
        NB_TORCS,
    ),
    Item(
        "Kit table: Section 7.5 scale (TORCS)",
        "Section 7.5's fitness of TORCS drivers under the readings of its race length",
        NB_TORCS,
        {"best_fitness": 330.7},
    ),
]

WIRING_2016 = "2016 wiring"
"""The label of the Chapter 8 items made with the 2016 code's Q-network wiring."""
WIRING_ITEMS = (
    "Table 8.2",
    "Figure 8.1",
    "Figure 8.2",
    "Table 8.3",
    "Figure 8.3",
    "Figure 8.4",
    "Table 8.4",
    "Figure 8.5",
    "Table 8.5",
    "Figure 8.6",
    "Figure 8.7",
)
"""The Chapter 8 items that change with the Q-network's wiring: each has a twin made by
notebook 03 with ``wiring="published"`` (the 2016 code's Dense 256 output bypassing the
ReLU), with the thesis's values of the original."""


def wiring_key(key: str, wiring: str = "thesis") -> str:
    """The registry key of ``key`` made with ``wiring``: ``key`` itself for Table 8.2's
    wiring (``"thesis"``), ``"<key> (2016 wiring)"`` for the 2016 code's (``"published"``)."""
    if wiring == "thesis":
        return key
    if wiring == "published":
        return f"{key} ({WIRING_2016})"
    raise ValueError(f"wiring must be 'thesis' or 'published', got {wiring!r}")


def _with_wiring_twins(items: list[Item]) -> list[Item]:
    """``items`` with the :data:`WIRING_ITEMS` twins after the last Chapter 8 item."""
    by_key = {i.key: i for i in items}
    twins = [
        Item(
            wiring_key(key, "published"),
            f"{by_key[key].caption}; the 2016 code's wiring (no ReLU after Dense 256)",
            NB_RCNFQ,
            by_key[key].thesis_values,
        )
        for key in WIRING_ITEMS
    ]
    last = max(k for k, i in enumerate(items) if i.notebook == NB_RCNFQ)
    return items[: last + 1] + twins + items[last + 1 :]


_ITEMS = _with_wiring_twins(_ITEMS)
REGISTRY: dict[str, Item] = {item.key: item for item in _ITEMS}


def item(key: str) -> Item:
    """Look up a registry item by its thesis number, e.g. ``item("Figure 7.2")``."""
    try:
        return REGISTRY[key]
    except KeyError:
        known = ", ".join(REGISTRY)
        raise KeyError(f"{key!r} is not a thesis table or figure in the registry; known: {known}")


def items_for(notebook: str) -> list[Item]:
    """The items a notebook is responsible for, in thesis order."""
    return [i for i in _ITEMS if i.notebook == notebook]


def thesis_q_frame():
    """Table 8.5's thesis numbers as a long ``pandas.DataFrame`` in the columns of
    :func:`thesis_lib.rcnfq.summaries.q_prediction_summary` (episode, action, mean, min,
    max, action_count, q_steps, greedy_share); NaN where the thesis prints "-" (episode
    1, ε = 1).

    The thesis's statistics cover every step (``q_steps`` = ``action_count``; see the
    summaries module). ``greedy_share`` is **not printed in the thesis**: it is inferred
    from the counts and Table 8.4's ε, as the share of greedy steps that chose the
    action if the ε N random steps split evenly over the 4 actions,
    (count - ε N / 4) / ((1 - ε) N). It is an estimate (the random split is not exactly
    even), so it can fall a little below 0 or above 1, and is shown as computed."""
    import numpy as np
    import pandas as pd

    values = item("Table 8.5").thesis_values
    epsilon = dict(enumerate(item("Table 8.4").thesis_values["epsilon"], start=1))
    rows = []
    for episode, counts in values["action_count"].items():
        n, eps = sum(counts), epsilon[episode]
        for a, name in enumerate(values["actions"]):
            has_q = episode in values["mean_q"]
            rows.append(
                {
                    "episode": episode,
                    "action": name,
                    "mean": values["mean_q"][episode][a] if has_q else np.nan,
                    "min": values["min_q"][episode][a] if has_q else np.nan,
                    "max": values["max_q"][episode][a] if has_q else np.nan,
                    "action_count": counts[a],
                    "q_steps": counts[a] if has_q else 0,
                    "greedy_share": (counts[a] - eps * n / len(counts)) / ((1 - eps) * n)
                    if eps < 1
                    else np.nan,
                }
            )
    return pd.DataFrame(rows)


def figure_7_4_thesis_rows() -> dict[tuple[float, int], tuple[str, str, str]]:
    """Section 7.6.2 per (mutation probability, tournament size), as a comparison table
    prints it: (best fitness, generation of the best, note); ``"-"`` where the thesis
    gives no generation, and the note in place of a best it gives no number for."""
    rows = {}
    for name, values in item("Figure 7.4").thesis_values.items():
        if not name.startswith("mutpb="):
            continue
        mutpb, tournament = (part.split("=")[1] for part in name.split(","))
        note = values.get("note", "")
        if "fitness_at_generation_10" in values:
            note = f"{values['fitness_at_generation_10']} by generation 10"
        best = str(values["best"]) if "best" in values else note
        generation = str(values["best_generation"]) if "best_generation" in values else "-"
        rows[(float(mutpb), int(tournament))] = (best, generation, note if "best" in values else "")
    return rows
