"""A student's answer, taken safely: the two steps every exercise check starts with.

A check calls the student's function with :func:`call_answer` (a bug is reported, not
raised, so an exercise's scaffold cell runs as it is) and reads numbers with
:func:`as_numbers` (an answer may be anything).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def call_answer(fn: Callable[..., Any], *args: Any) -> tuple[Any, str | None]:
    """``fn(*args)`` and None, or None and what it raised; ``TypeError`` only when ``fn``
    is not a function."""
    if not callable(fn):
        raise TypeError(f"pass your function itself, not {type(fn).__name__}")
    try:
        return fn(*args), None
    except Exception as exc:  # noqa: BLE001 -- a student's bug is reported, not raised
        return None, f"raised {type(exc).__name__}: {exc}"


def as_numbers(value: Any) -> np.ndarray | None:
    """``value`` as a float64 array, or None if it is not numbers."""
    if value is None:
        return None
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
