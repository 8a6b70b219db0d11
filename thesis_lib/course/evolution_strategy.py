"""A (1+λ) evolution strategy: a second direct policy search to set beside Algorithm 1.

The genetic algorithm of Algorithm 1 keeps a population and recombines it. The
simplest evolution strategy keeps one parent ``x`` and a step size ``σ``. Every
generation it draws λ children ``x + σ z`` with ``z ~ N(0, I)``, scores them in
one batched call, and the best child replaces the parent when it is at least as
fit. ``σ`` adapts by a one-fifth success rule: it grows by a factor 1.5 after a
generation whose best child beat the parent and shrinks by 1.5^(-1/4) after one
that did not, so it stays the same on average when one generation in five
succeeds. CMA-ES (the ``cma`` package, not a dependency of this kit) also adapts
the shape of the search distribution; this strategy is what is left without it,
and :func:`cma_es` runs CMA-ES on the same interface when ``cma`` is installed.

The objective has the interface of :mod:`thesis_lib.neuroevolution.ga`'s evaluators:
a ``(N, D)`` matrix in, ``(N,)`` fitness out, larger is better, so
``CompressorObjective(images)`` (notebook 01) and
``BatchedPolicyEvaluator(cnn, config)`` (notebook 02) plug in as they are.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

GROW = 1.5
"""Factor applied to σ after a generation that improved on the parent."""
SHRINK = GROW ** (-1 / 4)
"""Factor applied to σ after a generation that did not: four failures undo one success."""


@dataclass
class EvolutionStrategyResult:
    """What :func:`one_plus_lambda` returns."""

    best: np.ndarray
    """The final parent: the fittest point evaluated."""
    best_fitness: float
    history: pd.DataFrame
    """One row per generation (0 = the start point): ``evaluations`` so far, the parent's
    ``best fitness`` after that generation, and the ``sigma`` used for the next one."""

    @property
    def evaluations(self) -> int:
        """The objective's evaluations the run used."""
        return int(self.history["evaluations"].iloc[-1])


def one_plus_lambda(
    objective: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    sigma: float = 0.5,
    offspring: int = 10,
    evaluations: int = 1000,
    seed: int = 0,
) -> EvolutionStrategyResult:
    """Maximise ``objective`` from ``x0`` with a (1+λ) evolution strategy (module docstring).

    ``offspring`` is λ, the children per generation; the run stops before a generation
    would take the evaluations past ``evaluations`` (the start point counts as one).
    The same ``seed`` gives the same run.
    """
    if offspring < 1:
        raise ValueError(f"offspring = {offspring}: need at least one child per generation")
    if not sigma > 0:
        raise ValueError(f"sigma = {sigma}: the step size must be positive")
    rng = np.random.default_rng(seed)
    parent = np.asarray(x0, dtype=np.float64).copy()
    if parent.ndim != 1:
        raise ValueError(f"x0 must be one flat vector, got shape {parent.shape}")
    parent_fitness = float(np.asarray(objective(parent[None]))[0])
    used = 1
    rows = [{"evaluations": used, "best fitness": parent_fitness, "sigma": sigma}]
    while used + offspring <= evaluations:
        children = parent + sigma * rng.standard_normal((offspring, parent.size))
        fitness = np.asarray(objective(children), dtype=np.float64)
        if fitness.shape != (offspring,):
            raise ValueError(
                f"the objective returned shape {fitness.shape} for {offspring} children; "
                f"it must return one fitness per row"
            )
        used += offspring
        best = int(np.argmax(fitness))
        improved = fitness[best] > parent_fitness
        if fitness[best] >= parent_fitness:
            parent, parent_fitness = children[best], float(fitness[best])
        sigma *= GROW if improved else SHRINK
        rows.append({"evaluations": used, "best fitness": parent_fitness, "sigma": sigma})
    return EvolutionStrategyResult(parent, parent_fitness, pd.DataFrame(rows))


def cma_es(
    objective: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    sigma: float,
    population_size: int,
    evaluations: int,
    seed: int = 1,
    target: float | None = None,
) -> EvolutionStrategyResult | None:
    """Maximise ``objective`` with CMA-ES from the optional ``cma`` package (the optional
    exercises of notebooks 01 and 02), or None, saying so, when ``cma`` is not installed.

    CMA-ES minimises, so it is told the negated fitness. It starts at ``x0`` with step
    size ``sigma`` and ``population_size`` candidates per generation, and stops before a
    generation would take the evaluations past ``evaluations``, or once the best fitness
    reaches ``target``. ``seed`` is ``cma``'s own (it takes no 0). ``history`` has one row
    per generation, as :func:`one_plus_lambda`'s has (``sigma`` is CMA-ES's overall step).
    """
    try:
        import cma
    except ImportError:
        print("`cma` is not installed (pip install cma), so CMA-ES did not run.")
        return None
    options = {"popsize": population_size, "seed": seed, "verbose": -9}
    es = cma.CMAEvolutionStrategy(np.asarray(x0, dtype=np.float64), sigma, options)
    best, best_fitness, rows = np.asarray(x0, dtype=np.float64), -np.inf, []
    while es.countevals + population_size <= evaluations and (
        target is None or best_fitness < target
    ):
        candidates = np.array(es.ask())
        fitness = np.asarray(objective(candidates), dtype=np.float64)
        es.tell(list(candidates), list(-fitness))
        if fitness.max() > best_fitness:
            best, best_fitness = candidates[int(np.argmax(fitness))], float(fitness.max())
        rows.append({"evaluations": es.countevals, "best fitness": best_fitness, "sigma": es.sigma})
    if not rows:
        raise ValueError(
            f"evaluations = {evaluations} is less than one generation of {population_size}"
        )
    return EvolutionStrategyResult(best, best_fitness, pd.DataFrame(rows))


__all__ = ["EvolutionStrategyResult", "cma_es", "one_plus_lambda"]
