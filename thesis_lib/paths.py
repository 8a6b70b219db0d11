"""The kit's folders, defined once.

Every path the library reads or writes by default is built here from
:data:`KIT_ROOT`, the folder that holds ``thesis_lib/``, ``environment/``,
``notebooks/``, ``data/`` and ``results/``. (The race and robot processes find
their own package with :data:`environment.plumbing.lifecycle.PACKAGE_ROOT`:
``environment/`` sits below ``thesis_lib/`` and cannot import from it.)
"""

from __future__ import annotations

from pathlib import Path

KIT_ROOT = Path(__file__).resolve().parents[1]
"""The root of the kit's clone."""

NOTEBOOKS_DIR = KIT_ROOT / "notebooks"
"""The numbered notebooks (and ``solutions/``)."""

RESULTS_ROOT = KIT_ROOT / "results"
"""``make reproduce`` writes ``results/<budget>/`` here."""

DATA_DIR = KIT_ROOT / "data"
"""Committed data: training images, experience tuples, the reference and tolerances."""

TRAINING_IMAGES_DIR = DATA_DIR / "training_images"
"""The 40 training images of Section 7.2 (written by the race simulator)."""

EXPERIENCE_DIR = DATA_DIR / "experience_tuples"
"""The stand-in experience tuples of Chapter 8 (``python -m thesis_lib.experiments.chapter8``)."""

REFERENCE_DIR = DATA_DIR / "reference" / "thesis"
"""The thesis-budget reference run every report compares with."""

TOLERANCE_DIR = DATA_DIR / "tolerances"
"""Measured per-item tolerances, one JSON file per budget."""
