"""How a run is compared with the kit's own thesis-scale reference run (:mod:`thesis_lib.kit.reference`).

``data/reference/thesis/`` holds the outputs of one ``budget="thesis"`` run of
every notebook (``data/README.md`` says what is in it and how it was made).
Every report (:mod:`thesis_lib.kit.report`) shows, per item, three values side by
side -- the thesis's, the reference run's and this run's -- and, for a
thesis-budget run, whether this run matches the reference:

* **bit-identical** -- the item's key numbers (its sidecar's ``values``) are
  exactly the reference's; an item that records no numbers is compared by its
  file: a table's CSV byte for byte, a figure's decoded PNG pixels;
* **within tolerance** -- not identical, but every number named in
  :data:`TOLERANCES` lies within the stated tolerance of the reference's and
  every other number is identical;
* **differs** -- anything else;
* **not compared** -- the run has another budget or seed than the reference, or
  one of the two lacks the item.

Tolerances come from a measured spread only, in two ways:

* an item that runs several seeds carries its own spread: notebook 01 runs the
  Figure 7.2 sweep with 5 seeds and records the standard deviation of the best
  fitness (``seed_sd``), and a rerun's best fitness counts as the same result
  within two of them (:data:`TOLERANCES`);
* every other number is held to the measured table of its budget,
  ``data/tolerances/<budget>.json`` (:func:`measure_tolerances`): twice the
  range of that number over runs with other seeds and at other dispatch levels
  (:mod:`thesis_lib.common.cpu`). The reason: a float rounded differently on another
  CPU, early in a chaotic race or fit, acts like a new seed, so the seed-to-seed
  spread is the scale of an honest rerun's difference. A number that was the
  same in every measured run (a parameter count, an iteration count) must be
  identical; a label that changed with the seed (which configuration was best)
  may differ.

Without a table for its budget, or for the item in it, every number must be
identical. The quick budget's table is not borrowed for the thesis budget: its
relative spreads are far wider than a thesis-scale run's (Figure 7.4's best
fitnesses vary by 8 % to 340 % of their mean over the quick runs, 10 generations of
120-step races), so a borrowed tolerance could hardly fail. The thesis budget's
table (``data/tolerances/thesis.json``) covers notebooks 00 and 01, measured from
three thesis-scale runs of them; a thesis-scale run of notebook 02 takes most of an
hour and one of notebook 03 most of a day on 2 cores, so their items have no
measured table and a rerun must match them exactly (or within the item's own seed
spread, where it has one). :func:`tolerance_rule` says per item which rule applies,
and every report lists it. Each item's
verdict (its sidecar's ``status``, "reproduced" or "differs" from the thesis)
is derived by the notebook from the run's own numbers, so :class:`Match` also
says whether the two runs' verdicts agree.

"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from thesis_lib.paths import TOLERANCE_DIR
from thesis_lib.results.registry import REGISTRY, Item

TOLERANCE_TIMES = 2.0
"""A measured tolerance is this many times the range seen over the measured runs."""


@dataclass(frozen=True)
class Tolerance:
    """Numbers ``keys`` of an item match when within ``times`` x the reference's ``spread`` value."""

    keys: tuple[str, ...]
    spread: str
    times: float
    source: str

    def width(self, reference_values: dict[str, Any]) -> float | None:
        spread = reference_values.get(self.spread)
        if not isinstance(spread, (int, float)) or not math.isfinite(spread):
            return None
        return self.times * float(spread)


TOLERANCES: dict[str, Tolerance] = {
    "Figure 7.2": Tolerance(
        keys=("best_fitness", "seed_mean_best"),
        spread="seed_sd",
        times=2.0,
        source="2 x the standard deviation of the best fitness over notebook 01's 5 seeds",
    ),
}
"""Per item, the numbers compared within a tolerance; every other number must be identical."""


