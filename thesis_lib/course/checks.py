"""Answer checks for the notebooks' exercises.

Each ``check_...`` function runs the student's function on a few small cases,
prints what it found, and returns True only if every case matches. It never
raises on a wrong answer, so an exercise's scaffold cell runs as it is and the
notebook still executes end to end; it raises ``TypeError`` only when it is not
given a function. The worked answers are in ``notebooks/solutions/``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from environment.robot.reward import (
    CLIENT_2016_REWARDS,
    REWARD_PRESETS,
    THESIS_REWARDS,
    RewardConfig,
)
from thesis_lib.course import ga_exercises, rcnfq_exercises
from thesis_lib.course.answers import as_numbers, call_answer
from thesis_lib.course.controller_exercises import evaluations_failures, race_loop_failures
from thesis_lib.course.environments_exercises import (
    bellman_backup_failures,
    circuit_failures,
    q_learning_update_failures,
    restart_failures,
)
from thesis_lib.networks import ElmanController
from thesis_lib.neuroevolution.compressor import discrimination_fitness


def _report(name: str, failures: list[str], n_cases: int) -> bool:
    if failures:
        print(f"{name}: not yet. {len(failures)} of {n_cases} cases differ:")
        for line in failures:
            print("  " + line)
        return False
    print(f"{name}: correct on all {n_cases} cases.")
    return True


def _shown(numbers: np.ndarray, digits: int) -> str:
    """Numbers for a report line, in fixed-point notation."""
    if numbers.ndim == 0:
        return f"{float(numbers):.{digits}f}"
    return "[" + ", ".join(f"{v:.{digits}f}" for v in numbers.ravel()) + "]"


def _check_numbers(
    name: str,
    fn: Callable[..., Any],
    cases: Sequence[tuple[Any, ...]],
    reference: Callable[..., Any],
    describe: Callable[..., str],
    digits: int = 6,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    agree: Callable[[np.ndarray, np.ndarray], bool] | None = None,
) -> bool:
    """The loop of the checks: ``fn(*case)`` (on copies of the case's arrays, lists and
    dicts) against ``reference(*case)``, one number or an array, compared by ``agree``
    (default: ``np.allclose`` with ``rtol``, ``atol``) once the shapes match;
    ``describe(*case)`` names a case in the report."""
    failures = []
    for case in cases:
        got, error = call_answer(fn, *(a.copy() if hasattr(a, "copy") else a for a in case))
        expected = np.asarray(reference(*case), dtype=np.float64)
        label = describe(*case)
        numbers = as_numbers(got) if error is None else None
        if numbers is not None and expected.ndim == 0 and numbers.size == 1:
            numbers = numbers.reshape(())  # one number, however it is wrapped
        if error is not None:
            failures.append(f"{label}: {error}")
        elif got is None:
            failures.append(f"{label}: got None (does your function end with `return`?)")
        elif numbers is None or numbers.shape != expected.shape:
            shape = "no numbers" if numbers is None else f"shape {numbers.shape}"
            failures.append(f"{label}: expected shape {expected.shape}, got {shape}: {got!r}")
        elif not (agree or _allclose(rtol, atol))(numbers, expected):
            failures.append(
                f"{label}: expected {_shown(expected, digits)}, got {_shown(numbers, digits)}"
            )
    return _report(name, failures, len(cases))


def _allclose(rtol: float, atol: float) -> Callable[[np.ndarray, np.ndarray], bool]:
    return lambda got, expected: bool(np.allclose(got, expected, rtol=rtol, atol=atol))


def _discounted_return(rewards: Sequence[float], gamma: float) -> float:
    """G_0 = sum_k gamma**k * rewards[k] (the reference the check compares with)."""
    r = np.asarray(rewards, dtype=np.float64)
    return float(np.sum(r * gamma ** np.arange(len(r))))


def check_discounted_return(fn: Callable[[Sequence[float], float], float]) -> bool:
    """Check ``fn(rewards, gamma)`` = r_1 + γ r_2 + γ² r_3 + ... (Background 1 of notebook 03)."""
    rng = np.random.default_rng(0)
    cases = [
        ([0.0, 0.0, 5.0], 0.99),
        ([-1.0] * 10, 0.99),
        ([1.0, -2.0, 5.0, -0.1], 0.5),
        ([3.0], 0.9),
        (list(rng.choice([5.0, -0.1, -1.0, -2.0, 0.0], 200)), 0.99),
    ]

    def describe(rewards: list[float], gamma: float) -> str:
        shown = rewards if len(rewards) <= 10 else f"{len(rewards)} rewards"
        return f"rewards {shown}, γ = {gamma}"

    return _check_numbers("discounted return", fn, cases, _discounted_return, describe)


def _bellman_targets(rewards: np.ndarray, q_next: np.ndarray, gamma: float) -> np.ndarray:
    """y_i = r_i + γ max_a' Q̂(s'_i, a') (the reference the check compares with)."""
    return np.asarray(rewards, np.float64) + gamma * np.asarray(q_next, np.float64).max(axis=1)


