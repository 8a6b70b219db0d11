"""Making the kit's own thesis-scale reference run (``data/reference/thesis/``).

:func:`make_reference` copies a finished ``budget="thesis"`` run folder into the reference
folder: the artefacts a report compares (:data:`KEPT_SUFFIXES`, less :data:`LEFT_OUT`), every
executed notebook also as a self-contained page (:func:`notebook_page`), and the report of
the run against itself. How a run is compared with it is :mod:`thesis_lib.kit.compare`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from thesis_lib.kit.compare import read_metadata
from thesis_lib.kit.pages import notebook_page
from thesis_lib.kit.report import write_report
from thesis_lib.paths import KIT_ROOT, REFERENCE_DIR

KEPT_SUFFIXES = (".png", ".csv", ".md", ".json", ".ipynb", ".gif", ".npy")
"""The top-level files of a run folder a reference keeps: figures, tables, sidecars,
executed notebooks (as HTML pages, :func:`notebook_page`), drive GIFs, logbooks and the
best CNN and controller vectors."""


LEFT_OUT = (
    "checkpoints/ (GA checkpoints: their logbooks are exported as CSV)",
    (
        "rcnfq_online_checkpoint/ and rcnfq_online_checkpoint_2016_wiring/ (agents, episode "
        "frames, fit checkpoints: the fits' histories and the episodes' summaries are exported "
        "as CSV)"
    ),
    "experience_tuples/ (regenerable: notebook 03 writes them again)",
    "variants/ (the exercises' runs)",
    "*.pt (the best CNN is kept as its .npy vector)",
    "REPORT.md and REPORT.html of the run (written again, comparing with nothing)",
)


RCNFQ_RUN_FOLDERS = {
    "rcnfq": "rcnfq_online_checkpoint",
    "rcnfq_2016_wiring": "rcnfq_online_checkpoint_2016_wiring",
}
"""Notebook 03's run folders (Table 8.2's wiring, the 2016 code's), by the prefix of the
CSV files their fits' histories and episodes' summaries are exported to."""


def _fit_histories(folder: Path) -> list[dict[str, Any]]:
    rows = []
    for path in sorted((folder / "fits").glob("*/history.json")):
        h = json.loads(path.read_text())
        updates = set(h.get("target_updates", []))
        for i, (train, val) in enumerate(zip(h["train_loss"], h["validation_loss"])):
            rows.append(
                {
                    "fit": path.parent.name,
                    "iteration": i,
                    "train_loss": train,
                    "validation_loss": val,
                    "target_update": i in updates,
                }
            )
    return rows


def _episode_summaries(folder: Path) -> list[dict[str, Any]]:
    rows = []
    for path in sorted(folder.glob("episode_*.json")):
        e = json.loads(path.read_text())
        parts = e.pop("reward_parts", {}) or {}
        rows.append({**e, **{f"reward {k}": v for k, v in parts.items()}})
    return rows


FIT_HISTORIES = "_fit_histories.csv.gz"
"""The name ending of the fits' loss histories, one row per fit and iteration: 29,800 rows, 2 MB
per wiring as plain CSV, 0.55 MB gzipped (``pandas.read_csv`` reads it as it is). Gzipped so that
the reference with both wirings and notebook 04 stays within issue 29's 20 MB."""


BY_SUFFIX = {"method": "infer", "mtime": 0}
"""``to_csv``'s compression: from the name's suffix (gzip for :data:`FIT_HISTORIES`), with no
timestamp in the gzip header, so the same run gives the same bytes."""


TEXT_SUFFIXES = (".html", ".json", ".md", ".csv")
"""The reference's text files, in which :func:`_paths_relative_to_the_kit` rewrites paths."""


def _paths_relative_to_the_kit(out: Path, run_dir: Path) -> None:
    """Rewrite the making machine's absolute paths in the reference's text files: the run
    folder becomes ``results/thesis`` (where ``make reproduce BUDGET=thesis`` puts it) and
    the kit's own folder ``.``, so the pages' injected parameters and the sidecars' paths
    (the CNN a controller was evolved with, say) name no folder of the machine that made
    the reference."""
    replacements = [(str(run_dir), "results/thesis"), (str(KIT_ROOT.resolve()), ".")]
    replacements.sort(key=lambda pair: -len(pair[0]))  # the longer, more specific path first
    for path in out.iterdir():
        if path.suffix not in TEXT_SUFFIXES:
            continue
        text = original = path.read_text()
        for absolute, relative in replacements:
            text = text.replace(absolute, relative)
        if text != original:
            path.write_text(text)


def make_reference(
    run_dir: str | Path, out_dir: str | Path = REFERENCE_DIR, note: str = ""
) -> list[Path]:
    """Copy a finished ``budget="thesis"`` run folder into ``out_dir`` as the kit's reference.

    Keeps the files of :data:`KEPT_SUFFIXES` (PNGs re-saved losslessly with the
    smallest encoding, executed notebooks as pages, :func:`notebook_page`), exports the
    RC-NFQ fits' histories and the episodes' summaries as ``rcnfq_fit_histories.csv.gz``
    (:data:`FIT_HISTORIES`) and ``rcnfq_episodes.csv`` (and ``rcnfq_2016_wiring_*`` for
    the 2016 wiring's run, :data:`RCNFQ_RUN_FOLDERS`), leaves
    out :data:`LEFT_OUT`, adds ``note`` and the list of what was left out to
    ``run_metadata.json`` and writes the reference's own REPORT. ``out_dir`` is
    emptied first. Returns the files written.
    """
    import shutil

    import pandas as pd
    from PIL import Image

    run_dir, out = Path(run_dir).resolve(), Path(out_dir).resolve()
    meta = read_metadata(run_dir)
    if meta.get("budget") != "thesis":
        raise ValueError(
            f"{run_dir} holds a {meta.get('budget')!r} run; the reference is a thesis-budget run"
        )
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for path in sorted(run_dir.iterdir()):
        if not path.is_file() or path.suffix not in KEPT_SUFFIXES:
            continue
        if path.name in ("REPORT.md", "REPORT.html", "run_metadata.json"):
            continue
        if path.suffix == ".png":
            with Image.open(path) as image:
                image.save(out / path.name, optimize=True)
        elif path.suffix == ".ipynb":
            notebook_page(path, out / f"{path.stem}.html")
        else:
            shutil.copy2(path, out / path.name)
    for prefix, folder in RCNFQ_RUN_FOLDERS.items():
        for name, rows in (
            (f"{prefix}{FIT_HISTORIES}", _fit_histories(run_dir / folder)),
            (f"{prefix}_episodes.csv", _episode_summaries(run_dir / folder)),
        ):
            if rows:
                pd.DataFrame(rows).to_csv(out / name, index=False, compression=BY_SUFFIX)
    _paths_relative_to_the_kit(out, run_dir)
    for run in meta.get("notebooks", {}).values():
        run["output"] = f"{Path(run['output']).stem}.html"
    meta["reference"] = {"note": note, "left_out": list(LEFT_OUT)}
    (out / "run_metadata.json").write_text(json.dumps(meta, indent=2) + "\n")
    write_report(out, reference_dir=out)
    return sorted(p for p in out.iterdir() if p.is_file())
