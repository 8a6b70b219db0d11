"""Regularized Convolutional Neural Fitted Q Iteration (RC-NFQ), Algorithm 3 of Section 4.3.

The pieces of Algorithm 3, usable on plain arrays (no environment needed):

* :class:`RCNFQHyperparameters` -- Table 4.2 plus the knobs Chapter 8 varies
  (full vs mini batch, the validation split), with :func:`preset` for the
  settings of Figures 8.1-8.4 and 8.7.
* :class:`FittedQ` -- the Q-network Q and the target network Q̂ (lines 2-4) and
  :meth:`FittedQ.fit`, the fitted-Q iterations between episodes (lines 15-24).
* :func:`pattern_set` -- the training targets y = r + γ max_a' Q̂(s', a') (line 17).
* :func:`select_action` -- ε-greedy selection (lines 9-10), with softmax as the
  option Section 9.3 proposes; it returns the predicted Q of a greedy action and
  NaN for a random one, like the 2016 ``q_predicted``.

An online loop (Algorithm 3, lines 6-25) is then a few lines::

    agent = FittedQ(preset("batch1"))
    rng = np.random.default_rng(seed)
    for i, epsilon in enumerate(agent.hyperparameters.epsilon_schedule):
        ...  # for each step: a, q_pred = select_action(agent.q_values(frame), epsilon, rng)
        buffer.append(episode)                       # line 14
        history = agent.fit(buffer, hyperparameters=preset("batch2") if i else None)

How this implementation reads Algorithm 3 (decisions, not facts from the thesis)
-------------------------------------------------------------------------------
* **Iteration = epoch.** Chapter 8 uses "iterations" and "epochs" for the same
  thing. One iteration is one Keras-style ``fit`` epoch over the training tuples:
  with ``full_batch=True`` a single RMSprop step on the gradient of all training
  tuples (computed in chunks of ``chunk_size`` whose gradients are accumulated
  into that one step); with ``full_batch=False`` one shuffled pass over the
  training tuples in mini-batches of α_samples, one RMSprop step per mini-batch.
  α_samples is not given in the thesis (nor in REFERENCE_NOTES.md); the default
  128 is the default ``batch_size`` of Keras ``fit`` at the time, i.e. what the
  2016 code used if it did not set one. This is an assumption; change
  ``samples`` to test others.
* **Target updates.** Q̂ ← Q happens at the start of iterations 0, α_freq,
  2α_freq, ... ("if k is a multiple of α_freq"), so each target period is
  α_freq iterations long and Q̂ equals Q when the fit starts (line 4). Because
  the targets only change when Q̂ does, the pattern set is computed once per
  period and cached, instead of once per iteration as line 17 reads literally:
  the result is the same at 1/α_freq of the cost. max_a' uses
  :meth:`QNetwork.q_all`, which evaluates the conv trunk once per state (the
  2016 code ran the whole network once per action). The task is continuing, so
  no tuple is terminal.
* **Losses.** The training loss of an iteration is the MSE of the forward
  passes used for the update (dropout on, before the step, as Keras reports it;
  for mini-batches the tuple-weighted mean over the epoch). The validation loss
  is the MSE on the last ``validation_fraction`` of the tuples (not a random
  subset, REFERENCE_NOTES.md) in eval mode (no dropout) after the step, against
  the same cached targets. The parameters with the lowest validation loss are
  kept and, by default, loaded into Q when the fit ends: that is how the thesis
  chose the parameters for the next episode (Section 8.3.2).
* **Optimizer.** RMSprop with the Keras 0.x defaults except the learning rate:
  ρ = 0.9, ε = 1e-6, no momentum. Keras 0.x adds ε *inside* the square root,
  θ ← θ - lr g / sqrt(a + ε), while ``torch.optim.RMSprop`` adds it outside,
  θ ← θ - lr g / (sqrt(a) + ε). :class:`KerasRMSprop` follows Keras (the
  default, ``rmsprop_variant="keras"``); ``"torch"`` selects torch's.
* **Each fit builds a fresh optimizer** (the learning rate changes between
  batches in Chapter 8) and starts from the current Q, so batch 2 starts "with
  the result of the first batch" (Section 8.3.2).

Frames stay uint8 on the device and are turned into float batches on the fly
with :func:`thesis_lib.networks.preprocess_frames`, so 20,000 tuples take about
80 MB. A fit with a ``checkpoint_dir`` writes an atomic checkpoint at every
target update (and when stopped early) and resumes from it exactly.
"""

