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
