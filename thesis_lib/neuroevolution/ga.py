"""NEUROEVOLUTION (Algorithm 1, Section 4.2) on DEAP, with the hyperparameters of Table 4.1.

A genetic algorithm over flat parameter vectors θ (see :mod:`thesis_lib.common.flat_params`):

1. initialise a population of α0 vectors (uniform in [-1.5, 1.5] as the 2016
   code did, or Gaussian with μ0, σ0 as Table 4.1 describes);
2. every generation: tournament selection (α0 tournaments of α1 individuals,
   ``selTournament``), two-point crossover of consecutive pairs with probability
   α2 (``cxTwoPoint``), Gaussian mutation of an individual with probability α3
   (``mutGaussian`` with mean μ1, standard deviation σ1 and a per-gene
   probability ``indpb``), in the order of DEAP's ``varAnd``: :func:`one_generation`,
   the loop written out, which :func:`neuroevolution` calls once per generation;
3. EVALUATE-FITNESS-PARALLEL: only individuals whose fitness was invalidated
   by crossover or mutation are scored, all in one call of an :class:`Evaluator`;
4. the offspring replace the population (no elitism, as published; optional here).

These are the semantics of DEAP's ``eaSimple`` as the 2016 code ran it
(the 2016 code; README). The loop is written out here (it does not call
``eaSimple``) so that a whole population is scored in one batched call, so that
every generation is checkpointed, and so that elitism can be switched on.

An evaluator (:mod:`thesis_lib.common.evaluators`) maps a ``(N, D)`` float
population matrix to a ``(N,)`` fitness vector (larger is better); the
hyperparameters are :mod:`thesis_lib.neuroevolution.hyperparameters` and the
checkpoints :mod:`thesis_lib.neuroevolution.checkpoints`.

Randomness: DEAP's operators draw from Python's ``random``; initialisation draws
from ``numpy.random.default_rng(seed)``. :func:`neuroevolution` seeds
``random``, ``numpy`` and ``torch`` from the hyperparameters' seed, and each
checkpoint stores all three generators' states, so a resumed run ends exactly
where an uninterrupted run ends. While a run lasts, DEAP's operators draw from the
run's own ``random.Random`` (seeded as ``random.seed(seed)`` would seed the global
one, so the numbers are the same) instead of the module's global generator: other
threads of the process also draw from that one -- Dask's scheduler and workers pick
workers and sample sizes with ``random`` -- and would shift the GA's numbers
(:mod:`thesis_lib.common.dask`).

Memoised fitness: an evaluator whose ``deterministic`` attribute is true promises
that a row's fitness depends on that row alone -- not on the other rows of the
call, nor on earlier calls (the batched race of Algorithm 2 is: its CNN forward is
batch-invariant and every car is simulated on its own). For such an evaluator a
run scores each distinct genome once and looks repeated ones up: in a converging
population most invalidated offspring are bit-for-bit copies (crossover of two
identical parents, or no gene mutated), e.g. 11 of the 49 offspring per
generation were new in a 96 x 100 run at mutation probability 0.02 on a cheap stand-in
objective, and 209 of 618 raced controllers in 10 generations of the real race
(``benchmarks/neuroevolution.py --only memo``). The results
are the same as scoring every offspring; the memo lives only while the run does
(a resumed run starts a new one and gets the same numbers).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from deap import base, tools
from tqdm import tqdm

from thesis_lib.common.evaluators import Evaluator, as_evaluator
from thesis_lib.common.seeding import seed_everything
from thesis_lib.neuroevolution.checkpoints import (
    LOGBOOK_FIELDS,
    GAState,
    fitness_values,
    individuals_from,
    load_checkpoint,
    new_logbook,
    population_matrix,
    save_checkpoint,
)
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters


@dataclass
class NeuroevolutionResult:
    """What :func:`neuroevolution` returns (Algorithm 1's θ plus the run's record)."""

    best_individual: np.ndarray
    """θ*: the best individual ever evaluated (hall of fame first entry)."""
    best_fitness: float
    logbook: tools.Logbook
    """One record per generation (0 = initial population): gen, nevals, max, mean, min, std."""
    hall_of_fame: np.ndarray
    """``(k, D)`` distinct best-ever individuals, best first."""
    hall_of_fame_fitness: np.ndarray
    generation_best: np.ndarray
    """``(generations + 1, D)``: the best individual of each generation's population."""
    generation_best_fitness: np.ndarray
    population: np.ndarray
    """The final population ``(α0, D)``."""
    population_fitness: np.ndarray
    wall_time_s: float
    """Seconds spent in the run, summed over resumed segments."""
    hyperparameters: NeuroevolutionHyperparameters
    resumed_from_generation: int | None = None

    def logbook_frame(self) -> pd.DataFrame:
        """The logbook as a DataFrame indexed by generation."""
        return logbook_frame(self.logbook)


