"""The statistics of Tables 8.4 and 8.5 and Figure 8.6, from a run's episodes.

:func:`reward_summary` gives each episode's average reward per step (Table 8.4);
:func:`q_prediction_summary` and :func:`experience_q_summary` count the actions and
give the mean, minimum and maximum predicted Q per action (Table 8.5, Figure 8.6),
the way the thesis computed them and over the greedy steps alone;
:func:`episode_mean_q` gives each episode's mean over all its steps (Section 8.3.3's
falling Q values). :func:`recover_q_taken` fills in the Q of the action taken for an
episode recorded before the loop kept it.

**Which steps, which Q.** Table 8.5 gives Q statistics for every action in
episodes 2-4, "backward" included, yet its counts are what the ε-random steps alone
give for every action but "left" (episode 4: 286, 230, 253 of the 1000 random steps,
and left 4231 = 250 random + about all 4000 greedy). So the thesis's statistics run
over all steps with the Q of the action taken, random steps included: the kit's
``q_taken``. The 2016 code's ``q_predicted`` (NaN on random steps) gives the
greedy-only view instead.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd

from environment.robot.robot import ACTION_NAMES, N_ACTIONS
from thesis_lib.data.episodes import Episode


def reward_summary(rewards_per_episode: list[np.ndarray]) -> pd.DataFrame:
    """Average and total reward of each episode (Table 8.4, Figure 8.5)."""
    rows = [
        {"episode": i + 1, "average_reward": float(np.mean(r)), "total_reward": float(np.sum(r))}
        for i, r in enumerate(rewards_per_episode)
    ]
    return pd.DataFrame(rows)


def _stats(values: np.ndarray, prefix: str = "") -> dict[str, float]:
    if not values.size:
        return {f"{prefix}mean": np.nan, f"{prefix}min": np.nan, f"{prefix}max": np.nan}
    return {
        f"{prefix}mean": float(values.mean()),
        f"{prefix}min": float(values.min()),
        f"{prefix}max": float(values.max()),
    }


def _nan_if_none(values: np.ndarray | None, n: int) -> np.ndarray:
    return np.full(n, np.nan) if values is None else np.asarray(values, dtype=np.float64)


def q_prediction_summary(
    actions_per_episode: list[np.ndarray],
    q_predicted_per_episode: list[np.ndarray | None],
    q_taken_per_episode: list[np.ndarray | None] | None = None,
    *,
    action_names: tuple[str, ...] = ACTION_NAMES,
) -> pd.DataFrame:
    """Table 8.5 and Figure 8.6: per episode and action, the count and the predicted Q.

    Columns, one row per (episode, action):

    * ``action_count`` -- the steps that took the action (random or greedy);
    * ``mean``, ``min``, ``max`` and ``q_steps`` -- Q(s, a) of the action taken, over
      every step that took it and on which the network ran (``q_taken``): the thesis's
      statistic (module docstring). NaN where no such step exists (an ε = 1 episode,
      where the network did not run: the thesis prints "-") or ``q_taken`` is None;
    * ``greedy_count``, ``greedy_share`` -- the greedy steps (``q_predicted`` not NaN)
      that chose the action, and their share of the episode's greedy steps;
    * ``greedy_mean``, ``greedy_min``, ``greedy_max`` -- Q over those greedy steps only.

    **Why keep the greedy-only view.** It teaches two things the thesis's view hides.
    First, which action the policy itself prefers: ``greedy_share`` is the policy's own
    choice, where ``action_count`` mixes in ε/4 of the steps for every action (Table
    8.5's "backward" counts are random steps only). Second, the selection bias of the
    greedy Q: on a greedy step Q(s, a) is the largest of the four values, so the
    greedy-only mean of an action sits above its all-steps mean, and an action never
    chosen greedily has no greedy statistics at all.
    """
    if q_taken_per_episode is None:
        q_taken_per_episode = [None] * len(actions_per_episode)
    rows = []
    for i, (acts, q_pred, q_taken) in enumerate(
        zip(actions_per_episode, q_predicted_per_episode, q_taken_per_episode, strict=True)
    ):
        acts = np.asarray(acts)
        q_pred, q_taken = _nan_if_none(q_pred, len(acts)), _nan_if_none(q_taken, len(acts))
        greedy = ~np.isnan(q_pred)
        for a, name in enumerate(action_names[:N_ACTIONS]):
            took = acts == a
            with_q = q_taken[took & ~np.isnan(q_taken)]
            greedy_here = took & greedy
            rows.append(
                {
                    "episode": i + 1,
                    "action": name,
                    "action_count": int(took.sum()),
                    **_stats(with_q),
                    "q_steps": int(with_q.size),
                    "greedy_count": int(greedy_here.sum()),
                    "greedy_share": float(greedy_here.sum() / greedy.sum())
                    if greedy.any()
                    else np.nan,
                    **_stats(q_pred[greedy_here], "greedy_"),
                }
            )
    return pd.DataFrame(rows)


def experience_q_summary(
    experience: Any, action_names: tuple[str, ...] = ACTION_NAMES
) -> pd.DataFrame:
    """:func:`q_prediction_summary` of every episode of an ``experience`` (its ``episodes``
    with ``actions``, ``q_predicted`` and ``q_taken``); an episode that recorded no
    predictions (data from elsewhere) counts its actions and has NaN statistics."""
    episodes = experience.episodes
    return q_prediction_summary(
        [e.actions for e in episodes],
        [e.q_predicted for e in episodes],
        [getattr(e, "q_taken", None) for e in episodes],
        action_names=action_names,
    )


def episode_mean_q(summary: pd.DataFrame, prefix: str = "") -> pd.Series:
    """Each episode's mean predicted Q over all its steps with a Q (the per-action means
    of ``summary`` weighted by their ``q_steps``; ``prefix="greedy_"`` for the greedy
    steps, weighted by ``greedy_count``); NaN for an episode with none. Section 8.3.3's
    "mean values ... changed over time": the thesis's fall from episode 2 to 4."""
    weight = summary["greedy_count" if prefix else "q_steps"].astype(float)
    mean = summary[f"{prefix}mean"].astype(float)
    total = (mean.where(weight > 0, 0.0) * weight).groupby(summary["episode"]).sum()
    steps = weight.groupby(summary["episode"]).sum()
    return (total / steps.where(steps > 0)).rename(f"{prefix}mean_q")


