"""The figures of notebook 00's Part 0, on the toy MDP of :mod:`thesis_lib.course.toy_mdp`
(Chapter 2, Sections 2.1 and 2.5): discount weights, Q* and how value iteration,
Q-learning and fitted Q iteration approach it, and the returns of the Markov-property cell."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from thesis_lib.course.toy_mdp import TabularMDP


def plot_discount_weights(gammas: Sequence[float] = (0.5, 0.9, 0.99), horizon: int = 120) -> Figure:
    """γ^k, the weight of the reward k steps ahead in G_t, for a few γ; the dotted lines
    mark 1/(1 − γ), the horizon beyond which the rewards count little."""
    fig, ax = plt.subplots(figsize=(6.5, 3.0))
    k = np.arange(horizon)
    for gamma in gammas:
        (line,) = ax.plot(k, gamma**k, label=rf"$\gamma = {gamma}$")
        if 1 / (1 - gamma) < horizon:
            ax.axvline(1 / (1 - gamma), color=line.get_color(), linestyle=":")
    ax.set(xlabel="steps ahead $k$", ylabel=r"weight $\gamma^k$ of $r_{t+k+1}$", ylim=(0, 1.05))
    ax.set_title(r"How much a reward $k$ steps ahead counts in $G_t$")
    ax.legend()
    fig.tight_layout()
    return fig


def plot_q_table(mdp: TabularMDP, tables: dict[str, np.ndarray], title: str) -> Figure:
    """Q(s, a) against the state, one colour per action and one marker style per table
    (e.g. Q* from value iteration beside a learned Q); terminal states are left out."""
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    states = np.flatnonzero(~mdp.terminal)
    styles = ("-o", "--x", ":s")
    for (name, q), style in zip(tables.items(), styles, strict=False):
        for a, label in enumerate(mdp.action_labels):
            ax.plot(states, q[states, a], style, color=f"C{a}", label=f"{name}, {label}")
    ax.set_xticks(states, [mdp.state_labels[s] for s in states])
    ax.set(xlabel="state $s$", ylabel="$Q(s, a)$", title=title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def plot_errors(curves: dict[str, Sequence[float]], xlabel: str, title: str) -> Figure:
    """max_{s,a} |Q − Q*| per sweep, episode or iteration, on a log scale, one line per
    named curve."""
    fig, ax = plt.subplots(figsize=(6.5, 3.0))
    for name, errors in curves.items():
        ax.semilogy(np.arange(1, len(errors) + 1), errors, label=name)
    ax.set(xlabel=xlabel, ylabel=r"$\max_{s, a} |Q - Q^*|$", title=title)
    ax.legend()
    fig.tight_layout()
    return fig


def plot_returns(returns: dict[str, float], title: str) -> Figure:
    """One bar per policy: its expected return E[G_0] from the start states."""
    fig, ax = plt.subplots(figsize=(6.5, 2.8))
    names = list(returns)
    bars = ax.barh(names, [returns[n] for n in names], color=[f"C{i}" for i in range(len(names))])
    ax.bar_label(bars, fmt="%.3f")
    ax.invert_yaxis()
    ax.set(xlabel=r"expected return $\mathbb{E}[G_0]$", title=title)
    ax.set_xlim(0, max(returns.values()) * 1.2)
    fig.tight_layout()
    return fig
