"""The hyperparameters of NEUROEVOLUTION (Algorithm 1): Table 4.1 and the 2016 code's extras.

:class:`NeuroevolutionHyperparameters` holds α0 (population), α1 (tournament),
α2 (crossover), α3 (mutation probability), μ1 and σ1 (the mutation Gaussian),
the per-gene probability ``indpb``, the budget (generations), the initialisation
(uniform as published, or Gaussian with μ0 and σ0 as Table 4.1 describes),
optional elitism and the seed. Its defaults are Section 7.6.1's compressor run;
:meth:`~NeuroevolutionHyperparameters.rnn_thesis` applies Section 7.6.2's changes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

RNN_CHANGES: dict[str, Any] = {"population_size": 96, "gene_mutation_probability": 0.10}
"""What Section 7.6.2's controller runs change from the compressor's defaults (population
96; ``indpb`` 0.10, the 2016 code's); generations, cxpb and σ1 stay."""


@dataclass(frozen=True)
class NeuroevolutionHyperparameters:
    """Hyperparameters of NEUROEVOLUTION (Algorithm 1), Table 4.1 plus the published extras.

    The defaults are the thesis's own values, written here once: the CNN compressor
    run of Section 7.6.1 with mutation probability 0.20. :meth:`cnn_thesis` is
    that run at another mutation probability; :meth:`rnn_thesis` changes what
    Section 7.6.2 changes for the controller (:data:`RNN_CHANGES`). The budgets
    (:mod:`thesis_lib.experiments.budgets`) derive their thesis column from these.
    """

    population_size: int = 100
    """α0: number of individuals in the population (100 CNN, 96 RNN)."""
    tournament_size: int = 10
    """α1: individuals compared in each tournament (sampled with replacement)."""
    crossover_probability: float = 0.5
    """α2: probability that a consecutive pair undergoes two-point crossover."""
    mutation_probability: float = 0.20
    """α3: probability that an individual is mutated (DEAP's per-individual ``mutpb``)."""
    mutation_mean: float = 0.0
    """μ1: mean of the Gaussian added to a mutated gene."""
    mutation_std: float = 1.5
    """σ1: spread of the mutation Gaussian. Table 4.1 says "variance"; the code
    passed 1.5 to DEAP's ``sigma``, a standard deviation, which is what this is."""
    gene_mutation_probability: float = 0.05
    """``indpb``: probability that each gene of a mutated individual changes
    (0.05 for the CNN, 0.10 for the RNN in the 2016 code; not in Table 4.1)."""
    generations: int = 100
    """Computational budget of Algorithm 1's while loop: generations after the initial one."""
    init_scheme: Literal["uniform", "gaussian"] = "uniform"
    """``"uniform"``: genes uniform in [-init_bound, init_bound] (the published code);
    ``"gaussian"``: genes ~ N(μ0, σ0²) as Table 4.1 describes."""
    init_bound: float = 1.5
    """Half-width of the uniform initialisation (1.5 in the published code)."""
    init_mean: float = 0.0
    """μ0: mean of each gene of the initial population (``"gaussian"`` scheme only)."""
    init_std: float = 1.5
    """σ0: standard deviation of each initial gene (``"gaussian"`` scheme only; the
    thesis gives no value, 1.5 matches the uniform bound's scale)."""
    elitism: int = 0
    """Number of best parents copied into the next generation, replacing the worst
    offspring. 0 (off) as published."""
    hall_of_fame_size: int = 10
    """How many distinct best-ever individuals the hall of fame keeps."""
    seed: int = 0
    """Seeds ``random``, ``numpy`` and ``torch`` at the start of a fresh run."""

    def __post_init__(self) -> None:
        def fail(name: str, value: Any, need: str) -> None:
            raise ValueError(f"NeuroevolutionHyperparameters.{name} = {value!r}: {need}")

        for name in (
            "population_size",
            "tournament_size",
            "generations",
            "elitism",
            "hall_of_fame_size",
            "seed",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                fail(name, value, "must be an integer")
        if self.population_size < 2:
            fail(
                "population_size",
                self.population_size,
                "α0 must be at least 2 (crossover works on pairs)",
            )
        if self.tournament_size < 1:
            fail("tournament_size", self.tournament_size, "α1 must be at least 1")
        if self.tournament_size > self.population_size:
            fail(
                "tournament_size",
                self.tournament_size,
                f"α1 cannot exceed the population size α0 = {self.population_size}",
            )
        for name in ("crossover_probability", "mutation_probability", "gene_mutation_probability"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                fail(name, value, "a probability must lie in [0, 1]")
        if self.generations < 0:
            fail("generations", self.generations, "must be >= 0")
        if not 0 <= self.elitism < self.population_size:
            fail(
                "elitism",
                self.elitism,
                f"must be in [0, population_size) = [0, {self.population_size})",
            )
        if self.hall_of_fame_size < 1:
            fail("hall_of_fame_size", self.hall_of_fame_size, "must be at least 1")
        if not 0 <= self.seed < 2**32:
            fail("seed", self.seed, "must be in [0, 2**32)")
        if self.init_scheme not in ("uniform", "gaussian"):
            fail("init_scheme", self.init_scheme, "must be 'uniform' or 'gaussian'")
        for name in ("mutation_std", "init_std", "init_bound"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                fail(name, value, "must be a finite number >= 0")
        for name in ("mutation_mean", "init_mean"):
            if not np.isfinite(getattr(self, name)):
                fail(name, getattr(self, name), "must be finite")

    @classmethod
    def cnn_thesis(
        cls, mutation_probability: float = 0.20, **overrides: Any
    ) -> NeuroevolutionHyperparameters:
        """Section 7.6.1: population 100, 100 generations, cxpb 0.5, tournament 10, indpb 0.05
        (the defaults)."""
        return cls(**{"mutation_probability": mutation_probability, **overrides})

    @classmethod
    def rnn_thesis(
        cls, mutation_probability: float = 0.20, tournament_size: int = 10, **overrides: Any
    ) -> NeuroevolutionHyperparameters:
        """Section 7.6.2: population 96, 100 generations, cxpb 0.5, indpb 0.10."""
        base_values = {
            **RNN_CHANGES,
            "tournament_size": tournament_size,
            "mutation_probability": mutation_probability,
        }
        return cls(**{**base_values, **overrides})

    def replace(self, **changes: Any) -> NeuroevolutionHyperparameters:
        return dataclasses.replace(self, **changes)

    @classmethod
    def field_names(cls) -> frozenset[str]:
        """The names :meth:`replace` accepts (for the ``run_variant`` functions' checks)."""
        return frozenset(f.name for f in dataclasses.fields(cls))

    def initialisation_description(self) -> str:
        """One sentence naming the initialisation scheme, for notebooks and tables."""
        if self.init_scheme == "uniform":
            return (
                f"uniform in [-{self.init_bound:g}, {self.init_bound:g}] (the published 2016 code)"
            )
        return (
            f"Gaussian with mean μ0 = {self.init_mean:g} and std σ0 = {self.init_std:g} (Table 4.1)"
        )
