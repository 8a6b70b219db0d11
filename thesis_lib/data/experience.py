"""Experience tuples (s, a, r, s') of Chapter 8: in memory, on disk, and the 2016 layout.

The names live in three modules, one job each, and are all importable from here
(and from :mod:`thesis_lib.data`):

* :mod:`thesis_lib.data.episodes` -- the in-memory types :class:`Episode`,
  :class:`ExperienceSet` (the replay buffer D of Algorithm 3) and
  :class:`Transitions`, and :class:`ExperienceFormatError`;
* :mod:`thesis_lib.data.kit_format` -- the kit's on-disk format
  (:func:`write_experience`, :func:`load_experience`, ``data/experience_format.md``);
* :mod:`thesis_lib.data.layout_2016` -- the thesis's 2016 ``D_s``/``D_a``/``D_r``/
  ``D_s_prime`` layout (:func:`load_2016_layout`, :func:`write_2016_layout`) and its
  pixel scalings (:data:`PIXEL_SCALINGS`, :func:`detect_pixel_scaling`).
"""

from __future__ import annotations

from thesis_lib.data.episodes import (
    ACTION_NAMES,
    FRAME_SHAPE,
    N_ACTIONS,
    Episode,
    ExperienceFormatError,
    ExperienceSet,
    Transitions,
)
from thesis_lib.data.kit_format import (
    FORMAT_NAME,
    FORMAT_VERSION,
    KIT_PIXEL_SCALING,
    MANIFEST,
    load_experience,
    write_experience,
)
from thesis_lib.data.layout_2016 import (
    GRID_TOLERANCE,
    KIT_EXTRAS_2016,
    LAYOUT_2016_OPTIONAL,
    LAYOUT_2016_REQUIRED,
    PIXEL_SCALINGS,
    PixelScaling,
    decode_pixels,
    detect_pixel_scaling,
    encode_pixels,
    load_2016_layout,
    matching_pixel_scalings,
    write_2016_layout,
)

__all__ = [
    "ACTION_NAMES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "FRAME_SHAPE",
    "GRID_TOLERANCE",
    "KIT_EXTRAS_2016",
    "KIT_PIXEL_SCALING",
    "LAYOUT_2016_OPTIONAL",
    "LAYOUT_2016_REQUIRED",
    "MANIFEST",
    "N_ACTIONS",
    "PIXEL_SCALINGS",
    "Episode",
    "ExperienceFormatError",
    "ExperienceSet",
    "PixelScaling",
    "Transitions",
    "decode_pixels",
    "detect_pixel_scaling",
    "encode_pixels",
    "load_2016_layout",
    "load_experience",
    "matching_pixel_scalings",
    "write_2016_layout",
    "write_experience",
]
