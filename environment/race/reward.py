"""The race world's default reward: a weighted sum of its measurements.

The world reports measurements (:meth:`~environment.race.simulator.RaceBatch.signals`:
distance, damage, speeds, off-track state, control changes); what a learner
optimises is the learner's business (the GA's Section 7.5 objective is
:mod:`thesis_lib.policy_search.race_objective`). A Gymnasium env still needs a scalar reward, so
``PixelRace-v0`` has a documented default: the change over each step of
:func:`race_score`, so an episode's return is its final score (``info["fitness"]``).

:data:`REWARD_WEIGHTS` are the thesis's Section 7.5 weights, so by default the
return equals the GA's race fitness: the world's choice of default, not a
dependency on the learner.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

REWARD_WEIGHTS: Mapping[str, float] = {
    "distance": 1.0,
    "damage": -0.003,
    "max_velocity": 0.2,
    "control_change": -100.0,
}
"""Weight per measurement of :meth:`RaceBatch.signals` (summed in this order)."""


def race_score(signals: Mapping, weights: Mapping[str, float] = REWARD_WEIGHTS) -> np.ndarray:
    """Sum of ``weights[name] * signals[name]`` per car, as float64."""
    total = None
    for name, weight in weights.items():
        term = weight * np.asarray(signals[name], dtype=np.float64)
        total = term if total is None else total + term
    return total
