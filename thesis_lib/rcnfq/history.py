"""The learning curve of one RC-NFQ fit (Figures 8.1-8.5): every iteration's training and
validation loss, and the iteration with the lowest validation loss."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class FitHistory:
    """Losses of one :meth:`FittedQ.fit` call (the curves of Figures 8.1-8.4, 8.7).

    ``target_updates`` lists the iterations at whose start Q̂ ← Q happened.
    """

    train_loss: list[float] = field(default_factory=list)
    validation_loss: list[float] = field(default_factory=list)
    target_updates: list[int] = field(default_factory=list)
    best_iteration: int = -1
    best_validation_loss: float = math.inf
    n_train: int = 0
    n_validation: int = 0
    hyperparameters: dict[str, Any] = field(default_factory=dict)

    @property
    def iterations_done(self) -> int:
        return len(self.train_loss)

    def record(self, iteration: int, train_loss: float, validation_loss: float) -> bool:
        """Append one iteration's losses; True if it is the new best validation loss."""
        self.train_loss.append(train_loss)
        self.validation_loss.append(validation_loss)
        if validation_loss < self.best_validation_loss:
            self.best_validation_loss = validation_loss
            self.best_iteration = iteration
            return True
        return False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FitHistory:
        return cls(**data)