from __future__ import annotations

import copy
import hashlib
import io
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm.auto import tqdm

from thesis_lib.data.experience import ACTION_NAMES, Transitions
from thesis_lib.files import atomic_write_bytes
from thesis_lib.networks import N_ACTIONS, QNetwork, preprocess_frames
from thesis_lib.seeding import seed_everything

CHECKPOINT_NAME = "rcnfq_fit.pt"
KERAS_DEFAULT_BATCH_SIZE = 128


@dataclass(frozen=True)
class RCNFQHyperparameters:
    """Hyperparameters of RC-NFQ: Table 4.2, plus the choices Chapter 8 varies."""

    gamma: float = 0.99
    """γ: discount factor for future rewards (0.99, REFERENCE_NOTES.md)."""
    learning_rate: float = 1e-3
    """α_lr: RMSprop learning rate η (1e-3 for batch 1, 2.5e-5 later; Section 8.3)."""
    target_update_every: int = 200
    """α_freq: iterations between target-network updates Q̂ ← Q (200, later 400)."""
    iterations: int = 1000
    """α_iters: fitted-Q iterations (epochs) between episodes (1000 for batch 1)."""
    episode_length: int = 5000
    """α_len: time steps per episode (5000, Section 8.3.1)."""
    episodes: int = 4
    """α_eps: number of episodes (4, Section 8.3.1)."""
    samples: int = KERAS_DEFAULT_BATCH_SIZE
    """α_samples: mini-batch size when ``full_batch`` is False (not in the thesis;
    128 is the Keras default). Ignored for full batch, where every training tuple
    is used in each iteration."""
    dropout: float = 0.25
    """α_drop: dropout probability of the three dropout layers (0.25; 0 = off, Figure 8.7)."""
    full_batch: bool = True
    """Full-batch (one RMSprop step per iteration) or mini-batch RMSprop (Section 8.3.2)."""
    validation_fraction: float = 0.1
    """Fraction of tuples held out for validation: the LAST 10% (Section 8.3.1)."""
    epsilon_schedule: tuple[float, ...] = (1.0, 0.5, 0.5, 0.2)
    """ε per episode for ε-greedy exploration (Section 8.1); one entry per episode."""
    wiring: Literal["thesis", "published"] = "thesis"
    """Q-network wiring: ``"thesis"`` (ReLU after Dense 256, Table 8.2) or ``"published"``."""
    rmsprop_rho: float = 0.9
    """ρ: RMSprop decay of the squared-gradient average (Keras default 0.9)."""
    rmsprop_epsilon: float = 1e-6
    """RMSprop fuzz factor (Keras 0.x default 1e-6; see ``rmsprop_variant``)."""
    rmsprop_variant: Literal["keras", "torch"] = "keras"
    """Where ε enters: ``"keras"`` sqrt(a + ε) (Keras 0.x) or ``"torch"`` sqrt(a) + ε."""
    chunk_size: int = 512
    """Tuples per forward/backward chunk (memory only; results do not depend on it
    beyond floating-point summation order)."""
    seed: int = 0
    """One seed for initial weights, dropout masks and mini-batch order."""
    device: str | None = None
    """``"cpu"``, ``"cuda"``, ... or None for CUDA when present (``seed_everything``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "epsilon_schedule", tuple(float(e) for e in self.epsilon_schedule))
        problems = []
        if not 0.0 <= self.gamma < 1.0:
            problems.append(f"gamma (γ) must be in [0, 1), got {self.gamma}")
        if not self.learning_rate > 0:
            problems.append(f"learning_rate (α_lr) must be positive, got {self.learning_rate}")
        for name, symbol in (
            ("target_update_every", "α_freq"),
            ("iterations", "α_iters"),
            ("episode_length", "α_len"),
            ("episodes", "α_eps"),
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
        if len(self.epsilon_schedule) != self.episodes:
            problems.append(
                f"epsilon_schedule has {len(self.epsilon_schedule)} entries but episodes (α_eps) "
                f"is {self.episodes}; give one ε per episode"
            )
        if any(not 0.0 <= e <= 1.0 for e in self.epsilon_schedule):
            problems.append(f"every ε must be in [0, 1], got {self.epsilon_schedule}")
        if self.wiring not in ("thesis", "published"):
            problems.append(f"wiring must be 'thesis' or 'published', got {self.wiring!r}")
        if self.rmsprop_variant not in ("keras", "torch"):
            problems.append(
                f"rmsprop_variant must be 'keras' or 'torch', got {self.rmsprop_variant!r}"
            )
        if not 0.0 <= self.rmsprop_rho < 1.0:
            problems.append(f"rmsprop_rho must be in [0, 1), got {self.rmsprop_rho}")
        if not self.rmsprop_epsilon >= 0:
            problems.append(f"rmsprop_epsilon must be >= 0, got {self.rmsprop_epsilon}")
        if problems:
            raise ValueError("invalid RC-NFQ hyperparameters:\n  " + "\n  ".join(problems))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["epsilon_schedule"] = list(self.epsilon_schedule)
        return data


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
    "batch1": {
        "iterations": 1000,
        "full_batch": True,
        "learning_rate": 1e-3,
        "target_update_every": 200,
    },
    "comparison": {"iterations": 1000, "target_update_every": 200},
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
    "no_dropout": {
        "iterations": 1000,
        "dropout": 0.0,
        "full_batch": False,
        "learning_rate": 2.5e-4,
        "target_update_every": 200,
    },
}
"""Chapter 8's settings.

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


