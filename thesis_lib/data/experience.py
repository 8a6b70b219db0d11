"""Experience tuples (s, a, r, s') of Chapter 8: in memory, on disk, and the 2016 layout.

Algorithm 3 (Section 4.3) stores every transition (s, a, r, s') of an episode in a
temporary buffer D~ and appends it to the replay buffer D. On the robot (Section
6.6, REFERENCE_NOTES.md) s' of one step is the s of the next step, so an episode of
N steps has only N + 1 distinct frames. This module therefore stores each episode
ONCE, as frames plus per-step arrays:

* :class:`Episode` -- one episode: ``frames`` uint8 ``(N + 1, 64, 64)`` (``frames[t]``
  is s_t and ``frames[t + 1]`` is s'_t), ``actions`` int64 ``(N,)`` in
  ``[0, n_actions)``, ``rewards`` float32 ``(N,)``, optional ``epsilon`` float32
  ``(N,)`` (the exploration probability in force at each step) and optional
  ``q_predicted`` float32 ``(N,)`` (the predicted Q of the greedy action, NaN where
  the action was random -- the 2016 ``q_predicted``).
* :class:`ExperienceSet` -- the replay buffer D: a list of episodes. ``append`` is
  all-or-nothing; :meth:`ExperienceSet.transitions` gives the compact
  :class:`Transitions` that :class:`thesis_lib.rcnfq.FittedQ` trains on, and
  :meth:`ExperienceSet.to_arrays` the explicit ``(s, a, r, s')`` arrays.

The kit's on-disk format (``data/experience_format.md``)
--------------------------------------------------------
A directory holding ``episode_000.npz``, ``episode_001.npz``, ... (numpy ``.npz``,
compressed, no pickled objects) with the arrays ``frames``, ``actions``,
``rewards`` and, when known, ``epsilon`` and ``q_predicted``; and a
``manifest.json``::

    {"format": "thesis-kit-experience", "format_version": 1,
     "generator": "...", "seed": 0, "created_utc": "...",
     "versions": {"python": ..., "numpy": ..., "thesis_lib": ...},
     "pixel_scaling": "uint8 gray levels 0..255 (networks apply (x - 128) / 128)",
     "frame_shape": [64, 64], "n_actions": 4,
     "action_names": ["forward", "backward", "left", "right"],
     "counts": {"episodes": E, "steps": N, "frames": N + E},
     "episodes": [{"file": "episode_000.npz", "sha256": "...", "n_steps": ...,
                   "n_frames": ..., "has_epsilon": true, "has_q_predicted": true}],
     "extras": {...}}

The manifest is written last, so a directory with a manifest is complete.
:func:`load_experience` checks every file's sha256 against it.

The 2016 layout
---------------
The published experiment code saved NumPy files ``D_s`` ``(N, 1, 64, 64)`` float32,
``D_a`` int32, ``D_r`` float32, ``D_s_prime`` like ``D_s``, and optionally
``episode_r_history`` and ``q_predicted`` (REFERENCE_NOTES.md).
:func:`load_2016_layout` reads them from a folder or a zip (such as the released
``experience_tuples.zip``, also with one top-level folder) and detects the pixel
scaling they carry (:data:`PIXEL_SCALINGS`); :func:`write_2016_layout` writes
them, plus two kit extras (``kit_episode_lengths.npy``, ``kit_epsilon.npy``) that
make the round trip kit -> 2016 -> kit exact. The meaning of
``episode_r_history`` is not documented; it is carried through untouched in
``ExperienceSet.extras``.

Every check raises :class:`ExperienceFormatError` naming the file, the array, the
index and what was expected. Nothing is ever truncated, padded or clipped.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import logging
import os
import platform
import shutil
import tempfile
import warnings
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

log = logging.getLogger(__name__)

FRAME_SHAPE = (64, 64)
"""Frames are 64x64 grayscale (Section 6.7)."""
N_ACTIONS = 4
ACTION_NAMES = ("forward", "backward", "left", "right")
"""Robot actions of Section 6.8, in id order."""

FORMAT_NAME = "thesis-kit-experience"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
KIT_PIXEL_SCALING = "uint8 gray levels 0..255 (networks apply (x - 128) / 128)"

PixelScaling = Literal["wrapped", "centered", "raw", "unit"]
PIXEL_SCALINGS: dict[str, str] = {
    "centered": "intended thesis scaling: (x - 128) / 128, in [-1, 1)",
    "wrapped": "2016 code: ((x - 128) mod 256) / 128, in [0, 2) with a jump at gray level 128",
    "raw": "gray levels 0..255 as floats",
    "unit": "x / 255, in [0, 1]",
}
"""Pixel scalings a 2016-layout float array may carry, and how each maps gray level x.

