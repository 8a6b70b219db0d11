"""The compressor's training images of Section 7.2.

The thesis drove a built-in controller around each of the two tracks and picked
20 representative images per track: 40 grayscale 64x64 images. The kit's race
simulator regenerates such a set into ``data/training_images/`` (PNG files named
like ``track_a_00.png`` ... ``track_b_19.png``); :func:`training_images` loads
it, or a user's own folder or ``.zip`` of PNGs (for example the thesis's
released ``training_images.zip``).

Nothing is changed in silence: images of another size are only resized when
``resize=(64, 64)`` is passed, colour images only converted when
``grayscale=True`` is passed, and a set of the wrong size is an error unless
``expected_count=None``.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

from thesis_lib.paths import TRAINING_IMAGES_DIR

IMAGE_SIZE = (64, 64)
"""(height, width) of every image the compressor reads (Table 7.1)."""

EXPECTED_COUNT = 40
"""20 images from each of the two tracks (Section 7.2)."""

_GRAY_MODES = ("L", "I;16", "I", "1")


def _sources(location: Path) -> list[tuple[str, bytes]]:
    """(name, PNG bytes) of every PNG in a folder or zip, sorted by name."""
    if not location.exists():
        raise FileNotFoundError(
            f"training-image location {location} does not exist. The kit's images are written "
            "by the race simulator into data/training_images/; otherwise pass the folder or "
            ".zip holding your own 64x64 grayscale PNGs."
        )
    if location.is_dir():
        files = sorted(p for p in location.iterdir() if p.suffix.lower() == ".png")
        return [(p.name, p.read_bytes()) for p in files]
    if zipfile.is_zipfile(location):
        with zipfile.ZipFile(location) as archive:
            names = sorted(
                n
                for n in archive.namelist()
                if n.lower().endswith(".png") and not n.startswith("__MACOSX/")
            )
            return [(n, archive.read(n)) for n in names]
    raise ValueError(f"{location} is neither a folder nor a .zip archive of PNG images")


def _decode(
    name: str, data: bytes, where: Path, resize: tuple[int, int] | None, grayscale: bool
) -> np.ndarray:
    try:
        image = Image.open(io.BytesIO(data))
        image.load()
    except OSError as exc:
        raise ValueError(f"{where}/{name} is not a readable image: {exc}") from exc
    if image.mode not in _GRAY_MODES:
        if not grayscale:
            raise ValueError(
                f"{where}/{name} has colour mode {image.mode!r}, but the compressor reads "
                "grayscale images; pass grayscale=True to convert them (ITU-R 601-2 luma)"
            )
        image = image.convert("L")
    elif image.mode != "L":
        image = image.convert("L")
    size_hw = (image.height, image.width)
    if resize is not None:
        if size_hw != tuple(resize):
            image = image.resize((resize[1], resize[0]), Image.Resampling.BILINEAR)
    elif size_hw != IMAGE_SIZE:
        raise ValueError(
            f"{where}/{name} is {size_hw[1]}x{size_hw[0]} (width x height), expected "
            f"{IMAGE_SIZE[1]}x{IMAGE_SIZE[0]}; pass resize=(64, 64) to resize on loading"
        )
    return np.asarray(image, dtype=np.uint8)


def training_images(
    folder: str | Path | None = None,
    resize: tuple[int, int] | None = None,
    grayscale: bool = False,
    expected_count: int | None = EXPECTED_COUNT,
    return_names: bool = False,
) -> np.ndarray | tuple[np.ndarray, list[str]]:
    """Load the training images of Section 7.2 as a ``(40, 64, 64)`` uint8 array.

    Args:
        folder: a folder or ``.zip`` of PNG files; default ``data/training_images/``.
            Files are read in name order.
        resize: ``(height, width)`` to resize every image to (bilinear); by default
            an image that is not 64x64 is an error.
        grayscale: convert colour images to grayscale; by default a colour image
            is an error.
        expected_count: how many images the set must hold (40 by default);
            ``None`` accepts any non-zero number.
        return_names: also return the file names (in the array's order).

    Raises:
        FileNotFoundError: the folder or zip does not exist.
        ValueError: no PNGs, the wrong number of them, or an image of the wrong
            size or colour mode (the message names the file).
    """
    location = Path(folder) if folder is not None else TRAINING_IMAGES_DIR
    sources = _sources(location)
    if not sources:
        raise ValueError(f"{location} holds no .png images")
    if expected_count is not None and len(sources) != expected_count:
        raise ValueError(
            f"{location} holds {len(sources)} PNG images, expected {expected_count} "
            "(20 per track, Section 7.2); pass expected_count=None to load any number"
        )
    images = np.stack([_decode(n, d, location, resize, grayscale) for n, d in sources])
    names = [Path(n).name for n, _ in sources]
    return (images, names) if return_names else images


def training_images_or_stand_ins(
    folder: str | Path | None = None, seed: int = 0
) -> tuple[np.ndarray, list[str], str]:
    """The training images of Section 7.2 with their names and where they came from.

    ``folder`` None loads ``data/training_images/``; when that set is missing, 40
    :func:`synthetic_road_images` (``seed``) named ``track_a_00.png`` ... ``track_b_19.png``
    take its place, and a NOTE says so. A ``folder`` you named must exist: it has no
    stand-in, and its ``FileNotFoundError`` is raised. Returns ``(images, names, source)``.
    """
    try:
        images, names = training_images(folder, return_names=True)
    except FileNotFoundError as missing:
        if folder is not None:
            raise
        print(f"NOTE: {missing}\nFalling back to 40 synthetic road images (not the simulator's).")
        names = [f"track_{'ab'[k // 20]}_{k % 20:02d}.png" for k in range(EXPECTED_COUNT)]
        stand_ins = synthetic_road_images(EXPECTED_COUNT, seed=seed)
        return stand_ins, names, "synthetic stand-ins (training images missing)"
    return images, names, str(folder or "data/training_images/")


def track_labels(names: list[str]) -> np.ndarray:
    """Track of each image from its file name: 0 for ``track_a_*``, 1 for ``track_b_*``, -1 otherwise."""
    labels = []
    for name in names:
        stem = Path(name).stem.lower()
        labels.append(0 if stem.startswith("track_a") else 1 if stem.startswith("track_b") else -1)
    return np.array(labels)


def synthetic_road_images(n: int = EXPECTED_COUNT, seed: int = 0) -> np.ndarray:
    """``(n, 64, 64)`` uint8 stand-ins for the training images: sky, grass and a bending road.

    Not the simulator's images (those are in ``data/training_images/``); tests,
    benchmarks and the quick notebook fallback use these when the real set is
    not at hand. The road's bend and width are drawn from ``default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0 : IMAGE_SIZE[0], 0 : IMAGE_SIZE[1]]
    horizon = 20
    out = np.empty((n, *IMAGE_SIZE), dtype=np.uint8)
    for k in range(n):
        bend, width = rng.uniform(-20, 20), rng.uniform(6, 20)
        depth = np.clip((rows - horizon) / (IMAGE_SIZE[0] - horizon), 0, 1)
        centre = IMAGE_SIZE[1] / 2 + bend * (1 - depth)
        road = (np.abs(cols - centre) < width * depth + 2) & (rows >= horizon)
        image = np.where(rows < horizon, 200, np.where(road, 120, 60)).astype(float)
        out[k] = np.clip(image + rng.normal(0, 5, image.shape), 0, 255).astype(np.uint8)
    return out
