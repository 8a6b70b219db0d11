"""The GA's objective of Section 7.5: the fitness of one race (Algorithm 2's J).

The race world (:mod:`environment.race`) reports measurements; this module
turns them into the fitness the thesis's GA maximises. ``signals`` is
:meth:`environment.race.simulator.RaceBatch.signals` (or an env's ``info``):
``distance`` (m), ``damage``, ``max_velocity`` (km/h) and ``control_change``
(c, the mean absolute change of the clipped control signals per control step,
see ``environment/race/README.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FitnessWeights:
    """Weights of the Section 7.5 objective."""

    damage: float = 0.003
    """Penalty per damage point (0.003)."""
    max_velocity: float = 0.2
    """Reward per km/h of maximum velocity (0.2)."""
    control_change: float = 100.0
    """Penalty per unit of cumulative control change c (100)."""


def race_fitness(signals: dict, weights: FitnessWeights = FitnessWeights()) -> np.ndarray:
    """Section 7.5: ``distance - 0.003 damage + 0.2 max_velocity - 100 c`` per race.

    ``signals`` holds arrays (or scalars) ``distance`` (m), ``damage``,
    ``max_velocity`` (km/h) and ``control_change`` (c, the mean absolute change
    of the clipped control signals per control step, see the module docstring).
    With the defaults a perfect driver at the 10 km/h limit scores at most
    about 275 m + 2 = 277 in 500 control steps.
    """
    return (
        np.asarray(signals["distance"], dtype=np.float64)
        - weights.damage * np.asarray(signals["damage"], dtype=np.float64)
        + weights.max_velocity * np.asarray(signals["max_velocity"], dtype=np.float64)
        - weights.control_change * np.asarray(signals["control_change"], dtype=np.float64)
    )
