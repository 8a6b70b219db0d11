"""What notebook 03's exercises use besides their checks (Algorithm 3, Section 4.3; Chapter 8).

* :func:`loop_case_losses` -- the fit loop of Algorithm 3 (lines 15-24) on a small case,
  run by the kit's :meth:`thesis_lib.rcnfq.fit.FittedQ.fit` or by a student's function
  from the same start (``check_fitted_q_loop`` compares the two).
* Reference answers the checks compare with: :func:`softmax_probabilities` (Section 9.3),
  :func:`action_constants` (the 2016 code's linear head), :func:`training_tuples`
  (Section 8.3.1's split) and :func:`left_out_share` (a bootstrap's misses).
* What the exercises look at: :func:`expected_action_shares` (a softmax run's last
  episode against what softmax(Q / T) predicts), :func:`plot_variant_losses` (the loop's
  learning curves, one line per run) and :func:`plot_discount_weights` (Background 1).

Decision: the loop case switches dropout off (``dropout=0``) and runs full-batch
RMSprop, so the student's losses depend only on the loop's order of operations, not on
the order in which random dropout masks are drawn; everything else is the kit's fit.
"""

from __future__ import annotations

import contextlib
import functools
import random
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, NullFormatter

from environment.robot.robot import ACTION_NAMES
from thesis_lib.course.answers import as_numbers, call_answer
from thesis_lib.data.episodes import Episode, ExperienceSet, Transitions
from thesis_lib.networks import QNetwork, preprocess_frames
from thesis_lib.rcnfq.fit import FittedQ, make_optimizer, pattern_set
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters


@contextlib.contextmanager
def kept_random_state() -> Iterator[None]:
    """Run a block without changing the global ``random``, numpy and torch generators
    (``FittedQ`` reseeds them; a check should not change a student's notebook)."""
    python, numpy = random.getstate(), np.random.get_state()
    with torch.random.fork_rng():
        yield
    random.setstate(python)
    np.random.set_state(numpy)


@dataclass(frozen=True)
class LoopCase:
    """A small fit: ``n_tuples`` random frames and rewards, ``iterations`` full-batch
    RMSprop steps with learning rate η, Q̂ ← Q every ``target_update_every`` (α_freq)."""

    n_tuples: int = 30
    iterations: int = 6
    target_update_every: int = 2
    learning_rate: float = 1e-3
    gamma: float = 0.99
    seed: int = 0

    def hyperparameters(self) -> RCNFQHyperparameters:
        return RCNFQHyperparameters(
            gamma=self.gamma,
            learning_rate=self.learning_rate,
            target_update_every=self.target_update_every,
            iterations=self.iterations,
            dropout=0.0,
            full_batch=True,
            seed=self.seed,
            device="cpu",
        )

    def transitions(self) -> Transitions:
        rng = np.random.default_rng(self.seed + 1)
        episode = Episode(
            frames=rng.integers(0, 256, (self.n_tuples + 1, 64, 64), dtype=np.uint8),
            actions=rng.integers(0, len(ACTION_NAMES), self.n_tuples),
            rewards=rng.choice([5.0, -0.1, -2.0, -1.0, 0.0], self.n_tuples),
        )
        return ExperienceSet([episode]).transitions()


def training_tensors(transitions: Transitions, n_train: int) -> tuple[torch.Tensor, ...]:
    """``(s, a, r, s')`` of the first ``n_train`` tuples: float frames ``(N, 1, 64, 64)``
    (:func:`preprocess_frames`), action ids, rewards and next frames."""
    frames = torch.as_tensor(transitions.frames)
    rows = slice(0, n_train)
    return (
        preprocess_frames(frames[transitions.state_index[rows]]),
        torch.as_tensor(transitions.actions[rows], dtype=torch.long),
        torch.as_tensor(transitions.rewards[rows], dtype=torch.float32),
        preprocess_frames(frames[transitions.next_index[rows]]),
    )