class KerasRMSprop(torch.optim.Optimizer):
    """RMSprop exactly as Keras 0.x updated parameters (the optimizer of Chapter 8).

    a ← ρ a + (1 - ρ) g², θ ← θ - lr g / sqrt(a + ε), no momentum, no centering.
    """

    def __init__(self, params: Any, lr: float, rho: float = 0.9, eps: float = 1e-6) -> None:
        super().__init__(params, {"lr": lr, "rho": rho, "eps": eps})

    @torch.no_grad()
    def step(self, closure: Any = None) -> None:  # type: ignore[override]
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if "square_avg" not in state:
                    state["square_avg"] = torch.zeros_like(p)
                avg = state["square_avg"]
                avg.mul_(group["rho"]).addcmul_(p.grad, p.grad, value=1 - group["rho"])
                p.addcdiv_(p.grad, (avg + group["eps"]).sqrt_(), value=-group["lr"])


def make_optimizer(model: nn.Module, hp: RCNFQHyperparameters) -> torch.optim.Optimizer:
    """RMSprop for ``model`` as ``hp`` asks (see :class:`KerasRMSprop`)."""
    if hp.rmsprop_variant == "keras":
        return KerasRMSprop(
            model.parameters(), hp.learning_rate, hp.rmsprop_rho, hp.rmsprop_epsilon
        )
    return torch.optim.RMSprop(
        model.parameters(), lr=hp.learning_rate, alpha=hp.rmsprop_rho, eps=hp.rmsprop_epsilon
    )


# ---------------------------------------------------------------------------
# Action selection (Algorithm 3, lines 9-10; Section 9.3)
# ---------------------------------------------------------------------------


