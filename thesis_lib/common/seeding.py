"""One seed drives everything: ``random``, ``numpy`` and ``torch``.

Every experiment module calls :func:`seed_everything` first and uses the device
it returns, so the same seed and budget give the same tables.
"""

from __future__ import annotations

import random

import numpy as np
import torch


def default_device() -> torch.device:
    """CUDA when torch sees a GPU, otherwise the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def seed_everything(seed: int) -> torch.device:
    """Seed ``random``, ``numpy`` and ``torch`` (CPU and CUDA) and return the device to use.

    Raises ``TypeError``/``ValueError`` for a seed that is not a non-negative int,
    rather than letting numpy fail later with a less helpful message.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}: {seed!r}")
    if not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed must be in [0, 2**32), got {seed}")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # also seeds every CUDA device
    return default_device()


def sub_seed(seed: int, index: int) -> int:
    """The seed of the ``index``-th part of a run (one GA run of a sweep, one
    robot episode), derived from the run's seed with ``SeedSequence([seed, index])``
    so the parts are independent and each is reproducible on its own."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
