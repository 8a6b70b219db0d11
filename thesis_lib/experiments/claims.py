"""A thesis sentence tested on a run: what a verdict of Chapters 7 and 8 checks, one claim
at a time, and says whether it holds, does not hold, or cannot be tested on this run.

:class:`Claim` is one such test; :func:`describe` writes a list of them as verdict text,
and :func:`claim_values` as the numbers of the item's sidecar.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Claim:
    """One of the thesis's statements about an item, tested on one run."""

    name: str
    """A short key, e.g. ``"single_favourite"`` (the sidecar's ``claims`` entry)."""
    statement: str
    """What the thesis says, in words, with its own numbers where it gives them."""
    holds: bool | None
    """True or False; None when this run cannot test it (``numbers`` says why)."""
    numbers: str
    """The run's numbers the decision rests on, or why it cannot be tested."""


_MARK = {True: "holds", False: "does not hold", None: "cannot be tested"}


def _head(claims: Sequence[Claim]) -> str:
    tested = [c for c in claims if c.holds is not None]
    held = sum(bool(c.holds) for c in tested)
    head = f"{held} of {len(tested)} testable claims {'holds' if held == 1 else 'hold'}"
    if len(tested) < len(claims):
        head += f" ({len(claims) - len(tested)} cannot be tested on this run)"
    return head


def describe(claims: Sequence[Claim]) -> str:
    """``"k of n testable claims hold. <statement>: holds (numbers); ..."``."""
    head = _head(claims)
    body = "; ".join(f"{c.statement}: {_MARK[c.holds]} ({c.numbers})" for c in claims)
    return f"{head}. {body}."


def describe_beside(claims: Sequence[Claim], thesis: Sequence[Claim]) -> str:
    """Like :func:`describe`, with each claim's numbers on the thesis's own data (the same
    rule applied to the thesis's numbers) beside the run's."""
    head = (
        _head(claims)
        + "; on the thesis's own numbers "
        + ("every one holds" if all_hold(thesis) else "not every one holds")
    )
    body = "; ".join(
        f"{c.statement}: {_MARK[c.holds]} (kit: {c.numbers}; thesis: {t.numbers})"
        for c, t in zip(claims, thesis, strict=True)
    )
    return f"{head}. {body}."


def claim_values(claims: Sequence[Claim]) -> dict[str, str]:
    """The decisions for an item's sidecar values: ``{"claim <name>": "holds", ...}``
    ("holds", "does not hold" or "cannot be tested")."""
    return {f"claim {c.name}": _MARK[c.holds] for c in claims}


def all_hold(claims: Sequence[Claim]) -> bool:
    """Every claim was tested and holds."""
    return bool(claims) and all(c.holds is True for c in claims)
