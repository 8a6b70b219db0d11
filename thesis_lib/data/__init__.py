"""Data the experiments read: the Section 7.2 training images and the Chapter 8
experience tuples.

Names are re-exported lazily from the submodules (``images``, ``experience``),
so importing one kind of data never loads the other.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    # name: submodule
    "ACTION_NAMES": "experience",
    "Episode": "experience",
    "ExperienceFormatError": "experience",
    "ExperienceSet": "experience",
    "PIXEL_SCALINGS": "experience",
    "Transitions": "experience",
    "decode_pixels": "experience",
    "detect_pixel_scaling": "experience",
    "encode_pixels": "experience",
    "load_2016_layout": "experience",
    "load_experience": "experience",
    "write_2016_layout": "experience",
    "write_experience": "experience",
    "training_images": "images",
    "track_labels": "images",
}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_EXPORTS))