def loop_case_losses(fn: Callable[..., Any] | None, case: LoopCase = LoopCase()) -> Any:
    """The training loss of each iteration of ``case``'s fit, from the same start.

    ``fn=None`` runs the kit's :meth:`FittedQ.fit` (its ``train_loss``). Otherwise
    ``fn(q, q_target, optimizer, tuples, gamma, iterations, target_update_every)`` runs
    it, with the kit's Q and Q̂ (= Q) and RMSprop, ``tuples`` = ``(s, a, r, s')`` of the
    training tuples (:func:`training_tensors`), and its return value is passed back as
    it is. The global random generators are left as they were.
    """
    hp, transitions = case.hyperparameters(), case.transitions()
    with kept_random_state():
        agent = FittedQ(hp)
        if fn is None:
            return agent.fit(transitions, progress=False, restore_best=False).train_loss
        n_train = len(transitions) - int(len(transitions) * hp.validation_fraction)
        tuples = training_tensors(transitions, n_train)
        optimizer = make_optimizer(agent.q, hp)
        args = (agent.q, agent.q_target, optimizer, tuples, hp.gamma, hp.iterations)
        return fn(*args, hp.target_update_every)


LOOP_CASES = (
    LoopCase(),
    LoopCase(n_tuples=24, iterations=7, target_update_every=3, learning_rate=2.5e-4, seed=1),
)
"""The cases of ``check_fitted_q_loop``: α_freq = 2 and 3, two learning rates."""


@functools.lru_cache(maxsize=8)
def kit_loop_losses(case: LoopCase) -> tuple[float, ...]:
    """The kit's training losses of ``case`` (:func:`loop_case_losses` with ``fn=None``)."""
    return tuple(loop_case_losses(None, case))


def fitted_q_loop_failures(fn: Callable[..., Any]) -> tuple[list[str], int]:
    """The fit-loop check (notebook 03, Exercise 3): ``fn``'s losses on each of
    :data:`LOOP_CASES` against :func:`kit_loop_losses`, to a relative 1e-5 (the two sum
    the same float32 numbers in another order, about 1e-7 apart; a target update missed
    or made too often moves a loss by percents). Returns the report lines of the cases
    that differ and the number of cases."""
    if not callable(fn):
        raise TypeError(f"pass your function itself, not {type(fn).__name__}")
    failures = []
    for case in LOOP_CASES:
        label = f"{case.n_tuples} tuples, α_freq = {case.target_update_every}"
        expected = np.asarray(kit_loop_losses(case))
        answer, error = call_answer(loop_case_losses, fn, case)
        if error is not None:
            failures.append(f"{label}: {error}")
            continue
        got = as_numbers(answer)
        if got is None or got.shape != expected.shape:
            shown = "None (does it end with `return losses`?)" if got is None else got.size
            failures.append(f"{label}: expected {len(expected)} losses, got {shown}")
            continue
        wrong = np.flatnonzero(~np.isclose(got, expected, rtol=1e-5, atol=1e-8))
        if wrong.size:
            k, updates = int(wrong[0]), list(range(0, case.iterations, case.target_update_every))
            failures.append(
                f"{label}: first difference at iteration {k}: the kit's loss {expected[k]:.6f}, "
                f"yours {got[k]:.6f} (the kit updates Q̂ at iterations {updates})"
            )
    return failures, len(LOOP_CASES)


