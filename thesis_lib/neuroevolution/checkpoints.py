"""A NEUROEVOLUTION run's checkpoint, written after every generation, and its exact resume.

A checkpoint (``.npz``, no pickle) holds the population and its fitness, the
hall of fame, the logbook, the hyperparameters that made it and the states of
the three generators the GA draws from (``random``, ``numpy``, ``torch``), so a
resumed run ends exactly where an uninterrupted run ends
(:func:`~thesis_lib.neuroevolution.ga.neuroevolution`). :func:`checkpoint_progress`
reads only how far a run got, for a progress bar over worker processes.
The DEAP ``creator`` classes the GA's individuals are made of are created here, once.
"""

from __future__ import annotations

import array
import dataclasses
import io
import json
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from deap import base, creator, tools

from thesis_lib.common.files import atomic_write_bytes
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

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


CHECKPOINT_VERSION = 1


@dataclass
class GAState:
    generation: int
    population: list[Any]
    hall_of_fame: tools.HallOfFame
    logbook: tools.Logbook
    generation_best: list[np.ndarray] = field(default_factory=list)
    generation_best_fitness: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0
    rng: random.Random = field(default_factory=random.Random)
    """What DEAP's operators draw from during the run
    (:func:`thesis_lib.neuroevolution.ga.deap_draws_from`)."""


def population_matrix(individuals: Sequence[Any], n_genes: int) -> np.ndarray:
    if not individuals:
        return np.zeros((0, n_genes))
    return np.stack([np.frombuffer(ind, dtype=np.float64) for ind in individuals])


def fitness_values(individuals: Sequence[Any]) -> np.ndarray:
    return np.array([ind.fitness.values[0] for ind in individuals], dtype=np.float64)


def individuals_from(matrix: np.ndarray, fitness: np.ndarray | None = None) -> list[Any]:
    out = []
    for k, row in enumerate(np.asarray(matrix, dtype=np.float64)):
        ind = Individual(row.tolist())
        if fitness is not None:
            ind.fitness.values = (float(fitness[k]),)
        out.append(ind)
    return out


def save_checkpoint(path: str | Path, state: GAState, hp: NeuroevolutionHyperparameters) -> None:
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
        "population": population_matrix(state.population, n_genes),
        "population_fitness": fitness_values(state.population),
        "hall_of_fame": population_matrix(list(state.hall_of_fame), n_genes),
        "hall_of_fame_fitness": fitness_values(list(state.hall_of_fame)),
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


def load_checkpoint(path: str | Path) -> tuple[GAState, dict[str, Any]]:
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
    logbook = new_logbook()
    for record in meta["logbook"]:
        logbook.record(**record)
    hof = tools.HallOfFame(meta["hyperparameters"]["hall_of_fame_size"], similar=np.array_equal)
    members = individuals_from(arrays["hall_of_fame"], arrays["hall_of_fame_fitness"])
    # Exact order as saved (re-inserting could reorder ties). DEAP keeps the items
    # best first and their keys in ascending order.
    hof.items = members
    hof.keys = [m.fitness for m in reversed(members)]
    state = GAState(
        generation=int(meta["generation"]),
        population=individuals_from(arrays["population"], arrays["population_fitness"]),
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


def new_logbook() -> tools.Logbook:
    logbook = tools.Logbook()
    logbook.header = list(LOGBOOK_FIELDS)
    return logbook