Detection prefers this order: data with every gray level >= 128 is the same
under centered and wrapped, and is reported as centered (the wrap did not
change it)."""

LAYOUT_2016_REQUIRED = ("D_s", "D_a", "D_r", "D_s_prime")
LAYOUT_2016_OPTIONAL = ("episode_r_history", "q_predicted")
KIT_EXTRAS_2016 = ("kit_episode_lengths", "kit_epsilon")


class ExperienceFormatError(ValueError):
    """Experience data that does not match the documented format."""


# ---------------------------------------------------------------------------
# In-memory types
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Transitions:
    """Compact replay buffer D for :class:`thesis_lib.rcnfq.FittedQ` (Algorithm 3).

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

    @classmethod
    def from_arrays(
        cls, states: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_states: np.ndarray
    ) -> Transitions:
        """Build from explicit uint8 ``(N, 64, 64)`` (or ``(N, 1, 64, 64)``) s and s' arrays."""
        s = _as_frames(states, "states")
        sp = _as_frames(next_states, "next_states")
        if len(s) != len(sp):
            raise ExperienceFormatError(f"states has {len(s)} frames but next_states {len(sp)}")
        n = len(s)
        return cls(
            frames=np.concatenate([s, sp]),
            state_index=np.arange(n, dtype=np.int64),
            actions=np.asarray(actions, dtype=np.int64),
            rewards=np.asarray(rewards, dtype=np.float32),
            next_index=np.arange(n, 2 * n, dtype=np.int64),
        )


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
        out = (actions < 0) | (actions >= self.n_actions)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise ExperienceFormatError(
                f"{where}: actions[{i}] = {actions[i]} is not an action id in "
                f"0..{self.n_actions - 1} ({', '.join(ACTION_NAMES[: self.n_actions])})"
            )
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
        """Exact equality of every array (NaN in ``q_predicted`` equals NaN)."""

        def same(x: np.ndarray | None, y: np.ndarray | None) -> bool:
            if x is None or y is None:
                return x is None and y is None
            return (
                x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
            )

        return all(
            same(getattr(self, n), getattr(other, n))
            for n in ("frames", "actions", "rewards", "epsilon", "q_predicted")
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
        """The compact buffer for :class:`thesis_lib.rcnfq.FittedQ` (each frame once)."""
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


# ---------------------------------------------------------------------------
# The kit format
# ---------------------------------------------------------------------------


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _versions() -> dict[str, str]:
    import thesis_lib

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "thesis_lib": thesis_lib.__version__,
    }


