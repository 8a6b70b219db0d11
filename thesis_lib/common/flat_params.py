"""Conversion between a torch model and one flat parameter vector, for the GA.

The genetic algorithm of Algorithm 1 works on flat vectors θ. These helpers map a
model's parameters, in ``model.parameters()`` order, to a float32 numpy vector
and back. The round trip model -> vector -> model is exact.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


def parameter_count(model: nn.Module) -> int:
    """Number of scalar parameters, trainable or not (the length of :func:`model_to_vector`)."""
    return sum(p.numel() for p in model.parameters())


def model_to_vector(model: nn.Module) -> np.ndarray:
    """All parameters of ``model`` as one float32 vector."""
    return np.concatenate(
        [p.detach().cpu().reshape(-1).numpy().astype(np.float32) for p in model.parameters()]
    )


def vector_to_model(vector: Sequence[float] | np.ndarray, model: nn.Module) -> nn.Module:
    """Write a flat vector into ``model``'s parameters, in place, and return the model.

    Raises ``ValueError`` naming the expected and received lengths if the vector
    does not have exactly one value per parameter, and for non-finite values.
    """
    values = np.asarray(vector, dtype=np.float32)
    expected = parameter_count(model)
    if values.ndim != 1 or values.size != expected:
        raise ValueError(
            f"{type(model).__name__} has {expected} parameters, so it needs a flat vector of "
            f"length {expected}; received a vector of length {values.size} "
            f"(shape {values.shape})"
        )
    if not np.all(np.isfinite(values)):
        bad = int(np.flatnonzero(~np.isfinite(values))[0])
        raise ValueError(f"parameter vector holds a non-finite value at index {bad}: {values[bad]}")
    offset = 0
    with torch.no_grad():
        for param in model.parameters():
            size = param.numel()
            chunk = torch.from_numpy(values[offset : offset + size].copy())
            param.copy_(chunk.reshape(param.shape).to(param.dtype))
            offset += size
    return model


def check_population(population, n_parameters: int, kind: str) -> np.ndarray:
    """A GA population as a ``(N, n_parameters)`` float64 matrix, or a clear ``ValueError``.

    One flat vector is read as a population of one. ``kind`` names the network
    in the message ("CNN", "controller").
    """
    pop = np.asarray(
        population.detach().cpu() if isinstance(population, torch.Tensor) else population,
        dtype=np.float64,
    )
    if pop.ndim == 1:
        pop = pop[None, :]
    if pop.ndim != 2 or pop.shape[1] != n_parameters:
        raise ValueError(
            f"a {kind} population must be a (N, {n_parameters}) matrix of flat parameter "
            f"vectors (one row per individual), got shape {pop.shape}"
        )
    if not np.isfinite(pop).all():
        row, col = np.argwhere(~np.isfinite(pop))[0]
        raise ValueError(f"{kind} population holds a non-finite value at row {row}, gene {col}")
    return pop