def logbook_frame(logbook: tools.Logbook) -> pd.DataFrame:
    frame = pd.DataFrame(list(logbook), columns=list(LOGBOOK_FIELDS))
    return frame.set_index("gen")


def run_summary(run: NeuroevolutionResult) -> dict[str, float | int]:
    """One run in numbers: the best fitness ever found and the generation whose
    population held it, the last generation's max and mean, the largest fall of the max
    from one generation to the next (0 when it never falls, as with elitism) and the
    fitness evaluations used."""
    frame = run.logbook_frame()
    falls = -np.diff(frame["max"].to_numpy())
    return {
        "best fitness": run.best_fitness,
        "generation of best": int(np.argmax(run.generation_best_fitness)),
        "final max": float(frame["max"].iloc[-1]),
        "final mean": float(frame["mean"].iloc[-1]),
        "largest fall of max": max(0.0, float(falls.max(initial=0.0))),
        "evaluations": int(frame["nevals"].sum()),
    }


def compare_runs(runs: Mapping[str, NeuroevolutionResult], digits: int = 4) -> pd.DataFrame:
    """One row per named run (:func:`run_summary`), for setting runs side by side (the
    exercises of notebooks 01 and 02)."""
    rows = [{"run": name, **run_summary(run)} for name, run in runs.items()]
    return pd.DataFrame(rows).set_index("run").round(digits)


def stacked_logbooks(
    runs: Mapping[tuple[Any, ...], NeuroevolutionResult], key_names: Sequence[str]
) -> pd.DataFrame:
    """Every run's logbook (indexed by generation) in one frame, each row labelled by its
    run's key: ``key_names[i]`` is the column of the key's i-th part, e.g.
    ``("mutation_probability", "tournament_size")`` for notebook 02's grid."""
    frames = []
    for key, run in runs.items():
        if len(key) != len(key_names):
            raise ValueError(f"run {key!r} has {len(key)} key parts; key_names are {key_names}")
        frames.append(run.logbook_frame().assign(**dict(zip(key_names, key))))
    return pd.concat(frames)


GenerationStep = Callable[
    [list[Any], base.Toolbox, NeuroevolutionHyperparameters, random.Random, Callable], list[Any]
]
"""What :func:`one_generation` is: (population, toolbox, hp, rng, evaluate) -> next population."""


_DEAP_MODULES_DRAWING = (tools.selection, tools.crossover, tools.mutation)
"""The DEAP modules whose operators the GA calls, each calling ``random.<function>``."""


@contextlib.contextmanager
def deap_draws_from(generator: random.Random):
    """Within the block, DEAP's selection, crossover and mutation draw from ``generator``
    (it has the ``random`` module's functions as methods), so no other thread's use of the
    global ``random`` can change a run; :func:`one_generation` draws its coins from it too."""
    previous = [module.random for module in _DEAP_MODULES_DRAWING]
    for module in _DEAP_MODULES_DRAWING:
        module.random = generator
    try:
        yield
    finally:
        for module, original in zip(_DEAP_MODULES_DRAWING, previous):
            module.random = original


