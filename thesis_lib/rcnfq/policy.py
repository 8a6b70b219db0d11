"""Acting with a fitted Q-network (Algorithm 3, lines 9-10; Section 9.3).

:func:`select_action` is ε-greedy selection, with softmax(Q / T) as the option
Section 9.3 proposes; it returns the predicted Q of a greedy action and NaN for a
random one, like the 2016 ``q_predicted`` (the online loop keeps the Q of the action
taken on every step beside it, ``q_taken``, for Table 8.5). :func:`q_all_frames` gives
Q(s, ·) of many frames in chunks.
"""

from __future__ import annotations

import numpy as np
import torch

from thesis_lib.networks import QNetwork, preprocess_frames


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


@torch.no_grad()
def q_all_frames(
    model: QNetwork, frames: torch.Tensor, index: torch.Tensor, chunk_size: int
) -> torch.Tensor:
    """Q(s, ·) for uint8 ``frames[index]`` in eval mode, chunked: ``(len(index), n_actions)``."""
    was_training = model.training
    model.eval()
    try:
        out = [
            model.q_all(preprocess_frames(frames[index[i : i + chunk_size]]))
            for i in range(0, len(index), chunk_size)
        ]
    finally:
        model.train(was_training)
    return torch.cat(out) if out else torch.zeros(0, model.n_actions, device=frames.device)