def recover_q_taken(
    episode: Episode, agent: Any, network_ran: bool, rtol: float = 1e-4, atol: float = 1e-5
) -> Episode:
    """``episode`` with ``q_taken`` filled in, for an episode recorded before the loop kept it.

    ``agent`` (anything with ``q_values(frames) -> (N, n_actions)``) must be the network
    that acted in the episode; ``network_ran`` is False for an ε = 1 episode, whose
    ``q_taken`` is then all NaN, as the loop records it. The recomputed Q of the action
    taken must agree with the recorded ``q_predicted`` on every greedy step (to ``rtol``
    and ``atol``: one frame at a time and a batch of frames round differently); there
    the recorded value is kept, so the two arrays agree exactly. If they do not agree,
    or there is no greedy step to check against, the agent is not known to be the one
    that acted: the episode is returned unchanged, with a warning saying why.
    """
    n = episode.n_steps
    if not network_ran:
        q_taken = np.full(n, np.nan, dtype=np.float32)
    else:
        if episode.q_predicted is None or np.isnan(episode.q_predicted).all():
            warnings.warn(
                f"{episode.source}: no greedy step with a recorded Q to check the agent "
                "against; q_taken is left out (Table 8.5's all-steps columns will be NaN)",
                UserWarning,
                stacklevel=2,
            )
            return episode
        q = np.asarray(agent.q_values(episode.states), dtype=np.float64)
        recomputed = q[np.arange(n), episode.actions].astype(np.float32)
        greedy = ~np.isnan(episode.q_predicted)
        if not np.allclose(recomputed[greedy], episode.q_predicted[greedy], rtol, atol):
            gap = float(np.max(np.abs(recomputed[greedy] - episode.q_predicted[greedy])))
            warnings.warn(
                f"{episode.source}: the agent's Q differs from the recorded q_predicted by up "
                f"to {gap:.3g} on greedy steps, so it is not the network that acted; q_taken "
                "is left out (Table 8.5's all-steps columns will be NaN)",
                UserWarning,
                stacklevel=2,
            )
            return episode
        q_taken = np.where(greedy, episode.q_predicted, recomputed)
    return Episode(
        frames=episode.frames,
        actions=episode.actions,
        rewards=episode.rewards,
        epsilon=episode.epsilon,
        q_predicted=episode.q_predicted,
        q_taken=q_taken,
        source=episode.source,
        n_actions=episode.n_actions,
    )


def curve_roughness(validation_loss: list[float] | np.ndarray) -> float:
    """How jagged a learning curve is (Figure 8.2's "smoothest curve", Section 8.3.2): the
    mean absolute change of the validation loss from one iteration to the next, over the
    curve's mean, so curves of different loss scales compare. NaN for fewer than 2 points."""
    loss = np.asarray(validation_loss, dtype=np.float64)
    if loss.size < 2:
        return float("nan")
    return float(np.mean(np.abs(np.diff(loss))) / np.mean(np.abs(loss)))
