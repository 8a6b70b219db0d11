"""Data the experiments read: the Section 7.2 training images and the Chapter 8
experience tuples.

Names are re-exported lazily from the submodules (``images``; for experience
tuples ``episodes``, ``kit_format`` and ``layout_2016``, all three also
re-exported by ``experience``), so importing one kind of data never loads the other.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    # name: submodule
    "ACTION_NAMES": "episodes",
    "Episode": "episodes",
    "ExperienceFormatError": "episodes",
    "ExperienceSet": "episodes",
    "PIXEL_SCALINGS": "layout_2016",
    "Transitions": "episodes",
    "decode_pixels": "layout_2016",
    "detect_pixel_scaling": "layout_2016",
    "encode_pixels": "layout_2016",
    "load_2016_layout": "layout_2016",
    "load_experience": "kit_format",
    "write_2016_layout": "layout_2016",
    "write_experience": "kit_format",
    "training_images": "images",
    "track_labels": "images",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_EXPORTS))
