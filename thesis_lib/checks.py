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


def _report(name: str, failures: list[str], n_cases: int) -> bool:
    if failures:
        print(f"{name}: not yet. {len(failures)} of {n_cases} cases differ:")
        for line in failures:
            print("  " + line)
        return False
    print(f"{name}: correct on all {n_cases} cases.")
    return True


def _call(fn: Callable[..., Any], *args: Any) -> tuple[Any, str | None]:
    if not callable(fn):
        raise TypeError(f"pass your function itself, not {type(fn).__name__}")
    try:
        return fn(*args), None
    except Exception as exc:  # noqa: BLE001 -- a student's bug is reported, not raised
        return None, f"raised {type(exc).__name__}: {exc}"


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
    failures = []
    for rewards, gamma in cases:
        got, error = _call(fn, list(rewards), gamma)
        expected = _discounted_return(rewards, gamma)
        shown = rewards if len(rewards) <= 10 else f"{len(rewards)} rewards"
        if error is not None:
            failures.append(f"rewards {shown}, γ = {gamma}: {error}")
        elif got is None or not np.isclose(float(got), expected, rtol=1e-6, atol=1e-9):
            failures.append(f"rewards {shown}, γ = {gamma}: expected {expected:.6f}, got {got}")
    return _report("discounted return", failures, len(cases))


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
        got, error = _call(fn, rewards.copy(), q_next.copy(), gamma)
        expected = _bellman_targets(rewards, q_next, gamma)
        label = f"N = {len(rewards)}, γ = {gamma}"
        if error is not None:
            failures.append(f"{label}: {error}")
            continue
        got = np.asarray(got, dtype=np.float64)
        if got.shape != expected.shape:
            failures.append(f"{label}: expected shape {expected.shape}, got {got.shape}")
        elif not np.allclose(got, expected, rtol=1e-6, atol=1e-9):
            i = int(np.argmax(np.abs(got - expected)))
            failures.append(f"{label}: y[{i}] expected {expected[i]:.6f}, got {got[i]:.6f}")
    return _report("Bellman targets", failures, len(cases))


__all__ = ["check_bellman_targets", "check_discounted_return"]
