"""Section 7.6.2's experiment: Algorithm 2 at each (mutation probability, tournament size).

* :func:`run_configuration_grid` -- one POLICY-SEARCH-NEUROEVOLUTION run per
  configuration of :data:`THESIS_GRID` (Figure 7.4), checkpointed under a
  fingerprint of the frozen CNN and the races (:func:`evaluation_fingerprint`), here,
  in worker processes or on Dask (:func:`thesis_lib.experiments.sweep.run_sweep`).
* :func:`evolution_settings` -- notebook 02's GA and race settings for a budget.
* :func:`variant_settings` / :func:`run_variant` -- one run with some settings changed,
  for notebook 02's exercises.
* :func:`save_best_controller` -- the best controller as ``rnn_best_controller.json``
  with what it was evolved with.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from environment.race.simulator import CarParams
from thesis_lib.common.files import atomic_write_json
from thesis_lib.common.flat_params import model_to_vector, vector_to_model
from thesis_lib.experiments.budgets import RNN_EVOLUTION, knobs
from thesis_lib.experiments.sweep import plan_runs, run_sweep
from thesis_lib.experiments.variants import settings_label, split_settings
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.ga import NeuroevolutionResult
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import (
    N_PARAMETERS,
    BatchedPolicyEvaluator,
    ControllerRun,
    PolicyEvaluationConfig,
    evaluate_population,
    policy_search_neuroevolution,
)

THESIS_GRID = ((0.02, 2), (0.02, 10), (0.20, 2), (0.20, 10))
"""Section 7.6.2's (mutation probability α3, tournament size α1) configurations (Figure 7.4)."""


def variant_settings(
    hyperparameters: NeuroevolutionHyperparameters, config: PolicyEvaluationConfig, **changes: Any
) -> tuple[NeuroevolutionHyperparameters, PolicyEvaluationConfig]:
    """``hyperparameters`` and ``config`` with ``changes``, each a setting given by name: a
    field of :class:`~thesis_lib.neuroevolution.hyperparameters.NeuroevolutionHyperparameters`
    (``elitism=1``, ``tournament_size=1``), of :class:`PolicyEvaluationConfig`
    (``normalise_features=False``, ``episode_steps=60``) or of the car of every race,
    :class:`~environment.race.simulator.CarParams` (``runoff_drag=0.0``). Raises
    ``ValueError`` for any other name or an invalid value, before anything runs."""
    split = split_settings(
        changes,
        {
            "Hyperparameters": NeuroevolutionHyperparameters.field_names(),
            "evaluation (PolicyEvaluationConfig)": {
                f.name for f in dataclasses.fields(PolicyEvaluationConfig)
            },
            "car (CarParams)": {f.name for f in dataclasses.fields(CarParams)},
        },
    )
    hp = hyperparameters.replace(**split["Hyperparameters"])
    evaluation = split["evaluation (PolicyEvaluationConfig)"]
    car = split["car (CarParams)"]
    if car:
        overrides = {**config.race_overrides, **evaluation.get("race_overrides", {})}
        overrides["car"] = dataclasses.replace(overrides.get("car", CarParams()), **car)
        evaluation["race_overrides"] = overrides
    changed = config.replace(**evaluation)
    changed.race_config()  # raises now for a bad race setting
    return hp, changed


def run_variant(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig,
    *,
    progress: bool = False,
    **changes: Any,
) -> NeuroevolutionResult:
    """One run of Algorithm 2 with some settings changed (:func:`variant_settings`), for the
    exercises of notebook 02: ``run_variant(cnn, hp, config, elitism=1)``. No checkpoint is
    written: meant for short runs."""
    hp, changed = variant_settings(hyperparameters, config, **changes)
    return policy_search_neuroevolution(
        cnn, hp, changed, progress=progress, description=settings_label(changes)
    )


def evaluation_fingerprint(cnn: CNNCompressor, config: PolicyEvaluationConfig) -> str:
    """A short hash of the CNN's weights, the evaluation config and the race world.

    The full :class:`RaceConfig` (car constants included) is hashed, so a checkpoint
    written under other physics is never resumed as if it were this run's.
    """
    digest = hashlib.sha256(model_to_vector(cnn).tobytes())
    digest.update(repr(config).encode())
    digest.update(repr(config.race_config()).encode())
    return digest.hexdigest()[:10]


def evolution_settings(
    budget: str,
) -> tuple[NeuroevolutionHyperparameters, PolicyEvaluationConfig]:
    """Notebook 02's Algorithm 2 at ``budget`` (Section 7.6.2;
    :data:`thesis_lib.experiments.budgets.RNN_EVOLUTION`): the GA's hyperparameters (the budget's
    population and generations, uniform initial genes in [-1.5, 1.5], no elitism, as
    published) and the races (the budget's length, 10 km/h, both tracks)."""

    settings = knobs(RNN_EVOLUTION, budget)
    hp = NeuroevolutionHyperparameters.rnn_thesis(
        population_size=settings["population_size"], generations=settings["generations"]
    )
    return hp, PolicyEvaluationConfig(episode_steps=settings["episode_steps"])