def select_action(
    q_values: np.ndarray,
    epsilon: float,
    rng: np.random.Generator,
    softmax_temperature: float | None = None,
) -> tuple[int, float]:
    """ε-greedy action selection; returns ``(action, q_predicted)``.

    With probability ε a uniformly random action, whose ``q_predicted`` is NaN
    (as the 2016 code recorded it). Otherwise the greedy action argmax_a Q(s, a)
    (lowest id on ties), or, with ``softmax_temperature`` T, an action drawn with
    probability ∝ exp(Q(s, a) / T) (Section 9.3); ``q_predicted`` is then the
    predicted Q of the chosen action.
    """
    q = np.asarray(q_values, dtype=np.float64).reshape(-1)
    if q.size == 0 or not np.all(np.isfinite(q)):
        raise ValueError(f"q_values must be a non-empty finite vector, got {q_values!r}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    if rng.random() < epsilon:
        return int(rng.integers(q.size)), float("nan")
    if softmax_temperature is None:
        action = int(np.argmax(q))
    else:
        if not softmax_temperature > 0:
            raise ValueError(f"softmax_temperature must be positive, got {softmax_temperature}")
        logits = (q - q.max()) / softmax_temperature
        p = np.exp(logits)
        action = int(rng.choice(q.size, p=p / p.sum()))
    return action, float(q[action])


# ---------------------------------------------------------------------------
# Pattern set (Algorithm 3, line 17)
# ---------------------------------------------------------------------------


def _as_float_frames(frames: torch.Tensor) -> torch.Tensor:
    return preprocess_frames(frames)


@torch.no_grad()
def q_all_frames(
    model: QNetwork, frames: torch.Tensor, index: torch.Tensor, chunk_size: int
) -> torch.Tensor:
    """Q(s, ·) for ``frames[index]`` in eval mode, chunked: ``(len(index), n_actions)``."""
    was_training = model.training
    model.eval()
    try:
        out = [
            model.q_all(_as_float_frames(frames[index[i : i + chunk_size]]))
            for i in range(0, len(index), chunk_size)
        ]
    finally:
        model.train(was_training)
    return torch.cat(out) if out else torch.zeros(0, model.n_actions, device=frames.device)


@torch.no_grad()
def pattern_set(
    target: QNetwork,
    frames: torch.Tensor,
    rewards: torch.Tensor,
    next_index: torch.Tensor,
    gamma: float,
    chunk_size: int = 512,
) -> torch.Tensor:
    """Training targets y_i = r_i + γ max_a' Q̂(s'_i, a') (Algorithm 3, line 17).

    ``frames`` are uint8 ``(F, 64, 64)``; s'_i is ``frames[next_index[i]]``. Q̂ runs
    in eval mode (no dropout), with the trunk computed once per distinct s'
    (:meth:`QNetwork.q_all`). No state is terminal (continuing task).
    """
    unique, inverse = torch.unique(next_index, return_inverse=True)
    best_next = q_all_frames(target, frames, unique, chunk_size).max(dim=1).values
    return rewards + gamma * best_next[inverse]


# ---------------------------------------------------------------------------
# History
# ---------------------------------------------------------------------------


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

    def to_frame(self) -> pd.DataFrame:
        """One row per iteration: iteration, train_loss, validation_loss, target_update, best."""
        n = self.iterations_done
        updates = set(self.target_updates)
        return pd.DataFrame(
            {
                "iteration": np.arange(n),
                "train_loss": self.train_loss,
                "validation_loss": self.validation_loss,
                "target_update": [k in updates for k in range(n)],
                "best": [k == self.best_iteration for k in range(n)],
            }
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FitHistory:
        return cls(**data)


class _HasTransitions(Protocol):
    def transitions(self) -> Transitions: ...


# ---------------------------------------------------------------------------
# Fitted Q iteration
# ---------------------------------------------------------------------------


def _fingerprint(data: Transitions) -> str:
    digest = hashlib.sha256()
    for array in (data.frames, data.state_index, data.actions, data.rewards, data.next_index):
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def _model_fingerprint(model: nn.Module) -> str:
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _tensor(array: np.ndarray | torch.Tensor) -> torch.Tensor:
    """A tensor sharing memory with ``array`` where possible (copied only if read-only)."""
    if isinstance(array, torch.Tensor):
        return array
    return torch.from_numpy(np.require(np.asarray(array), requirements=["C", "W"]))


def _cpu_state(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


class FittedQ:
    """Q and Q̂ of Algorithm 3 (lines 2-4) and the fitted-Q iterations (lines 15-24).

    ``FittedQ(hp)`` seeds everything with ``hp.seed`` (:func:`seed_everything`,
    which reseeds the global ``random``/``numpy``/``torch`` generators; build the
    agent before seeding an environment) and builds Q with Glorot-uniform
    weights and Q̂ = Q. Dropout masks come from the global torch generator,
    mini-batch order from a private one. Each :meth:`fit` trains
    Q on the whole replay buffer D; :meth:`q_values` gives Q(s, ·) for action
    selection. ``histories`` keeps the :class:`FitHistory` of every fit.
    """

    def __init__(self, hyperparameters: RCNFQHyperparameters | None = None) -> None:
        self.hyperparameters = hyperparameters or RCNFQHyperparameters()
        hp = self.hyperparameters
        device = seed_everything(hp.seed)
        self.device = torch.device(hp.device) if hp.device else device
        self.q = QNetwork(dropout=hp.dropout, wiring=hp.wiring).to(self.device)
        self.q_target = copy.deepcopy(self.q).eval()
        self.q_target.requires_grad_(False)
        self.histories: list[FitHistory] = []
        self._interrupted: dict[str, str] = {}  # checkpoint path -> start-weights fingerprint

    # -- inference ---------------------------------------------------------

    def q_values(self, frames: np.ndarray | torch.Tensor) -> np.ndarray:
        """Q(s, a) for every action, eval mode: one uint8 frame -> ``(4,)``, N frames -> ``(N, 4)``."""
        x = _tensor(frames)
        single = x.dim() == 2
        if single:
            x = x.unsqueeze(0)
        x = x.to(self.device)
        index = torch.arange(len(x), device=self.device)
        q = q_all_frames(self.q, x, index, self.hyperparameters.chunk_size).cpu().numpy()
        return q[0] if single else q

    def act(
        self,
        frame: np.ndarray,
        epsilon: float,
        rng: np.random.Generator,
        softmax_temperature: float | None = None,
    ) -> tuple[int, float]:
        """:func:`select_action` on Q(frame, ·); draws from ``rng`` only (not torch)."""
        return select_action(self.q_values(frame), epsilon, rng, softmax_temperature)

    def epsilon(self, episode: int) -> float:
        """ε for episode ``episode`` (0-based) from the schedule of Section 8.1."""
        return self.hyperparameters.epsilon_schedule[episode]

    # -- persistence ---------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Save Q, Q̂ and the hyperparameters (atomically)."""
        payload = {
            "q": _cpu_state(self.q),
            "q_target": _cpu_state(self.q_target),
            "hyperparameters": self.hyperparameters.to_dict(),
            "histories": [h.to_dict() for h in self.histories],
        }
        _atomic_save(payload, Path(path))

    @classmethod
    def load(cls, path: str | Path, device: str | None = None) -> FittedQ:
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        hp = RCNFQHyperparameters(**{**payload["hyperparameters"], "device": device})
        agent = cls(hp)
        agent.q.load_state_dict(payload["q"])
        agent.q_target.load_state_dict(payload["q_target"])
        agent.histories = [FitHistory.from_dict(h) for h in payload["histories"]]
        return agent

    # -- training ------------------------------------------------------------

    def _use(self, hp: RCNFQHyperparameters) -> None:
        if hp.wiring != self.hyperparameters.wiring:
            raise ValueError(
                f"this FittedQ was built with wiring={self.hyperparameters.wiring!r}; a fit "
                f"cannot switch to {hp.wiring!r} (build a new FittedQ)"
            )
        self.hyperparameters = hp
        for model in (self.q, self.q_target):
            model.dropout_p = hp.dropout
            for module in model.modules():
                if isinstance(module, nn.Dropout):
                    module.p = hp.dropout

    def fit(
        self,
        data: Transitions | _HasTransitions,
        *,
        hyperparameters: RCNFQHyperparameters | None = None,
        checkpoint_dir: str | Path | None = None,
        progress: bool = True,
        stop_after: int | None = None,
        restore_best: bool = True,
    ) -> FitHistory:
        """Run α_iters fitted-Q iterations on the replay buffer D (Algorithm 3, lines 15-24).

        Args:
            data: the replay buffer: a :class:`Transitions` or anything with
                ``.transitions()`` (an :class:`~thesis_lib.data.ExperienceSet`).
            hyperparameters: settings for this fit (e.g. ``preset("batch2")``);
                default: the current ones. The wiring cannot change.
            checkpoint_dir: if given, a checkpoint is written there at every
                target update and when stopping; if one from the same data,
                settings and starting weights exists, the fit resumes from it and
                ends exactly where an uninterrupted fit would.
            progress: show a tqdm bar with each iteration's losses.
            stop_after: stop after this many iterations in total (a checkpoint is
                written); call ``fit`` again with the same ``checkpoint_dir`` (on this
                or a fresh ``FittedQ`` with the same settings) to go on. Without a
                checkpoint_dir the next ``fit`` starts a new fit from the current Q.
            restore_best: load the parameters with the lowest validation loss into
                Q at the end (what the thesis kept for the next episode).
        """
        if hyperparameters is not None:
            self._use(hyperparameters)
        hp = self.hyperparameters
        transitions = data if isinstance(data, Transitions) else data.transitions()
        n = len(transitions)
        n_val = int(n * hp.validation_fraction)
        n_train = n - n_val
        if n_val < 1 or n_train < 1:
            raise ValueError(
                f"{n} tuples are too few for a {hp.validation_fraction:.0%} validation split "
                f"(train {n_train}, validation {n_val}); collect more experience"
            )
        if int(transitions.actions.min()) < 0 or int(transitions.actions.max()) >= self.q.n_actions:
            raise ValueError(f"actions must be ids in 0..{self.q.n_actions - 1}")
        dev = self.device
        frames = _tensor(transitions.frames).to(dev)
        s_idx = torch.as_tensor(transitions.state_index, dtype=torch.long).to(dev)
        sp_idx = torch.as_tensor(transitions.next_index, dtype=torch.long).to(dev)
        actions = torch.as_tensor(transitions.actions, dtype=torch.long).to(dev)
        rewards = torch.as_tensor(transitions.rewards, dtype=torch.float32).to(dev)
        train = torch.arange(n_train, device=dev)
        val = torch.arange(n_train, n, device=dev)

        optimizer = make_optimizer(self.q, hp)
        shuffle = torch.Generator().manual_seed(hp.seed + 7919 * (len(self.histories) + 1))
        history = FitHistory(n_train=n_train, n_validation=n_val, hyperparameters=hp.to_dict())
        best_state = _cpu_state(self.q)
        start = 0

        ckpt_path = Path(checkpoint_dir) / CHECKPOINT_NAME if checkpoint_dir else None
        identity = {
            "data": _fingerprint(transitions),
            "start_model": self._interrupted.pop(str(ckpt_path), None)
            or _model_fingerprint(self.q),
            "hyperparameters": {k: v for k, v in hp.to_dict().items() if k != "device"},
        }
        if ckpt_path is not None and ckpt_path.exists():
            state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
            if state["identity"] != identity:
                raise ValueError(
                    f"{ckpt_path} belongs to a different fit (other data, settings or starting "
                    "weights); delete it or choose another checkpoint_dir"
                )
            start = self._restore(state, optimizer, shuffle)
            history = FitHistory.from_dict(state["history"])
            best_state = state["best_state"]

        def checkpoint(next_iteration: int) -> None:
            if ckpt_path is None:
                return
            payload = {
                "identity": identity,
                "next_iteration": next_iteration,
                "q": _cpu_state(self.q),
                "q_target": _cpu_state(self.q_target),
                "optimizer": optimizer.state_dict(),
                "history": history.to_dict(),
                "best_state": best_state,
                "rng_torch": torch.get_rng_state(),
                "rng_cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
                "rng_shuffle": shuffle.get_state(),
            }
            _atomic_save(payload, ckpt_path)

        stop = hp.iterations if stop_after is None else min(stop_after, hp.iterations)
        stop = max(stop, start)  # never step a checkpoint backwards
        targets: torch.Tensor | None = None
        bar = tqdm(
            range(start, stop),
            total=hp.iterations,
            initial=start,
            disable=not progress,
            desc="RC-NFQ fit",
            leave=False,
        )
        for k in bar:
            if k % hp.target_update_every == 0:
                if k > start:
                    checkpoint(k)
                self.q_target.load_state_dict(self.q.state_dict())
                history.target_updates.append(k)
                targets = None
            if targets is None:  # new period, or resuming in the middle of one
                targets = pattern_set(
                    self.q_target, frames, rewards, sp_idx, hp.gamma, hp.chunk_size
                )
            train_loss = self._train_iteration(
                frames, s_idx, actions, targets, train, optimizer, shuffle
            )
            val_loss = self._loss(frames, s_idx, actions, targets, val)
            history.train_loss.append(train_loss)
            history.validation_loss.append(val_loss)
            if val_loss < history.best_validation_loss:
                history.best_validation_loss = val_loss
                history.best_iteration = k
                best_state = _cpu_state(self.q)
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}", refresh=False)
        bar.close()
        if stop > start or ckpt_path is None or not ckpt_path.exists():
            checkpoint(stop)
        if stop < hp.iterations and ckpt_path is not None:
            self._interrupted[str(ckpt_path)] = identity["start_model"]
        if stop == hp.iterations:
            self.histories.append(history)
            if restore_best:
                self.q.load_state_dict(best_state)
        return history

    def _restore(
        self, state: dict[str, Any], optimizer: torch.optim.Optimizer, shuffle: torch.Generator
    ) -> int:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["rng_torch"])
        if torch.cuda.is_available() and state["rng_cuda"]:
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        shuffle.set_state(state["rng_shuffle"])
        return int(state["next_iteration"])

    def _predict(self, frames, s_idx, actions, rows) -> torch.Tensor:
        return self.q(_as_float_frames(frames[s_idx[rows]]), actions[rows])

    def _train_iteration(self, frames, s_idx, actions, targets, train, optimizer, shuffle) -> float:
        hp = self.hyperparameters
        self.q.train()
        n_train = len(train)
        total = 0.0
        if hp.full_batch:
            optimizer.zero_grad(set_to_none=True)
            for i in range(0, n_train, hp.chunk_size):
                rows = train[i : i + hp.chunk_size]
                squared = (self._predict(frames, s_idx, actions, rows) - targets[rows]).pow(2).sum()
                (squared / n_train).backward()
                total += float(squared.detach())
            optimizer.step()
            return total / n_train
        order = train[torch.randperm(n_train, generator=shuffle).to(train.device)]
        for i in range(0, n_train, hp.samples):
            rows = order[i : i + hp.samples]
            optimizer.zero_grad(set_to_none=True)
            loss = (self._predict(frames, s_idx, actions, rows) - targets[rows]).pow(2).mean()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(rows)
        return total / n_train

    @torch.no_grad()
    def _loss(self, frames, s_idx, actions, targets, rows) -> float:
        """MSE in eval mode (no dropout) on ``rows``."""
        self.q.eval()
        total = 0.0
        for i in range(0, len(rows), self.hyperparameters.chunk_size):
            part = rows[i : i + self.hyperparameters.chunk_size]
            total += float(
                (self._predict(frames, s_idx, actions, part) - targets[part]).pow(2).sum()
            )
        self.q.train()
        return total / len(rows)


def _atomic_save(payload: dict[str, Any], path: Path) -> None:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(path, buffer.getvalue())


# ---------------------------------------------------------------------------
# Per-episode summaries (Tables 8.4 and 8.5)
# ---------------------------------------------------------------------------


def reward_summary(rewards_per_episode: list[np.ndarray]) -> pd.DataFrame:
    """Average and total reward of each episode (Table 8.4, Figure 8.5)."""
    rows = [
        {"episode": i + 1, "average_reward": float(np.mean(r)), "total_reward": float(np.sum(r))}
        for i, r in enumerate(rewards_per_episode)
    ]
    return pd.DataFrame(rows)


def q_prediction_summary(
    actions_per_episode: list[np.ndarray],
    q_predicted_per_episode: list[np.ndarray],
    action_names: tuple[str, ...] = ACTION_NAMES,
) -> pd.DataFrame:
    """Mean, min and max of the predicted Q of greedy actions, and the count of every
    action, per episode and action (Table 8.5, Figure 8.6). Random actions (NaN
    ``q_predicted``) count but have no prediction; a statistic with no greedy
    action is NaN."""
    rows = []
    for i, (acts, q) in enumerate(zip(actions_per_episode, q_predicted_per_episode)):
        acts, q = np.asarray(acts), np.asarray(q, dtype=np.float64)
        for a, name in enumerate(action_names[:N_ACTIONS]):
            chosen = q[(acts == a) & ~np.isnan(q)]
            rows.append(
                {
                    "episode": i + 1,
                    "action": name,
                    "mean": float(chosen.mean()) if chosen.size else np.nan,
                    "min": float(chosen.min()) if chosen.size else np.nan,
                    "max": float(chosen.max()) if chosen.size else np.nan,
                    "action_count": int(np.sum(acts == a)),
                }
            )
    return pd.DataFrame(rows)


__all__ = [
    "PRESETS",
    "TABLE_4_2_SYMBOLS",
    "FitHistory",
    "FittedQ",
    "KerasRMSprop",
    "RCNFQHyperparameters",
    "make_optimizer",
    "pattern_set",
    "preset",
    "q_all_frames",
    "q_prediction_summary",
    "reward_summary",
    "select_action",
]
