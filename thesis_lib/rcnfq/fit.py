"""Regularized Convolutional Neural Fitted Q Iteration (RC-NFQ), Algorithm 3 of Section 4.3.

The fitter of Algorithm 3, usable on plain arrays (no environment needed); the
online loop around it (lines 6-14) is :func:`thesis_lib.rcnfq.online.rc_nfq`.

* :class:`RCNFQHyperparameters` -- what a fit uses: Table 4.2's γ, α_lr,
  α_freq, α_iters, α_samples and α_drop, plus the knobs Chapter 8 varies (full
  vs mini batch, the validation split), with :func:`preset` for the settings of
  Figures 8.1-8.4 and 8.7. α_len and α_eps belong to the online loop
  (:class:`thesis_lib.rcnfq.online.OnlineConfig`).
* :class:`FittedQ` -- the Q-network Q and the target network Q̂ (lines 2-4) and
  :meth:`FittedQ.fit`, the fitted-Q iterations after an episode (lines 15-24), whose
  loop is :meth:`FittedQ.iterate` (short, so that notebook 03 can show it).
* :func:`pattern_set` -- the training targets y = r + γ max_a' Q̂(s', a') (line 17).
* :func:`select_action` -- ε-greedy selection (lines 9-10), with softmax as the
  option Section 9.3 proposes; it returns the predicted Q of a greedy action and
  NaN for a random one, like the 2016 ``q_predicted``.

Where this code departs from Algorithm 3 as printed
----------------------------------------------------
* **Line 17** prints y = r + γ·Q̂(s, a). That is not a Q-learning target (it
  does not look at s'); the kit uses the NFQ/DQN target r + γ·max_a' Q̂(s', a'),
  which the 2016 code computed too.
* **Line 16** samples a batch D' of α_samples tuples from D every iteration. The
  2016 code drew its tuples with replacement. The kit offers both readings
  (``sampling``): ``"epoch"`` (the default) runs one Keras-style epoch over the
  training tuples, shuffled, in mini-batches of α_samples; ``"bootstrap"`` draws
  the iteration's tuples with replacement (as many as there are training
  tuples, so an iteration costs the same) and then runs the same epoch over
  them. With ``full_batch=True`` an iteration is one RMSprop step on the
  gradient of all its tuples.
* **Lines 19-23** (Q̂ ← Q when k is a multiple of α_freq) happen at the start of
  iterations 0, α_freq, 2α_freq, ..., so each target period is α_freq iterations
  long and Q̂ equals Q when the fit starts (line 4). The targets only change
  when Q̂ does, so the pattern set is computed once per period and cached: the
  same numbers at 1/α_freq of the cost.
* **The parameters kept** are those with the lowest validation loss, loaded into
  Q when the fit ends: Section 8.3.2 chose the next episode's parameters that
  way; the printed algorithm keeps the last ones.

Other decisions (not facts from the thesis)
-------------------------------------------
* **Iteration = epoch.** Chapter 8 uses "iterations" and "epochs" for the same
  thing. α_samples is not given in the thesis; the default 128 is the default
  ``batch_size`` of Keras ``fit`` at the time. Change ``samples`` to test others.
* **Losses.** The training loss of an iteration is the MSE of the forward
  passes used for the update (dropout on, before the step, as Keras reports it;
  for mini-batches the tuple-weighted mean over the epoch). The validation loss
  is the MSE on the last ``validation_fraction`` of the tuples (not a random
  subset; the 2016 code split it off the end) in eval mode (no dropout) after
  the step, against the same cached targets. No tuple is terminal (the robot's
  task is continuing).
* **Optimizer.** RMSprop with the Keras 0.x defaults except the learning rate:
  ρ = 0.9, ε = 1e-6, no momentum. Keras 0.x adds ε *inside* the square root,
  θ ← θ - lr g / sqrt(a + ε), while ``torch.optim.RMSprop`` adds it outside,
  θ ← θ - lr g / (sqrt(a) + ε). :class:`KerasRMSprop` follows Keras (the
  default, ``rmsprop_variant="keras"``); ``"torch"`` selects torch's.
* **Each fit builds a fresh optimizer** (the learning rate changes between
  batches in Chapter 8) and starts from the current Q, so batch 2 starts "with
  the result of the first batch" (Section 8.3.2).
* **Precision.** float32 by default. ``precision="bf16"`` runs the forward
  passes under ``torch.autocast`` in bfloat16 (the CPU's AMX units); opt-in,
  with its effect on the losses measured in ``benchmarks/rcnfq.py``.

Speed (``benchmarks/rcnfq.py``): the conv trunk runs as explicit GEMMs on conv
1's patches, which a fit builds once (:mod:`thesis_lib.conv_gemm`,
:class:`FitBatch`); it runs once per state for max_a' (:meth:`QNetwork.q_all`;
the 2016 code ran the network once per action); and the dropout masks cost a
few bits per activation (:mod:`thesis_lib.dropout`). A fit
with a ``checkpoint_dir`` writes an atomic checkpoint at every target update
(and when stopped early) and resumes from it exactly.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from thesis_lib.common.seeding import seed_everything
from thesis_lib.conv_gemm import conv1_patches
from thesis_lib.data.episodes import Transitions
from thesis_lib.networks import QNetwork, preprocess_frames
from thesis_lib.rcnfq.checkpoint import (
    CHECKPOINT_NAME,
    FitCheckpoint,
    FitState,
    atomic_save,
    cpu_state,
    data_fingerprint,
    model_fingerprint,
)
from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters
from thesis_lib.rcnfq.policy import q_all_frames, select_action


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


class _HasTransitions(Protocol):
    def transitions(self) -> Transitions: ...


@dataclass
class FitBatch:
    """The replay data of one fit, as tensors on the fit's device (Section 8.3.1).

    The first ``n_train`` tuples train, the last ``n_validation`` validate. What the
    Q-network reads is built once per fit, in tuple order, so a full-batch step
    reads contiguous slices: conv 1's input patches (:attr:`patches`, for the
    GEMM trunk of :mod:`thesis_lib.conv_gemm`) or, under bfloat16 autocast, the
    float frames (:attr:`states`), each when first used. The uint8 ``frames``
    stay for the pattern set, which needs s' once per target period.

    Memory: the patches hold each pixel about 3.5 times (14,400 floats, 57.6 KB a
    tuple): 0.29 GB for one 5000-step episode, 1.15 GB for the four of Table 8.5.
    """

    frames: torch.Tensor
    state_index: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_index: torch.Tensor
    n_train: int
    fingerprint: str

    @classmethod
    def prepare(
        cls, transitions: Transitions, validation_fraction: float, n_actions: int, device
    ) -> FitBatch:
        n = len(transitions)
        n_val = int(n * validation_fraction)
        if n_val < 1 or n - n_val < 1:
            raise ValueError(
                f"{n} tuples are too few for a {validation_fraction:.0%} validation split "
                f"(train {n - n_val}, validation {n_val}); collect more experience"
            )
        actions = np.asarray(transitions.actions)
        if int(actions.min()) < 0 or int(actions.max()) >= n_actions:
            raise ValueError(f"actions must be ids in 0..{n_actions - 1}")
        return cls(
            frames=_tensor(transitions.frames).to(device),
            state_index=torch.as_tensor(transitions.state_index, dtype=torch.long).to(device),
            actions=torch.as_tensor(actions, dtype=torch.long).to(device),
            rewards=torch.as_tensor(transitions.rewards, dtype=torch.float32).to(device),
            next_index=torch.as_tensor(transitions.next_index, dtype=torch.long).to(device),
            n_train=n - n_val,
            fingerprint=data_fingerprint(transitions),
        )

    @functools.cached_property
    def states(self) -> torch.Tensor:
        """The states as float frames ``(N, 1, 64, 64)`` (:func:`preprocess_frames`)."""
        return preprocess_frames(self.frames[self.state_index])

    @functools.cached_property
    def patches(self) -> torch.Tensor:
        """conv 1's input patches of the states, ``(N, 225, 64)`` (built in chunks)."""
        index = self.state_index
        return torch.cat(
            [
                conv1_patches(preprocess_frames(self.frames[index[i : i + 1024]]))
                for i in range(0, len(index), 1024)
            ]
        )

    @property
    def n_validation(self) -> int:
        return len(self.actions) - self.n_train


