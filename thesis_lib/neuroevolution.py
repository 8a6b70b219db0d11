"""NEUROEVOLUTION (Algorithm 1, Section 4.2) on DEAP, with the hyperparameters of Table 4.1.

A genetic algorithm over flat parameter vectors θ (see :mod:`thesis_lib.flat_params`):

1. initialise a population of α0 vectors (uniform in [-1.5, 1.5] as the 2016
   code did, or Gaussian with μ0, σ0 as Table 4.1 describes);
2. every generation: tournament selection (α0 tournaments of α1 individuals,
   ``selTournament``), two-point crossover of consecutive pairs with probability
   α2 (``cxTwoPoint``), Gaussian mutation of an individual with probability α3
   (``mutGaussian`` with mean μ1, standard deviation σ1 and a per-gene
   probability ``indpb``), combined as DEAP's ``varAnd``;
3. EVALUATE-FITNESS-PARALLEL: only individuals whose fitness was invalidated
   by crossover or mutation are scored, all in one call of an :class:`Evaluator`;
4. the offspring replace the population (no elitism, as published; optional here).

These are the semantics of DEAP's ``eaSimple`` as the 2016 code ran it
(the 2016 code; README). The loop is written out here (it does not call
``eaSimple``) so that a whole population is scored in one batched call, so that
every generation is checkpointed, and so that elitism can be switched on.

An evaluator maps a ``(N, D)`` float population matrix to a ``(N,)`` fitness
vector (larger is better). :class:`BatchedEvaluator` wraps a function that
scores the whole matrix at once (the CNN compressor of Section 7.2, vectorised
race cars); :class:`ProcessPoolEvaluator` maps a per-individual function over a
process pool for objectives that cannot batch.

Randomness: DEAP's operators draw from Python's ``random``; initialisation draws
from ``numpy.random.default_rng(seed)``. :func:`neuroevolution` seeds
``random``, ``numpy`` and ``torch`` from the hyperparameters' seed, and each
checkpoint stores all three generators' states, so a resumed run ends exactly
where an uninterrupted run ends. While a run lasts, DEAP's operators draw from the
run's own ``random.Random`` (seeded as ``random.seed(seed)`` would seed the global
one, so the numbers are the same) instead of the module's global generator: other
threads of the process also draw from that one -- Dask's scheduler and workers pick
workers and sample sizes with ``random`` -- and would shift the GA's numbers
(:mod:`thesis_lib.dask_evaluation`).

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

import array
import concurrent.futures
import contextlib
import dataclasses
import io
import json
import multiprocessing
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, Self

import deap.algorithms
import numpy as np
import pandas as pd
import torch
from deap import base, creator, tools
from deap.algorithms import varAnd
from tqdm import tqdm

from thesis_lib.files import atomic_write_bytes
from thesis_lib.seeding import seed_everything

FITNESS_CLASS = "NeuroevolutionFitnessMax"
INDIVIDUAL_CLASS = "NeuroevolutionIndividual"

# Module-level and guarded, so re-importing (or re-running a notebook cell) never
# triggers DEAP's "class already exists" warning, and worker processes that
# import this module can unpickle individuals.
if not hasattr(creator, FITNESS_CLASS):
    creator.create(FITNESS_CLASS, base.Fitness, weights=(1.0,))
if not hasattr(creator, INDIVIDUAL_CLASS):
    creator.create(
        INDIVIDUAL_CLASS, array.array, typecode="d", fitness=getattr(creator, FITNESS_CLASS)
    )

Individual = getattr(creator, INDIVIDUAL_CLASS)
"""DEAP individual: an ``array.array('d')`` of genes with a maximising fitness."""

LOGBOOK_FIELDS = ("gen", "nevals", "max", "mean", "min", "std")


# --------------------------------------------------------------------------- hyperparameters


@dataclass(frozen=True)
class NeuroevolutionHyperparameters:
    """Hyperparameters of NEUROEVOLUTION (Algorithm 1), Table 4.1 plus the published extras.

    Defaults are the CNN compressor run of Section 7.6.1 with mutation probability
    0.20; :meth:`cnn_thesis` and :meth:`rnn_thesis` give the thesis budgets.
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
        """Section 7.6.1: population 100, 100 generations, cxpb 0.5, tournament 10, indpb 0.05."""
        base_values = {
            "population_size": 100,
            "generations": 100,
            "crossover_probability": 0.5,
            "tournament_size": 10,
            "gene_mutation_probability": 0.05,
            "mutation_probability": mutation_probability,
        }
        return cls(**{**base_values, **overrides})

    @classmethod
    def rnn_thesis(
        cls, mutation_probability: float = 0.20, tournament_size: int = 10, **overrides: Any
    ) -> NeuroevolutionHyperparameters:
        """Section 7.6.2: population 96, 100 generations, cxpb 0.5, indpb 0.10."""
        base_values = {
            "population_size": 96,
            "generations": 100,
            "crossover_probability": 0.5,
            "tournament_size": tournament_size,
            "gene_mutation_probability": 0.10,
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


# --------------------------------------------------------------------------- evaluators


class Evaluator(Protocol):
    """EVALUATE-FITNESS-PARALLEL: ``(N, D)`` float population -> ``(N,)`` fitness.

    An evaluator may set ``deterministic = True`` when a row's fitness depends on
    that row alone; :func:`neuroevolution` then scores each distinct genome once
    (see the module docstring).
    """

    def __call__(self, population: np.ndarray) -> np.ndarray: ...


class BatchedEvaluator:
    """Scores a whole population in one call of ``fn(population) -> fitness``."""

    def __init__(self, fn: Callable[[np.ndarray], Sequence[float] | np.ndarray]) -> None:
        self.fn = fn
        self.deterministic = bool(getattr(fn, "deterministic", False))

    def __call__(self, population: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(population), dtype=np.float64)


def _init_worker() -> None:
    # Each worker is one of several processes on the machine; torch's own
    # intra-op threads would only oversubscribe the cores.
    torch.set_num_threads(1)


class ProcessPoolEvaluator:
    """Maps a per-individual ``fn(vector) -> float`` over a process pool.

    For objectives that cannot be batched. ``fn`` must be picklable (a
    module-level function or a ``functools.partial`` of one), because workers
    are started with ``spawn`` (or ``forkserver``) and import it. Workers call
    ``torch.set_num_threads(1)``. The pool starts on first use and is shut down
    by :meth:`close`, by leaving a ``with`` block, or when the evaluator is
    garbage collected. A worker that dies raises ``BrokenProcessPool`` instead
    of hanging; ``timeout_s`` bounds one population's evaluation.
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray], float],
        processes: int = 2,
        context: Literal["spawn", "forkserver"] = "spawn",
        chunksize: int | None = None,
        timeout_s: float | None = 3600.0,
    ) -> None:
        if processes < 1:
            raise ValueError(f"ProcessPoolEvaluator needs processes >= 1, got {processes}")
        if context not in ("spawn", "forkserver"):
            raise ValueError(
                f"context must be 'spawn' or 'forkserver' (fork is unsafe with torch), got {context!r}"
            )
        self.fn, self.processes, self.context = fn, processes, context
        self.chunksize, self.timeout_s = chunksize, timeout_s
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._executor is None:
            self._executor = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.processes,
                mp_context=multiprocessing.get_context(self.context),
                initializer=_init_worker,
            )
        return self._executor

    def __call__(self, population: np.ndarray) -> np.ndarray:
        rows = [np.array(row, dtype=np.float64) for row in np.asarray(population)]
        chunk = self.chunksize or max(1, len(rows) // (4 * self.processes))
        results = self._pool().map(self.fn, rows, chunksize=chunk, timeout=self.timeout_s)
        return np.fromiter((float(r) for r in results), dtype=np.float64, count=len(rows))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown the executor machinery may already be gone.
        with contextlib.suppress(OSError, RuntimeError, AttributeError, TypeError):
            self.close()

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a ProcessPoolEvaluator owns a process pool and cannot be pickled")


def as_evaluator(objective: Evaluator | Callable[[np.ndarray], Any]) -> Evaluator:
    """An :class:`Evaluator` as is; any other callable is taken to be batched."""
    if isinstance(objective, (BatchedEvaluator, ProcessPoolEvaluator)):
        return objective
    if not callable(objective):
        raise TypeError(f"the objective must be callable, got {type(objective).__name__}")
    return BatchedEvaluator(objective)


# --------------------------------------------------------------------------- result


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


# --------------------------------------------------------------------------- checkpoints

CHECKPOINT_VERSION = 1


@dataclass
class _State:
    generation: int
    population: list[Any]
    hall_of_fame: tools.HallOfFame
    logbook: tools.Logbook
    generation_best: list[np.ndarray] = field(default_factory=list)
    generation_best_fitness: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0
    rng: random.Random = field(default_factory=random.Random)
    """What DEAP's operators draw from during the run (:func:`_deap_draws_from`)."""


def _matrix(individuals: Sequence[Any], n_genes: int) -> np.ndarray:
    if not individuals:
        return np.zeros((0, n_genes))
    return np.stack([np.frombuffer(ind, dtype=np.float64) for ind in individuals])


def _fitness_values(individuals: Sequence[Any]) -> np.ndarray:
    return np.array([ind.fitness.values[0] for ind in individuals], dtype=np.float64)


def _individuals(matrix: np.ndarray, fitness: np.ndarray | None = None) -> list[Any]:
    out = []
    for k, row in enumerate(np.asarray(matrix, dtype=np.float64)):
        ind = Individual(row.tolist())
        if fitness is not None:
            ind.fitness.values = (float(fitness[k]),)
        out.append(ind)
    return out


def save_checkpoint(path: str | Path, state: _State, hp: NeuroevolutionHyperparameters) -> None:
    """Write a checkpoint atomically (temporary file + ``os.replace``).

    The file is a NumPy ``.npz`` holding only arrays and one JSON string (no
    pickle), so loading it never executes code.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n_genes = len(state.population[0])
    py_version, py_internal, py_gauss = state.rng.getstate()
    np_name, np_keys, np_pos, np_has_gauss, np_cached = np.random.get_state()
    meta = {
        "version": CHECKPOINT_VERSION,
        "generation": state.generation,
        "hyperparameters": dataclasses.asdict(hp),
        "logbook": [dict(record) for record in state.logbook],
        "random_state": [py_version, list(py_internal), py_gauss],
        "numpy_state": [np_name, int(np_pos), int(np_has_gauss), float(np_cached)],
        "wall_time_s": state.wall_time_s,
    }
    arrays = {
        "meta": np.array(json.dumps(meta)),
        "population": _matrix(state.population, n_genes),
        "population_fitness": _fitness_values(state.population),
        "hall_of_fame": _matrix(list(state.hall_of_fame), n_genes),
        "hall_of_fame_fitness": _fitness_values(list(state.hall_of_fame)),
        "generation_best": np.stack(state.generation_best),
        "generation_best_fitness": np.array(state.generation_best_fitness, dtype=np.float64),
        "numpy_keys": np.asarray(np_keys, dtype=np.uint32),
        "torch_state": torch.get_rng_state().numpy(),
    }
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def checkpoint_progress(path: str | Path) -> tuple[int, dict[str, Any]] | None:
    """``(generation, last logbook record)`` of a checkpoint, or None if there is none yet.

    Reads only the checkpoint's metadata and leaves every RNG alone, so another
    process can watch a run's progress (see ``run_configuration_grid``).
    """
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
    except (FileNotFoundError, ValueError, KeyError, OSError):
        return None
    return int(meta["generation"]), (meta["logbook"][-1] if meta["logbook"] else {})


def load_checkpoint(path: str | Path) -> tuple[_State, dict[str, Any]]:
    """Read a checkpoint written by :func:`save_checkpoint` and restore the RNG states.

    Returns the run state and the stored hyperparameters (as a dict).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no neuroevolution checkpoint at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads(str(arrays["meta"]))
    except (ValueError, KeyError, OSError) as exc:
        raise ValueError(f"{path} is not a readable neuroevolution checkpoint: {exc}") from exc
    if meta.get("version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path} has checkpoint version {meta.get('version')}, this code reads version "
            f"{CHECKPOINT_VERSION}"
        )
    logbook = _new_logbook()
    for record in meta["logbook"]:
        logbook.record(**record)
    hof = tools.HallOfFame(meta["hyperparameters"]["hall_of_fame_size"], similar=np.array_equal)
    members = _individuals(arrays["hall_of_fame"], arrays["hall_of_fame_fitness"])
    # Exact order as saved (re-inserting could reorder ties). DEAP keeps the items
    # best first and their keys in ascending order.
    hof.items = members
    hof.keys = [m.fitness for m in reversed(members)]
    state = _State(
        generation=int(meta["generation"]),
        population=_individuals(arrays["population"], arrays["population_fitness"]),
        hall_of_fame=hof,
        logbook=logbook,
        generation_best=list(arrays["generation_best"]),
        generation_best_fitness=list(arrays["generation_best_fitness"]),
        wall_time_s=float(meta["wall_time_s"]),
    )
    version, internal, gauss = meta["random_state"]
    random.setstate((version, tuple(internal), gauss))
    state.rng.setstate((version, tuple(internal), gauss))
    name, pos, has_gauss, cached = meta["numpy_state"]
    np.random.set_state((name, arrays["numpy_keys"], pos, has_gauss, cached))
    torch.set_rng_state(torch.from_numpy(arrays["torch_state"].copy()))
    return state, meta["hyperparameters"]


# --------------------------------------------------------------------------- the algorithm


def _new_logbook() -> tools.Logbook:
    logbook = tools.Logbook()
    logbook.header = list(LOGBOOK_FIELDS)
    return logbook


_DEAP_MODULES_DRAWING = (tools.selection, tools.crossover, tools.mutation, deap.algorithms)
"""The DEAP modules whose operators the GA calls, each calling ``random.<function>``."""


@contextlib.contextmanager
def _deap_draws_from(generator: random.Random):
    """Within the block, DEAP's selection, crossover, mutation and ``varAnd`` draw from
    ``generator`` (it has the ``random`` module's functions as methods), so no other
    thread's use of the global ``random`` can change a run."""
    previous = [module.random for module in _DEAP_MODULES_DRAWING]
    for module in _DEAP_MODULES_DRAWING:
        module.random = generator
    try:
        yield
    finally:
        for module, original in zip(_DEAP_MODULES_DRAWING, previous):
            module.random = original


def _toolbox(hp: NeuroevolutionHyperparameters) -> base.Toolbox:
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
    matrix = _matrix(individuals, n_genes)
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


def _record(state: _State, nevals: int, n_genes: int) -> None:
    values = _fitness_values(state.population)
    state.logbook.record(
        gen=state.generation,
        nevals=nevals,
        max=float(values.max()),
        mean=float(values.mean()),
        min=float(values.min()),
        std=float(values.std()),
    )
    best = int(np.argmax(values))
    state.generation_best.append(_matrix([state.population[best]], n_genes)[0].copy())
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
            dashboard of a :class:`~thesis_lib.dask_evaluation.DaskEvaluator` that has one).

    Returns:
        A :class:`NeuroevolutionResult`; ``best_individual`` is θ* (line 10).
    """
    hp = hyperparameters
    n_genes = int(theta) if isinstance(theta, (int, np.integer)) else len(np.asarray(theta))
    if n_genes < 2:
        raise ValueError(f"two-point crossover needs at least 2 genes; θ has {n_genes}")
    evaluator = as_evaluator(objective)
    memo: dict[bytes, float] | None = {} if getattr(evaluator, "deterministic", False) else None
    toolbox = _toolbox(hp)
    checkpoint = Path(checkpoint_path) if checkpoint_path is not None else None
    started = time.perf_counter()
    resumed_from = None

    if resume and checkpoint is not None and checkpoint.exists():
        state, stored = load_checkpoint(checkpoint)
        _check_resumable(stored, hp, checkpoint)
        if len(state.population[0]) != n_genes:
            raise ValueError(
                f"checkpoint {checkpoint} holds individuals of {len(state.population[0])} genes, "
                f"but θ has {n_genes}"
            )
        resumed_from = state.generation
        elapsed_before = state.wall_time_s
    else:
        seed_everything(hp.seed)
        population = _individuals(initial_population(n_genes, hp))
        state = _State(
            generation=0,
            population=population,
            hall_of_fame=tools.HallOfFame(hp.hall_of_fame_size, similar=np.array_equal),
            logbook=_new_logbook(),
            rng=random.Random(hp.seed),  # the state random.seed(hp.seed) gives
        )
        _evaluate(evaluator, population, n_genes, memo)
        state.hall_of_fame.update(population)
        _record(state, len(population), n_genes)
        elapsed_before = 0.0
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
    # A Dask evaluator's dashboard (thesis_lib.dask_evaluation), beside the generation.
    dashboard = {"dashboard": link} if (link := getattr(evaluator, "dashboard_link", None)) else {}
    bar.set_postfix(gen=state.generation, **dashboard)
    with contextlib.closing(bar), _deap_draws_from(state.rng):
        while state.generation < hp.generations:
            offspring = toolbox.select(state.population, len(state.population))
            offspring = varAnd(
                offspring, toolbox, hp.crossover_probability, hp.mutation_probability
            )
            invalid = [ind for ind in offspring if not ind.fitness.valid]
            _evaluate(evaluator, invalid, n_genes, memo)
            if hp.elitism:
                elites = [toolbox.clone(ind) for ind in tools.selBest(state.population, hp.elitism)]
                worst = np.argsort(_fitness_values(offspring), kind="stable")[: hp.elitism]
                for slot, elite in zip(sorted(worst), elites):
                    offspring[slot] = elite
            state.population[:] = offspring
            state.generation += 1
            state.hall_of_fame.update(state.population)
            _record(state, len(invalid), n_genes)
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
    hof = list(state.hall_of_fame)
    return NeuroevolutionResult(
        best_individual=_matrix(hof[:1], n_genes)[0].copy(),
        best_fitness=float(hof[0].fitness.values[0]),
        logbook=state.logbook,
        hall_of_fame=_matrix(hof, n_genes),
        hall_of_fame_fitness=_fitness_values(hof),
        generation_best=np.stack(state.generation_best),
        generation_best_fitness=np.array(state.generation_best_fitness),
        population=_matrix(state.population, n_genes),
        population_fitness=_fitness_values(state.population),
        wall_time_s=state.wall_time_s,
        hyperparameters=hp,
        resumed_from_generation=resumed_from,
    )