def check_bellman_targets(fn: Callable[[np.ndarray, np.ndarray, float], np.ndarray]) -> bool:
    """Check ``fn(rewards, q_next, gamma)`` -> the targets y of Algorithm 3, line 17, as
    the kit computes them: ``rewards`` is ``(N,)``, ``q_next[i, a']`` = Q̂(s'_i, a') is
    ``(N, 4)``, and the answer is ``(N,)``."""
    rng = np.random.default_rng(1)
    cases = [
        (np.array([5.0, -1.0]), np.array([[0.0, 1.0, 2.0, 3.0], [-1.0, -2.0, -3.0, -0.5]]), 0.99),
        (np.zeros(3), np.eye(3, 4), 0.5),
        (rng.normal(size=50), rng.normal(size=(50, 4)), 0.99),
    ]
    failures = []
    for rewards, q_next, gamma in cases:
        got, error = call_answer(fn, rewards.copy(), q_next.copy(), gamma)
        expected = _bellman_targets(rewards, q_next, gamma)
        label = f"N = {len(rewards)}, γ = {gamma}"
        if error is not None:
            failures.append(f"{label}: {error}")
            continue
        got = as_numbers(got)
        if got is None or got.shape != expected.shape:
            shape = "no numbers" if got is None else got.shape
            failures.append(f"{label}: expected shape {expected.shape}, got {shape}")
        elif not np.allclose(got, expected, rtol=1e-6, atol=1e-9):
            i = int(np.argmax(np.abs(got - expected)))
            failures.append(f"{label}: y[{i}] expected {expected[i]:.6f}, got {got[i]:.6f}")
    return _report("Bellman targets", failures, len(cases))


def check_fitted_q_loop(fn: Callable[..., Any]) -> bool:
    """Check ``fn(q, q_target, optimizer, tuples, gamma, iterations, target_update_every)``
    -> the training loss of each iteration of Algorithm 3's lines 15-24, full batch: at
    k = 0, α_freq, 2 α_freq, ... Q̂ ← Q and y = r + γ max_a' Q̂(s', a'); then one RMSprop
    step on the mean of (y - Q(s, a))², its loss taken before the step. Compared with the
    kit's ``FittedQ.fit`` from the same start (notebook 03, Exercise 3;
    :func:`thesis_lib.course.rcnfq_exercises.fitted_q_loop_failures`)."""
    return _report("fit loop", *rcnfq_exercises.fitted_q_loop_failures(fn))


def check_softmax_probabilities(fn: Callable[[np.ndarray, float], np.ndarray]) -> bool:
    """Check ``fn(q_values, temperature)`` -> P(a) ∝ exp(Q(s, a) / T) for one state's
    ``(4,)`` Q-values (Section 9.3; notebook 03, Exercise 4), also where Q / T is large."""
    return _check_numbers(
        "softmax probabilities",
        rcnfq_exercises.numpy_answer(fn),
        rcnfq_exercises.softmax_cases(),
        rcnfq_exercises.softmax_probabilities,
        lambda q, temperature: f"Q = {np.round(q, 2).tolist()}, T = {temperature}",
        digits=4,
    )


