"""Settings changed by name, for the exercises' ``run_variant`` functions.

A student writes ``run_variant(..., elitism=1, runoff_drag=0.0)``; each name belongs
to one group of settings (GA hyperparameters, evaluation, car, ...).
:func:`split_settings` sorts the names into their groups and refuses a misspelt
one before anything runs, listing what every group accepts; :func:`settings_label`
names the variant.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any


def split_settings(
    changes: Mapping[str, Any], groups: Mapping[str, Iterable[str]]
) -> dict[str, dict[str, Any]]:
    """``changes`` sorted into ``groups`` (group label -> the names it accepts), in the
    groups' order; a name two groups accept goes to the first. Raises ``ValueError``
    for a name no group accepts."""
    names = {label: set(accepted) for label, accepted in groups.items()}
    known = set().union(*names.values())
    unknown = sorted(set(changes) - known)
    if unknown:
        listing = "; ".join(f"{label}: {sorted(accepted)}" for label, accepted in names.items())
        raise ValueError(f"unknown setting(s) {unknown}. {listing}")
    split: dict[str, dict[str, Any]] = {label: {} for label in names}
    for key, value in changes.items():
        label = next(label for label, accepted in names.items() if key in accepted)
        split[label][key] = value
    return split


def settings_label(changes: Mapping[str, Any]) -> str:
    """``"baseline"``, or the changes as ``"name=value, ..."`` in name order."""
    return ", ".join(f"{k}={v}" for k, v in sorted(changes.items())) or "baseline"


__all__ = ["settings_label", "split_settings"]
