"""The crash-safe checkpoint of one RC-NFQ fit, and the fingerprints that tie it to its fit.

:class:`FitCheckpoint` saves (atomically, ``torch.save`` of tensors and plain data,
loaded with ``weights_only=True``) Q, Q̂, the optimizer, the history, the best
parameters so far and every generator the fit draws from, at each target update;
:meth:`~thesis_lib.rcnfq.fit.FittedQ.fit` resumes from it exactly. A checkpoint names
its fit by the data, the settings and the starting weights (:func:`data_fingerprint`,
:func:`model_fingerprint`); another fit's checkpoint is refused.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from thesis_lib.common.files import atomic_write_bytes
from thesis_lib.data.episodes import Transitions
from thesis_lib.rcnfq.history import FitHistory

CHECKPOINT_NAME = "rcnfq_fit.pt"


def data_fingerprint(data: Transitions) -> str:
    digest = hashlib.sha256()
    for array in (data.frames, data.state_index, data.actions, data.rewards, data.next_index):
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def model_fingerprint(model: nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def cpu_state(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


class _QPair(Protocol):
    """What a checkpoint saves of an agent (a :class:`~thesis_lib.rcnfq.fit.FittedQ`)."""

    q: nn.Module
    q_target: nn.Module


class FitCheckpoint:
    """The crash-safe state of one fit in ``<checkpoint_dir>/rcnfq_fit.pt``.

    A checkpoint belongs to one fit: its data, settings and starting weights
    (``identity``); another fit's checkpoint is refused. It holds Q, Q̂, the
    optimizer, the history, the best parameters so far and every RNG the fit
    draws from, so a resumed fit ends exactly where an uninterrupted one ends.
    """

    def __init__(self, checkpoint_dir: str | Path | None, identity: dict[str, Any]) -> None:
        self.path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir else None
        self.identity = identity

    def exists(self) -> bool:
        return self.path is not None and self.path.exists()

    def save(self, agent: _QPair, fit: FitState) -> None:
        if self.path is None:
            return
        payload = {
            "identity": self.identity,
            "next_iteration": fit.next_iteration,
            "q": cpu_state(agent.q),
            "q_target": cpu_state(agent.q_target),
            "optimizer": fit.optimizer.state_dict(),
            "history": fit.history.to_dict(),
            "best_state": fit.best_state,
            "rng_torch": torch.get_rng_state(),
            "rng_cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "rng_sampler": fit.sampler.get_state(),
        }
        atomic_save(payload, self.path)

    def restore(self, agent: _QPair, fit: FitState) -> None:
        state = torch.load(self.path, map_location="cpu", weights_only=True)
        if state["identity"] != self.identity:
            raise ValueError(
                f"{self.path} belongs to a different fit (other data, settings or starting "
                "weights); delete it or choose another checkpoint_dir"
            )
        agent.q.load_state_dict(state["q"])
        agent.q_target.load_state_dict(state["q_target"])
        fit.optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng_torch"])
        if torch.cuda.is_available() and state["rng_cuda"]:
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        fit.sampler.set_state(state["rng_sampler"])
        fit.history = FitHistory.from_dict(state["history"])
        fit.best_state = state["best_state"]
        fit.next_iteration = int(state["next_iteration"])


@dataclass
class FitState:
    """What changes during a fit besides Q and Q̂ (checkpointed by :class:`FitCheckpoint`)."""

    optimizer: torch.optim.Optimizer
    sampler: torch.Generator
    history: FitHistory
    best_state: dict[str, torch.Tensor]
    next_iteration: int = 0


def atomic_save(payload: dict[str, Any], path: Path) -> None:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())
