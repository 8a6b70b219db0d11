"""The statistics of Tables 8.4 and 8.5 and Figure 8.6, from a run's episodes.

:func:`reward_summary` gives each episode's average reward per step (Table 8.4);
:func:`q_prediction_summary` and :func:`experience_q_summary` count the actions and
give the mean, minimum and maximum predicted Q per action (Table 8.5, Figure 8.6).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from environment.robot.robot import ACTION_NAMES, N_ACTIONS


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


def experience_q_summary(
    experience: Any, action_names: tuple[str, ...] = ACTION_NAMES
) -> pd.DataFrame:
    """:func:`q_prediction_summary` of every episode of an ``experience`` (its ``episodes``
    with ``actions`` and ``q_predicted``); an episode that recorded no predictions (data
    from elsewhere) counts its actions and has NaN statistics (Table 8.5, Figure 8.6)."""
    episodes = experience.episodes
    q = [
        e.q_predicted if e.q_predicted is not None else np.full(e.n_steps, np.nan) for e in episodes
    ]
    return q_prediction_summary([e.actions for e in episodes], q, action_names)
