"""Saving tables and figures under the names the registry gives them.

Every notebook saves through :func:`save_table` and :func:`save_figure`. Each
writes its artefact files plus a ``<stem>.json`` sidecar with the verdict the
notebook gives (one sentence: does it reproduce the thesis, and if not why) and
the item's key numbers (``values``), which the report collects and
:mod:`thesis_lib.kit.compare` compares with the committed reference run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from thesis_lib.results.registry import item
from thesis_lib.results.tables import to_markdown

Status = Literal["reproduced", "differs", "regenerated"]
"""``reproduced``: matches the thesis's claim; ``differs``: does not (the verdict
says why); ``regenerated``: an item with no number to compare (e.g. a diagram)."""

_STATUSES = ("reproduced", "differs", "regenerated")


Values = dict[str, Any]
"""An item's key numbers: names to numbers, short lists of numbers, or short strings
(e.g. ``{"best_fitness": 0.958, "best_mutpb": 0.05}``), as JSON stores them."""


def _check_values(key: str, values: Values | None) -> Values:
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise TypeError(f"{key}: values must be a dict of names to numbers, got {type(values)}")
    clean = {}
    for name, value in values.items():
        if isinstance(value, (np.generic, np.ndarray)):
            value = value.tolist()
        if isinstance(value, tuple):
            value = list(value)
        flat = value if isinstance(value, list) else [value]
        if not all(isinstance(v, (int, float, str, bool)) for v in flat):
            raise TypeError(f"{key}: value {name!r} = {value!r} is not numbers or strings")
        clean[str(name)] = value
    return clean


def _write_sidecar(
    key: str, results_dir: Path, status: Status, verdict: str, values: Values | None
) -> None:
    if status not in _STATUSES:
        raise ValueError(f"status must be one of {_STATUSES}, got {status!r}")
    if not verdict.strip():
        raise ValueError(f"{key}: the verdict must be a sentence saying whether it reproduces")
    entry = item(key)
    meta = {"key": key, "status": status, "verdict": verdict.strip(), "notebook": entry.notebook}
    meta["values"] = _check_values(key, values)
    path = results_dir / f"{entry.artefact}.json"
    path.write_text(json.dumps(meta, indent=2, default=str) + "\n")


def _results_dir(results_dir: str | Path) -> Path:
    path = Path(results_dir).resolve()
    path.mkdir(parents=True, exist_ok=True)
    return path


def save_table(
    key: str,
    frame: pd.DataFrame,
    results_dir: str | Path,
    *,
    status: Status,
    verdict: str,
    values: Values | None = None,
) -> Path:
    """Write a thesis table as CSV and markdown; returns the CSV path.

    Put the thesis's numbers in columns of ``frame`` beside the kit's (for
    example ``thesis best`` next to ``kit best``) so the comparison travels
    with the table. ``values`` are the table's key numbers for the report
    (without them the reference comparison uses the whole CSV).
    """
    out = _results_dir(results_dir)
    stem = item(key).artefact
    frame.to_csv(out / f"{stem}.csv", index=False)
    (out / f"{stem}.md").write_text(f"**{key}.** {item(key).caption}\n\n" + to_markdown(frame))
    _write_sidecar(key, out, status, verdict, values)
    return out / f"{stem}.csv"


def save_figure(
    key: str,
    figure: Any,
    results_dir: str | Path,
    *,
    status: Status,
    verdict: str,
    values: Values | None = None,
    dpi: int = 110,
) -> Path:
    """Write a matplotlib figure as ``figure_<n>.png``; returns the path.

    ``values`` are the numbers the figure shows that decide its verdict (without
    them the reference comparison uses the PNG's pixels).
    """
    out = _results_dir(results_dir)
    path = out / f"{item(key).artefact}.png"
    figure.savefig(path, dpi=dpi, bbox_inches="tight")
    _write_sidecar(key, out, status, verdict, values)
    return path
