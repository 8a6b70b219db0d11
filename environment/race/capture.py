"""Capture the CNN training set of Section 7.2: 20 images per track, 40 in all.

As in the thesis, a built-in driver (:class:`~environment.race.driver.PurePursuitDriver`,
steering from the true state) drives each of the two mirror-image tracks while
frames are captured. The 20 frames of a track are taken where the car passes
20 arc lengths spread evenly over one lap (``2 m + k * lap / 20``), so the set
holds the straights, the left and right turns of several radii, the kerbs and
the landmarks on the horizon. Everything is deterministic: rerunning the
script rewrites byte-identical PNGs.

Run ``python -m environment.race.capture [out_dir]`` (default
``data/training_images``); files are ``track_a_00.png`` ... ``track_b_19.png``,
64x64 8-bit grayscale.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from environment.race.driver import PurePursuitDriver
from environment.race.simulator import RaceBatch, RaceConfig

TRACKS = ("track_a", "track_b")
IMAGES_PER_TRACK = 20
FIRST_ARC_LENGTH = 2.0  # metres past the starting line


def capture_training_images(
    tracks=TRACKS, per_track: int = IMAGES_PER_TRACK, config: RaceConfig | None = None
) -> dict[str, np.ndarray]:
    """Drive one lap of each track with the built-in driver; return ``{name: (64, 64) uint8}``.

    Names are ``<track>_<k:02d>``. The frame of image k is the first control
    step at which the car has travelled ``2 m + k * lap / per_track``.
    """
    config = config or RaceConfig()
    batch = RaceBatch(list(tracks), config)
    driver = PurePursuitDriver()
    lap = np.array([t.length for t in batch.tracks])[batch.track_index]
    targets = FIRST_ARC_LENGTH + np.arange(per_track)[None, :] * (lap[:, None] / per_track)
    taken = np.zeros((len(tracks), per_track), dtype=bool)
    images: dict[str, np.ndarray] = {}
    max_steps = int(2 * lap.max() / (2.0 / 3.6) / config.control_dt)  # generous: 2 laps at 2 km/h
    obs = batch.observe()
    for _ in range(max_steps):
        distance = batch.signals()["distance"]
        due = (~taken) & (distance[:, None] >= targets)
        for car, k in zip(*np.nonzero(due)):
            images[f"{tracks[car]}_{k:02d}"] = obs[car].copy()
        taken |= due
        if taken.all():
            break
        obs, _ = batch.step(driver.act(batch))
    if not taken.all():
        raise RuntimeError(
            f"the built-in driver did not reach every capture point: {taken.sum()} taken"
        )
    return dict(sorted(images.items()))


def save_training_images(out_dir: Path | str = Path("data/training_images")) -> list[Path]:
    """Capture the 40 images and write them as PNGs into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, image in capture_training_images().items():
        path = out_dir / f"{name}.png"
        Image.fromarray(image, mode="L").save(path, optimize=False)
        paths.append(path)
    return paths


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("data/training_images")
    written = save_training_images(target)
    print(f"wrote {len(written)} images to {target}")
