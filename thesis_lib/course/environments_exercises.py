"""The cases and comparisons behind notebook 00's checks (``thesis_lib.course.checks``):
Exercise 2's circuit (Section 5.2), Exercise 4's server restart (Section 5.3.1), and the
toy-MDP Exercises 5 and 6 (Section 2.5: the Bellman optimality backup and the Q-learning
update). Each ``*_failures`` function returns (what differs, one line per case; the number
of cases), which ``checks`` reports; none raises on a wrong answer, and those that take a
student's function raise ``TypeError`` only when not given a function."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from environment.race.tracks import make_track
from thesis_lib.course import toy_mdp
from thesis_lib.course.answers import as_numbers, call_answer

TURN_RADIUS_M = 50.0
"""A circuit "turns" a way when its radius that way gets below this (track_a: 11.5 m)."""


def circuit_failures(waypoints: Sequence[Sequence[float]]) -> tuple[list[str], int]:
    """Is ``waypoints`` a circuit ``make_track`` accepts, turning left and right with a
    radius under :data:`TURN_RADIUS_M` each way (as ``track_a`` does)?"""
    try:
        track = make_track("candidate", waypoints)
    except (ValueError, TypeError) as refused:
        return [f"make_track refused it: {refused}"], 1
    curvature = track.curvature
    sides = (("left", curvature.max()), ("right", -curvature.min()))
    failures = [
        f"no {side} turn: its tightest {side} radius is {_radius(k)} (needs < {TURN_RADIUS_M:g} m)"
        for side, k in sides
        if k * TURN_RADIUS_M <= 1.0
    ]
    return failures, 2


def _radius(curvature: float) -> str:
    return f"{1 / curvature:.1f} m" if curvature > 0 else "none (it never turns that way)"


def restart_failures(
    before: Sequence[tuple[int, str]], after: Sequence[tuple[int, str]], restarted: Any
) -> tuple[list[str], int]:
    """Right: ``restarted == [1]``, server 1 has a new pid and a new endpoint, and server 0
    kept both (``before``/``after``: each server's (pid, endpoint))."""
    if len(before) != 2 or len(after) != 2:
        return ["expected the (pid, endpoint) of two servers before and after"], 1
    failures = []
    if restarted is None or list(restarted) != [1]:
        failures.append(f"ensure_alive() returned {restarted!r}, expected [1]")
    if tuple(after[0]) != tuple(before[0]):
        failures.append(f"server 0 changed from {before[0]} to {after[0]}; kill only server 1")
    for what, i in (("pid", 0), ("endpoint", 1)):
        if after[1][i] == before[1][i]:
            failures.append(f"server 1 kept its {what} {before[1][i]}: it was not restarted")
    return failures, 4


def bellman_backup_cases() -> list[tuple[toy_mdp.TabularMDP, np.ndarray]]:
    """The corridor from zero and from a random table, a slipperier corridor with γ = 0.5,
    and the rolling corridor; the random tables hold numbers in the terminal rows too."""
    rng = np.random.default_rng(5)
    return [
        (toy_mdp.corridor(), np.zeros((6, 2))),
        (toy_mdp.corridor(), rng.normal(size=(6, 2))),
        (toy_mdp.corridor(slip=0.3, gamma=0.5), rng.normal(size=(6, 2))),
        (toy_mdp.rolling_corridor(), rng.normal(size=(12, 2))),
    ]


def bellman_backup_failures(fn: Callable[..., Any]) -> tuple[list[str], int]:
    """``fn(mdp, q)`` against :func:`toy_mdp.bellman_optimality_backup` on each case."""
    cases = bellman_backup_cases()
    failures = []
    for mdp, q in cases:
        got, error = call_answer(fn, mdp, q.copy())
        expected = toy_mdp.bellman_optimality_backup(mdp, q)
        label = f"{mdp.n_states} states, γ = {mdp.gamma}, Q {'= 0' if not q.any() else 'random'}"
        numbers = as_numbers(got) if error is None else None
        if error is not None:
            failures.append(f"{label}: {error}")
        elif numbers is None or numbers.shape != expected.shape:
            shape = "no numbers" if numbers is None else f"shape {numbers.shape}"
            failures.append(f"{label}: expected shape {expected.shape}, got {shape}")
        elif not np.allclose(numbers, expected, rtol=1e-6, atol=1e-9):
            s, a = np.unravel_index(np.argmax(np.abs(numbers - expected)), expected.shape)
            failures.append(
                f"{label}: Q({s}, {a}) expected {expected[s, a]:.4f}, got {numbers[s, a]:.4f}"
                " (the entry that differs most)"
            )
    return failures, len(cases)


Q_LEARNING_CASES = (
    (0, 1, -0.1, 1, False, 0.1, 0.9),
    (4, 1, 1.0, 5, True, 0.5, 0.9),
    (3, 0, -0.1, 2, False, 0.2, 0.99),
    (2, 1, -0.1, 2, False, 1.0, 0.5),
)
"""(s, a, r, s', terminated, α, γ) of the Q-learning update's cases, on the corridor's
6 × 2 table: a step, the step into the goal, another γ, and α = 1 with s' = s."""


def q_learning_update_failures(fn: Callable[..., Any]) -> tuple[list[str], int]:
    """``fn(q, s, a, r, s_next, terminated, alpha, gamma)`` against
    :func:`toy_mdp.q_learning_update`: the δ it returns and the table it leaves."""
    rng = np.random.default_rng(6)
    failures = []
    for s, a, r, s_next, terminated, alpha, gamma in Q_LEARNING_CASES:
        q = rng.normal(size=(6, 2))
        q[s_next, a] = q[s_next].min() - 0.5  # so that Q(s', a) is not the max over a'
        expected = q.copy()
        delta = toy_mdp.q_learning_update(expected, s, a, r, s_next, terminated, alpha, gamma)
        got = q.copy()
        returned, error = call_answer(fn, got, s, a, r, s_next, terminated, alpha, gamma)
        label = f"s={s}, a={a}, r={r}, s'={s_next}, terminated={terminated}, α={alpha}, γ={gamma}"
        found = [error] if error else _td_differences(returned, delta, got, expected, (s, a))
        failures += [f"{label}: " + "; ".join(found)] if found else []
    return failures, len(Q_LEARNING_CASES)


def _td_differences(
    returned: Any, delta: float, got: np.ndarray, expected: np.ndarray, pair: tuple[int, int]
) -> list[str]:
    """What differs between a student's Q-learning update and the kit's on one case."""
    number = as_numbers(returned)
    if number is None or number.size != 1:
        return [f"expected the TD error δ = {delta:.4f} returned, got {returned!r}"]
    found = []
    if not np.isclose(float(number.ravel()[0]), delta, atol=1e-9):
        found.append(f"δ expected {delta:.4f}, got {float(number.ravel()[0]):.4f}")
    if not np.allclose(got, expected, atol=1e-9):
        i = np.unravel_index(np.argmax(np.abs(got - expected)), got.shape)
        entry = "Q(s, a)" if i == pair else f"q[{i[0]}, {i[1]}], not Q(s, a),"
        found.append(f"{entry} expected {expected[i]:.4f} after, got {got[i]:.4f}")
    return found