@dataclass(frozen=True)
class Match:
    """How one item of a run compares with the reference."""

    label: str
    """"bit-identical", "within tolerance", "differs", "not compared" or "this is the reference"."""
    detail: str = ""
    verdicts: tuple[str, str] | None = None
    """This run's and the reference's status ("reproduced", "differs", ...), when both exist."""

    @property
    def verdicts_agree(self) -> bool | None:
        return None if self.verdicts is None else self.verdicts[0] == self.verdicts[1]

    def __str__(self) -> str:
        text = f"{self.label} ({self.detail})" if self.detail else self.label
        if self.verdicts is not None and self.label != "this is the reference":
            here, there = self.verdicts
            text += (
                f"; verdicts agree ({here})"
                if here == there
                else f"; verdicts differ ({here} here, {there} in the reference)"
            )
        return text


def read_sidecar(results_dir: Path, entry: Item) -> dict[str, Any] | None:
    path = Path(results_dir) / f"{entry.artefact}.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())


def read_metadata(results_dir: Path) -> dict[str, Any]:
    path = Path(results_dir) / "run_metadata.json"
    return json.loads(path.read_text()) if path.exists() else {}


def format_values(values: dict[str, Any] | None) -> str:
    """``values`` as a short line: ``best_fitness 0.9581, best_mutpb 0.05``."""
    if not values:
        return ""

    def one(v: Any) -> str:
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(one(x) for x in v) + "]"
        if isinstance(v, dict):
            return "(" + ", ".join(f"{k} {one(x)}" for k, x in v.items()) + ")"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    return "; ".join(f"{name} {one(v)}" for name, v in values.items())


def _same_file(a: Path, b: Path) -> bool:
    if a.suffix == ".png":
        from PIL import Image

        with Image.open(a) as ia, Image.open(b) as ib:
            return ia.size == ib.size and np.array_equal(
                np.asarray(ia.convert("RGBA")), np.asarray(ib.convert("RGBA"))
            )
    return a.read_bytes() == b.read_bytes()


def _within(run: dict[str, Any], ref: dict[str, Any], tolerance: Tolerance) -> tuple[bool, str]:
    width = tolerance.width(ref)
    if width is None or set(run) != set(ref):
        return False, ""
    worst = 0.0
    for name, value in ref.items():
        if name not in tolerance.keys:
            if run[name] != value:
                return False, ""
            continue
        a, b = _leaves(run[name]), _leaves(value)
        if len(a) != len(b) or not all(isinstance(x, (int, float)) for x in a + b):
            return False, ""
        worst = max([worst] + [abs(x - y) for x, y in zip(a, b)])
    ok = worst <= width
    return ok, f"largest difference {worst:.4g}, tolerance ±{width:.4g}: {tolerance.source}"


def compare(
    entry: Item,
    run_dir: Path,
    run_meta: dict[str, Any],
    reference_dir: Path,
    reference_meta: dict[str, Any],
    measured: dict[str, Any] | None = None,
) -> Match:
    """How ``entry`` in ``run_dir`` compares with the reference (see the module docstring).

    ``measured`` is the tolerance table of the runs' budget (:func:`read_tolerances`).
    """
    run_dir, reference_dir = Path(run_dir).resolve(), Path(reference_dir).resolve()
    if run_dir == reference_dir:
        return Match("this is the reference")
    for field in ("budget", "seed"):
        if run_meta.get(field) != reference_meta.get(field):
            return Match(
                "not compared",
                f"this run's {field} is {run_meta.get(field)}, the reference's "
                f"{reference_meta.get(field)}",
            )
    run, ref = read_sidecar(run_dir, entry), read_sidecar(reference_dir, entry)
    if run is None or ref is None:
        return Match(
            "not compared", "missing from " + ("this run" if run is None else "the reference")
        )
    verdicts = (run.get("status", "?"), ref.get("status", "?"))
    label, detail = _compare_values(entry, run_dir, reference_dir, run, ref, measured)
    return Match(label, detail, verdicts)