def _take(tensor: torch.Tensor, rows: slice | torch.Tensor) -> torch.Tensor:
    """``tensor[rows]``: a view for a slice; for an index tensor ``index_select``, the same
    copy as ``tensor[rows]`` at about twice its speed on a mini-batch's patches."""
    return tensor[rows] if isinstance(rows, slice) else tensor.index_select(0, rows)


def _tensor(array: np.ndarray | torch.Tensor) -> torch.Tensor:
    """A tensor sharing memory with ``array`` where possible (copied only if read-only)."""
    if isinstance(array, torch.Tensor):
        return array
    return torch.from_numpy(np.require(np.asarray(array), requirements=["C", "W"]))


class FittedQ:
    """Q and Q̂ of Algorithm 3 (lines 2-4) and the fitted-Q iterations (lines 15-24).

    ``FittedQ(hp)`` seeds everything with ``hp.seed`` (:func:`seed_everything`,
    which reseeds the global ``random``/``numpy``/``torch`` generators; build the
    agent before seeding an environment) and builds Q with Keras's Glorot-uniform
    weights and Q̂ = Q. Dropout masks come from the global torch generator,
    mini-batch order from a private one. Each :meth:`fit` trains Q on the replay
    data it is given; :meth:`q_values` gives Q(s, ·) for action selection.
    ``histories`` keeps the :class:`FitHistory` of every finished fit.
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

    # -- persistence ---------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Save Q, Q̂ and the hyperparameters (atomically)."""
        payload = {
            "q": cpu_state(self.q),
            "q_target": cpu_state(self.q_target),
            "hyperparameters": self.hyperparameters.to_dict(),
            "histories": [h.to_dict() for h in self.histories],
        }
        atomic_save(payload, Path(path))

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
        on_iteration: Callable[[int, FitHistory], Any] | None = None,
    ) -> FitHistory:
        """Run α_iters fitted-Q iterations on the replay data (Algorithm 3, lines 15-24).

        Args:
            data: the tuples to fit: a :class:`Transitions` or anything with
                ``.transitions()`` (an :class:`~thesis_lib.data.episodes.ExperienceSet`).
                The last ``validation_fraction`` of them validate.
            hyperparameters: settings for this fit (e.g. ``preset("batch2")``);
                default: the current ones. The wiring cannot change.
            checkpoint_dir: if given, a checkpoint is written there at every
                target update and when stopping; if one from the same data,
                settings and starting weights exists, the fit resumes from it and
                ends exactly where an uninterrupted fit would.
            progress: show a tqdm bar with each iteration's losses.
            stop_after: stop after this many iterations in total (a checkpoint is
                written); call ``fit`` again with the same ``checkpoint_dir`` (on this
                or a fresh ``FittedQ`` with the same settings) to go on.
            restore_best: load the parameters with the lowest validation loss into
                Q at the end (what the thesis kept for the next episode).
            on_iteration: called as ``on_iteration(k, history)`` after iteration k
                (e.g. to report progress from a worker process).
        """
        hp, batch, fit, checkpoint = self._begin(data, hyperparameters, checkpoint_dir)
        start = fit.next_iteration
        stop = max(start, hp.iterations if stop_after is None else min(stop_after, hp.iterations))
        with tqdm(
            range(start, stop),
            total=hp.iterations,
            initial=start,
            disable=not progress,
            desc="RC-NFQ fit",
            leave=False,
        ) as bar:

            def report(k: int, history: FitHistory) -> None:
                if on_iteration is not None:
                    on_iteration(k, history)
                train, val = history.train_loss[-1], history.validation_loss[-1]
                bar.set_postfix(train=f"{train:.4f}", val=f"{val:.4f}", refresh=False)

            self.iterate(batch, fit, bar, checkpoint, report)
        fit.next_iteration = stop
        if stop > start or not checkpoint.exists():
            checkpoint.save(self, fit)
        return self._finish(fit, checkpoint, stop, restore_best)

    def iterate(
        self,
        batch: FitBatch,
        fit: FitState,
        iterations: Iterable[int],
        checkpoint: FitCheckpoint,
        report: Callable[[int, FitHistory], Any],
    ) -> None:
        """The fitted-Q iterations, Algorithm 3 lines 15-24 (Section 4.3): what :meth:`fit` runs.

        Every α_freq iterations Q̂ ← Q and the targets y = r + γ max_a' Q̂(s', a') are
        recomputed (they change only when Q̂ does); every iteration is one RMSprop step on
        all training tuples, or one epoch of mini-batch steps, and records both losses.
        """
        hp, targets, start = self.hyperparameters, None, fit.next_iteration
        for k in iterations:  # line 15
            if k % hp.target_update_every == 0:  # lines 19-23: every α_freq iterations
                if k > start:  # a checkpoint at each target update, to resume from
                    fit.next_iteration = k
                    checkpoint.save(self, fit)
                self.q_target.load_state_dict(self.q.state_dict())  # Q̂ ← Q
                fit.history.target_updates.append(k)
                targets = None
            if targets is None:  # line 17, once per target period (or on resuming)
                targets = pattern_set(
                    self.q_target, batch.frames, batch.rewards, batch.next_index, hp.gamma
                )
            train_loss = self._train_iteration(batch, targets, fit)  # lines 16 and 18
            validation_loss = self._validation_loss(batch, targets)
            if fit.history.record(k, train_loss, validation_loss):  # lowest so far: keep it
                fit.best_state = cpu_state(self.q)
            report(k, fit.history)

    def _begin(
        self,
        data: Transitions | _HasTransitions,
        hyperparameters: RCNFQHyperparameters | None,
        checkpoint_dir: str | Path | None,
    ) -> tuple[RCNFQHyperparameters, FitBatch, FitState, FitCheckpoint]:
        """A fit's settings, data, fresh state and checkpoint; the state restored from the
        checkpoint when one of this fit exists."""
        if hyperparameters is not None:
            self._use(hyperparameters)
        hp = self.hyperparameters
        transitions = data if isinstance(data, Transitions) else data.transitions()
        batch = FitBatch.prepare(transitions, hp.validation_fraction, self.q.n_actions, self.device)
        fit = FitState(
            optimizer=make_optimizer(self.q, hp),
            sampler=torch.Generator().manual_seed(hp.seed + 7919 * (len(self.histories) + 1)),
            history=FitHistory(
                n_train=batch.n_train, n_validation=batch.n_validation, hyperparameters=hp.to_dict()
            ),
            best_state=cpu_state(self.q),
        )
        checkpoint = self._checkpoint(checkpoint_dir, batch, hp)
        if checkpoint.exists():
            checkpoint.restore(self, fit)
        return hp, batch, fit, checkpoint

    def _checkpoint(
        self, checkpoint_dir: str | Path | None, batch: FitBatch, hp: RCNFQHyperparameters
    ) -> FitCheckpoint:
        key = str(Path(checkpoint_dir) / CHECKPOINT_NAME) if checkpoint_dir else None
        identity = {
            "data": batch.fingerprint,
            # an interrupted fit resumes from the weights it started with, not the current Q
            "start_model": self._interrupted.pop(key, None) or model_fingerprint(self.q),
            "hyperparameters": {k: v for k, v in hp.to_dict().items() if k != "device"},
        }
        return FitCheckpoint(checkpoint_dir, identity)

    def _finish(
        self, fit: FitState, checkpoint: FitCheckpoint, stop: int, restore_best: bool
    ) -> FitHistory:
        if stop < self.hyperparameters.iterations:
            if checkpoint.path is not None:
                self._interrupted[str(checkpoint.path)] = checkpoint.identity["start_model"]
            return fit.history
        self.histories.append(fit.history)
        if restore_best:
            self.q.load_state_dict(fit.best_state)
        return fit.history

    def _iteration_rows(self, n_train: int, sampler: torch.Generator) -> torch.Tensor | None:
        """Line 16: the training tuples of one iteration, in order; None = all, as stored."""
        hp = self.hyperparameters
        if hp.sampling == "bootstrap":
            return torch.randint(0, n_train, (n_train,), generator=sampler)
        if hp.full_batch:
            return None
        return torch.randperm(n_train, generator=sampler)

    def _squared_errors(self, batch: FitBatch, targets: torch.Tensor, rows) -> torch.Tensor:
        """(Q(s, a) - y)² for ``rows`` (a slice or an index tensor) of the batch."""
        with torch.autocast(
            self.device.type, dtype=torch.bfloat16, enabled=self.hyperparameters.precision == "bf16"
        ):
            actions = _take(batch.actions, rows)
            if self.q.uses_gemm_trunk():
                predicted = self.q.from_patches(_take(batch.patches, rows), actions)
            else:
                predicted = self.q(_take(batch.states, rows), actions)
        return (predicted.float() - _take(targets, rows)).pow(2)

    def _train_iteration(self, batch: FitBatch, targets: torch.Tensor, fit: FitState) -> float:
        """Lines 16 and 18: one RMSprop step on all tuples, or one epoch of mini-batch steps."""
        hp = self.hyperparameters
        self.q.train()
        n_train = batch.n_train
        order = self._iteration_rows(n_train, fit.sampler)
        if order is not None:
            order = order.to(self.device)
        step = n_train if hp.full_batch else hp.samples
        total = 0.0
        for first in range(0, n_train, step):
            last = min(first + step, n_train)
            fit.optimizer.zero_grad(set_to_none=True)
            for i in range(first, last, hp.chunk_size):  # chunks of one step's gradient
                j = min(i + hp.chunk_size, last)
                rows = slice(i, j) if order is None else order[i:j]
                squared = self._squared_errors(batch, targets, rows).sum()
                (squared / (last - first)).backward()
                total += float(squared.detach())
            fit.optimizer.step()
        return total / n_train

    @torch.no_grad()
    def _validation_loss(self, batch: FitBatch, targets: torch.Tensor) -> float:
        """MSE in eval mode (no dropout) on the validation tuples."""
        self.q.eval()
        total = 0.0
        n = len(batch.actions)
        for i in range(batch.n_train, n, self.hyperparameters.chunk_size):
            rows = slice(i, min(i + self.hyperparameters.chunk_size, n))
            total += float(self._squared_errors(batch, targets, rows).sum())
        self.q.train()
        return total / batch.n_validation
