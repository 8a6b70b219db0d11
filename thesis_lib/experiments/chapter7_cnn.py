"""Section 7.6.1's experiment: the CNN compressor evolved at each mutation probability.

* :func:`run_mutation_sweep` -- one NEUROEVOLUTION run of the compressor
  (:class:`~thesis_lib.neuroevolution.compressor.CompressorObjective`) per mutation
  probability (:data:`THESIS_MUTATION_PROBABILITIES`), checkpointed, here or on Dask
  (:func:`thesis_lib.experiments.sweep.run_sweep`); :func:`run_seeded_sweeps` runs the
  whole sweep with several seeds, the spread Figure 7.2 shows.
* :func:`run_variant` -- one run with some settings changed, for notebook 01's exercises.
* :func:`save_best_compressor` / :func:`load_or_evolve_compressor` -- the best CNN as
  ``best_cnn.npy`` with its provenance, which notebook 02 freezes (or evolves when it
  is missing, e.g. when notebook 02 runs alone).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from thesis_lib.common.files import atomic_write_json
from thesis_lib.data.images import synthetic_road_images, training_images
from thesis_lib.experiments.sweep import plan_runs, run_sweep
from thesis_lib.experiments.variants import settings_label, split_settings
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.compressor import (
    BEST_CNN_FILE,
    CompressorObjective,
    load_compressor,
    save_compressor,
)
from thesis_lib.neuroevolution.compressor_forward import (
    N_PARAMETERS,
)
from thesis_lib.neuroevolution.ga import neuroevolution
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

THESIS_MUTATION_PROBABILITIES = (0.05, 0.10, 0.20, 0.30, 0.40, 0.50)
"""The α3 values compared in Section 7.6.1 (Figure 7.2)."""


def run_mutation_sweep(
    images: np.ndarray | torch.Tensor,
    hyperparameters: Any,
    mutation_probabilities: Sequence[float] = THESIS_MUTATION_PROBABILITIES,
    seed: int = 0,
    checkpoint_dir: str | Path | None = None,
    progress: bool = False,
    scheduler: Any = None,
) -> dict[float, Any]:
    """Section 7.6.1: one NEUROEVOLUTION run of the compressor per mutation probability.

    Run ``i`` uses ``hyperparameters`` with ``mutation_probability`` set to the
    i-th value and seed ``sub_seed(seed, i)`` (the pattern of :mod:`thesis_lib.experiments.sweep`).
    With ``checkpoint_dir`` every run checkpoints each generation to ``cnn_seed<seed>_mutpb<p>.npz`` and
    resumes from it when present (so an interrupted sweep continues).
    Returns ``{mutation probability: NeuroevolutionResult}``.

    ``scheduler`` (:func:`thesis_lib.common.dask.connect`) runs every mutation
    probability as one task on a Dask cluster, with the same results; the workers write
    the checkpoints into ``checkpoint_dir`` (a folder every host sees at the same path).
    """

    objective = CompressorObjective(images)
    runs = plan_runs(
        hyperparameters,
        [(float(p), {"mutation_probability": float(p)}) for p in mutation_probabilities],
        seed,
        checkpoint_name=lambda mutpb: f"cnn_seed{seed}_mutpb{mutpb:.2f}.npz",
        description=lambda mutpb: f"mutpb {mutpb:.2f}",
    )
    return run_sweep(
        runs,
        _sweep_run,
        (objective,),
        checkpoint_dir=checkpoint_dir,
        progress=progress,
        bar_description="mutation sweep",
        scheduler=scheduler,
        run_here=lambda run, checkpoint: _sweep_run(
            objective, run.hyperparameters, checkpoint, run.description, progress
        ),
    )


def _sweep_run(
    objective: CompressorObjective,
    hyperparameters: Any,
    checkpoint: str | Path | None,
    description: str,
    progress: bool = False,
) -> Any:
    """One run of :func:`run_mutation_sweep`, here or as a Dask task (resumes from its
    checkpoint when there is one)."""

    return neuroevolution(
        N_PARAMETERS,
        objective,
        hyperparameters,
        checkpoint_path=checkpoint,
        resume=True,
        progress=progress,
        description=description,
    )


def run_seeded_sweeps(
    images: np.ndarray | torch.Tensor,
    hyperparameters: Any,
    mutation_probabilities: Sequence[float] = THESIS_MUTATION_PROBABILITIES,
    seeds: Sequence[int] = (0,),
    checkpoint_dir: str | Path | None = None,
    progress: bool = False,
    scheduler: Any = None,
) -> dict[int, dict[float, Any]]:
    """Section 7.6.1's sweep (:func:`run_mutation_sweep`) once per seed, for Figure 7.2's
    spread over seeds (the thesis ran each setting once). Returns
    ``{seed: {mutation probability: NeuroevolutionResult}}``, checkpointed and resumed
    as :func:`run_mutation_sweep` does (``scheduler``: see there)."""
    return {
        int(s): run_mutation_sweep(
            images,
            hyperparameters,
            mutation_probabilities,
            seed=int(s),
            checkpoint_dir=checkpoint_dir,
            progress=progress,
            scheduler=scheduler,
        )
        for s in seeds
    }


def run_variant(
    images: np.ndarray | torch.Tensor,
    hyperparameters: Any,
    *,
    progress: bool = False,
    **changes: Any,
) -> Any:
    """One NEUROEVOLUTION run of the compressor with some settings changed, each given
    by name, for the exercises of notebook 01: a field of
    :class:`~thesis_lib.neuroevolution.hyperparameters.NeuroevolutionHyperparameters`
    (``tournament_size=2``, ``elitism=1``, ``init_scheme="gaussian"``, ``seed=3``) or an
    objective setting of :class:`CompressorObjective` (``final_relu=False``, or
    ``score=fn`` with ``fn(features) -> float`` scoring one network's raw
    ``(n_images, 3)`` features). A misspelt name or a bad value raises ``ValueError``
    before anything runs. No checkpoint is written: these runs are short. Returns the
    :class:`~thesis_lib.neuroevolution.ga.NeuroevolutionResult`.
    """

    split = split_settings(
        changes,
        {
            "Hyperparameters": NeuroevolutionHyperparameters.field_names(),
            "objective settings": {"final_relu", "score"},
        },
    )
    objective = CompressorObjective(images, **split["objective settings"])
    hp = hyperparameters.replace(**split["Hyperparameters"])
    return neuroevolution(
        N_PARAMETERS, objective, hp, progress=progress, description=settings_label(changes)
    )


def save_best_compressor(
    runs: Mapping[float, Any],
    results_dir: str | Path,
    budget: str,
    seed: int,
    ceiling: float,
    images: str,
) -> list[Path]:
    """Save the fittest compressor of a sweep (``{mutation probability: result}``) for
    notebook 02, Algorithm 1's line 11: ``<results_dir>/best_cnn.pt`` and ``best_cnn.npy``
    (:func:`save_compressor`) and ``best_cnn.json``, which records where it came from: its
    fitness and mutation probability, the notebook's ``budget`` and ``seed``, the run's
    own seed, the fitness ``ceiling``, the initialisation, the image scaling and where the
    ``images`` came from. Returns the three paths."""

    mutpb = max(runs, key=lambda p: runs[p].best_fitness)
    best = runs[mutpb]
    path = save_compressor(best.best_individual, Path(results_dir) / BEST_CNN_FILE)
    record = {
        "fitness": best.best_fitness,
        "mutation_probability": mutpb,
        "budget": budget,
        "seed": seed,
        "run_seed": best.hyperparameters.seed,
        "fitness_ceiling": ceiling,
        "initialisation": best.hyperparameters.initialisation_description(),
        "image_scaling": "x / 255",
        "images": images,
        "format": "CNNCompressor state_dict (torch.save); best_cnn.npy: flat vector",
    }
    return [path, path.with_suffix(".npy"), atomic_write_json(path.with_suffix(".json"), record)]


def load_or_evolve_compressor(
    path: str | Path | None, results_dir: str | Path, seed: int = 0
) -> tuple[CNNCompressor, str]:
    """The frozen compressor notebook 02 drives with, and where it came from.

    ``path`` names a ``.pt`` / ``.npy`` compressor (``FileNotFoundError`` if it does not
    exist). None: notebook 01's ``best_cnn.pt`` in ``results_dir``, or, when notebook 01
    has not run, a small compressor evolved here (population 20, 5 generations,
    mutation probability 0.20) and saved as ``rnn_fallback_cnn.pt``, with a note saying so.
    """
    import json

    results_dir = Path(results_dir)
    source = Path(path) if path is not None else results_dir / BEST_CNN_FILE
    if source.is_file():
        meta = source.with_suffix(".json")
        if meta.is_file():
            info = json.loads(meta.read_text())
            print(
                f"compressor {source.name}: fitness {info['fitness']:.3f} (budget "
                f"{info['budget']}, mutation probability {info['mutation_probability']})"
            )
        return load_compressor(source), str(source)
    if path is not None:
        raise FileNotFoundError(
            f"cnn_path = {str(path)!r} does not exist; give a .pt or .npy compressor"
        )

    print(
        f"NOTE: no {BEST_CNN_FILE} in {results_dir} (run notebook 01 first for a proper one).\n"
        "Evolving a small compressor here: population 20, 5 generations, mutation probability 0.20."
    )
    try:
        images = training_images()
    except FileNotFoundError:
        images = synthetic_road_images(40, seed=seed)
    hp = NeuroevolutionHyperparameters.cnn_thesis(population_size=20, generations=5)
    small = run_mutation_sweep(images, hp, [0.20], seed=seed)[0.20]
    fallback = save_compressor(small.best_individual, results_dir / "rnn_fallback_cnn.pt")
    return load_compressor(fallback), f"{fallback} (evolved here, fitness {small.best_fitness:.3f})"