def _compare_values(
    entry: Item,
    run_dir: Path,
    reference_dir: Path,
    run: dict[str, Any],
    ref: dict[str, Any],
    measured: dict[str, Any] | None,
) -> tuple[str, str]:
    run_file, ref_file = run_dir / entry.files[0], reference_dir / entry.files[0]
    both = run_file.exists() and ref_file.exists()
    what = "pixels" if entry.kind == "figure" else "CSV"
    run_values, ref_values = run.get("values") or {}, ref.get("values") or {}
    if not (ref_values or run_values):
        if not both:
            return "not compared", "file missing"
        return ("bit-identical" if _same_file(run_file, ref_file) else "differs"), what
    if run_values == ref_values:
        if both and _same_file(run_file, ref_file):
            return "bit-identical", ""
        return "within tolerance", f"every number identical, the {what} not"
    tolerance = TOLERANCES.get(entry.key)
    if tolerance is not None:
        ok, detail = _within(run_values, ref_values, tolerance)
        if ok:
            return "within tolerance", detail
        if detail:
            return "differs", detail
    table = (measured or {}).get("items", {}).get(entry.key)
    if table is not None:
        ok, detail = _within_measured(run_values, ref_values, table, measured)
        return ("within tolerance" if ok else "differs"), detail
    changed = sorted(
        n for n in set(run_values) | set(ref_values) if run_values.get(n) != ref_values.get(n)
    )
    return "differs", "numbers that differ: " + ", ".join(changed)


def _leaves(value: Any) -> list[Any]:
    """A sidecar value as a flat list: numbers stay numbers, anything else is one leaf."""
    if isinstance(value, dict):
        return [leaf for v in value.values() for leaf in _leaves(v)]
    if isinstance(value, (list, tuple)):
        return [leaf for v in value for leaf in _leaves(v)]
    return [value]


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _value_tolerance(seen: list[Any]) -> dict[str, Any]:
    """The tolerance of one value from what the measured runs gave for it."""
    leaves = [_leaves(v) for v in seen]
    numeric = all(_is_number(x) for row in leaves for x in row)
    if numeric and len({len(row) for row in leaves}) == 1:
        ranges = [float(np.ptp([row[i] for row in leaves])) for i in range(len(leaves[0]))]
        return {"width": [TOLERANCE_TIMES * r for r in ranges], "range": ranges}
    if all(x == seen[0] for x in seen):
        return {"exact": True}
    return {"varies": [seen[0]] + [x for i, x in enumerate(seen[1:]) if x not in seen[: i + 1]]}


def measure_tolerances(run_dirs: list[str | Path], note: str = "") -> dict[str, Any]:
    """A tolerance table from finished runs of one budget with other seeds or dispatch levels.

    For every number of every item's sidecar: :data:`TOLERANCE_TIMES` x its range
    over the runs (0 when every run gave the same number: it must then be
    identical); for a label, ``exact`` when every run gave it, else the labels
    seen (``varies``). The table records which runs it came from, on which CPU.
    """

    dirs = [Path(d).resolve() for d in run_dirs]
    metas = [read_metadata(d) for d in dirs]
    budgets = {m.get("budget") for m in metas}
    if len(dirs) < 2 or len(budgets) != 1 or None in budgets:
        raise ValueError(
            f"need at least 2 finished runs of one budget, got budgets {sorted(map(str, budgets))}"
        )
    items: dict[str, dict[str, Any]] = {}
    for entry in REGISTRY.values():
        sidecars = [read_sidecar(d, entry) for d in dirs]
        if any(s is None for s in sidecars):
            continue
        values = [s.get("values") or {} for s in sidecars]
        names = sorted(set().union(*values))
        items[entry.key] = {name: _value_tolerance([v.get(name) for v in values]) for name in names}
    runs = [
        {
            "folder": d.name,
            "seed": m.get("seed"),
            "commit": m.get("commit"),
            "cpu_model": m.get("cpu_model"),
            "torch_dispatch": (m.get("cpu") or {}).get("torch_dispatch"),
        }
        for d, m in zip(dirs, metas)
    ]
    how = (
        f"{TOLERANCE_TIMES:g} x the range of each number over {len(dirs)} {budgets.pop()}-budget "
        "runs: " + ", ".join(f"seed {r['seed']} at {r['torch_dispatch']}" for r in runs)
    )
    return {"budget": metas[0]["budget"], "how": how, "note": note, "runs": runs, "items": items}