def make_toolbox(hp: NeuroevolutionHyperparameters) -> base.Toolbox:
    """DEAP's operators with Table 4.1's values: ``select`` (tournaments of α1), ``mate``
    (two-point crossover), ``mutate`` (Gaussian, μ1, σ1, per-gene ``indpb``) and ``clone``."""
    toolbox = base.Toolbox()
    toolbox.register("select", tools.selTournament, tournsize=hp.tournament_size)
    toolbox.register("mate", tools.cxTwoPoint)
    toolbox.register(
        "mutate",
        tools.mutGaussian,
        mu=hp.mutation_mean,
        sigma=hp.mutation_std,
        indpb=hp.gene_mutation_probability,
    )
    return toolbox


def initial_population(n_genes: int, hp: NeuroevolutionHyperparameters) -> np.ndarray:
    """Line 3 of Algorithm 1: the ``(α0, D)`` initial population (from ``default_rng(seed)``)."""
    rng = np.random.default_rng(hp.seed)
    shape = (hp.population_size, n_genes)
    if hp.init_scheme == "uniform":
        return rng.uniform(-hp.init_bound, hp.init_bound, size=shape)
    return rng.normal(hp.init_mean, hp.init_std, size=shape)


def _evaluate(
    evaluator: Evaluator,
    individuals: list[Any],
    n_genes: int,
    memo: dict[bytes, float] | None = None,
) -> None:
    """Score ``individuals``; with a ``memo`` (a deterministic evaluator), only the genomes
    not in it, each distinct one once."""
    if not individuals:
        return
    matrix = population_matrix(individuals, n_genes)
    if memo is None:
        fitness = _scores(evaluator, matrix)
    else:
        keys = [row.tobytes() for row in matrix]
        todo: dict[bytes, int] = {}
        for row, key in enumerate(keys):
            if key not in memo and key not in todo:
                todo[key] = row
        if todo:
            memo.update(zip(todo, _scores(evaluator, matrix[list(todo.values())]).tolist()))
        fitness = np.array([memo[key] for key in keys], dtype=np.float64)
    for ind, value in zip(individuals, fitness):
        ind.fitness.values = (float(value),)


def _scores(evaluator: Evaluator, matrix: np.ndarray) -> np.ndarray:
    fitness = np.asarray(evaluator(matrix), dtype=np.float64)
    if fitness.shape != (len(matrix),):
        raise ValueError(
            f"the evaluator returned fitness of shape {fitness.shape} for a population of "
            f"{len(matrix)}; it must return one value per row, shape ({len(matrix)},)"
        )
    bad = np.flatnonzero(np.isnan(fitness))
    if bad.size:
        raise ValueError(
            f"the evaluator returned NaN fitness for {bad.size} individual(s), first at row "
            f"{int(bad[0])}; fix the objective so every individual gets a number"
        )
    return fitness


def _record(state: GAState, nevals: int, n_genes: int) -> None:
    values = fitness_values(state.population)
    state.logbook.record(
        gen=state.generation,
        nevals=nevals,
        max=float(values.max()),
        mean=float(values.mean()),
        min=float(values.min()),
        std=float(values.std()),
    )
    best = int(np.argmax(values))
    state.generation_best.append(population_matrix([state.population[best]], n_genes)[0].copy())
    state.generation_best_fitness.append(float(values[best]))


def _check_resumable(stored: dict[str, Any], hp: NeuroevolutionHyperparameters, path: Path) -> None:
    current = dataclasses.asdict(hp)
    differ = {
        k: (stored.get(k), v)
        for k, v in current.items()
        if k != "generations" and stored.get(k) != v
    }
    if differ:
        listed = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in differ.items())
        raise ValueError(
            f"checkpoint {path} was written with different hyperparameters ({listed}); "
            "resume with the same ones (only 'generations' may grow) or start a fresh run"
        )


