"""Notebook 01's exercises on Algorithm 1 (Section 4.2): the cases their checks run, and helpers.

Each ``*_failures`` function runs a student's function beside the kit's on small cases and
returns ``(failures, n_cases)``, one line per case that differs, for
:mod:`thesis_lib.course.checks` to report. The comparisons are exact, draw for draw: the
student's code gets the same seeded ``random.Random`` (or ``hp.seed``) as the kit's, so a
right answer gives the very same numbers and a wrong one cannot match by accident.
"""

from __future__ import annotations

import copy
import random
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from deap import tools

from thesis_lib.course.answers import call_answer
from thesis_lib.neuroevolution.checkpoints import (
    fitness_values,
    individuals_from,
    population_matrix,
)
from thesis_lib.neuroevolution.ga import (
    deap_draws_from,
    initial_population,
    keep_elites,
    make_toolbox,
    one_generation,
)
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

Failures = tuple[list[str], int]


def _sphere(individual: Sequence[float]) -> float:
    """The cases' fitness: larger nearer (0.3, 0.3, ...); distinct for random genomes."""
    return -float(np.sum((np.asarray(individual) - 0.3) ** 2))


def _scored_population(size: int, n_genes: int, seed: int) -> list[Any]:
    matrix = np.random.default_rng(seed).uniform(-1.5, 1.5, (size, n_genes))
    return individuals_from(matrix, np.array([_sphere(row) for row in matrix]))


GENERATION_CASES: tuple[tuple[dict[str, Any], int, int], ...] = (
    ({"population_size": 10, "tournament_size": 3, "mutation_probability": 0.5}, 6, 0),
    ({"population_size": 9, "tournament_size": 2, "crossover_probability": 0.9}, 5, 1),
    ({"population_size": 12, "tournament_size": 4, "crossover_probability": 0.0}, 8, 2),
    ({"population_size": 8, "tournament_size": 8, "mutation_probability": 0.0}, 4, 3),
    ({"population_size": 20, "crossover_probability": 1.0, "mutation_probability": 1.0}, 30, 4),
    ({"population_size": 32}, 50, 5),
)
"""(changes to Table 4.1's values, genes, seed): an odd population, no crossover, no
mutation, both always, and Section 7.6.1's own values on a small genome."""


def _generation_run(
    fn: Callable[..., Any], population: list[Any], hp: NeuroevolutionHyperparameters, seed: int
) -> tuple[Any, str | None, int]:
    """``fn`` on a copy of ``population`` with ``rng = random.Random(seed)`` (DEAP's
    operators draw from it too), scoring with :func:`_sphere`; also the number scored."""
    scored: list[int] = []

    def evaluate(individuals: list[Any]) -> None:
        scored.append(len(individuals))
        for ind in individuals:
            ind.fitness.values = (_sphere(ind),)

    rng = random.Random(seed)
    with deap_draws_from(rng):
        result, error = call_answer(fn, population, make_toolbox(hp), hp, rng, evaluate)
    return result, error, sum(scored)


def _generation_difference(
    got: Any, expected: list[Any], parents_changed: bool, scored: tuple[int, int], n_genes: int
) -> str | None:
    """What is wrong with a student's next population ``got``, or None."""
    if parents_changed:
        return "your function changed the population it was given: clone the parents first"
    if not isinstance(got, list) or len(got) != len(expected):
        return f"expected a list of {len(expected)} individuals, got {_what(got)}"
    if len({id(ind) for ind in got}) < len(got):
        return "some offspring are one object twice: clone each selected parent"
    rows = np.flatnonzero(
        (population_matrix(got, n_genes) != population_matrix(expected, n_genes)).any(axis=1)
    )
    if rows.size:
        return (
            f"offspring {_some(rows)} differ from the kit's (select, then every pair's "
            "crossover coin, then every individual's mutation coin, all from rng)"
        )
    if not all(ind.fitness.valid and ind.fitness.values[0] == _sphere(ind) for ind in got):
        return (
            "some offspring keep a stale fitness: delete it when crossover or mutation changes them"
        )
    if scored[0] != scored[1]:
        return (
            f"you scored {scored[0]} individuals, the kit {scored[1]}: score only the changed ones"
        )
    return None


def _what(value: Any) -> str:
    """A student's answer in a few words: its type, and its length for a list."""
    if isinstance(value, list):
        return f"a list of {len(value)}"
    return type(value).__name__


def _some(rows: np.ndarray, shown: int = 6) -> str:
    """Row numbers for a report line, the first few of many."""
    listed = ", ".join(str(r) for r in rows[:shown])
    return listed + (f" and {len(rows) - shown} more" if len(rows) > shown else "")


def generation_failures(fn: Callable[..., Any]) -> Failures:
    """``fn(population, toolbox, hp, rng, evaluate)`` against the kit's
    :func:`~thesis_lib.neuroevolution.ga.one_generation` on :data:`GENERATION_CASES`."""
    failures = []
    for changes, n_genes, seed in GENERATION_CASES:
        hp = NeuroevolutionHyperparameters.cnn_thesis(**changes, seed=seed)
        parents = _scored_population(hp.population_size, n_genes, seed)
        before = population_matrix(parents, n_genes)
        expected, _, kit_scored = _generation_run(one_generation, copy.deepcopy(parents), hp, seed)
        got, error, scored = _generation_run(fn, parents, hp, seed)
        changed = not np.array_equal(population_matrix(parents, n_genes), before)
        problem = error or _generation_difference(
            got, expected, changed, (scored, kit_scored), n_genes
        )
        if problem:
            label = f"α0 = {hp.population_size}, α1 = {hp.tournament_size}"
            probabilities = f"α2 = {hp.crossover_probability}, α3 = {hp.mutation_probability}"
            failures.append(f"{label}, {probabilities}, {n_genes} genes: {problem}")
    return failures, len(GENERATION_CASES)