def check_action_constants(fn: Callable[[Any], np.ndarray]) -> bool:
    """Check ``fn(q_network)`` -> the 4 constants c_a of a ``wiring="published"``
    ``QNetwork``, Q(s, a) = h(s) + c_a (notebook 03, Exercise 5); only their differences
    matter, so a shift shared by all four is accepted."""
    return _check_numbers(
        "action constants c_a",
        rcnfq_exercises.numpy_answer(fn),
        [(net,) for net in rcnfq_exercises.published_networks()],
        rcnfq_exercises.action_constants,
        lambda net: f"a published-wiring network (dense 2 bias {net.dense2.bias.item():.3f})",
        agree=lambda got, c: bool(np.allclose(got - got.mean(), c - c.mean(), atol=1e-6)),
    )


def check_training_tuples(fn: Callable[[Sequence[int], str, float], Sequence[int]]) -> bool:
    """Check ``fn(steps_per_episode, replay, validation_fraction)`` -> the training tuples
    of the fit after each episode, ``replay`` "episode" or "accumulate" (Section 8.3.1;
    notebook 03, Exercise 6)."""
    return _check_numbers(
        "training tuples per fit",
        rcnfq_exercises.numpy_answer(fn),
        rcnfq_exercises.TUPLE_CASES,
        rcnfq_exercises.training_tuples,
        lambda steps, replay, fraction: f"{steps} steps, {replay!r}, validation {fraction}",
        digits=0,
    )


def check_left_out_share(fn: Callable[[int], float]) -> bool:
    """Check ``fn(n)`` -> the expected share of n training tuples that one bootstrap
    iteration (n draws with replacement) leaves out (notebook 03, Exercise 7)."""
    return _check_numbers(
        "share left out",
        rcnfq_exercises.numpy_answer(fn),
        [(n,) for n in (1, 2, 3, 10, 225, 4500)],
        rcnfq_exercises.left_out_share,
        lambda n: f"n = {n}",
        digits=4,
    )


# --------------------------------------------------------------------------- notebook 00


def _mirror_pose(pose: Sequence[float]) -> np.ndarray:
    """The pose on ``track_b`` that mirrors ``pose`` on ``track_a`` (the reference)."""
    x, y, heading = (float(v) for v in pose)
    return np.array([x, -y, -heading])


def _same_heading(a: float, b: float) -> bool:
    """Two headings in radians agree up to whole turns."""
    return bool(np.isclose(np.angle(np.exp(1j * (a - b))), 0.0, atol=1e-9))


def check_mirror_pose(fn: Callable[[np.ndarray], Sequence[float]]) -> bool:
    """Check ``fn(pose)`` -> the mirror image of ``pose = (x, y, heading)`` in the x axis,
    the reflection that makes ``track_b`` from ``track_a`` (Section 5.2). Headings are in
    radians, counter-clockwise from the x axis, and may differ by whole turns."""
    rng = np.random.default_rng(2)
    cases = [
        np.array([40.0, -0.37, -0.0065]),
        np.array([64.1, 35.2, 2.54]),
        np.array([0.0, 0.0, 0.0]),
        np.array([-22.0, 2.0, np.pi / 2]),
        np.array([10.0, 5.0, np.pi]),
        *rng.uniform([-50.0, -50.0, -np.pi], [50.0, 100.0, np.pi], size=(3, 3)),
    ]

    def agree(got: np.ndarray, expected: np.ndarray) -> bool:
        return bool(np.allclose(got[:2], expected[:2], atol=1e-9)) and _same_heading(
            got[2], expected[2]
        )

    return _check_numbers(
        "mirror pose",
        fn,
        [(pose,) for pose in cases],
        _mirror_pose,
        lambda pose: f"pose ({pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.3f})",
        digits=3,
        agree=agree,
    )