def save_best_controller(
    runs: dict[tuple[float, int], NeuroevolutionResult],
    replay: ControllerRun,
    config: PolicyEvaluationConfig,
    results_dir: str | Path,
    budget: str,
    seed: int,
    driver_fitness: float,
    cnn_origin: str,
) -> list[Path]:
    """Save the fittest controller of the grid (``{(α3, α1): result}``; Algorithm 2's answer)
    as ``<results_dir>/rnn_best_controller.npy``, the flat 33-vector in ``ElmanController``
    order, and ``rnn_best_controller.json``, where it came from: its fitness, its ``replay``'s
    per-track fitness and whether it stays on the track, its configuration, the notebook's
    ``budget`` and ``seed``, the run's own seed, the races of ``config``, the built-in
    driver's ``driver_fitness`` and the compressor's ``cnn_origin``. Returns the two paths."""

    key = max(runs, key=lambda k: runs[k].best_fitness)
    best = runs[key]
    vector_path = Path(results_dir) / "rnn_best_controller.npy"
    vector_path.parent.mkdir(parents=True, exist_ok=True)
    np.save(vector_path, best.best_individual)
    record = {
        "fitness": best.best_fitness,
        "track_fitness": replay.track_fitness,
        "mutation_probability": key[0],
        "tournament_size": key[1],
        "budget": budget,
        "seed": seed,
        "run_seed": best.hyperparameters.seed,
        "episode_steps": config.episode_steps,
        "speed_limit_kmh": config.speed_limit_kmh,
        "normalise_features": config.normalise_features,
        "builtin_driver_fitness": driver_fitness,
        "stays_on_track": replay.stays_on_track,
        "cnn": cnn_origin,
    }
    return [vector_path, atomic_write_json(vector_path.with_suffix(".json"), record)]


def run_configuration_grid(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    grid: Sequence[tuple[float, int]] = THESIS_GRID,
    seed: int = 0,
    checkpoint_dir: str | Path | None = None,
    progress: bool = False,
    workers: int = 1,
    scheduler: Any = None,
) -> dict[tuple[float, int], NeuroevolutionResult]:
    """Section 7.6.2: one Algorithm 2 run per (mutation probability, tournament size).

    Run ``i`` uses seed ``sub_seed(seed, i)`` (:mod:`thesis_lib.experiments.sweep`); with
    ``checkpoint_dir`` each run checkpoints to ``rnn_seed<seed>_mutpb<p>_tour<t>_<tag>.npz``
    and resumes from it. ``<tag>`` fingerprints the frozen CNN's weights and the evaluation
    config (:func:`evaluation_fingerprint`): a fitness only means something for
    the compressor and races it was measured with, so a run made with another
    CNN (e.g. after re-running notebook 01) starts afresh instead of resuming.

    ``workers > 1`` runs that many configurations at once, each in its own
    (spawned) process. An evaluation uses one thread (``config.threads``), so on
    a 2-core machine two runs side by side take about the time of one. Each run
    is the same computation as in the sequential case (its own seed, its own
    checkpoint), so the results do not depend on ``workers``: the workers write
    their checkpoints, and this process reads the finished runs back from them
    (a temporary folder when ``checkpoint_dir`` is None). A worker that dies
    raises ``BrokenProcessPool`` here instead of hanging.

    ``scheduler`` (:func:`thesis_lib.common.dask.connect`: ``"local"``, an address
    such as ``"tcp://host:8786"`` or a ``distributed.Client``) runs every configuration
    as one task on a Dask cluster instead, ``workers`` unused: the same worker function,
    the frozen CNN and the config scattered once, and the same results. The checkpoints
    are written by the workers into ``checkpoint_dir`` (a folder every host sees at the
    same path; README, "Several machines").
    """
    tag = evaluation_fingerprint(cnn, config)
    runs = plan_runs(
        hyperparameters,
        [
            ((float(m), int(t)), {"mutation_probability": float(m), "tournament_size": int(t)})
            for m, t in grid
        ],
        seed,
        checkpoint_name=lambda key: f"rnn_seed{seed}_mutpb{key[0]:.2f}_tour{key[1]}_{tag}.npz",
        description=_describe,
        label=lambda key: f"{key[0]:.2f}/{key[1]}",
    )

    def resume_here(evaluator, show: bool):
        """A run in this process, resuming from its checkpoint, scored by ``evaluator``."""
        return lambda run, checkpoint: policy_search_neuroevolution(
            cnn,
            run.hyperparameters,
            config,
            evaluator=evaluator,
            checkpoint_path=checkpoint,
            resume=True,
            progress=show,
            description=run.description,
        )

    return run_sweep(
        runs,
        _grid_run,
        (model_to_vector(cnn), config),
        checkpoint_dir=checkpoint_dir,
        progress=progress,
        bar_description="configuration grid",
        workers=workers,
        scheduler=scheduler,
        run_here=resume_here(BatchedPolicyEvaluator(cnn, config), progress),
        # runs the workers finished, read back from their checkpoints (no evaluation happens)
        read_back=resume_here(_no_evaluation, False),
    )


def _describe(key: tuple[float, int]) -> str:
    return f"mutpb {key[0]:.2f} tournament {key[1]}"


def _grid_run(vector, config, hp, checkpoint, description) -> NeuroevolutionResult:
    """One configuration of :func:`run_configuration_grid` in a worker process or a Dask
    task (no bar of its own: the parent's bar shows every run)."""
    cnn = vector_to_model(vector, CNNCompressor())
    return policy_search_neuroevolution(
        cnn, hp, config, checkpoint_path=checkpoint, resume=True, description=description
    )


def _no_evaluation(population):
    raise RuntimeError("a finished grid run was asked to evaluate again; its checkpoint is short")


def random_search(
    cnn: CNNCompressor,
    n_evaluations: int,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    seed: int = 0,
    bound: float = 1.5,
) -> tuple[np.ndarray, float]:
    """Baseline: the best of ``n_evaluations`` controllers drawn uniformly in [-bound, bound]."""
    population = np.random.default_rng(seed).uniform(-bound, bound, (n_evaluations, N_PARAMETERS))
    fitness = evaluate_population(population, cnn, config).fitness
    best = int(np.argmax(fitness))
    return population[best], float(fitness[best])