ELITE_CASES: tuple[tuple[int, int, int], ...] = ((8, 1, 0), (8, 2, 1), (11, 3, 2), (5, 4, 3))
"""(population size, elites n, seed) of :func:`elite_failures`."""


def elite_failures(fn: Callable[[list[Any], list[Any], int], Any]) -> Failures:
    """``fn(parents, offspring, n)`` -> the next population with copies of the ``n``
    fittest parents in the places of the ``n`` least fit offspring, against
    :func:`~thesis_lib.neuroevolution.ga.keep_elites`. Which elite takes which of those
    places is free; every other offspring must keep its place."""
    failures = []
    for size, n, seed in ELITE_CASES:
        parents, offspring = (
            _scored_population(size, 4, seed),
            _scored_population(size, 4, 50 + seed),
        )
        expected = population_matrix(keep_elites(parents, offspring, n), 4)
        got, error = call_answer(fn, copy.deepcopy(parents), copy.deepcopy(offspring), n)
        problem = error or _elite_difference(got, expected, offspring, n)
        if problem:
            failures.append(f"population {size}, n = {n}: {problem}")
    return failures, len(ELITE_CASES)


def _elite_difference(got: Any, expected: np.ndarray, offspring: list[Any], n: int) -> str | None:
    if not isinstance(got, list) or len(got) != len(expected):
        return f"expected a list of {len(expected)} individuals, got {_what(got)}"
    matrix = population_matrix(got, expected.shape[1])
    worst = np.sort(np.argsort(fitness_values(offspring), kind="stable")[:n])
    others = np.setdiff1d(np.arange(len(expected)), worst)
    if not np.array_equal(matrix[others], expected[others]):
        return (
            f"the offspring outside the {n} least fit places {worst.tolist()} must stay as they are"
        )
    if not np.array_equal(np.sort(matrix[worst], axis=0), np.sort(expected[worst], axis=0)):
        places = worst.tolist()
        return f"places {places} (the least fit offspring) should hold the {n} fittest parents"
    return None


INITIAL_CASES: tuple[tuple[dict[str, Any], int], ...] = (
    ({"population_size": 6, "tournament_size": 2, "seed": 0}, 5),
    ({"population_size": 4, "tournament_size": 2, "seed": 3, "init_bound": 0.5}, 7),
    ({"population_size": 5, "tournament_size": 2, "seed": 1, "init_scheme": "gaussian"}, 6),
    (
        {
            "population_size": 3,
            "tournament_size": 2,
            "seed": 2,
            "init_scheme": "gaussian",
            "init_mean": 1.0,
            "init_std": 0.2,
        },
        9,
    ),
)
"""(hyperparameters, genes D) of :func:`initial_population_failures`."""


def initial_population_failures(
    fn: Callable[[int, NeuroevolutionHyperparameters], Any],
) -> Failures:
    """``fn(n_genes, hp)`` -> line 3's ``(α0, D)`` initial population, drawn from
    ``numpy.random.default_rng(hp.seed)`` in one call, against
    :func:`~thesis_lib.neuroevolution.ga.initial_population`."""
    failures = []
    for changes, n_genes in INITIAL_CASES:
        hp = NeuroevolutionHyperparameters(**changes)
        expected = initial_population(n_genes, hp)
        got, error = call_answer(fn, n_genes, hp)
        label = f"init_scheme {hp.init_scheme!r}, α0 = {hp.population_size}, D = {n_genes}"
        try:
            numbers = None if error else np.asarray(got, dtype=np.float64)
        except (TypeError, ValueError):
            numbers = None
        if error:
            failures.append(f"{label}: {error}")
        elif numbers is None or numbers.shape != expected.shape:
            shape = "no numbers" if numbers is None else f"shape {numbers.shape}"
            failures.append(f"{label}: expected shape {expected.shape}, got {shape}")
        elif not np.allclose(numbers, expected, rtol=1e-12, atol=0.0):
            failures.append(
                f"{label}: first row expected {np.round(expected[0], 4).tolist()}, "
                f"got {np.round(numbers[0], 4).tolist()}"
            )
    return failures, len(INITIAL_CASES)


def tournament_copies(
    population_size: int, tournament_sizes: Sequence[int], repeats: int, seed: int
) -> dict[int, float]:
    """The mean number of copies of the best among the winners of ``population_size``
    DEAP tournaments (``selTournament``, as Algorithm 1's line 5 runs it) of each size, over
    ``repeats`` selections from a population of distinct fitness (notebook 01, Exercise 1)."""
    population = _scored_population(population_size, 2, seed)
    best = population[int(np.argmax(fitness_values(population)))]
    rng = random.Random(seed)
    means = {}
    with deap_draws_from(rng):
        for size in tournament_sizes:
            counts = [
                sum(
                    winner is best
                    for winner in tools.selTournament(population, population_size, size)
                )
                for _ in range(repeats)
            ]
            means[size] = float(np.mean(counts))
    return means


__all__ = [
    "ELITE_CASES",
    "GENERATION_CASES",
    "INITIAL_CASES",
    "elite_failures",
    "generation_failures",
    "initial_population_failures",
    "tournament_copies",
]