REWARD_EVENTS = ("yellow_then_red", "red_then_yellow", "bumper", "reverse")
"""What an episode's reward counts (Section 6.5): marker pairs each way, bumper presses,
reverse steps. ``check_reward_total`` passes a dict with these keys."""


def _reward_total(events: dict[str, int], rewards: Any) -> float:
    """Sum over the events of their count times their constant in ``rewards``."""
    return float(sum(events[name] * getattr(rewards, name) for name in REWARD_EVENTS))


def check_reward_total(fn: Callable[[dict[str, int], Any], float]) -> bool:
    """Check ``fn(events, rewards)`` -> an episode's total reward from its event counts.

    ``events`` maps each of :data:`REWARD_EVENTS` to how often it happened (bumper: how
    many presses, as the default ``bumper_mode="on_press"`` pays); ``rewards`` is an
    ``environment.robot.reward.RewardConfig`` (use its fields, not the thesis's numbers:
    the cases include the 2016 client's constants)."""

    def events(yr: int, ry: int, bumper: int, reverse: int) -> dict[str, int]:
        return dict(zip(REWARD_EVENTS, (yr, ry, bumper, reverse), strict=True))

    cases = [
        (events(1, 0, 0, 0), THESIS_REWARDS),
        (events(3, 3, 41, 110), THESIS_REWARDS),
        (events(3, 3, 41, 110), CLIENT_2016_REWARDS),
        (events(0, 2, 0, 0), THESIS_REWARDS),
        (events(10, 1, 5, 0), RewardConfig(yellow_then_red=1.0, bumper=-0.5)),
    ]

    def describe(counts: dict[str, int], rewards: Any) -> str:
        name = next((n for n, r in REWARD_PRESETS.items() if r == rewards), "other")
        return f"{counts} with the {name} constants"

    return _check_numbers("reward total", fn, cases, _reward_total, describe, digits=1)


def check_circuit(waypoints: Sequence[Sequence[float]]) -> bool:
    """Check that ``make_track`` accepts ``waypoints`` and that the circuit turns left and
    right, each with a radius under 50 m somewhere, as ``track_a`` does (Section 5.2;
    notebook 00, Exercise 2; :func:`.environments_exercises.circuit_failures`)."""
    return _report("circuit", *circuit_failures(waypoints))


def check_server_restart(
    before: Sequence[tuple[int, str]], after: Sequence[tuple[int, str]], restarted: Any
) -> bool:
    """Check notebook 00's Exercise 4 (Section 5.3.1): ``before`` and ``after`` are each
    server's (pid, endpoint) around the kill and ``pool.ensure_alive()``, which returned
    ``restarted``. Right: ``[1]``, server 1 with a new pid and endpoint, server 0 untouched."""
    return _report("server restart", *restart_failures(before, after, restarted))


def check_bellman_backup(fn: Callable[[Any, np.ndarray], np.ndarray]) -> bool:
    """Check ``fn(mdp, q)`` -> one Bellman optimality backup of the whole table,
    Q(s, a) ← Σ_{s'} P(s' | s, a) [R(s, a, s') + γ max_{a'} Q(s', a')] with no future
    after a terminal s' (whatever ``q`` holds in its row), against
    ``thesis_lib.course.toy_mdp.bellman_optimality_backup`` (notebook 00, Exercise 5)."""
    return _report("Bellman optimality backup", *bellman_backup_failures(fn))


def check_q_learning_update(fn: Callable[..., float]) -> bool:
    """Check ``fn(q, s, a, r, s_next, terminated, alpha, gamma)`` -> the TD error δ, having
    updated ``q[s, a]`` in place by α δ, against
    ``thesis_lib.course.toy_mdp.q_learning_update`` (notebook 00, Exercise 6)."""
    return _report("Q-learning update", *q_learning_update_failures(fn))


