"""Experience tuples (s, a, r, s') of Chapter 8 in memory: episodes and the replay buffer D.

Algorithm 3 (Section 4.3) stores every transition (s, a, r, s') of an episode in a
temporary buffer D~ and appends it to the replay buffer D. On the robot (Section
6.6, README) s' of one step is the s of the next step, so an episode of
N steps has only N + 1 distinct frames. Each episode is therefore stored ONCE, as
frames plus per-step arrays:

* :class:`Episode` -- one episode: ``frames`` uint8 ``(N + 1, 64, 64)`` (``frames[t]``
  is s_t and ``frames[t + 1]`` is s'_t), ``actions`` int64 ``(N,)`` in
  ``[0, n_actions)``, ``rewards`` float32 ``(N,)``, optional ``epsilon`` float32
  ``(N,)`` (the exploration probability in force at each step), optional
  ``q_predicted`` float32 ``(N,)`` (the predicted Q of the greedy action, NaN where
  the action was random -- the 2016 ``q_predicted``) and optional ``q_taken``
  float32 ``(N,)`` (the predicted Q of the action taken, random or greedy, on every
  step where the network ran; NaN where it did not, e.g. an ε = 1 episode). Table
  8.5's counts show the thesis computed its statistics from the latter
  (:mod:`thesis_lib.rcnfq.summaries`); the 2016 code saved only the former.
* :class:`ExperienceSet` -- the replay buffer D: a list of episodes. ``append`` is
  all-or-nothing; :meth:`ExperienceSet.transitions` gives the compact
  :class:`Transitions` that :class:`thesis_lib.rcnfq.fit.FittedQ` trains on, and
  :meth:`ExperienceSet.to_arrays` the explicit ``(s, a, r, s')`` arrays.

On disk they are the kit's format (:mod:`thesis_lib.data.kit_format`) or the
thesis's 2016 layout (:mod:`thesis_lib.data.layout_2016`). Every check raises
:class:`ExperienceFormatError` naming the file, the array, the index and what was
expected. Nothing is ever truncated, padded or clipped.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from environment.robot.robot import ACTION_NAMES, N_ACTIONS

FRAME_SHAPE = (64, 64)
"""Frames are 64x64 grayscale (Section 6.7)."""
# The robot actions of Section 6.8, in id order, defined with the robot world.


class ExperienceFormatError(ValueError):
    """Experience data that does not match the documented format."""


@dataclass(frozen=True)
class Transitions:
    """Compact replay buffer D for :class:`thesis_lib.rcnfq.fit.FittedQ` (Algorithm 3).

    ``frames`` holds every distinct frame once (uint8 ``(F, 64, 64)``); tuple ``i``
    is ``(frames[state_index[i]], actions[i], rewards[i], frames[next_index[i]])``.
    Tuples are in buffer order, so "the last 10%" (the validation split of Section
    8.3.1) is the last 10% of this order.
    """

    frames: np.ndarray
    state_index: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_index: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.actions)
        if self.frames.dtype != np.uint8 or self.frames.ndim != 3:
            raise ExperienceFormatError(
                f"Transitions.frames must be uint8 (F, H, W), got {self.frames.dtype} "
                f"{self.frames.shape}"
            )
        for name in ("state_index", "rewards", "next_index"):
            if len(getattr(self, name)) != n:
                raise ExperienceFormatError(
                    f"Transitions.{name} has {len(getattr(self, name))} entries but actions has {n}"
                )
        for name in ("state_index", "next_index"):
            idx = getattr(self, name)
            if n and (idx.min() < 0 or idx.max() >= len(self.frames)):
                raise ExperienceFormatError(
                    f"Transitions.{name} points outside frames (0..{len(self.frames) - 1})"
                )

    def __len__(self) -> int:
        return len(self.actions)


def _as_frames(array: np.ndarray, name: str, count: str = "N") -> np.ndarray:
    """uint8 frames ``(count, 64, 64)`` (a channel axis of 1 is dropped), or a clear error."""
    array = np.asarray(array)
    if array.dtype != np.uint8:
        raise ExperienceFormatError(f"{name} must be uint8, got {array.dtype}")
    if array.ndim == 4 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 3 or array.shape[1:] != FRAME_SHAPE:
        raise ExperienceFormatError(
            f"{name} must have shape ({count}, 64, 64) or ({count}, 1, 64, 64), got {array.shape}"
        )
    return array


def check_action_ids(actions: np.ndarray, n_actions: int, where: str, name: str) -> None:
    """Raise naming the first entry of ``actions`` that is not an id in ``0..n_actions - 1``."""
    out = (actions < 0) | (actions >= n_actions)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise ExperienceFormatError(
            f"{where}: {name}[{i}] = {actions[i]} is not an action id in "
            f"0..{n_actions - 1} ({', '.join(ACTION_NAMES[:n_actions])})"
        )


def _check_finite(values: np.ndarray, where: str, name: str, allow_nan: bool = False) -> None:
    """Raise naming the first entry that is NaN/inf (inf only, with ``allow_nan``)."""
    values = np.asarray(values)
    bad = ~np.isfinite(values)
    if allow_nan:
        bad &= ~np.isnan(values)
    if bad.any():
        position = np.unravel_index(int(np.flatnonzero(bad)[0]), values.shape)
        index = ", ".join(str(int(p)) for p in position)
        what = "inf" if allow_nan else "NaN or inf"
        raise ExperienceFormatError(
            f"{where}: {name}[{index}] is {values[position]!r}; {name} must not contain {what}"
        )


@dataclass
class Episode:
    """One episode of Algorithm 3's inner loop (lines 8-13), stored once.

    ``frames[t]`` is s_t and ``frames[t + 1]`` is s'_t, so ``len(frames) ==
    n_steps + 1``. ``source`` names where the episode came from, for error messages.
    """

    frames: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    epsilon: np.ndarray | None = None
    q_predicted: np.ndarray | None = None
    q_taken: np.ndarray | None = None
    source: str = "<memory>"
    n_actions: int = N_ACTIONS

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes, dtypes, ranges and finiteness; raise :class:`ExperienceFormatError`."""
        where = self.source
        frames = _as_frames(self.frames, f"{where}: frames", count="N + 1")
        n = len(frames) - 1
        if n < 1:
            raise ExperienceFormatError(
                f"{where}: an episode needs at least 2 frames (one step), got {len(frames)}"
            )
        self.frames = frames
        actions = np.asarray(self.actions)
        if actions.shape != (n,):
            raise ExperienceFormatError(
                f"{where}: actions has shape {actions.shape}, expected ({n},) "
                f"(one per step; frames holds {n + 1} = steps + 1)"
            )
        whole = np.issubdtype(actions.dtype, np.integer) or (
            np.issubdtype(actions.dtype, np.floating) and np.all(actions == np.round(actions))
        )
        if not whole:
            raise ExperienceFormatError(
                f"{where}: actions must be integer ids, got dtype {actions.dtype}"
            )
        check_action_ids(actions, self.n_actions, where, "actions")
        self.actions = actions.astype(np.int64)
        self.rewards = self._per_step("rewards", self.rewards, n, allow_nan=False)
        if self.epsilon is not None:
            self.epsilon = self._per_step("epsilon", self.epsilon, n, allow_nan=False)
            bad = (self.epsilon < 0) | (self.epsilon > 1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ExperienceFormatError(
                    f"{where}: epsilon[{i}] = {self.epsilon[i]} is not a probability in [0, 1]"
                )
        if self.q_predicted is not None:
            self.q_predicted = self._per_step("q_predicted", self.q_predicted, n, allow_nan=True)
        if self.q_taken is not None:
            self.q_taken = self._per_step("q_taken", self.q_taken, n, allow_nan=True)
            self._check_q_taken_agrees()

    def _check_q_taken_agrees(self) -> None:
        """On a greedy step (``q_predicted`` not NaN) both arrays hold the Q of the action
        taken, so they must be equal there."""
        if self.q_predicted is None:
            return
        greedy = ~np.isnan(self.q_predicted)
        bad = greedy & ~(self.q_taken == self.q_predicted)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ExperienceFormatError(
                f"{self.source}: q_taken[{i}] = {float(self.q_taken[i])} but q_predicted[{i}] = "
                f"{float(self.q_predicted[i])}; on a greedy step both are the predicted Q of the "
                "action taken and must be equal"
            )

    def _per_step(self, name: str, values: Any, n: int, allow_nan: bool) -> np.ndarray:
        values = np.asarray(values)
        if values.shape != (n,):
            raise ExperienceFormatError(
                f"{self.source}: {name} has shape {values.shape}, expected ({n},) (one per step)"
            )
        if not np.issubdtype(values.dtype, np.number) or np.issubdtype(
            values.dtype, np.complexfloating
        ):
            raise ExperienceFormatError(
                f"{self.source}: {name} must be real numbers, got {values.dtype}"
            )
        values = values.astype(np.float32)
        _check_finite(values, self.source, name, allow_nan=allow_nan)
        return values

    @property
    def n_steps(self) -> int:
        return len(self.actions)

    @property
    def states(self) -> np.ndarray:
        """s_t for every step, uint8 ``(N, 64, 64)`` (a view, no copy)."""
        return self.frames[:-1]

    @property
    def next_states(self) -> np.ndarray:
        """s'_t for every step, uint8 ``(N, 64, 64)`` (a view, no copy)."""
        return self.frames[1:]

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(s, a, r, s')`` with s and s' as uint8 ``(N, 64, 64)`` views."""
        return self.states, self.actions, self.rewards, self.next_states

    def equals(self, other: Episode) -> bool:
        """Exact equality of every array (NaN in ``q_predicted`` and ``q_taken`` equals NaN)."""

        def same(x: np.ndarray | None, y: np.ndarray | None) -> bool:
            if x is None or y is None:
                return x is None and y is None
            return (
                x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
            )

        return all(
            same(getattr(self, n), getattr(other, n))
            for n in ("frames", "actions", "rewards", "epsilon", "q_predicted", "q_taken")
        )


class ExperienceSet:
    """The experience replay buffer D of Algorithm 3 (line 5), as a list of episodes.

    ``pixel_scaling`` records the scaling the data was loaded from (``"uint8"``
    for kit data or data made in memory; one of :data:`PIXEL_SCALINGS` for the
    2016 layout). ``extras`` holds arrays carried through untouched (e.g. the
    2016 ``episode_r_history``).
    """

    def __init__(
        self,
        episodes: Iterable[Episode] = (),
        pixel_scaling: str = "uint8",
        extras: dict[str, np.ndarray] | None = None,
    ) -> None:
        self.episodes: list[Episode] = []
        self.pixel_scaling = pixel_scaling
        self.extras: dict[str, np.ndarray] = dict(extras or {})
        self.append(list(episodes))

    def __len__(self) -> int:
        """Number of transitions (steps) in D."""
        return sum(e.n_steps for e in self.episodes)

    def __iter__(self):
        return iter(self.episodes)

    def __repr__(self) -> str:
        return (
            f"ExperienceSet({len(self.episodes)} episodes, {len(self)} transitions, "
            f"pixel_scaling={self.pixel_scaling!r})"
        )

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    def append(self, item: Episode | ExperienceSet | Iterable[Episode]) -> None:
        """Append episodes (Algorithm 3, line 14), all-or-nothing.

        Every new episode is validated first; if any fails, D is left unchanged.
        """
        if isinstance(item, Episode):
            new = [item]
        elif isinstance(item, ExperienceSet):
            new = list(item.episodes)
        else:
            new = list(item)
        for k, episode in enumerate(new):
            if not isinstance(episode, Episode):
                raise TypeError(f"item {k} is a {type(episode).__name__}, expected an Episode")
            episode.validate()
        self.episodes.extend(new)

    def transitions(self) -> Transitions:
        """The compact buffer for :class:`thesis_lib.rcnfq.fit.FittedQ` (each frame once)."""
        if not self.episodes:
            raise ExperienceFormatError("the experience set is empty; collect an episode first")
        frames, s_idx, sp_idx = [], [], []
        offset = 0
        for e in self.episodes:
            frames.append(e.frames)
            steps = np.arange(e.n_steps, dtype=np.int64) + offset
            s_idx.append(steps)
            sp_idx.append(steps + 1)
            offset += len(e.frames)
        return Transitions(
            frames=np.concatenate(frames),
            state_index=np.concatenate(s_idx),
            actions=np.concatenate([e.actions for e in self.episodes]),
            rewards=np.concatenate([e.rewards for e in self.episodes]),
            next_index=np.concatenate(sp_idx),
        )

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Explicit ``(s, a, r, s')`` over all episodes; s, s' uint8 ``(N, 64, 64)`` copies."""
        parts = [e.to_arrays() for e in self.episodes]
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(4))  # type: ignore[return-value]

    def equals(self, other: ExperienceSet) -> bool:
        """Same episodes, exactly, and the same extras."""
        if len(self.episodes) != len(other.episodes) or set(self.extras) != set(other.extras):
            return False
        if not all(a.equals(b) for a, b in zip(self.episodes, other.episodes)):
            return False
        return all(
            np.array_equal(self.extras[k], other.extras[k], equal_nan=True) for k in self.extras
        )