def numpy_answer(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` with a torch tensor answer handed back as a numpy array (detached)."""
    if not callable(fn):
        raise TypeError(f"pass your function itself, not {type(fn).__name__}")

    def answer(*args: Any) -> Any:
        value = fn(*args)
        return value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value

    return answer


def episode_targets(
    agent: FittedQ, episode: Episode, gamma: float = 0.99
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rewards, q_next, targets)`` of one episode's tuples with ``agent.q`` standing in
    for Q̂: ``q_next[i, a']`` = Q̂(s'_i, a') and the kit's :func:`pattern_set` targets
    (notebook 03, Exercise 2)."""
    batch = ExperienceSet([episode]).transitions()
    q_next = agent.q_values(batch.frames[batch.next_index])
    frames, rewards, next_index = (
        torch.as_tensor(batch.frames).to(agent.device),
        torch.as_tensor(batch.rewards, dtype=torch.float32).to(agent.device),
        torch.as_tensor(batch.next_index).to(agent.device),
    )
    targets = pattern_set(agent.q, frames, rewards, next_index, gamma).cpu().numpy()
    return np.asarray(batch.rewards), q_next, targets


def softmax_cases() -> list[tuple[np.ndarray, float]]:
    """``(Q(s, ·), T)`` cases of ``check_softmax_probabilities``: ties, a small and a large
    T, and Q / T large enough (3000) to overflow exp without subtracting the maximum."""
    rng = np.random.default_rng(14)
    return [
        (np.array([0.0, 1.0, 2.0, 3.0]), 1.0),
        (np.array([1.0, 1.0, 1.0, 1.0]), 0.1),
        (np.array([0.5, 0.4, -0.2, 0.45]), 0.1),
        (np.array([30.0, 29.99, 10.0, -5.0]), 0.01),
        (np.array([-2.0, -1.5, -1.9, -3.0]), 10.0),
        (rng.normal(0.0, 0.5, 4), 0.05),
    ]


def published_networks() -> list[QNetwork]:
    """Three ``wiring="published"`` Q-networks with random weights and biases (the cases of
    ``check_action_constants``); the global torch generator is left as it was."""
    networks = []
    with kept_random_state():
        for seed in range(3):
            torch.manual_seed(seed)
            net = QNetwork(wiring="published").eval()
            if seed:
                with torch.no_grad():
                    for layer in (net.dense1, net.dense2):
                        layer.bias.normal_(0.0, 0.1)
            networks.append(net)
    return networks


TUPLE_CASES = [
    ([250, 250, 250], "episode", 0.1),
    ([250, 250, 250], "accumulate", 0.1),
    ([5000, 5000, 5000], "accumulate", 0.1),
    ([255, 101, 333], "episode", 0.1),
    ([255, 101, 333], "accumulate", 0.3),
]
"""``(steps_per_episode, replay, validation_fraction)`` cases of ``check_training_tuples``
(255 x 0.1 = 25.5 validates 25, so 230 train, not 229)."""


def softmax_probabilities(q_values: np.ndarray, temperature: float) -> np.ndarray:
    """P(a | s) ∝ exp(Q(s, a) / T) over the last axis (Section 9.3, as
    :func:`thesis_lib.rcnfq.policy.select_action` draws it), stable for small T."""
    q = np.asarray(q_values, dtype=np.float64)
    weights = np.exp((q - q.max(axis=-1, keepdims=True)) / temperature)
    return weights / weights.sum(axis=-1, keepdims=True)


def action_constants(q_network: QNetwork) -> np.ndarray:
    """c_a = w^T W_a e_a of the 2016 code's linear head (``wiring="published"``):
    Q(s, a) = h(s) + c_a, so the greedy action is argmax_a c_a in every state."""
    w = q_network.dense2.weight.detach().double()  # (1, 256)
    w_action = q_network.dense1.weight.detach().double()[:, q_network.trunk_features :]
    return (w @ w_action).reshape(-1).numpy()


def training_tuples(
    steps_per_episode: Sequence[int], replay: str, validation_fraction: float = 0.1
) -> list[int]:
    """The training tuples of the fit after each episode (Section 8.3.1): its batch is
    that episode (``replay="episode"``) or all episodes so far (``"accumulate"``), and
    the last ``int(n * validation_fraction)`` of its n tuples validate
    (:meth:`thesis_lib.rcnfq.fit.FitBatch.prepare`)."""
    counts = np.asarray(steps_per_episode, dtype=int)
    batches = counts if replay == "episode" else np.cumsum(counts)
    return [int(n) - int(int(n) * validation_fraction) for n in batches]


def left_out_share(n: int) -> float:
    """The expected share of n tuples that n draws with replacement miss: (1 - 1/n)^n."""
    return (1.0 - 1.0 / n) ** n


def expected_action_shares(
    run: Any, probabilities: Callable[[np.ndarray, float], np.ndarray], temperature: float
) -> pd.DataFrame:
    """The last episode of a softmax ``run`` (:class:`thesis_lib.rcnfq.online.OnlineRun`):
    each action's share of its steps, beside the share ε-softmax predicts from the agent
    that drove it, ε/4 + (1 - ε) ``probabilities(Q(s_t, ·), T)`` (one state's Q-values at
    a time) averaged over the steps, and that prediction's standard error (each step's
    action is a draw of its own, given the frame)."""
    episode = run.experience.episodes[-1]
    epsilon = float(episode.epsilon[0])
    q = run.agent.q_values(episode.frames[: len(episode.actions)])
    drawn = np.array([np.asarray(probabilities(row, temperature), float) for row in q])
    p = epsilon / q.shape[1] + (1 - epsilon) * drawn
    observed = np.bincount(episode.actions, minlength=q.shape[1]) / len(episode.actions)
    se = np.sqrt((p * (1 - p)).sum(axis=0)) / len(p)
    table = {"observed": observed, "predicted": p.mean(axis=0), "standard error": se}
    return pd.DataFrame(table, index=list(ACTION_NAMES)).round(3)


def plot_variant_losses(runs: Mapping[str, Any], validation: bool = True) -> Figure:
    """The loop's learning curves, one panel per fit and one line per named run
    (:class:`OnlineRun`): validation loss (or training loss) against the iteration, on
    a log scale (a fit's first iterations can sit far above the rest). Runs whose first
    episode is the same random one share fit 1; the line styles keep both visible."""
    n_fits = max(len(run.histories) for run in runs.values())
    fig, axes = plt.subplots(1, n_fits, figsize=(4.2 * n_fits, 3.2), squeeze=False)
    styles = ("-", "--", ":", "-.")
    for k, ax in enumerate(axes[0]):
        for j, (name, run) in enumerate(runs.items()):
            if k < len(run.histories):
                history = run.histories[k]
                curve = history.validation_loss if validation else history.train_loss
                ax.plot(curve, ls=styles[j % len(styles)], label=name)
        ax.set(title=f"fit {k + 1}", xlabel="iteration", yscale="log")
        low, high = ax.get_ylim()
        ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:.3g}"))
        minor = FuncFormatter(lambda y, _: f"{y:.3g}") if high < 10 * low else NullFormatter()
        ax.yaxis.set_minor_formatter(minor)  # labelled minor ticks only within a decade
    axes[0][0].set_ylabel(f"{'validation' if validation else 'training'} loss")
    axes[0][0].legend(fontsize="small", loc="upper right")  # fit 1 drops at once: room there
    fig.tight_layout()
    return fig


def plot_discount_weights(gamma: float = 0.99, steps: int = 500) -> Figure:
    """Background 1 of notebook 03: the weight γ^k of the reward k + 1 steps ahead in
    G_t, and the sum of the weights so far against its limit 1 / (1 - γ)."""
    k = np.arange(steps)
    weights = gamma**k
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.2))
    left.plot(k, weights)
    left.axvline(100, color="grey", ls=":")
    left.annotate(rf"$\gamma^{{100}}$ = {gamma**100:.2f}", (100, gamma**100), xytext=(150, 0.6))
    left.set(xlabel="k (steps ahead)", ylabel=r"$\gamma^k$")
    left.set_title(rf"weight of $r_{{t+k+1}}$ in $G_t$, $\gamma$ = {gamma}")
    right.plot(k, np.cumsum(weights))
    limit = 1 / (1 - gamma)
    right.axhline(limit, color="grey", ls=":", label=rf"$1 / (1 - \gamma)$ = {limit:g}")
    right.set(xlabel="k", ylabel="sum of the weights up to k")
    right.set_title(r"the weights add up to $1 / (1 - \gamma)$")
    right.legend()
    fig.tight_layout()
    return fig