# --------------------------------------------------------------------------- notebook 01


def _best_copies(population_size: int, tournament_size: int) -> float:
    """E[copies of the best] = α0 (1 - (1 - 1/α0)^α1) (the reference)."""
    return population_size * (1.0 - (1.0 - 1.0 / population_size) ** tournament_size)


def check_best_copies(fn: Callable[[int, int], float]) -> bool:
    """Check ``fn(population_size, tournament_size)`` -> the expected number of copies of
    the best individual after tournament selection (α0 tournaments of α1 drawn with
    replacement; the background cell on tournament selection of notebook 01)."""
    cases = [(100, 10), (32, 10), (32, 2), (32, 16), (100, 1), (100, 50), (2, 2), (96, 2)]
    return _check_numbers(
        "expected copies of the best",
        fn,
        cases,
        _best_copies,
        lambda alpha0, alpha1: f"α0 = {alpha0}, α1 = {alpha1}",
        digits=4,
    )


def check_discrimination_fitness(fn: Callable[[np.ndarray], float]) -> bool:
    """Check ``fn(features)`` -> the Section 7.2 fitness of one network, from its raw
    ``(n_images, 3)`` features: L2-normalise each row (a zero row stays zero), then the mean
    plus the minimum of the distances over the distinct pairs i < j."""

    rng = np.random.default_rng(3)
    cases = [
        np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.5]]),
        np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 3.0]]),
        np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]]),
        rng.uniform(0.0, 2.0, size=(40, 3)),
    ]
    return _check_numbers(
        "Section 7.2 fitness",
        fn,
        [(f,) for f in cases],
        lambda features: float(discrimination_fitness(features[None])[0]),
        lambda features: (
            f"{len(features)} feature vectors"
            + (f" {features.tolist()}" if len(features) <= 3 else "")
        ),
    )


def check_one_generation(fn: Callable[..., list[Any]]) -> bool:
    """Check ``fn(population, toolbox, hp, rng, evaluate)`` -> the next population, lines 5-8
    of Algorithm 1, against the kit's ``thesis_lib.neuroevolution.ga.one_generation`` on
    small populations, draw for draw (notebook 01, Exercise 2; the cases and the comparison
    are :func:`thesis_lib.course.ga_exercises.generation_failures`)."""
    return _report("one generation", *ga_exercises.generation_failures(fn))


def check_keep_elites(fn: Callable[[list[Any], list[Any], int], list[Any]]) -> bool:
    """Check ``fn(parents, offspring, n)`` -> the next population with copies of the ``n``
    fittest parents in the places of the ``n`` least fit offspring (elitism; notebook 01,
    Exercise 3; :func:`thesis_lib.course.ga_exercises.elite_failures`)."""
    return _report("elitism", *ga_exercises.elite_failures(fn))


def check_initial_population(fn: Callable[[int, Any], np.ndarray]) -> bool:
    """Check ``fn(n_genes, hp)`` -> line 3's ``(α0, D)`` initial population from
    ``numpy.random.default_rng(hp.seed)``, uniform or Gaussian as ``hp.init_scheme`` says
    (notebook 01, Exercise 4; :func:`thesis_lib.course.ga_exercises.initial_population_failures`)."""
    return _report("initial population", *ga_exercises.initial_population_failures(fn))


# --------------------------------------------------------------------------- notebook 02


