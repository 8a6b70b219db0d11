"""The kit's on-disk format for experience tuples (``data/experience_format.md``).

A directory holding ``episode_000.npz``, ``episode_001.npz``, ... (numpy ``.npz``,
compressed, no pickled objects) with the arrays ``frames``, ``actions``,
``rewards`` and, when known, ``epsilon``, ``q_predicted`` and ``q_taken`` (the fields
of :class:`~thesis_lib.data.episodes.Episode`; ``q_taken`` is new, so files written
before it existed simply lack it and still load); and a ``manifest.json``::

    {"format": "thesis-kit-experience", "format_version": 1,
     "generator": "...", "seed": 0, "created_utc": "...",
     "versions": {"python": ..., "numpy": ..., "thesis_lib": ...},
     "pixel_scaling": "uint8 gray levels 0..255 (networks apply (x - 128) / 128)",
     "frame_shape": [64, 64], "n_actions": 4,
     "action_names": ["forward", "backward", "left", "right"],
     "counts": {"episodes": E, "steps": N, "frames": N + E},
     "episodes": [{"file": "episode_000.npz", "sha256": "...", "n_steps": ...,
                   "n_frames": ..., "has_epsilon": true, "has_q_predicted": true,
                   "has_q_taken": true}],
     "extras": {...}}

The manifest is written last, so a directory with a manifest is complete.
:func:`load_experience` checks every file's sha256 against it.
"""

from __future__ import annotations

import hashlib
import json
import platform
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

import thesis_lib
from environment.robot.robot import ACTION_NAMES, N_ACTIONS
from thesis_lib.common.files import atomic_dir
from thesis_lib.data.episodes import FRAME_SHAPE, Episode, ExperienceFormatError, ExperienceSet

FORMAT_NAME = "thesis-kit-experience"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
KIT_PIXEL_SCALING = "uint8 gray levels 0..255 (networks apply (x - 128) / 128)"
OPTIONAL_ARRAYS = ("epsilon", "q_predicted", "q_taken")


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _versions() -> dict[str, str]:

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
    with atomic_dir(directory) as tmp:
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
            if episode.q_taken is not None:
                arrays["q_taken"] = episode.q_taken
            np.savez_compressed(tmp / name, **arrays)
            entries.append(
                {
                    "file": name,
                    "sha256": _sha256(tmp / name),
                    "n_steps": episode.n_steps,
                    "n_frames": len(episode.frames),
                    "has_epsilon": episode.epsilon is not None,
                    "has_q_predicted": episode.q_predicted is not None,
                    "has_q_taken": episode.q_taken is not None,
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
        unknown = set(arrays) - {"frames", "actions", "rewards", *OPTIONAL_ARRAYS}
        if unknown:
            raise ExperienceFormatError(f"{path}: unexpected arrays {sorted(unknown)}")
        episode = Episode(
            frames=arrays["frames"],
            actions=arrays["actions"],
            rewards=arrays["rewards"],
            epsilon=arrays.get("epsilon"),
            q_predicted=arrays.get("q_predicted"),
            q_taken=arrays.get("q_taken"),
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
