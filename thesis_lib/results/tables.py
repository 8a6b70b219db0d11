"""Tables computed from the code, never typed in.

* :func:`architecture` -- the layer tables 7.1 (CNN compressor) and 8.1 (the
  Q-network's conv trunk), traced from the model with forward hooks.
* :func:`q_network_summary` -- Table 8.2, the Q-network as a whole.
* :func:`to_markdown` -- a dependency-free markdown rendering for reports.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from environment.robot.robot import ACTION_NAMES
from thesis_lib.networks import QNetwork
from thesis_lib.neuroevolution.ga import run_summary
from thesis_lib.rcnfq.hyperparameters import TABLE_4_2_SYMBOLS, RCNFQHyperparameters
from thesis_lib.rcnfq.online import OnlineConfig
from thesis_lib.results.registry import figure_7_4_thesis_rows, item, thesis_q_frame

ARCHITECTURE_COLUMNS = [
    "Layer",
    "Input",
    "Output",
    "Filter Width",
    "Filters",
    "Stride",
    "Parameters",
]
NOT_APPLICABLE = "-"

_LABELS: dict[type[nn.Module], str] = {
    nn.Conv2d: "Convolutional",
    nn.ReLU: "ReLU",
    nn.MaxPool2d: "Max Pooling",
    nn.Dropout: "Dropout",
    nn.Flatten: "Flatten",
    nn.Linear: "Dense",
}


def _shape(tensor: torch.Tensor) -> str:
    dims = tuple(tensor.shape[1:])
    return f"({dims[0]})" if len(dims) == 1 else str(dims)


def _pair(value: int | tuple[int, ...]) -> tuple[int, ...]:
    return value if isinstance(value, tuple) else (value, value)


def _trace(module: nn.Module, example: torch.Tensor) -> list[tuple[nn.Module, str, str]]:
    """(leaf module, input shape, output shape) in execution order."""
    calls: list[tuple[nn.Module, str, str]] = []

    def hook(mod: nn.Module, inputs: tuple[torch.Tensor, ...], output: torch.Tensor) -> None:
        calls.append((mod, _shape(inputs[0]), _shape(output)))

    leaves = [m for m in module.modules() if not list(m.children())]
    handles = [m.register_forward_hook(hook) for m in leaves]
    was_training = module.training
    try:
        module.eval()
        with torch.no_grad():
            module(example)
    finally:
        module.train(was_training)
        for handle in handles:
            handle.remove()
    return calls


def architecture(model: nn.Module, activation_label: str | None = None) -> pd.DataFrame:
    """Layer table in the format of Tables 7.1 and 8.1.

    For a :class:`~thesis_lib.networks.QNetwork` this is Table 8.1, its conv
    trunk (activations are labelled "Activation" as in the thesis); for the
    :class:`~thesis_lib.networks.CNNCompressor` it is Table 7.1. Any module with
    an ``example_input()`` method (or a trunk of one) can be traced.
    """
    if isinstance(model, QNetwork):
        traced, example = model.trunk, model.example_input()
        activation_label = activation_label or "Activation"
    else:
        if not hasattr(model, "example_input"):
            raise TypeError(
                f"{type(model).__name__} has no example_input(); architecture() needs one "
                "to trace layer shapes"
            )
        traced, example = model, model.example_input()
    labels = dict(_LABELS)
    if activation_label:
        labels[nn.ReLU] = activation_label
    counters: dict[str, int] = defaultdict(int)
    rows = []
    for module, shape_in, shape_out in _trace(traced, example):
        label = next(
            (labels[cls] for cls in type(module).__mro__ if cls in labels), type(module).__name__
        )
        counters[label] += 1
        width = filters = stride = NOT_APPLICABLE
        if isinstance(module, nn.Conv2d):
            width = _pair(module.kernel_size)[0]
            filters = module.out_channels
            stride = str(_pair(module.stride))
        elif isinstance(module, nn.MaxPool2d):
            width = _pair(module.kernel_size)[0]
        n_params = sum(p.numel() for p in module.parameters(recurse=False))
        numbered = label if label == "Flatten" else f"{label} {counters[label]}"
        rows.append(
            [numbered, shape_in, shape_out, width, filters, stride, n_params or NOT_APPLICABLE]
        )
    return pd.DataFrame(rows, columns=ARCHITECTURE_COLUMNS)


def q_network_summary(model: QNetwork) -> pd.DataFrame:
    """Table 8.2: the Q-network (conv trunk, action input, merge, dense head)."""
    example = model.example_input()
    model_was_training = model.training
    model.eval()
    with torch.no_grad():
        features = model.trunk(example)
    model.train(model_was_training)
    n_features, n_actions = features.shape[1], model.n_actions
    n_merged = n_features + n_actions
    hidden = model.dense1.out_features

    def params(module: nn.Module) -> int:
        return sum(p.numel() for p in module.parameters())

    activation = "Activation" if model.wiring == "thesis" else "(no activation: published wiring)"
    rows = [
        ["ConvNet", _shape(example), f"({n_features})", params(model.trunk)],
        ["Action Input", f"({n_actions})", f"({n_actions})", NOT_APPLICABLE],
        ["Merge", f"({n_features}) and ({n_actions})", f"({n_merged})", NOT_APPLICABLE],
        ["Dense 1", f"({n_merged})", f"({hidden})", params(model.dense1)],
        [activation, f"({hidden})", f"({hidden})", NOT_APPLICABLE],
        ["Dropout", f"({hidden})", f"({hidden})", NOT_APPLICABLE],
        ["Dense 2", f"({hidden})", f"({model.dense2.out_features})", params(model.dense2)],
    ]
    return pd.DataFrame(rows, columns=["Layer", "Input", "Output", "Parameters"])


def show_table(frame: pd.DataFrame) -> None:
    """Display ``frame`` in a notebook as the Markdown of :func:`to_markdown`, which reads the
    same in the executed notebook, its HTML and the report."""
    from IPython.display import Markdown, display

    display(Markdown(to_markdown(frame)))


def to_markdown(frame: pd.DataFrame, float_format: str = "{:.4g}") -> str:
    """Render a DataFrame as a GitHub markdown table without optional dependencies."""

    def cell(value: object) -> str:
        if isinstance(value, float):
            return "" if pd.isna(value) else float_format.format(value)
        return str(value).replace("|", "\\|")

    header = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += [
        "| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)
    ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# Chapter 8 / RC-NFQ tables (Tables 4.2, 8.3, 8.4, 8.5)
# ---------------------------------------------------------------------------


def table_4_2(
    hyperparameters: object | None = None,
    online_config: object | None = None,
    include_kit_settings: bool = False,
) -> pd.DataFrame:
    """Table 4.2: the RC-NFQ hyperparameters with the values in use.

    The fitting rows come from :class:`thesis_lib.rcnfq.hyperparameters.RCNFQHyperparameters`
    (default: its defaults, which are batch 1's), α_len and α_eps from
    :class:`thesis_lib.rcnfq.online.OnlineConfig` (default: the thesis's 5000 and
    4). ``include_kit_settings`` adds the knobs the thesis varies in Chapter 8 but
    does not list (full batch, validation split, sampling, wiring, RMSprop
    constants, the ε schedule, the replay protocol) below the eight thesis rows.
    """
    from dataclasses import fields

    hp = hyperparameters if hyperparameters is not None else RCNFQHyperparameters()
    online = online_config if online_config is not None else OnlineConfig()

    def value(name: str) -> object:
        return getattr(hp, name) if hasattr(hp, name) else getattr(online, name)

    rows = [
        [symbol, description, value(name), name]
        for name, (symbol, description) in TABLE_4_2_SYMBOLS.items()
    ]
    if include_kit_settings:
        skip = set(TABLE_4_2_SYMBOLS) | {"device", "chunk_size", "seed"}
        for source, names in (
            (hp, [f.name for f in fields(hp)]),
            (online, ["epsilon_schedule", "replay"]),
        ):
            for name in names:
                if name not in skip:
                    rows.append(
                        ["-", "kit setting (not in Table 4.2)", getattr(source, name), name]
                    )
    frame = pd.DataFrame(rows, columns=["Hyperparameter", "Description", "Value", "Field"])
    frame["Value"] = frame["Value"].astype(str)
    return frame


def _best(value: object) -> float:
    """A best validation loss given as a number or a FitHistory."""
    return float(getattr(value, "best_validation_loss", value))


def table_8_3(results: dict[tuple[float, bool], object]) -> pd.DataFrame:
    """Table 8.3: best validation loss by learning rate, full vs mini batch, with the thesis's.

    ``results[(learning_rate, full_batch)]`` is a best validation loss or a
    :class:`~thesis_lib.rcnfq.fit.FitHistory`. Learning rates the thesis used are
    always listed (kit cells NaN where not run).
    """

    thesis = item("Table 8.3").thesis_values
    rates = sorted(set(thesis["full_batch"]) | {lr for lr, _ in results}, reverse=True)
    rows = []
    for lr in rates:
        rows.append(
            {
                "Learning Rate": lr,
                "kit full-batch": _best(results[(lr, True)])
                if (lr, True) in results
                else float("nan"),
                "thesis full-batch": thesis["full_batch"].get(lr, float("nan")),
                "kit mini-batch": _best(results[(lr, False)])
                if (lr, False) in results
                else float("nan"),
                "thesis mini-batch": thesis["mini_batch"].get(lr, float("nan")),
            }
        )
    return pd.DataFrame(rows)


def table_8_4(rewards_per_episode: list) -> pd.DataFrame:
    """Table 8.4: average and total reward per episode, kit beside thesis.

    ``rewards_per_episode`` is a list of per-step reward arrays (one per
    episode). The thesis's episodes had 5000 steps; compare averages when the
    kit's episodes are shorter.
    """
    import numpy as np

    thesis = item("Table 8.4").thesis_values
    n = max(len(rewards_per_episode), len(thesis["average_reward"]))
    rows = []
    for k in range(n):
        r = (
            np.asarray(rewards_per_episode[k], dtype=float)
            if k < len(rewards_per_episode)
            else None
        )
        has_thesis = k < len(thesis["average_reward"])
        rows.append(
            {
                "Episode": k + 1,
                "epsilon (thesis)": thesis["epsilon"][k] if has_thesis else float("nan"),
                "kit steps": len(r) if r is not None else 0,
                "kit average reward": float(r.mean()) if r is not None else float("nan"),
                "thesis average reward": thesis["average_reward"][k]
                if has_thesis
                else float("nan"),
                "kit total reward": float(r.sum()) if r is not None else float("nan"),
                "thesis total reward": thesis["total_reward"][k] if has_thesis else float("nan"),
            }
        )
    return pd.DataFrame(rows)


def table_8_5(kit_summary: pd.DataFrame) -> pd.DataFrame:
    """Table 8.5: per episode and action, the predicted Q (mean, min, max) and the count,
    kit beside thesis, then the kit's greedy-only view.

    ``kit_summary`` is :func:`thesis_lib.rcnfq.summaries.q_prediction_summary` output.
    The first columns are the thesis's statistic: Q of the action taken over every step
    (random ones too) on which the network ran; NaN where it did not (ε = 1, the
    thesis's "-"). Then each action's share of the episode's greedy steps, the kit's
    beside the thesis's as inferred from its counts and ε (not printed in the thesis;
    :func:`~thesis_lib.results.registry.thesis_q_frame`), and the kit's Q statistics
    over the greedy steps alone (the 2016 ``q_predicted``), which the thesis does not
    give.
    """
    shared = ("mean", "min", "max", "action_count", "greedy_share")
    thesis = thesis_q_frame()[["episode", "action", *shared]].rename(
        columns={c: f"thesis {c}" for c in shared}
    )
    greedy = ("greedy_mean", "greedy_min", "greedy_max")
    kit = kit_summary[["episode", "action", *shared, *greedy]].rename(
        columns={c: f"kit {c}" for c in (*shared, *greedy)}
    )
    merged = pd.merge(kit, thesis, on=["episode", "action"], how="outer")
    order = {name: k for k, name in enumerate(ACTION_NAMES)}
    merged = merged.sort_values(
        ["episode", "action"], key=lambda c: c.map(order) if c.name == "action" else c
    )
    columns = ["episode", "action"]
    for stat in shared:
        columns += [f"kit {stat}", f"thesis {stat}"]
    columns += [f"kit {stat}" for stat in greedy]
    merged = merged[columns].rename(
        columns={
            "episode": "Episode",
            "action": "Action",
            "thesis greedy_share": "thesis greedy_share (inferred)",
        }
    )
    return merged.reset_index(drop=True)


# --------------------------------------------------------------------------- Chapter 4 / 7


def neuroevolution_hyperparameters(hp, applies: str = "CNN compressor") -> pd.DataFrame:
    """Table 4.1 from a :class:`~thesis_lib.neuroevolution.hyperparameters.NeuroevolutionHyperparameters`.

    Columns: the thesis symbol, what it applies to, its purpose (Table 4.1's
    wording), and the value this run used; rows the thesis does not list
    (``indpb``, the uniform initialisation, elitism, generations) are marked
    "(not in Table 4.1)".
    """
    if hp.init_scheme == "uniform":
        init_value = f"not used: uniform in [-{hp.init_bound:g}, {hp.init_bound:g}] instead"
    else:
        init_value = f"{hp.init_mean:g}, {hp.init_std:g} (std)"
    rows = [
        ["μ0, σ0", "initial population", "mean and variance for each entry", init_value],
        ["α0", "initial population", "population size", hp.population_size],
        ["α1", "tournament selection", "tournament size", hp.tournament_size],
        ["α2", "two-point crossover", "crossover probability", hp.crossover_probability],
        ["μ1", "gaussian mutation", "mutation mean", hp.mutation_mean],
        [
            "σ1",
            "gaussian mutation",
            "mutation variance (used as standard deviation)",
            hp.mutation_std,
        ],
        [
            "α3",
            "gaussian mutation",
            "mutation probability (per individual)",
            hp.mutation_probability,
        ],
        [
            "indpb",
            "gaussian mutation",
            "per-gene mutation probability (not in Table 4.1)",
            hp.gene_mutation_probability,
        ],
        [
            "init",
            "initial population",
            "initialisation scheme (not in Table 4.1)",
            hp.initialisation_description(),
        ],
        [
            "budget",
            "main loop",
            "generations after the initial one (not in Table 4.1)",
            hp.generations,
        ],
        [
            "elitism",
            "replacement",
            "best parents kept (not in Table 4.1; 0 as published)",
            hp.elitism,
        ],
    ]
    frame = pd.DataFrame(
        rows, columns=["Hyperparameter", "Applies to", "Purpose", f"Value used ({applies})"]
    )
    frame[frame.columns[-1]] = frame[frame.columns[-1]].astype(str)
    return frame


def sweep_summary(sweeps: Mapping[int, Mapping[float, Any]]) -> pd.DataFrame:
    """One row per run of :func:`~thesis_lib.experiments.chapter7_cnn.run_mutation_sweep` results by
    seed, ``sweeps[seed][mutation probability]``: the run's seed, its numbers
    (:func:`thesis_lib.neuroevolution.ga.run_summary`) and its wall time."""

    return pd.DataFrame(
        [
            {
                "sweep seed": sweep_seed,
                "mutation probability": p,
                "run seed": r.hyperparameters.seed,
                **run_summary(r),
                "run seconds": r.wall_time_s,
            }
            for sweep_seed, runs in sweeps.items()
            for p, r in runs.items()
        ]
    )


def seed_spread(summary: pd.DataFrame) -> pd.DataFrame:
    """Per mutation probability, the best fitness over the seeds of :func:`sweep_summary`:
    mean, standard deviation, lowest and highest."""
    best = summary.groupby("mutation probability")["best fitness"]
    return pd.DataFrame(
        {
            "seeds": best.count(),
            "mean best": best.mean(),
            "sd": best.std(ddof=1),
            "lowest": best.min(),
            "highest": best.max(),
        }
    ).reset_index()


def best_fitness_by_mutation(
    best: dict[float, float],
    thesis_best: float = 1.30,
    thesis_mutpb: float = 0.20,
    generations_to_best: dict[float, int] | None = None,
    ceiling: float | None = None,
) -> pd.DataFrame:
    """Best CNN fitness per mutation probability next to the thesis's 1.30 (Section 7.6.1).

    The thesis reports only its overall best (1.30, with mutation probability
    0.20), so that value sits in the row for 0.20 and the other rows' thesis
    column is empty. ``ceiling`` (the best fitness any network could reach,
    :func:`thesis_lib.neuroevolution.compressor.fitness_ceiling`) adds a ``kit / ceiling`` column.
    """
    rows = []
    for mutpb in sorted(best):
        thesis = thesis_best if abs(mutpb - thesis_mutpb) < 1e-12 else float("nan")
        row = {
            "mutation probability": mutpb,
            "kit best fitness": float(best[mutpb]),
            "thesis best fitness": thesis,
            "kit / thesis best": float(best[mutpb]) / thesis_best,
        }
        if generations_to_best is not None:
            row["generation of kit best"] = int(generations_to_best[mutpb])
        if ceiling is not None:
            row["kit / ceiling"] = float(best[mutpb]) / ceiling
        rows.append(row)
    return pd.DataFrame(rows)


def best_fitness_of_sweep(runs: Mapping[float, Any], ceiling: float) -> pd.DataFrame:
    """:func:`best_fitness_by_mutation` of a sweep's ``{mutation probability: result}``: each
    run's best fitness and the generation whose population first held it (notebook 01)."""
    return best_fitness_by_mutation(
        {p: r.best_fitness for p, r in runs.items()},
        generations_to_best={p: int(np.argmax(r.generation_best_fitness)) for p, r in runs.items()},
        ceiling=ceiling,
    )


def final_relu_hypothesis(published: float, without_relu: float, thesis: float) -> pd.DataFrame:
    """Notebook 01's hypothesis check: the best fitness of Table 7.1's network (with ReLU 4),
    of the same network without ReLU 4, and the thesis's reported best (1.30)."""
    return pd.DataFrame(
        [
            {"network": "Table 7.1 (with ReLU 4)", "kit best fitness": published},
            {"network": "without ReLU 4", "kit best fitness": without_relu},
            {"network": "thesis (reported)", "kit best fitness": thesis},
        ]
    )


def grid_wall_times(runs: Mapping[tuple[float, int], Any]) -> pd.DataFrame:
    """Notebook 02's grid: generations, evaluations and wall time per (α3, α1) run."""
    rows = []
    for (mutpb, tournament), r in runs.items():
        generations = r.hyperparameters.generations
        rows.append(
            {
                "mutpb α3": mutpb,
                "tournament α1": tournament,
                "generations": generations,
                "evaluations": int(r.logbook_frame()["nevals"].sum()),
                "run seconds": round(r.wall_time_s, 1),
                "seconds / generation": round(r.wall_time_s / (generations + 1), 2),
            }
        )
    return pd.DataFrame(rows)


def _first_generation_above(frame: pd.DataFrame, level: float) -> int | str:
    hits = frame.index[frame["max"] >= level]
    return int(hits[0]) if len(hits) else "not reached"


def figure_7_4_comparison(
    runs: Mapping[tuple[float, int], Any], driver_fitness: float, threshold: float
) -> pd.DataFrame:
    """Section 7.6.2's numbers beside the kit's, per (α3, α1): best fitness and when it
    was found, the first generations above ``threshold`` and above 90 % of the built-in
    driver, the final maximum, and the ratio to the driver."""

    thesis = figure_7_4_thesis_rows()
    rows = []
    for key, r in runs.items():
        frame = r.logbook_frame()
        best, generation, note = thesis.get(key, ("-", "-", "not run in the thesis"))
        rows.append(
            {
                "mutpb α3": key[0],
                "tournament α1": key[1],
                "kit best": round(r.best_fitness, 1),
                "kit gen of best": int(np.argmax(r.generation_best_fitness)),
                "kit first gen ≥ threshold": _first_generation_above(frame, threshold),
                "kit first gen ≥ 90% driver": _first_generation_above(frame, 0.9 * driver_fitness),
                "kit final max": round(float(frame["max"].iloc[-1]), 1),
                "kit / driver": round(r.best_fitness / driver_fitness, 3),
                "thesis best": best,
                "thesis gen of best": generation,
                "thesis note": note,
            }
        )
    return pd.DataFrame(rows)