def _widths(widths: list[float]) -> str:
    low, high = min(widths), max(widths)
    return f"±{high:.3g}" if len(widths) == 1 or low == high else f"±{low:.3g} to ±{high:.3g}"


def tolerance_rule(
    entry: Item, measured: dict[str, Any] | None, values: dict[str, Any] | None
) -> str:
    """In words, how a rerun's numbers of ``entry`` are held to a reference's: the item's own
    spread (:data:`TOLERANCES`), the measured table of the budget (``measured``, with how it
    was measured), or, with neither, "identical"; an item without numbers (``values``) is
    compared by its file. Each report lists it per item."""
    fixed = TOLERANCES.get(entry.key)
    if fixed is not None:
        return (
            f"{', '.join(fixed.keys)} within {fixed.times:g} x {fixed.spread} ({fixed.source}); "
            "every other number identical"
        )
    if not values:
        return "no numbers: compared by its file (CSV bytes, PNG pixels)"
    table = (measured or {}).get("items", {}).get(entry.key)
    if not table:
        budget = (measured or {}).get("budget", "this")
        return f"none measured for the {budget} budget: every number must be identical"
    spread = [f"{n} {_widths(r['width'])}" for n, r in table.items() if any(r.get("width", []))]
    exact = [
        n for n, r in table.items() if r.get("exact") or ("width" in r and not any(r["width"]))
    ]
    varies = [n for n, r in table.items() if "varies" in r]
    parts = [", ".join(spread)] if spread else []
    if exact:
        parts.append(f"identical: {', '.join(exact)}")
    if varies:
        parts.append(f"may differ: {', '.join(varies)}")
    return "; ".join(parts) + f" ({measured.get('how', 'measured')})"


def read_tolerances(budget: str | None) -> dict[str, Any] | None:
    """The measured tolerance table of ``budget`` (``data/tolerances/<budget>.json``), if any."""
    path = TOLERANCE_DIR / f"{budget}.json"
    return json.loads(path.read_text()) if budget and path.exists() else None


def _within_measured(
    run: dict[str, Any], ref: dict[str, Any], table: dict[str, Any], measured: dict[str, Any]
) -> tuple[bool, str]:
    """Every value of ``run`` against ``ref`` under the item's measured ``table``."""
    failures, worst, varied = [], (0.0, ""), []
    for name in sorted(set(run) | set(ref)):
        a, b, rule = run.get(name), ref.get(name), table.get(name)
        if a == b:
            continue
        if rule is None or name not in run or name not in ref:
            failures.append(f"{name} (no tolerance measured)")
        elif "varies" in rule:
            varied.append(name)
        elif "width" in rule:
            x, y = _leaves(a), _leaves(b)
            if len(x) != len(y) or len(x) != len(rule["width"]):
                failures.append(f"{name} (another shape)")
                continue
            for u, v, w in zip(x, y, rule["width"]):
                u, v = float(u), float(v)
                if math.isnan(u) or math.isnan(v):  # no number (an episode with no Q, say)
                    if not (math.isnan(u) and math.isnan(v)):
                        failures.append(f"{name} (NaN against a number)")
                    continue
                gap = abs(u - v)
                if not gap <= w:  # a NaN width: no run measured a number here
                    failures.append(f"{name} by {gap:.4g} > ±{w:.4g}")
                elif w > 0 and gap / w > worst[0]:
                    worst = (gap / w, f"{name} by {gap:.4g} of ±{w:.4g}")
        else:
            failures.append(f"{name} (the same in every measured run)")
    if failures:
        return False, "outside the measured tolerance: " + "; ".join(failures)
    parts = [f"largest: {worst[1]}"] if worst[1] else []
    if varied:
        parts.append("labels that vary with the seed: " + ", ".join(varied))
    return True, "; ".join(parts + [f"tolerances: {measured.get('how', 'measured')}"])
