"""The thesis's 2016 layout of experience tuples, and the pixel scalings it may carry.

The published experiment code saved NumPy files ``D_s`` ``(N, 1, 64, 64)`` float32,
``D_a`` int32, ``D_r`` float32, ``D_s_prime`` like ``D_s``, and optionally
``episode_r_history`` and ``q_predicted`` (the 2016 code; README).
:func:`load_2016_layout` reads them from a folder or a zip (such as the released
``experience_tuples.zip``, also with one top-level folder) and detects the pixel
scaling they carry (:data:`PIXEL_SCALINGS`); :func:`write_2016_layout` writes
them, plus three kit extras (``kit_episode_lengths.npy``, ``kit_epsilon.npy``,
``kit_q_taken.npy``) that make the round trip kit -> 2016 -> kit exact.

**The Q of random steps.** The 2016 code saved ``q_predicted`` only: the Q of each
greedy action, NaN where the action was random. Table 8.5 as the thesis computed it
needs the Q of the action taken on every step, random ones too (the kit's
``q_taken``), and that is not in the 2016 files. Data in this layout from anywhere
but the kit's writer therefore loads with ``q_taken = None``: its Table 8.5 has the
greedy-only columns and NaN in the all-steps ones
(:func:`thesis_lib.rcnfq.summaries.q_prediction_summary`). Nothing is guessed: a
random step's Q cannot be recovered without the network that acted. The meaning of
``episode_r_history`` is not documented; it is carried through untouched in
``ExperienceSet.extras``.
"""

from __future__ import annotations

import io
import itertools
import logging
import warnings
import zipfile
from pathlib import Path
from typing import Literal

import numpy as np

from environment.robot.robot import N_ACTIONS
from thesis_lib.common.files import atomic_dir, atomic_file
from thesis_lib.data.episodes import (
    FRAME_SHAPE,
    Episode,
    ExperienceFormatError,
    ExperienceSet,
    _check_finite,
    check_action_ids,
)

log = logging.getLogger(__name__)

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
KIT_EXTRAS_2016 = ("kit_episode_lengths", "kit_epsilon", "kit_q_taken")


# ---------------------------------------------------------------------------
# Pixel scalings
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
# The layout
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
    actions, rewards = _actions_and_rewards(source, n_actions)
    n = len(actions)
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
    q_predicted = _per_tuple(source, "q_predicted", n)
    epsilon = _per_tuple(source, "kit_epsilon", n)
    q_taken = _per_tuple(source, "kit_q_taken", n)
    lengths = _episode_lengths(source, s, sp, n, episode_length)
    per_step = {"epsilon": epsilon, "q_predicted": q_predicted, "q_taken": q_taken}
    episodes = _episodes(source, path, s, sp, actions, rewards, lengths, per_step, n_actions)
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


def _actions_and_rewards(source: _Source, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
    """``D_a`` and ``D_r``, checked: one integer action id and one finite number per tuple."""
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
    check_action_ids(actions, n_actions, source.where("D_a"), "D_a")
    rewards = source.load("D_r")
    if not np.issubdtype(rewards.dtype, np.floating) and not np.issubdtype(
        rewards.dtype, np.integer
    ):
        raise ExperienceFormatError(
            f"{source.where('D_r')}: rewards must be numbers, got {rewards.dtype}"
        )
    _check_finite(rewards.astype(np.float64), source.where("D_r"), "D_r")
    return actions, rewards


def _per_tuple(source: _Source, stem: str, n: int) -> np.ndarray | None:
    """An optional per-tuple array (``q_predicted``, ``kit_epsilon``, ``kit_q_taken``), or
    None when absent."""
    if stem not in source.files:
        return None
    values = source.load(stem)
    if values.shape != (n,):
        raise ExperienceFormatError(f"{source.where(stem)}: shape {values.shape}, expected ({n},)")
    return values


def _episodes(source, path, s, sp, actions, rewards, lengths, per_step, n_actions):
    """The tuples cut into episodes of ``lengths``; within one, s'_t must be s_{t+1}.
    ``per_step`` maps an optional Episode field (``epsilon``, ``q_predicted``, ``q_taken``)
    to its array over all tuples, or None."""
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
                **{k: None if v is None else v[start:stop] for k, v in per_step.items()},
                source=f"{path} (episode {k}, tuples {start}..{stop - 1})",
                n_actions=n_actions,
            )
        )
        start = stop
    return episodes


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
    is in ``experience.extras``. The kit extras ``kit_episode_lengths``,
    ``kit_epsilon`` and ``kit_q_taken`` (each when every episode has it) make
    :func:`load_2016_layout` give back the same episodes.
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
    if all(e.q_taken is not None for e in experience.episodes):
        arrays["kit_q_taken"] = np.concatenate([e.q_taken for e in experience.episodes])
    if "episode_r_history" in experience.extras:
        arrays["episode_r_history"] = np.asarray(experience.extras["episode_r_history"])
    if path.suffix == ".zip":
        with (
            atomic_file(path, tmp_name=f".{path.name}.tmp") as tmp,
            zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive,
        ):
            for name, value in arrays.items():
                buffer = io.BytesIO()
                np.save(buffer, value, allow_pickle=False)
                archive.writestr(f"{path.stem}/{name}.npy", buffer.getvalue())
    else:
        with atomic_dir(path) as tmp:
            for name, value in arrays.items():
                np.save(tmp / f"{name}.npy", value, allow_pickle=False)
    return path