def neuroevolution(
    theta: int | Sequence[float] | np.ndarray,
    objective: Evaluator | Callable[[np.ndarray], Any],
    hyperparameters: NeuroevolutionHyperparameters,
    *,
    checkpoint_path: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    description: str = "neuroevolution",
    generation: GenerationStep | None = None,
) -> NeuroevolutionResult:
    """NEUROEVOLUTION(θ, J, hyperparameters) of Algorithm 1.

    Args:
        theta: the parameter vector to optimise, or just its length D. Only the
            length is used: the initial population is drawn afresh (line 3).
        objective: J as an :class:`Evaluator` (``(N, D) -> (N,)``, larger is
            better); a plain callable is treated as a batched evaluator.
        hyperparameters: Table 4.1 and the published extras.
        checkpoint_path: if given, the state is written there after every
            generation (atomically). With ``resume=True`` and an existing file,
            the run continues from it up to ``hyperparameters.generations``.
        progress: show a tqdm bar with the generation, best and mean fitness (and the Dask
            dashboard of a :class:`~thesis_lib.common.dask.DaskEvaluator` that has one).
        generation: the loop's body, lines 5-8, with :func:`one_generation`'s signature;
            None runs :func:`one_generation` (notebook 01 passes a student's own).

    Returns:
        A :class:`NeuroevolutionResult`; ``best_individual`` is θ* (line 10).
    """
    hp = hyperparameters
    n_genes = int(theta) if isinstance(theta, (int, np.integer)) else len(np.asarray(theta))
    if n_genes < 2:
        raise ValueError(f"two-point crossover needs at least 2 genes; θ has {n_genes}")
    evaluator = as_evaluator(objective)
    memo: dict[bytes, float] | None = {} if getattr(evaluator, "deterministic", False) else None
    toolbox = make_toolbox(hp)
    checkpoint = Path(checkpoint_path) if checkpoint_path is not None else None
    started = time.perf_counter()
    if resume and checkpoint is not None and checkpoint.exists():
        state = _resumed_state(checkpoint, hp, n_genes)
        resumed_from, elapsed_before = state.generation, state.wall_time_s
    else:  # lines 3-5: a random population, scored
        state = _first_generation(n_genes, hp, evaluator, memo)
        resumed_from, elapsed_before = None, 0.0
        if checkpoint is not None:
            state.wall_time_s = time.perf_counter() - started
            save_checkpoint(checkpoint, state, hp)

    bar = tqdm(
        total=hp.generations,
        initial=min(state.generation, hp.generations),
        desc=description,
        disable=not progress,
        leave=False,
    )
    # A Dask evaluator's dashboard (thesis_lib.common.dask), beside the generation.
    dashboard = {"dashboard": link} if (link := getattr(evaluator, "dashboard_link", None)) else {}
    bar.set_postfix(gen=state.generation, **dashboard)
    with contextlib.closing(bar), deap_draws_from(state.rng):
        while state.generation < hp.generations:  # line 4: within the budget
            _next_generation(state, toolbox, hp, evaluator, n_genes, memo, generation)
            last = state.logbook[-1]
            bar.update(1)
            bar.set_postfix(
                gen=state.generation,
                best=f"{last['max']:.4g}",
                mean=f"{last['mean']:.4g}",
                **dashboard,
            )
            if checkpoint is not None:
                state.wall_time_s = elapsed_before + time.perf_counter() - started
                save_checkpoint(checkpoint, state, hp)

    state.wall_time_s = elapsed_before + time.perf_counter() - started
    return _result(state, hp, n_genes, resumed_from)


def _resumed_state(checkpoint: Path, hp: NeuroevolutionHyperparameters, n_genes: int) -> GAState:
    """The state of a checkpointed run, after checking it belongs to this run."""
    state, stored = load_checkpoint(checkpoint)
    _check_resumable(stored, hp, checkpoint)
    if len(state.population[0]) != n_genes:
        raise ValueError(
            f"checkpoint {checkpoint} holds individuals of {len(state.population[0])} genes, "
            f"but θ has {n_genes}"
        )
    return state


def _first_generation(
    n_genes: int, hp: NeuroevolutionHyperparameters, evaluator: Evaluator, memo
) -> GAState:
    """Generation 0: seed every generator, draw the population, score it (lines 3 and 5)."""
    seed_everything(hp.seed)
    population = individuals_from(initial_population(n_genes, hp))
    state = GAState(
        generation=0,
        population=population,
        hall_of_fame=tools.HallOfFame(hp.hall_of_fame_size, similar=np.array_equal),
        logbook=new_logbook(),
        rng=random.Random(hp.seed),  # the state random.seed(hp.seed) gives
    )
    _evaluate(evaluator, population, n_genes, memo)
    state.hall_of_fame.update(population)
    _record(state, len(population), n_genes)
    return state


