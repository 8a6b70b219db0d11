"""What one RC-NFQ fit uses (Table 4.2), and Chapter 8's settings as presets.

:class:`RCNFQHyperparameters` holds γ, α_lr, α_freq, α_iters, α_samples and α_drop,
plus the knobs Chapter 8 varies (full vs mini batch, the validation split, the
Q-network's wiring, the optimizer's variant). Its defaults are batch 1's (Figure 8.1);
:data:`PRESETS` and :func:`preset` give the settings of Figures 8.2-8.4 and 8.7. α_len
and α_eps belong to the online loop (:class:`thesis_lib.rcnfq.online.OnlineConfig`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

import numpy as np

KERAS_DEFAULT_BATCH_SIZE = 128


@dataclass(frozen=True)
class RCNFQHyperparameters:
    """What one fit of RC-NFQ uses: Table 4.2's fitting rows, plus the choices Chapter 8 varies.

    The defaults are the thesis's values, written here once; the iterations, η and α_freq
    are those of batch 1 (Figure 8.1), and :data:`PRESETS` change them for the later fits.
    """

    gamma: float = 0.99
    """γ: discount factor for future rewards (0.99, the 2016 code; Table 4.2 prints none)."""
    learning_rate: float = 1e-3
    """α_lr: RMSprop learning rate η (1e-3 for batch 1, 2.5e-5 later; Section 8.3)."""
    target_update_every: int = 200
    """α_freq: iterations between target-network updates Q̂ ← Q (200, later 400)."""
    iterations: int = 1000
    """α_iters: fitted-Q iterations (epochs) between episodes (1000 for batch 1)."""
    samples: int = KERAS_DEFAULT_BATCH_SIZE
    """α_samples: mini-batch size when ``full_batch`` is False (not in the thesis;
    128 is the Keras default). Ignored for full batch, where every tuple of the
    iteration enters one step."""
    sampling: Literal["epoch", "bootstrap"] = "epoch"
    """Algorithm 3, line 16: ``"epoch"`` uses every training tuple once per iteration
    (shuffled for mini batches); ``"bootstrap"`` draws them with replacement, as the
    2016 code did (see the module doc)."""
    dropout: float = 0.25
    """α_drop: dropout probability of the three dropout layers (0.25; 0 = off, Figure 8.7)."""
    full_batch: bool = True
    """Full-batch (one RMSprop step per iteration) or mini-batch RMSprop (Section 8.3.2)."""
    validation_fraction: float = 0.1
    """Fraction of tuples held out for validation: the LAST 10% (Section 8.3.1)."""
    wiring: Literal["thesis", "published"] = "thesis"
    """Q-network wiring: ``"thesis"`` (ReLU after Dense 256, Table 8.2) or ``"published"``."""
    rmsprop_rho: float = 0.9
    """ρ: RMSprop decay of the squared-gradient average (Keras default 0.9)."""
    rmsprop_epsilon: float = 1e-6
    """RMSprop fuzz factor (Keras 0.x default 1e-6; see ``rmsprop_variant``)."""
    rmsprop_variant: Literal["keras", "torch"] = "keras"
    """Where ε enters: ``"keras"`` sqrt(a + ε) (Keras 0.x) or ``"torch"`` sqrt(a) + ε."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """``"bf16"`` runs the forward passes under bfloat16 autocast (opt-in; see the module doc)."""
    chunk_size: int = 512
    """Tuples per forward/backward chunk of a full-batch step (memory and speed only;
    results depend on it only through floating-point summation order). 512 keeps a
    chunk's activations in cache: faster on this kit's CPU than 1500 or 4500."""
    seed: int = 0
    """One seed for initial weights, dropout masks and mini-batch order."""
    device: str | None = None
    """``"cpu"``, ``"cuda"``, ... or None for CUDA when present (``seed_everything``)."""

    def __post_init__(self) -> None:
        problems = []
        if not 0.0 <= self.gamma < 1.0:
            problems.append(f"gamma (γ) must be in [0, 1), got {self.gamma}")
        if not self.learning_rate > 0:
            problems.append(f"learning_rate (α_lr) must be positive, got {self.learning_rate}")
        for name, symbol in (
            ("target_update_every", "α_freq"),
            ("iterations", "α_iters"),
            ("samples", "α_samples"),
            ("chunk_size", "chunk"),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                problems.append(f"{name} ({symbol}) must be a positive int, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            problems.append(f"dropout (α_drop) must be in [0, 1), got {self.dropout}")
        if not 0.0 < self.validation_fraction < 1.0:
            problems.append(
                f"validation_fraction must be in (0, 1), got {self.validation_fraction}"
            )
        for name, allowed in (
            ("sampling", ("epoch", "bootstrap")),
            ("wiring", ("thesis", "published")),
            ("rmsprop_variant", ("keras", "torch")),
            ("precision", ("fp32", "bf16")),
        ):
            if getattr(self, name) not in allowed:
                problems.append(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if not 0.0 <= self.rmsprop_rho < 1.0:
            problems.append(f"rmsprop_rho must be in [0, 1), got {self.rmsprop_rho}")
        if not self.rmsprop_epsilon >= 0:
            problems.append(f"rmsprop_epsilon must be >= 0, got {self.rmsprop_epsilon}")
        if problems:
            raise ValueError("invalid RC-NFQ hyperparameters:\n  " + "\n  ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


TABLE_4_2_SYMBOLS: dict[str, tuple[str, str]] = {
    "gamma": ("γ", "discount factor for future rewards"),
    "learning_rate": ("α_lr", "learning rate for RMSprop"),
    "target_update_every": ("α_freq", "frequency at which the target Q-network is updated"),
    "iterations": ("α_iters", "number of iterations of fitted Q-iteration to run between episodes"),
    "episode_length": ("α_len", "length of each episode"),
    "episodes": ("α_eps", "number of episodes"),
    "samples": (
        "α_samples",
        "number of samples to use within each iteration of fitted Q-iteration",
    ),
    "dropout": ("α_drop", "dropout probability for the dropout regularization layers"),
}
"""Table 4.2: field name -> (thesis symbol, thesis description), in thesis order."""


PRESETS: dict[str, dict[str, Any]] = {
    "batch1": {},  # the defaults
    "comparison": {},  # the defaults' length and period; the caller sets η and the batch mode
    "batch2": {
        "iterations": 1650,
        "full_batch": True,
        "learning_rate": 2.5e-5,
        "target_update_every": 400,
    },
    "batch3": {
        "iterations": 1650,
        "full_batch": False,
        "learning_rate": 2.5e-5,
        "target_update_every": 400,
    },
    "no_dropout": {"dropout": 0.0, "full_batch": False, "learning_rate": 2.5e-4},
}
"""Chapter 8's settings, each as its changes from the defaults of
:class:`RCNFQHyperparameters` (which are batch 1's).

* ``batch1`` -- Figure 8.1: 1000 iterations, full batch, η = 1e-3, Q̂ every 200.
* ``comparison`` -- Figure 8.2 / Table 8.3: Q̂ every 200; pass ``learning_rate``
  and ``full_batch``. The thesis does not say how long these runs were (it
  quotes epoch 396); 1000 iterations is this kit's choice.
* ``batch2`` -- Figure 8.3: η = 2.5e-5, Q̂ every 400, 1650 epochs, full batch
  (the result the thesis kept). ``batch3`` -- Figure 8.4: the same with mini
  batches (kept for episode 4); its length is not stated, 1650 is assumed.
* ``no_dropout`` -- Figure 8.7: no dropout, mini batch, η = 2.5e-4 (the period
  and length are not stated; 200 and 1000 are assumed).
"""


def preset(name: str, **overrides: Any) -> RCNFQHyperparameters:
    """Hyperparameters for one of :data:`PRESETS`, with any field overridden."""
    if name not in PRESETS:
        raise KeyError(f"unknown RC-NFQ preset {name!r}; known: {', '.join(PRESETS)}")
    unknown = set(overrides) - {f.name for f in fields(RCNFQHyperparameters)}
    if unknown:
        raise TypeError(f"unknown hyperparameter(s) {sorted(unknown)}")
    return RCNFQHyperparameters(**{**PRESETS[name], **overrides})
