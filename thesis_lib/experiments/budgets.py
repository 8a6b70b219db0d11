"""The quick and thesis budgets of every notebook, in one place.

A notebook's ``parameters`` cell picks a ``budget`` by name: ``"quick"`` for CI
and a first look, ``"thesis"`` for the thesis's own scale. What each name means
for a notebook is here, so the notebooks, the command line and the tests read
the same numbers. :func:`knobs` looks one up and says what to do with an
unknown name; :func:`start_notebook` is every notebook's first call, and
:func:`scaled_down_label` names a run smaller than the thesis's.

The quick column is defined here. The thesis column is not: each thesis value is
written once, as a default of its algorithm's settings
(:class:`~thesis_lib.neuroevolution.hyperparameters.NeuroevolutionHyperparameters`,
:class:`~thesis_lib.policy_search.controller.PolicyEvaluationConfig`,
:class:`~thesis_lib.rcnfq.hyperparameters.RCNFQHyperparameters` and its presets,
:class:`~thesis_lib.rcnfq.online.OnlineConfig`), and read from there.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

from thesis_lib.common.seeding import seed_everything
from thesis_lib.experiments.chapter7_cnn import THESIS_MUTATION_PROBABILITIES
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import PolicyEvaluationConfig
from thesis_lib.rcnfq.hyperparameters import preset
from thesis_lib.rcnfq.online import OnlineConfig

if TYPE_CHECKING:
    import torch

_CNN = NeuroevolutionHyperparameters.cnn_thesis()
_RNN = NeuroevolutionHyperparameters.rnn_thesis()
_SWEEP, _NO_DROPOUT = preset("comparison"), preset("no_dropout")

BUDGET_NAMES = ("quick", "thesis")
"""The budgets every notebook knows, quickest first."""

CNN_EVOLUTION: Mapping[str, Mapping[str, Any]] = {
    # Section 7.6.1: population 100, 100 generations
    "thesis": {"population_size": _CNN.population_size, "generations": _CNN.generations},
    "quick": {"population_size": 32, "generations": 12},
}
"""Notebook 01: the GA of each compressor run (``NeuroevolutionHyperparameters.cnn_thesis``)."""

CNN_SEEDS: Mapping[str, int] = {"thesis": 5, "quick": 2}
"""Notebook 01: how many seeds (``seed``, ``seed + 1``, ...) run the whole mutation sweep;
Figure 7.2 shows their mean and spread. The thesis reports one run per setting."""

CNN_CEILING_SEARCH: Mapping[str, Mapping[str, Any]] = {
    "thesis": {"restarts": 3, "steps": 2000},
    "quick": {"restarts": 3, "steps": 1000},
}
"""Notebook 01: the search for the best arrangement of unit vectors
(:func:`thesis_lib.neuroevolution.compressor.fitness_ceiling`)."""

RNN_EVOLUTION: Mapping[str, Mapping[str, Any]] = {
    # Section 7.6.2: population 96, 100 generations; Section 7.5: 500-step races
    "thesis": {
        "population_size": _RNN.population_size,
        "generations": _RNN.generations,
        "episode_steps": PolicyEvaluationConfig().episode_steps,
    },
    "quick": {"population_size": 20, "generations": 10, "episode_steps": 120},
}
"""Notebook 02: the GA of each controller run and the length of its races (control steps)."""

TORCS: Mapping[str, Mapping[str, Any]] = {
    "quick": {
        "capture_span": 300.0,
        "cnn_population": 16,
        "cnn_generations": 4,
        "cnn_mutation_probabilities": (0.05, 0.20),
        "population_size": 10,
        "generations": 2,
        "episode_steps": 30,
        "server_sets": 1,
    },
    "thesis": {
        "capture_span": None,
        "cnn_population": _CNN.population_size,
        "cnn_generations": _CNN.generations,
        "cnn_mutation_probabilities": THESIS_MUTATION_PROBABILITIES,
        "population_size": 40,
        "generations": 20,
        "episode_steps": 200,
        "server_sets": 2,
    },
}
"""Notebook 04 (Chapter 7 on TORCS): the metres of each lap the 40 training frames sample
(None: the whole lap, as Section 7.2); Algorithm 1's GA on them (one seed, the
mutation probabilities of Section 7.6.1); Algorithm 2's GA on TORCS (Section 7.6.2's
best setting, 0.20 / 10) with its races' control steps and the TORCS server sets
racing in parallel. Its thesis budget is meant to fit about an hour on 2 cores
(population 24, 12 generations and 150-step races took 16.5 min on a 2-core AMD EPYC,
11 min of it Algorithm 2; this size races about 3.6 times as many steps);
the thesis's own scale (population 96, 100 generations, 500-step races) runs with
``torcs_scale="thesis"`` on a Dask cluster of TORCS workers (notebook 04)."""


RCNFQ: Mapping[str, Mapping[str, Any]] = {
    "quick": {
        "episode_length": 250,
        "iteration_scale": 0.02,
        "sweep_iterations": 12,
        "sweep_every": 4,
        "subset_steps": 150,
        "no_dropout_iterations": 150,
        "no_dropout_every": 50,
        "random_episodes": 2,
        "batch_mode_seeds": 2,
    },
    "thesis": {
        "episode_length": OnlineConfig().episode_length,
        "iteration_scale": 1.0,
        "sweep_iterations": _SWEEP.iterations,
        "sweep_every": _SWEEP.target_update_every,
        "subset_steps": None,
        "no_dropout_iterations": _NO_DROPOUT.iterations,
        "no_dropout_every": _NO_DROPOUT.target_update_every,
        "random_episodes": 3,
        "batch_mode_seeds": 3,
    },
}
"""Notebook 03 and ``python -m thesis_lib.experiments.chapter8 make-experience``: steps per episode; the iteration scale of the loop's fits (1 = the
thesis's 1000, 1650 and 1650); the Figure 8.2 sweep's and Figure 8.7's iterations
and target period (the thesis gives neither length; 1000 and 200 are batch 1's,
this kit's choice); ``subset_steps``, the steps of episode 2 these side fits use
(None: all); how many ε = 1 episodes measure the random policy for Table 8.4; and how
many fit seeds (dropout masks and mini-batch order; the loop's own fit is the first) each
batch mode of Figures 8.3 and 8.4 gets, so their verdicts test the thesis's ordering
against the seeds' spread (one seed decided it before; issue 27)."""


def knobs(budgets: Mapping[str, Mapping[str, Any]], budget: str) -> dict[str, Any]:
    """The settings of ``budget`` in one notebook's ``budgets`` (a copy), or a clear error."""
    if budget not in budgets:
        raise ValueError(f"budget must be one of {sorted(budgets)}, got {budget!r}")
    return dict(budgets[budget])


def _check_budget(budget: str) -> None:
    if budget not in BUDGET_NAMES:
        raise ValueError(f"budget must be one of {list(BUDGET_NAMES)}, got {budget!r}")


class NotebookStart(NamedTuple):
    """What :func:`start_notebook` settled: unpack it as ``results_dir, show_progress, device``."""

    results_dir: Path
    """The notebook's results folder, absolute and created."""
    show_progress: bool
    """Whether long loops show a tqdm bar."""
    device: torch.device
    """The device :func:`thesis_lib.common.seeding.seed_everything` chose."""


def start_notebook(
    budget: str, seed: int, results_dir: str | Path, show_progress: bool | None = None
) -> NotebookStart:
    """The shared start of notebooks 00-03, after their ``parameters`` cell.

    Checks that ``budget`` is one of :data:`BUDGET_NAMES`, makes ``results_dir``
    absolute and creates it, seeds ``random``, ``numpy`` and ``torch`` with ``seed``,
    and turns progress bars on at the thesis budget when ``show_progress`` is None
    (long runs show progress; quick runs keep the executed notebook short). Prints
    one line saying so.
    """

    _check_budget(budget)
    device = seed_everything(seed)
    results_dir = Path(results_dir).resolve()
    results_dir.mkdir(parents=True, exist_ok=True)
    progress = budget == "thesis" if show_progress is None else bool(show_progress)
    print(f"budget={budget}, seed={seed}, device={device}, results in {results_dir}")
    return NotebookStart(results_dir, progress, device)


def scaled_down_label(budget: str, detail: str = "", iteration_scale: float = 1.0) -> str | None:
    """A run's label when it is smaller than the thesis's, e.g. ``"Quick run (population 32,
    12 generations)"`` (``"Quick run"`` with no ``detail``), ``"Scaled-down run
    (iteration_scale 0.1)"`` at the thesis budget with fewer RC-NFQ iterations, and None
    for a thesis-scale run; its thesis items then say "differs"
    (:mod:`thesis_lib.results.chapter7_items`, :mod:`thesis_lib.results.chapter8_items`)."""
    _check_budget(budget)
    if budget == "thesis":
        if iteration_scale < 1:
            return f"Scaled-down run (iteration_scale {iteration_scale:g})"
        return None
    return f"Quick run ({detail})" if detail else "Quick run"


def rcnfq_settings(budget: str, iteration_scale: float | None = None) -> dict[str, Any]:
    """:data:`RCNFQ` ``[budget]``; ``iteration_scale`` scales the thesis's iterations."""
    settings = knobs(RCNFQ, budget)
    if iteration_scale is not None:
        thesis = RCNFQ["thesis"]
        settings["iteration_scale"] = iteration_scale
        for key in ("sweep_iterations", "no_dropout_iterations"):
            settings[key] = max(2, round(thesis[key] * iteration_scale))
        for key in ("sweep_every", "no_dropout_every"):
            settings[key] = max(1, round(thesis[key] * iteration_scale))
    return settings