def write_experience(
    experience: ExperienceSet,
    directory: str | Path,
    *,
    generator: str,
    seed: int | None = None,
    overwrite: bool = False,
    extra_manifest: dict[str, Any] | None = None,
) -> Path:
    """Write ``experience`` in the kit format (module docstring); returns the manifest path.

    ``generator`` says what made the data (e.g. ``"RobotTrack-v0 random policy"``).
    Files are written into a temporary sibling directory which is renamed into
    place at the end, so a crash never leaves a half-written dataset.
    """
    directory = Path(directory)
    if directory.exists() and not overwrite:
        raise FileExistsError(f"{directory} already exists; pass overwrite=True to replace it")
    if not experience.episodes:
        raise ExperienceFormatError("refusing to write an empty experience set")
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    try:
        entries = []
        for k, episode in enumerate(experience.episodes):
            name = f"episode_{k:03d}.npz"
            arrays = {
                "frames": episode.frames,
                "actions": episode.actions,
                "rewards": episode.rewards,
            }
            if episode.epsilon is not None:
                arrays["epsilon"] = episode.epsilon
            if episode.q_predicted is not None:
                arrays["q_predicted"] = episode.q_predicted
            np.savez_compressed(tmp / name, **arrays)
            entries.append(
                {
                    "file": name,
                    "sha256": _sha256(tmp / name),
                    "n_steps": episode.n_steps,
                    "n_frames": len(episode.frames),
                    "has_epsilon": episode.epsilon is not None,
                    "has_q_predicted": episode.q_predicted is not None,
                }
            )
        extras = {}
        for key, value in experience.extras.items():
            name = f"extra_{key}.npy"
            np.save(tmp / name, np.asarray(value), allow_pickle=False)
            extras[key] = {"file": name, "sha256": _sha256(tmp / name)}
        manifest = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "generator": generator,
            "seed": seed,
            "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "versions": _versions(),
            "pixel_scaling": KIT_PIXEL_SCALING,
            "loaded_from_scaling": experience.pixel_scaling,
            "frame_shape": list(FRAME_SHAPE),
            "n_actions": experience.episodes[0].n_actions,
            "action_names": list(ACTION_NAMES),
            "counts": {
                "episodes": experience.n_episodes,
                "steps": len(experience),
                "frames": sum(len(e.frames) for e in experience.episodes),
            },
            "episodes": entries,
            "extras": extras,
        }
        manifest.update(extra_manifest or {})
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700; a dataset is meant to be shared
        if directory.exists():
            shutil.rmtree(directory)
        os.replace(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory / MANIFEST


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as exc:  # zipfile/format errors: say which file
        raise ExperienceFormatError(f"{path}: cannot read as a .npz archive ({exc})") from exc


def load_experience(directory: str | Path, verify: bool = True) -> ExperienceSet:
    """Load a kit-format directory (see module docstring), checking sha256 and counts."""
    directory = Path(directory)
    manifest_path = directory / MANIFEST
    if not manifest_path.is_file():
        raise ExperienceFormatError(
            f"{manifest_path} is missing; a kit experience directory has a manifest.json "
            "(for the 2016 D_s/D_a/... files use load_2016_layout)"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise ExperienceFormatError(f"{manifest_path}: not valid JSON ({exc})") from exc
    if manifest.get("format") != FORMAT_NAME or manifest.get("format_version") != FORMAT_VERSION:
        raise ExperienceFormatError(
            f"{manifest_path}: format is {manifest.get('format')!r} version "
            f"{manifest.get('format_version')!r}, expected {FORMAT_NAME!r} version {FORMAT_VERSION}"
        )
    n_actions = int(manifest.get("n_actions", N_ACTIONS))
    episodes = []
    for entry in manifest["episodes"]:
        path = directory / entry["file"]
        if not path.is_file():
            raise ExperienceFormatError(f"{path}: listed in {manifest_path} but missing")
        if verify and _sha256(path) != entry["sha256"]:
            raise ExperienceFormatError(
                f"{path}: sha256 does not match {manifest_path}; the file was changed or "
                "damaged after it was written"
            )
        arrays = _load_npz(path)
        for key in ("frames", "actions", "rewards"):
            if key not in arrays:
                raise ExperienceFormatError(f"{path}: array {key!r} is missing")
        unknown = set(arrays) - {"frames", "actions", "rewards", "epsilon", "q_predicted"}
        if unknown:
            raise ExperienceFormatError(f"{path}: unexpected arrays {sorted(unknown)}")
        episode = Episode(
            frames=arrays["frames"],
            actions=arrays["actions"],
            rewards=arrays["rewards"],
            epsilon=arrays.get("epsilon"),
            q_predicted=arrays.get("q_predicted"),
            source=str(path),
            n_actions=n_actions,
        )
        if episode.n_steps != entry["n_steps"]:
            raise ExperienceFormatError(
                f"{path}: holds {episode.n_steps} steps but the manifest says {entry['n_steps']}"
            )
        episodes.append(episode)
    extras = {}
    for key, entry in manifest.get("extras", {}).items():
        path = directory / entry["file"]
        if verify and _sha256(path) != entry["sha256"]:
            raise ExperienceFormatError(f"{path}: sha256 does not match {manifest_path}")
        extras[key] = np.load(path, allow_pickle=False)
    result = ExperienceSet(episodes, pixel_scaling="uint8", extras=extras)
    expected = manifest["counts"]["steps"]
    if len(result) != expected:
        raise ExperienceFormatError(
            f"{manifest_path}: counts.steps is {expected} but the episodes hold {len(result)}"
        )
    return result


# ---------------------------------------------------------------------------
# Pixel scalings of the 2016 layout
# ---------------------------------------------------------------------------


def encode_pixels(frames: np.ndarray, scaling: str) -> np.ndarray:
    """uint8 gray levels -> float32 in the given scaling (:data:`PIXEL_SCALINGS`)."""
    x = np.asarray(frames, dtype=np.uint8)
    if scaling == "wrapped":
        return (x - np.uint8(128)).astype(np.float32) / np.float32(128)  # uint8 wraps, like 2016
    if scaling == "centered":
        return (x.astype(np.float32) - np.float32(128)) / np.float32(128)
    if scaling == "raw":
        return x.astype(np.float32)
    if scaling == "unit":
        return x.astype(np.float32) / np.float32(255)
    raise ValueError(f"unknown pixel scaling {scaling!r}; known: {', '.join(PIXEL_SCALINGS)}")


_GRID: dict[str, tuple[float, float]] = {
    # scaling: (multiplier m, offset c) with m * v + c = an integer k in 0..255
    "wrapped": (128.0, 0.0),
    "centered": (128.0, 128.0),
    "raw": (1.0, 0.0),
    "unit": (255.0, 0.0),
}
GRID_TOLERANCE = 1e-3
"""How far (in gray levels) a stored value may sit from an exact gray level.

float32 rounding of x / 255 is about 1e-5 gray levels; anything further off is not
data in that scaling, and is refused rather than rounded."""
_CHUNK = 1024


def decode_pixels(values: np.ndarray, scaling: str) -> np.ndarray | None:
    """Invert :func:`encode_pixels` exactly; ``None`` if ``values`` are not in that scaling.

    For each scaling m v + c is a gray-level index k in 0..255 (m = 128 and c = 0
    for wrapped, since v = ((x - 128) mod 256) / 128, giving x = (k + 128) mod 256;
    m = 128, c = 128 for centered, x = k; m = 1 for raw; m = 255 for unit). Every
    value must lie within :data:`GRID_TOLERANCE` of an integer k in 0..255, so
    off-grid or out-of-range data is never rounded or clipped into gray levels.
    Works in chunks of frames, so large arrays need little extra memory.
    """
    if scaling not in _GRID:
        raise ValueError(f"unknown pixel scaling {scaling!r}; known: {', '.join(PIXEL_SCALINGS)}")
    m, c = _GRID[scaling]
    values = np.asarray(values)
    out = np.empty(values.shape, dtype=np.uint8)
    flat_in = values.reshape(len(values), -1) if values.ndim else values.reshape(1, 1)
    flat_out = out.reshape(flat_in.shape)
    for i in range(0, len(flat_in), _CHUNK):
        k_real = flat_in[i : i + _CHUNK].astype(np.float64) * m + c
        k = np.rint(k_real)
        if k.min() < 0 or k.max() > 255 or np.abs(k_real - k).max() > GRID_TOLERANCE:
            return None
        k = k.astype(np.int64)
        flat_out[i : i + _CHUNK] = (k + 128) % 256 if scaling == "wrapped" else k
    return out


def matching_pixel_scalings(values: np.ndarray, where: str) -> tuple[list[str], np.ndarray]:
    """Every scaling that explains ``values``, and the uint8 frames they decode to.

    Wrapped and centered data coincide (and decode to the same gray levels) when
    every pixel is at least 128, so several names can match; they must then all
    decode to the same frames. If two scalings decode to different frames, or
    none fits, it is an error: pass ``pixel_scaling=`` explicitly.
    """
    values = np.asarray(values)
    if values.dtype == np.uint8:
        return ["raw"], values
    if not np.issubdtype(values.dtype, np.floating):
        raise ExperienceFormatError(f"{where}: expected float pixels, got dtype {values.dtype}")
    _check_finite(values, where, Path(where).stem)
    matches: list[tuple[str, np.ndarray]] = []
    for name in PIXEL_SCALINGS:
        decoded = decode_pixels(values, name)
        if decoded is not None:
            matches.append((name, decoded))
    if not matches:
        raise ExperienceFormatError(
            f"{where}: unknown pixel scaling (values in [{values.min():.6g}, {values.max():.6g}] "
            f"fit none of: " + "; ".join(f"{k}: {d}" for k, d in PIXEL_SCALINGS.items()) + ")"
        )
    if len({m[1].tobytes() for m in matches}) > 1:
        names = ", ".join(m[0] for m in matches)
        raise ExperienceFormatError(
            f"{where}: pixel scaling is ambiguous ({names} all fit but give different images); "
            "pass pixel_scaling= to say which one the data carries"
        )
    return [m[0] for m in matches], matches[0][1]


def detect_pixel_scaling(values: np.ndarray, where: str = "<array>") -> tuple[str, np.ndarray]:
    """The scaling of ``values`` (first match in :data:`PIXEL_SCALINGS` order) and its frames."""
    names, decoded = matching_pixel_scalings(values, where)
    return names[0], decoded


# ---------------------------------------------------------------------------
# The 2016 layout
# ---------------------------------------------------------------------------


class _Source:
    """A folder or a zip of ``.npy`` files, possibly under one top-level folder."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.is_zip = path.is_file() and zipfile.is_zipfile(path)
        if not self.is_zip and not path.is_dir():
            raise ExperienceFormatError(
                f"{path}: not a folder or a zip archive of the 2016 .npy files "
                f"({', '.join(LAYOUT_2016_REQUIRED)})"
            )
        if self.is_zip:
            with zipfile.ZipFile(path) as archive:
                names = [
                    n for n in archive.namelist() if n.endswith(".npy") and "__MACOSX" not in n
                ]
        else:
            names = [str(p.relative_to(path)) for p in path.rglob("*.npy")]
        self.files: dict[str, str] = {}
        for name in names:
            stem = Path(name).stem
            if stem in self.files:
                raise ExperienceFormatError(
                    f"{path}: two files are named {stem}.npy ({self.files[stem]} and {name}); "
                    "keep one data set per folder or zip"
                )
            self.files[stem] = name

    def where(self, stem: str) -> str:
        return (
            f"{self.path}::{self.files[stem]}" if self.is_zip else str(self.path / self.files[stem])
        )

    def load(self, stem: str) -> np.ndarray:
        try:
            if self.is_zip:
                with zipfile.ZipFile(self.path) as archive:
                    return np.load(io.BytesIO(archive.read(self.files[stem])), allow_pickle=False)
            return np.load(self.path / self.files[stem], allow_pickle=False)
        except Exception as exc:
            raise ExperienceFormatError(f"{self.where(stem)}: cannot read as .npy ({exc})") from exc


def _frames_2016(
    array: np.ndarray, where: str, n: int, scaling: str | None
) -> tuple[list[str], np.ndarray]:
    if array.shape != (n, 1, *FRAME_SHAPE):
        raise ExperienceFormatError(
            f"{where}: shape {array.shape}, expected ({n}, 1, 64, 64) (N tuples, 1 channel, 64x64)"
        )
    if scaling is None:
        return matching_pixel_scalings(array, where)
    if not np.issubdtype(array.dtype, np.floating):
        raise ExperienceFormatError(f"{where}: expected float pixels, got dtype {array.dtype}")
    _check_finite(array, where, Path(where).stem)
    decoded = decode_pixels(array, scaling)
    if decoded is None:
        raise ExperienceFormatError(
            f"{where}: values are not in the {scaling!r} scaling ({PIXEL_SCALINGS[scaling]})"
        )
    return [scaling], decoded


def load_2016_layout(
    path: str | Path,
    *,
    pixel_scaling: str | None = None,
    episode_length: int | None = None,
    n_actions: int = N_ACTIONS,
) -> ExperienceSet:
    """Load the 2016 ``D_s``/``D_a``/``D_r``/``D_s_prime`` files from a folder or zip.

    Episode boundaries: taken from ``kit_episode_lengths.npy`` when present (the
    kit's writer adds it), else from ``episode_length`` (every block of that many
    tuples is one episode, e.g. 5000 in Section 8.3.1), else inferred wherever
    ``D_s_prime[t]`` differs from ``D_s[t + 1]``. Within an episode s'_t must equal
    s_{t+1}; a mismatch is an error naming the index.

    The detected scaling is in the returned set's ``pixel_scaling`` and is logged;
    data in the 2016 wrapped scaling also raises a ``UserWarning``, since it was
    inverted back to gray levels.
    """
    source = _Source(Path(path))
    missing = [k for k in LAYOUT_2016_REQUIRED if k not in source.files]
    if missing:
        raise ExperienceFormatError(
            f"{path}: missing {', '.join(m + '.npy' for m in missing)} "
            f"(found: {', '.join(sorted(source.files)) or 'no .npy files'})"
        )
    if pixel_scaling is not None and pixel_scaling not in PIXEL_SCALINGS:
        raise ValueError(
            f"pixel_scaling must be one of {list(PIXEL_SCALINGS)}, got {pixel_scaling!r}"
        )
    actions = source.load("D_a")
    n = len(actions) if actions.ndim else 0
    for stem, shape in (("D_a", (n,)), ("D_r", (n,))):
        arr = actions if stem == "D_a" else source.load("D_r")
        if arr.shape != shape or n == 0:
            raise ExperienceFormatError(
                f"{source.where(stem)}: shape {arr.shape}, expected ({n},) with N >= 1 "
                f"(one entry per tuple, N = len(D_a))"
            )
    if not np.issubdtype(actions.dtype, np.integer):
        raise ExperienceFormatError(
            f"{source.where('D_a')}: actions must be integer ids, got dtype {actions.dtype}"
        )
    out = (actions < 0) | (actions >= n_actions)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise ExperienceFormatError(
            f"{source.where('D_a')}: D_a[{i}] = {actions[i]} is not an action id in "
            f"0..{n_actions - 1} ({', '.join(ACTION_NAMES[:n_actions])})"
        )
    rewards = source.load("D_r")
    if not np.issubdtype(rewards.dtype, np.floating) and not np.issubdtype(
        rewards.dtype, np.integer
    ):
        raise ExperienceFormatError(
            f"{source.where('D_r')}: rewards must be numbers, got {rewards.dtype}"
        )
    _check_finite(rewards.astype(np.float64), source.where("D_r"), "D_r")
    names_s, s = _frames_2016(source.load("D_s"), source.where("D_s"), n, pixel_scaling)
    names_sp, sp = _frames_2016(
        source.load("D_s_prime"), source.where("D_s_prime"), n, pixel_scaling
    )
    common = [name for name in names_s if name in names_sp]
    if not common:
        raise ExperienceFormatError(
            f"{path}: D_s carries the {names_s[0]!r} scaling but D_s_prime the {names_sp[0]!r} "
            "scaling; both must use the same one"
        )
    scaling = common[0]
    s, sp = s[:, 0], sp[:, 0]
    q_predicted = source.load("q_predicted") if "q_predicted" in source.files else None
    if q_predicted is not None and q_predicted.shape != (n,):
        raise ExperienceFormatError(
            f"{source.where('q_predicted')}: shape {q_predicted.shape}, expected ({n},)"
        )
    epsilon = source.load("kit_epsilon") if "kit_epsilon" in source.files else None
    if epsilon is not None and epsilon.shape != (n,):
        raise ExperienceFormatError(
            f"{source.where('kit_epsilon')}: shape {epsilon.shape}, expected ({n},)"
        )
    lengths = _episode_lengths(source, s, sp, n, episode_length)
    episodes = []
    start = 0
    for k, length in enumerate(lengths):
        stop = start + length
        jump = np.flatnonzero(np.any(sp[start : stop - 1] != s[start + 1 : stop], axis=(1, 2)))
        if len(jump):
            t = start + int(jump[0])
            raise ExperienceFormatError(
                f"{source.where('D_s_prime')}: D_s_prime[{t}] differs from D_s[{t + 1}] inside "
                f"episode {k} (tuples {start}..{stop - 1}); within an episode s' must be the next s"
            )
        episodes.append(
            Episode(
                frames=np.concatenate([s[start : start + 1], sp[start:stop]]),
                actions=actions[start:stop],
                rewards=rewards[start:stop],
                epsilon=None if epsilon is None else epsilon[start:stop],
                q_predicted=None if q_predicted is None else q_predicted[start:stop],
                source=f"{path} (episode {k}, tuples {start}..{stop - 1})",
                n_actions=n_actions,
            )
        )
        start = stop
    extras = {}
    if "episode_r_history" in source.files:
        extras["episode_r_history"] = source.load("episode_r_history")
    message = f"{path}: pixels carry the {scaling!r} scaling ({PIXEL_SCALINGS[scaling]}); " + (
        "converted to uint8 gray levels exactly"
    )
    log.info(message)
    if scaling == "wrapped":
        warnings.warn(
            message + ". This is the 2016 code's uint8 wrap-around.", UserWarning, stacklevel=2
        )
    return ExperienceSet(episodes, pixel_scaling=scaling, extras=extras)


def _episode_lengths(
    source: _Source, s: np.ndarray, sp: np.ndarray, n: int, episode_length: int | None
) -> list[int]:
    if "kit_episode_lengths" in source.files:
        lengths = source.load("kit_episode_lengths")
        where = source.where("kit_episode_lengths")
        if lengths.ndim != 1 or not np.issubdtype(lengths.dtype, np.integer) or np.any(lengths < 1):
            raise ExperienceFormatError(
                f"{where}: expected a 1-D array of positive episode lengths"
            )
        if int(lengths.sum()) != n:
            raise ExperienceFormatError(
                f"{where}: lengths sum to {int(lengths.sum())}, expected {n} tuples"
            )
        return [int(x) for x in lengths]
    if episode_length is not None:
        if episode_length < 1:
            raise ValueError(f"episode_length must be positive, got {episode_length}")
        if n % episode_length:
            raise ExperienceFormatError(
                f"{source.path}: {n} tuples are not a whole number of episodes of {episode_length}"
            )
        return [episode_length] * (n // episode_length)
    breaks = np.flatnonzero(np.any(sp[:-1] != s[1:], axis=(1, 2))) + 1
    bounds = [0, *breaks.tolist(), n]
    lengths = [b - a for a, b in itertools.pairwise(bounds)]
    log.info(
        "%s: no episode lengths given; found %d episode(s) from s'/s continuity",
        source.path,
        len(lengths),
    )
    return lengths


def write_2016_layout(
    experience: ExperienceSet,
    path: str | Path,
    *,
    pixel_scaling: str = "centered",
    overwrite: bool = False,
) -> Path:
    """Write the 2016 layout (folder, or a zip when ``path`` ends in ``.zip``).

    ``D_s``/``D_s_prime`` are float32 ``(N, 1, 64, 64)`` in ``pixel_scaling``
    (``"wrapped"`` reproduces what the 2016 code saved). ``q_predicted`` is written
    when every episode has it (NaN where random) and ``episode_r_history`` when it
    is in ``experience.extras``. The kit extras ``kit_episode_lengths`` and
    ``kit_epsilon`` make :func:`load_2016_layout` give back the same episodes.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it")
    if not experience.episodes:
        raise ExperienceFormatError("refusing to write an empty experience set")
    s, a, r, sp = experience.to_arrays()
    arrays = {
        "D_s": encode_pixels(s, pixel_scaling)[:, None],
        "D_a": a.astype(np.int32),
        "D_r": r.astype(np.float32),
        "D_s_prime": encode_pixels(sp, pixel_scaling)[:, None],
        "kit_episode_lengths": np.array([e.n_steps for e in experience.episodes], dtype=np.int64),
    }
    if all(e.q_predicted is not None for e in experience.episodes):
        arrays["q_predicted"] = np.concatenate([e.q_predicted for e in experience.episodes])
    if all(e.epsilon is not None for e in experience.episodes):
        arrays["kit_epsilon"] = np.concatenate([e.epsilon for e in experience.episodes])
    if "episode_r_history" in experience.extras:
        arrays["episode_r_history"] = np.asarray(experience.extras["episode_r_history"])
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".zip":
        tmp = path.with_name(f".{path.name}.tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name, value in arrays.items():
                buffer = io.BytesIO()
                np.save(buffer, value, allow_pickle=False)
                archive.writestr(f"{path.stem}/{name}.npy", buffer.getvalue())
        os.replace(tmp, path)
    else:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        for name, value in arrays.items():
            np.save(tmp / f"{name}.npy", value, allow_pickle=False)
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    return path