def one_generation(
    population: list[Any],
    toolbox: base.Toolbox,
    hp: NeuroevolutionHyperparameters,
    rng: random.Random,
    evaluate: Callable[[list[Any]], None],
) -> list[Any]:
    """Lines 5-8 of Algorithm 1 (Section 4.2): one generation, as :func:`neuroevolution` runs it.

    ``toolbox`` is :func:`make_toolbox`'s; its operators and the coins drawn here come
    from ``rng`` (within :func:`deap_draws_from`), crossovers first, then mutations, in
    the order of DEAP's ``varAnd``. ``evaluate`` scores the individuals it is given in
    place; only the changed ones are given. Returns the next population.
    """
    parents = toolbox.select(population, len(population))  # line 5: α0 tournaments of α1
    offspring = [toolbox.clone(parent) for parent in parents]  # a parent drawn twice: 2 copies
    for i in range(1, len(offspring), 2):  # line 6: the pairs (0, 1), (2, 3), ...
        if rng.random() < hp.crossover_probability:  # α2
            toolbox.mate(offspring[i - 1], offspring[i])  # two-point crossover, in place
            del offspring[i - 1].fitness.values, offspring[i].fitness.values
    for child in offspring:  # line 7
        if rng.random() < hp.mutation_probability:  # α3: this individual is mutated,
            toolbox.mutate(child)  # each of its genes with probability indpb
            del child.fitness.values
    evaluate([child for child in offspring if not child.fitness.valid])  # line 8
    if hp.elitism:  # off as published
        offspring = keep_elites(population, offspring, hp.elitism, toolbox.clone)
    return offspring


def keep_elites(
    parents: Sequence[Any],
    offspring: Sequence[Any],
    n: int,
    clone: Callable[[Any], Any] = copy.deepcopy,
) -> list[Any]:
    """Elitism (not in Algorithm 1; ``elitism`` of the hyperparameters): copies of the ``n``
    fittest ``parents`` take the places of the ``n`` least fit ``offspring`` (the first
    ones on ties), the best elite in the lowest of those places. Returns a new list."""
    elites = [clone(ind) for ind in tools.selBest(parents, n)]
    worst = np.argsort(fitness_values(offspring), kind="stable")[:n]
    kept = list(offspring)
    for slot, elite in zip(sorted(worst), elites):
        kept[slot] = elite
    return kept


def _next_generation(
    state: GAState,
    toolbox: base.Toolbox,
    hp: NeuroevolutionHyperparameters,
    evaluator: Evaluator,
    n_genes: int,
    memo,
    generation: GenerationStep | None = None,
) -> None:
    """One pass of Algorithm 1's loop: :func:`one_generation` (or ``generation``), then its
    record: the hall of fame, and the logbook's row with the number of evaluations."""
    scored: list[Any] = []

    def evaluate(individuals: list[Any]) -> None:
        scored.extend(individuals)
        _evaluate(evaluator, individuals, n_genes, memo)

    step = one_generation if generation is None else generation
    state.population[:] = step(state.population, toolbox, hp, state.rng, evaluate)
    state.generation += 1
    state.hall_of_fame.update(state.population)
    _record(state, len(scored), n_genes)


def _result(
    state: GAState, hp: NeuroevolutionHyperparameters, n_genes: int, resumed_from: int | None
) -> NeuroevolutionResult:
    """θ* and everything else a finished run reports (line 10)."""
    hof = list(state.hall_of_fame)
    return NeuroevolutionResult(
        best_individual=population_matrix(hof[:1], n_genes)[0].copy(),
        best_fitness=float(hof[0].fitness.values[0]),
        logbook=state.logbook,
        hall_of_fame=population_matrix(hof, n_genes),
        hall_of_fame_fitness=fitness_values(hof),
        generation_best=np.stack(state.generation_best),
        generation_best_fitness=np.array(state.generation_best_fitness),
        population=population_matrix(state.population, n_genes),
        population_fitness=fitness_values(state.population),
        wall_time_s=state.wall_time_s,
        hyperparameters=hp,
        resumed_from_generation=resumed_from,
    )
