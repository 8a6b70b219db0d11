"""What notebook 02's exercises and their worked solutions share (Algorithm 2, Sections 7.3-7.6).

* :func:`elman_weights` -- one controller's 33 genes as the five blocks of Section 7.3.
* :func:`frame_features` / :func:`kit_race_fitness` -- the pieces of one race for the
  exercise that writes the race loop (J of Algorithm 2), and the kit's answer for it.
* :func:`tiny_settings` / :func:`stand_in_controller` / :func:`quick_compressor` -- the
  small runs the exercises and the solutions use, whatever the notebook's budget.
* :func:`variant_curves` -- the max and mean fitness per generation of runs with one
  setting changed, on one pair of axes.
* :func:`saturated_fraction` -- how many tanh units a population drives into saturation.
* :func:`optimiser_row` -- one optimiser's line of the CMA-ES exercise's table.
* :func:`race_loop_failures` / :func:`evaluations_failures` -- the comparisons behind
  ``check_race_loop`` and ``check_evaluations_to_pass`` of :mod:`thesis_lib.course.checks`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from environment.race.env import PixelRaceEnv
from thesis_lib.common.flat_params import vector_to_model
from thesis_lib.course.answers import as_numbers, call_answer
from thesis_lib.data.images import training_images
from thesis_lib.experiments.budgets import CNN_EVOLUTION, knobs
from thesis_lib.experiments.chapter7_cnn import THESIS_MUTATION_PROBABILITIES, run_mutation_sweep
from thesis_lib.experiments.chapter7_rnn import run_variant
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS as CNN_PARAMETERS
from thesis_lib.neuroevolution.ga import NeuroevolutionResult
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import (
    PolicyEvaluationConfig,
    cnn_features,
    evaluate_population,
    prepare_cnn,
)

Weights = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def elman_weights(genes: Sequence[float] | np.ndarray) -> Weights:
    """``(W_in, W_rec, b_h, W_out, b_out)`` of one controller, float64, from its 33 genes in
    ``ElmanController`` order (genes 0-8, 9-17, 18-20, 21-29, 30-32; matrices row-major,
    Section 7.3's sizes)."""
    g = np.asarray(genes, dtype=np.float64)
    if g.shape != (33,):
        raise ValueError(f"one controller has 33 genes; got an array of shape {g.shape}")
    return g[0:9].reshape(3, 3), g[9:18].reshape(3, 3), g[18:21], g[21:30].reshape(3, 3), g[30:]


def frame_features(
    cnn: CNNCompressor, normalise: bool = True
) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``frame -> x_t``: one 64x64 uint8 frame through the frozen compressor
    (L2-normalised when ``normalise``), as the ``(3,)`` float64 input of the Elman step."""
    frozen = prepare_cnn(cnn)
    return lambda frame: (
        cnn_features(frozen, np.asarray(frame)[None], normalise)[0].double().numpy()
    )


def kit_race_fitness(genes: np.ndarray, cnn: CNNCompressor, track: str, steps: int) -> float:
    """The Section 7.5 fitness of one race of ``steps`` control steps on ``track``, as the
    GA measures it (:func:`thesis_lib.policy_search.controller.evaluate_population`)."""
    config = PolicyEvaluationConfig(tracks=(track,), episode_steps=steps)
    return float(evaluate_population(np.asarray(genes)[None], cnn, config).track_fitness[0, 0])


def check_compressor() -> CNNCompressor:
    """The fixed compressor the race-loop check drives with: random weights from a seeded
    generator (any compressor will do to compare two loops; it need not be a good one)."""
    vector = np.random.default_rng(11).normal(0.0, 0.1, CNN_PARAMETERS)
    with torch.random.fork_rng(devices=[]):  # a check leaves torch's generator as it was
        return vector_to_model(vector.astype(np.float32), CNNCompressor())


def race_loop_cases() -> list[tuple[str, np.ndarray, str, int]]:
    """``(name, genes, track, steps)`` of the race-loop check: a full-throttle controller
    whose steering comes from its hidden state (so a forgotten ``h_{t-1}`` shows), and two
    random controllers with a pushed accelerator, on both tracks and over 30-50 steps."""
    rng = np.random.default_rng(12)
    steady = rng.uniform(-0.5, 0.5, 33)
    steady[9:18] = rng.uniform(-1.5, 1.5, 9)  # W_rec: the hidden state carries a lot
    steady[30:] = (0.0, 0.0, 2.0)  # b_out: full throttle
    random_pair = rng.uniform(-1.5, 1.5, (2, 33))
    random_pair[:, 32] += 1.5  # the accelerator's bias: these cars move
    return [
        ("steady controller", steady, "track_a", 40),
        ("steady controller", steady, "track_b", 50),
        ("random controller 1", random_pair[0], "track_a", 30),
        ("random controller 2", random_pair[1], "track_b", 45),
    ]


def tiny_settings(
    seed: int, generations: int = 5
) -> tuple[NeuroevolutionHyperparameters, PolicyEvaluationConfig]:
    """The exercises' tiny Algorithm 2 run: 6 controllers, ``generations`` generations,
    the 0.20/2 configuration of Section 7.6.2 (α3 = 0.20, α1 = 2), 60-step races."""
    hp = NeuroevolutionHyperparameters.rnn_thesis(
        population_size=6,
        generations=generations,
        mutation_probability=0.20,
        tournament_size=2,
        seed=seed,
    )
    return hp, PolicyEvaluationConfig(episode_steps=60)


def stand_in_hyperparameters(seed: int) -> NeuroevolutionHyperparameters:
    """The solutions' stand-in for notebook 02's grid: 12 controllers, 5 generations, 0.20/2."""
    return NeuroevolutionHyperparameters.rnn_thesis(
        population_size=12, generations=5, mutation_probability=0.20, tournament_size=2, seed=seed
    )


def stand_in_controller(
    cnn: CNNCompressor, config: PolicyEvaluationConfig, seed: int
) -> NeuroevolutionResult:
    """The solutions' stand-in run (:func:`stand_in_hyperparameters`, with elitism)."""
    return run_variant(cnn, stand_in_hyperparameters(seed), config, elitism=1)


def quick_compressor(seed: int) -> tuple[CNNCompressor, float]:
    """Notebook 01's compressor at the quick budget, evolved here (its six runs, one per
    mutation probability of Section 7.6.1; deterministic for a seed): the fittest of the
    six and its Section 7.2 fitness."""
    hp = NeuroevolutionHyperparameters.cnn_thesis(**knobs(CNN_EVOLUTION, "quick"))
    sweep = run_mutation_sweep(training_images(), hp, THESIS_MUTATION_PROBABILITIES, seed=seed)
    best = max(sweep.values(), key=lambda run: run.best_fitness)
    return vector_to_model(best.best_individual, CNNCompressor()), float(best.best_fitness)


def variant_curves(
    runs: Mapping[str, NeuroevolutionResult], title: str = "One setting changed"
) -> Figure:
    """Each run's max (left) and mean (right) fitness per generation, one colour per run,
    so that runs with one setting changed can be compared on the same axes."""
    if not runs:
        raise ValueError("variant_curves needs at least one run")
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 3.8), sharex=True)
    for k, (name, run) in enumerate(runs.items()):
        frame = run.logbook_frame()
        for ax, column in zip(axes, ("max", "mean")):
            style = {"color": f"C{k}", "ls": ("-", "--", "-.", ":")[k % 4], "marker": "o"}
            ax.plot(frame.index, frame[column], ms=3, label=name, **style)
    for ax, column in zip(axes, ("best of the generation (max)", "population mean")):
        ax.set_title(column, fontsize=10)
        ax.set_xlabel("generation")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fitness (Section 7.5)")
    axes[1].legend(fontsize=8, loc="center left", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def saturated_fraction(features: np.ndarray, population: np.ndarray, level: float = 2.0) -> float:
    """The fraction of the hidden units' pre-activations ``W_in x + b_h`` beyond ``level``
    in size (tanh 2 = 0.96: the unit passes on little of a change in its input), over every
    controller of ``population`` ``(N, 33)`` and every feature vector ``(T, 3)``, with
    ``h_{t-1} = 0`` (the first step of a race)."""
    w_in = np.asarray(population)[:, 0:9].reshape(-1, 3, 3)
    b_h = np.asarray(population)[:, 18:21]
    pre = np.einsum("nij,tj->nti", w_in, np.asarray(features, np.float64)) + b_h[:, None, :]
    return float(np.mean(np.abs(pre) > level))


def optimiser_row(
    name: str,
    evaluations: Sequence[int],
    best_so_far: Sequence[float],
    passed_after: int | None,
) -> dict[str, object]:
    """One optimiser's line of the CMA-ES exercise: its best fitness, the evaluations it
    used, and after how many it first reached the target (``passed_after``, or None)."""
    return {
        "optimiser": name,
        "best": round(float(max(best_so_far)), 2),
        "evaluations": int(list(evaluations)[-1]),
        "passed 90 % after": "not passed" if passed_after is None else int(passed_after),
    }


def race_loop_failures(fn: Callable[..., float]) -> tuple[list[str], int]:
    """The race-loop check (notebook 02, Exercise 3): ``fn(genes, env, features, steps)``
    against :func:`kit_race_fitness` on each of :func:`race_loop_cases`, with a fresh
    ``PixelRaceEnv`` of the case's track and :func:`frame_features` of
    :func:`check_compressor`. Returns the report lines of the cases that differ and the
    number of cases. The student's loop steps in float64 and the kit's RNN in float32, so
    the two agree to about 1e-5; a wrong loop is off by far more (a step too many or too
    few moves the car some 0.5 m, a dropped 100 c costs points, a lost hidden state
    steers another way)."""
    cnn = check_compressor()
    features = frame_features(cnn)
    cases, failures = race_loop_cases(), []
    for name, genes, track, steps in cases:
        env = PixelRaceEnv(
            track=track, config=PolicyEvaluationConfig(episode_steps=steps).race_config()
        )
        label = f"{name} on {track}, {steps} steps"
        expected = kit_race_fitness(genes, cnn, track, steps)
        answer, error = call_answer(fn, genes.copy(), env, features, steps)
        numbers = as_numbers(answer) if error is None else None
        if numbers is None or numbers.size != 1:
            failures.append(f"{label}: {error or f'expected one number, got {answer!r}'}")
            continue
        got = float(numbers.reshape(()))
        if not np.isclose(got, expected, rtol=1e-5, atol=1e-3):
            failures.append(f"{label}: the kit's J = {expected:.4f}, yours {got:.4f}")
    return failures, len(cases)


def evaluations_to_pass(
    evaluations: Sequence[int], best_so_far: Sequence[float], target: float
) -> int | None:
    """The evaluations an optimiser had used when its best fitness first reached
    ``target`` (``>=``), from its history (cumulative evaluations and best fitness so far
    after each generation), or None if it never did (the reference of the CMA-ES
    exercise's check)."""
    for used, best in zip(evaluations, best_so_far):
        if best >= target:
            return int(used)
    return None


def evaluations_failures(fn: Callable[..., int | None]) -> tuple[list[str], int]:
    """The CMA-ES exercise's check: ``fn(evaluations, best_so_far, target)`` against
    :func:`evaluations_to_pass` on histories that pass early, late, exactly at the target,
    never, and at the first generation."""
    cases = [
        ([1, 7, 13, 19, 25], [0.0, 5.0, 12.0, 31.0, 31.0], 30.6),
        ([6, 12, 18, 24, 30, 36, 42, 48], [2.0, 2.0, 9.5, 20.0, 20.0, 28.2, 28.2, 28.2], 30.6),
        ([20, 36, 52], [10.0, 25.0, 25.0], 25.0),
        ([6, 11, 16], [40.0, 41.0, 45.0], 30.6),
        ([1, 11, 21, 31], [-3.0, 1.0, 2.0, 3.5], 3.5),
    ]
    failures = []
    for evaluations, best, target in cases:
        expected = evaluations_to_pass(evaluations, best, target)
        label = f"evaluations {evaluations}, best so far {best}, target {target}"
        got, error = call_answer(fn, list(evaluations), list(best), target)
        if error is not None:
            failures.append(f"{label}: {error}")
            continue
        if not _same_count(got, expected):
            failures.append(f"{label}: expected {expected}, got {got!r}")
    return failures, len(cases)


def _same_count(got: object, expected: int | None) -> bool:
    if expected is None or got is None:
        return got is None and expected is None
    return isinstance(got, (int, np.integer)) and int(got) == expected


__all__ = [
    "check_compressor",
    "elman_weights",
    "evaluations_failures",
    "evaluations_to_pass",
    "frame_features",
    "kit_race_fitness",
    "optimiser_row",
    "quick_compressor",
    "race_loop_cases",
    "race_loop_failures",
    "saturated_fraction",
    "stand_in_controller",
    "stand_in_hyperparameters",
    "tiny_settings",
    "variant_curves",
]