def check_elman_step(
    fn: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
) -> bool:
    """Check ``fn(x, h_prev, w_in, w_rec, b_h)`` -> h_t = tanh(W_in x_t + W_rec h_{t-1} + b_h),
    one step of the Elman controller's hidden state (Section 7.3); all arguments are numpy
    arrays, ``x``, ``h_prev`` and ``b_h`` of shape (3,), the matrices (3, 3)."""
    rng = np.random.default_rng(4)
    eye, zero = np.eye(3), np.zeros(3)
    cases = [
        (np.array([1.0, 0.0, 0.0]), zero, eye, eye, zero),
        (np.array([0.0, 0.0, 0.0]), np.array([0.5, -0.5, 1.0]), eye, 2 * eye, np.ones(3)),
        (np.array([0.6, 0.8, 0.0]), zero, np.triu(np.ones((3, 3))), eye, zero),
        *(
            (
                rng.normal(size=3),
                rng.uniform(-1, 1, 3),
                *rng.uniform(-1.5, 1.5, (2, 3, 3)),
                rng.uniform(-1, 1, 3),
            )
            for _ in range(3)
        ),
    ]
    return _check_numbers(
        "Elman step",
        fn,
        cases,
        lambda x, h_prev, w_in, w_rec, b_h: np.tanh(w_in @ x + w_rec @ h_prev + b_h),
        lambda x, *_: f"x = {np.round(x, 2).tolist()}",
        digits=4,
    )


def elman_step_gaps(
    fn: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    genes: np.ndarray,
    features: np.ndarray,
) -> list[float]:
    """Step ``fn(x, h_prev, w_in, w_rec, b_h)`` (:func:`check_elman_step`) and the kit's
    ``ElmanController`` side by side through ``features`` (``(T, 3)``, one row per control
    step), both from h_0 = 0, with the weights of one controller's 33 ``genes`` in
    ``ElmanController`` order (W_in, W_rec, b_h, W_out, b_out, matrices row-major;
    Section 7.3). Returns the largest ``|h_t - kit h_t|`` of each step (notebook 02,
    Exercise 1)."""
    import torch

    genes = np.asarray(genes, dtype=np.float64)
    w_in, w_rec, b_h = genes[0:9].reshape(3, 3), genes[9:18].reshape(3, 3), genes[18:21]
    kit = ElmanController()
    kit.load_population(torch.as_tensor(genes[None]))
    kit.reset()
    h, gaps = np.zeros(3), []
    for x in np.asarray(features, dtype=np.float64):
        kit(torch.as_tensor(x))
        h = np.asarray(fn(x, h, w_in, w_rec, b_h), dtype=np.float64)
        gaps.append(float(np.abs(h - kit.hidden[0].double().numpy()).max()))
    return gaps


def _control_change(actions: np.ndarray) -> float:
    """c = (1/K) sum_{k>=1} (|Δ steering_k| + |Δ acceleration_k|) / 2 (the reference)."""
    a = np.asarray(actions, dtype=np.float64)
    return float(np.abs(np.diff(a, axis=0)).mean(axis=1).sum() / len(a))


def check_control_change(fn: Callable[[np.ndarray], float]) -> bool:
    """Check ``fn(actions)`` -> the control-smoothness term c of Section 7.5, as the kit
    reads it, for a ``(K, 2)`` array of applied (steering, acceleration) controls:
    the mean over the K control steps of the change from the step before, averaged over
    the two controls (the first step has no step before it)."""
    rng = np.random.default_rng(5)
    cases = [
        np.array([[0.0, 1.0], [1.0, 1.0], [0.0, 1.0], [1.0, 1.0]]),
        np.array([[0.2, 0.5]] * 10),
        np.array([[0.0, 0.0], [-1.0, 1.0]]),
        np.array([[0.3, 0.7]]),
        np.column_stack([rng.uniform(-1, 1, 120), rng.uniform(0, 1, 120)]),
    ]
    return _check_numbers(
        "control change c",
        fn,
        [(a,) for a in cases],
        _control_change,
        lambda a: f"K = {len(a)}" + (f" {a.tolist()}" if len(a) <= 4 else ""),
        atol=1e-12,
    )


def check_race_loop(fn: Callable[..., float]) -> bool:
    """Check ``fn(genes, env, features, steps)`` -> J of one race (Algorithm 2, line 3, for
    one track; Sections 7.3-7.5): reset ``env`` (a ``PixelRaceEnv``), then ``steps`` times
    x_t = ``features(frame)``, the Elman step from h_{t-1} (h_0 = 0), o_t, the control
    mapping and ``env.step``; return distance - 0.003 damage + 0.2 v_max - 100 c. Compared
    with the kit's race of the same controller, which the GA scores (notebook 02, Exercise 3;
    :func:`thesis_lib.course.controller_exercises.race_loop_failures`)."""
    return _report("race loop J", *race_loop_failures(fn))


