"""The quick and thesis budgets of every notebook, in one place.

A notebook's ``parameters`` cell picks a ``budget`` by name: ``"quick"`` for CI
and a first look, ``"thesis"`` for the thesis's own scale. What each name means
for a notebook is here, so the notebooks, the command line and the tests read
the same numbers. :func:`knobs` looks one up and says what to do with an
unknown name.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

BUDGET_NAMES = ("quick", "thesis")
"""The budgets every notebook knows, quickest first."""

CNN_EVOLUTION: Mapping[str, Mapping[str, Any]] = {
    # Section 7.6.1: population 100, 100 generations, cxpb 0.5, tournament 10, indpb 0.05
    "thesis": {"population_size": 100, "generations": 100},
    "quick": {"population_size": 32, "generations": 12},
}
"""Notebook 01: the GA of each compressor run (``NeuroevolutionHyperparameters.cnn_thesis``)."""

CNN_CEILING_SEARCH: Mapping[str, Mapping[str, Any]] = {
    "thesis": {"restarts": 3, "steps": 2000},
    "quick": {"restarts": 1, "steps": 1000},
}
"""Notebook 01: the search for the best arrangement of unit vectors
(:func:`thesis_lib.compressor.fitness_ceiling`)."""

RNN_EVOLUTION: Mapping[str, Mapping[str, Any]] = {
    # Section 7.6.2: population 96, 100 generations, cxpb 0.5, indpb 0.10, sigma 1.5
    "thesis": {"population_size": 96, "generations": 100, "episode_steps": 500},
    "quick": {"population_size": 20, "generations": 10, "episode_steps": 120},
}
"""Notebook 02: the GA of each controller run and the length of its races (control steps)."""


def knobs(budgets: Mapping[str, Mapping[str, Any]], budget: str) -> dict[str, Any]:
    """The settings of ``budget`` in one notebook's ``budgets`` (a copy), or a clear error."""
    if budget not in budgets:
        raise ValueError(f"budget must be one of {sorted(budgets)}, got {budget!r}")
    return dict(budgets[budget])
