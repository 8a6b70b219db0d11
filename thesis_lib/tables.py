"""Tables computed from the code, never typed in.

* :func:`architecture` -- the layer tables 7.1 (CNN compressor) and 8.1 (the
  Q-network's conv trunk), traced from the model with forward hooks.
* :func:`q_network_summary` -- Table 8.2, the Q-network as a whole.
* :func:`to_markdown` -- a dependency-free markdown rendering for reports.
"""

from __future__ import annotations

from collections import defaultdict

import pandas as pd
import torch
from torch import nn

from thesis_lib.networks import QNetwork

ARCHITECTURE_COLUMNS = ["Layer", "Input", "Output", "Filter Width", "Filters", "Stride", "Parameters"]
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
        label = labels.get(type(module), type(module).__name__)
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
        rows.append([numbered, shape_in, shape_out, width, filters, stride, n_params or NOT_APPLICABLE])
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


def to_markdown(frame: pd.DataFrame, float_format: str = "{:.4g}") -> str:
    """Render a DataFrame as a GitHub markdown table without optional dependencies."""

    def cell(value: object) -> str:
        if isinstance(value, float):
            return "" if pd.isna(value) else float_format.format(value)
        return str(value).replace("|", "\\|")

    header = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- Chapter 4 / 7


def neuroevolution_hyperparameters(hp, applies: str = "CNN compressor") -> pd.DataFrame:
    """Table 4.1 from a :class:`~thesis_lib.neuroevolution.NeuroevolutionHyperparameters`.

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
    :func:`thesis_lib.compressor.fitness_ceiling`) adds a ``kit / ceiling`` column.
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