def _winner_fitness(fitness: np.ndarray, tournament_size: int) -> float:
    """E[fitness of a tournament's winner]: α1 draws with replacement, the fittest wins;
    sorted ascending, rank i wins with probability (i/n)^α1 - ((i-1)/n)^α1 (the reference)."""
    f, n = np.sort(np.asarray(fitness, dtype=np.float64)), len(fitness)
    ranks = np.arange(1, n + 1)
    wins = (ranks / n) ** tournament_size - ((ranks - 1) / n) ** tournament_size
    return float(np.sum(f * wins))


def check_winner_fitness(fn: Callable[[np.ndarray, int], float]) -> bool:
    """Check ``fn(fitness, tournament_size)`` -> the expected fitness of the winner of one
    tournament of α1 = ``tournament_size`` drawn with replacement from a population with
    these ``(α0,)`` fitness values, as DEAP's ``selTournament`` (the kit's selection) draws
    them (notebook 02, Exercise 4)."""
    rng = np.random.default_rng(13)
    cases = [
        (np.array([0.0, 1.0]), 2),
        (np.array([1.0, 2.0, 3.0, 4.0]), 1),
        (np.array([1.0, 2.0, 3.0, 4.0]), 3),
        (np.array([0.0, 0.0, 5.0, -20.0, 0.0, 12.5]), 2),
        (rng.normal(0.0, 10.0, 96), 10),
        (rng.normal(0.0, 10.0, 96), 1),
    ]
    return _check_numbers(
        "expected winner fitness",
        fn,
        cases,
        _winner_fitness,
        lambda f, k: f"α0 = {len(f)}, α1 = {k}" + (f", {f.tolist()}" if len(f) <= 6 else ""),
        digits=4,
    )


def check_best_lost(fn: Callable[[int, int], float]) -> bool:
    """Check ``fn(population_size, tournament_size)`` -> the probability that none of a
    generation's α0 tournaments (α1 drawn with replacement each) picks the best individual,
    so that without elitism selection alone loses it (notebook 02, Exercise 5)."""
    cases = [(96, 2), (96, 10), (96, 1), (6, 2), (20, 2), (2, 1), (100, 3)]
    return _check_numbers(
        "best lost to selection",
        fn,
        cases,
        lambda alpha0, alpha1: (1.0 - 1.0 / alpha0) ** (alpha0 * alpha1),
        lambda alpha0, alpha1: f"α0 = {alpha0}, α1 = {alpha1}",
        digits=6,
    )


def check_evaluations_to_pass(fn: Callable[..., Any]) -> bool:
    """Check ``fn(evaluations, best_so_far, target)`` -> the evaluations used when the best
    fitness first reached ``target`` (``>=``), or None if it never did, from an optimiser's
    history after each generation (notebook 02, Exercise 8;
    :func:`thesis_lib.course.controller_exercises.evaluations_failures`)."""
    return _report("evaluations to pass", *evaluations_failures(fn))


__all__ = [
    "REWARD_EVENTS",
    "check_action_constants",
    "check_bellman_backup",
    "check_bellman_targets",
    "check_best_copies",
    "check_best_lost",
    "check_circuit",
    "check_control_change",
    "check_discounted_return",
    "check_discrimination_fitness",
    "check_elman_step",
    "check_evaluations_to_pass",
    "check_fitted_q_loop",
    "check_left_out_share",
    "check_mirror_pose",
    "check_q_learning_update",
    "check_race_loop",
    "check_reward_total",
    "check_server_restart",
    "check_softmax_probabilities",
    "check_training_tuples",
    "check_winner_fitness",
]
