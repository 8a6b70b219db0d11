"""The reproduction report: every thesis table and figure, regenerated and compared.

:func:`write_report` reads ``results/<budget>/`` after the notebooks ran and
writes ``REPORT.md`` and a self-contained ``REPORT.html`` (figures embedded as
base64). Every item of :mod:`thesis_lib.results.registry` is listed: with its
artefact, the thesis's numbers beside it and the notebook's verdict when it was
produced, and as **missing** (in red) when the run did not produce it.

Each item also shows three values side by side: the thesis's, those of the
kit's committed thesis-scale reference run (``data/reference/thesis``) and this
run's, and whether this run matches the reference (:mod:`thesis_lib.kit.compare`).

``REPORT.html`` loads no script: the ``$…$`` equations of the captions and verdicts are
written as MathML (:func:`thesis_lib.kit.mathml.text_with_math`), which browsers render
natively, with no network.
"""

from __future__ import annotations

import base64
import html
import importlib.metadata
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from thesis_lib.kit import compare
from thesis_lib.kit.mathml import UnconvertedMath, text_with_math
from thesis_lib.paths import KIT_ROOT, REFERENCE_DIR
from thesis_lib.results.registry import REGISTRY, Item
from thesis_lib.results.tables import to_markdown

PACKAGES = (
    "torch",
    "deap",
    "numpy",
    "pandas",
    "matplotlib",
    "pyzmq",
    "papermill",
    "jupyterlab",
    "ipykernel",
    "gymnasium",
    "tqdm",
    "pillow",
)

STATUS_LABEL = {
    "reproduced": "reproduced",
    "differs": "differs",
    "regenerated": "regenerated (no thesis number to compare)",
    "missing": "MISSING: the run did not produce this item",
    "not run": "not run: its notebook needs what this machine lacks",
}
STATUS_COLOUR = {
    "reproduced": "#1a7f37",
    "differs": "#9a6700",
    "regenerated": "#0550ae",
    "missing": "#cf222e",
    "not run": "#57606a",
}


@dataclass
class ItemResult:
    item: Item
    status: str
    verdict: str
    files: list[Path]
    values: dict[str, Any] | None = None
    reference_values: dict[str, Any] | None = None
    match: compare.Match | None = None
    tolerance: str = ""
    """How a rerun's numbers are held to the reference's (:func:`compare.tolerance_rule`)."""

    @property
    def produced(self) -> bool:
        return self.status not in ("missing", "not run")


def collect(results_dir: Path, reference_dir: Path | None = None) -> list[ItemResult]:
    """The state of every registry item in ``results_dir``, compared with the reference
    run in ``reference_dir`` when given."""
    results = []
    run_meta = compare.read_metadata(results_dir)
    ref_meta = compare.read_metadata(reference_dir) if reference_dir is not None else {}
    measured = compare.read_tolerances(run_meta.get("budget"))
    for entry in REGISTRY.values():
        files = [results_dir / name for name in entry.files]
        sidecar = results_dir / f"{entry.artefact}.json"
        if all(f.exists() for f in files) and sidecar.exists():
            meta = json.loads(sidecar.read_text())
            result = ItemResult(
                entry, meta["status"], meta["verdict"], files, meta.get("values") or {}
            )
        else:
            absent = [f.name for f in files + [sidecar] if not f.exists()]
            skipped = run_meta.get("skipped", {}).get(entry.notebook)
            result = (
                ItemResult(entry, "not run", skipped, files)
                if skipped
                else ItemResult(entry, "missing", f"not found: {', '.join(absent)}", files)
            )
        if reference_dir is not None:
            ref = compare.read_sidecar(reference_dir, entry)
            result.reference_values = (ref or {}).get("values") if ref else None
            result.match = compare.compare(
                entry, results_dir, run_meta, reference_dir, ref_meta, measured
            )
            values = result.reference_values or result.values
            result.tolerance = compare.tolerance_rule(entry, measured, values)
        results.append(result)
    return results


def _short(text: str, limit: int = 140) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _columns(r: ItemResult) -> tuple[str, str, str, str]:
    """The thesis's, the reference's and this run's values, and the match, as short text."""
    thesis = _short(compare.format_values(r.item.thesis_values)) or "—"
    if r.match is None:
        ref, match = "no reference", "not compared (no reference)"
    elif r.reference_values is None:
        ref, match = "not in the reference", str(r.match)
    else:
        ref = _short(compare.format_values(r.reference_values)) or "(file)"
        match = str(r.match)
    this = "—" if not r.produced else _short(compare.format_values(r.values)) or "(file)"
    return thesis, ref, this, match


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def notebook_items(results_dir: str | Path, notebook: str) -> pd.DataFrame:
    """The items ``notebook`` made in ``results_dir``: key, status and verdict (the
    table a notebook ends with)."""
    rows = [
        {"item": r.item.key, "status": r.status, "verdict": r.verdict}
        for r in collect(Path(results_dir))
        if r.item.notebook == notebook
    ]
    return pd.DataFrame(rows)


def _metadata(results_dir: Path) -> dict[str, Any]:
    meta = compare.read_metadata(results_dir)
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    meta["versions"] = versions
    return meta


def _thesis_values(entry: Item) -> str:
    if not entry.thesis_values:
        return ""
    return json.dumps(entry.thesis_values, default=str)


def _markdown(results: list[ItemResult], meta: dict[str, Any]) -> str:
    produced = sum(r.produced for r in results)
    lines = [
        f"# Reproduction report (budget: {meta.get('budget', '?')}, seed: {meta.get('seed', '?')})",
        "",
        f"{produced} of {len(results)} thesis tables and figures were produced by this run.",
        "",
        _reference_line(meta),
        "",
        "| item | notebook | status | verdict |",
        "|---|---|---|---|",
    ]
    for r in results:
        status = STATUS_LABEL[r.status]
        if r.status == "missing":
            status = f'<span style="color:red">**{status}**</span>'
        lines.append(f"| {r.item.key} | `{r.item.notebook}` | {status} | {_md_cell(r.verdict)} |")
    lines += [
        "",
        "## The thesis, the reference run and this run",
        "",
        "| item | thesis | reference run | this run | this run vs the reference | tolerance |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        cells = " | ".join(_md_cell(c) for c in (*_columns(r), r.tolerance or "—"))
        lines.append(f"| {r.item.key} | {cells} |")
    lines += ["", "## Run", ""]
    lines += [
        f"- budget: {meta.get('budget')}",
        f"- seed: {meta.get('seed')}",
        (
            f"- machine: {meta.get('cpu_count')} cores, {meta.get('cpu_model')}, "
            f"{_dispatch(meta)}, {meta.get('platform')}, Python {meta.get('python')}"
        ),
        "- packages: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()),
    ]
    if meta.get("commit"):
        lines.append(f"- kit commit: {meta['commit']}")
    if (meta.get("reference") or {}).get("note"):
        lines.append(f"- how this reference run was made: {meta['reference']['note']}")
    for name, run in meta.get("notebooks", {}).items():
        note = f" ({run['note']})" if run.get("note") else ""
        lines.append(f"- `{name}`: {run['seconds']:.1f} s wall time{note}")
    lines += [f"- {line}" for line in _sitting_lines(meta)]
    for r in results:
        lines += ["", f"## {r.item.key}. {r.item.caption}", ""]
        lines.append(f"*{STATUS_LABEL[r.status]}* — {r.verdict}")
        if r.item.thesis_values:
            lines += ["", f"Thesis values: `{_thesis_values(r.item)}`"]
        _, ref, this, match = _columns(r)
        lines += ["", f"Reference run: {ref}. This run: {this}. Match: **{match}**."]
        if r.tolerance:
            lines += ["", f"Tolerance: {r.tolerance}."]
        lines.append("")
        if r.status == "not run":
            lines.append(f"**Not run.** {r.verdict}")
        elif r.status == "missing":
            lines.append(f'<span style="color:red">**Missing.** Run `{r.item.notebook}`.</span>')
        elif r.item.kind == "table":
            lines.append(to_markdown(pd.read_csv(r.files[0])))
        else:
            lines.append(f"![{r.item.key}]({r.files[0].name})")
    return "\n".join(lines) + "\n"


def _html(results: list[ItemResult], meta: dict[str, Any]) -> str:
    esc = html.escape
    unconverted: list[UnconvertedMath] = []

    def prose(text: str) -> str:  # captions and verdicts may hold $…$ equations
        return text_with_math(text, unconverted)

    produced = sum(r.produced for r in results)
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>Reproduction report ({esc(str(meta.get('budget')))})</title><style>",
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1f2328}",
        (
            "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #d0d7de;"
            "padding:3px 8px;font-size:0.9em}th{background:#f6f8fa}img{max-width:100%;"
            "border:1px solid #d0d7de}.missing{color:#cf222e;font-weight:bold}"
            "code{font-size:0.85em}"
        ),
        "math[display=block]{margin:0.6em 0}.unconverted-math{color:#cf222e}",
        "</style></head><body>",
        (
            f"<h1>Reproduction report</h1><p>Budget <b>{esc(str(meta.get('budget')))}</b>, seed "
            f"<b>{esc(str(meta.get('seed')))}</b>. {produced} of {len(results)} thesis tables and "
            "figures were produced by this run.</p>"
        ),
        f"<p>{esc(_reference_line(meta))}</p>",
        "<table><tr><th>item</th><th>notebook</th><th>status</th><th>verdict</th></tr>",
    ]
    for r in results:
        colour = STATUS_COLOUR[r.status]
        parts.append(
            f"<tr><td><a href='#{r.item.artefact}'>{esc(r.item.key)}</a></td>"
            f"<td><code>{esc(r.item.notebook)}</code></td>"
            f"<td style='color:{colour};font-weight:bold'>{esc(STATUS_LABEL[r.status])}</td>"
            f"<td>{prose(r.verdict)}</td></tr>"
        )
    parts.append("</table><h2>The thesis, the reference run and this run</h2>")
    parts.append(
        "<table><tr><th>item</th><th>thesis</th><th>reference run</th><th>this run</th>"
        "<th>this run vs the reference</th><th>tolerance</th></tr>"
    )
    for r in results:
        cells = "".join(f"<td>{esc(c)}</td>" for c in (*_columns(r), r.tolerance or "—"))
        parts.append(f"<tr><td><a href='#{r.item.artefact}'>{esc(r.item.key)}</a></td>{cells}</tr>")
    parts.append("</table><h2>Run</h2><ul>")
    parts.append(
        f"<li>machine: {esc(str(meta.get('cpu_count')))} cores, "
        f"{esc(str(meta.get('cpu_model')))}, {esc(_dispatch(meta))}, "
        f"{esc(str(meta.get('platform')))}, "
        f"Python {esc(str(meta.get('python')))}</li>"
    )
    parts.append(
        "<li>packages: " + esc(", ".join(f"{k} {v}" for k, v in meta["versions"].items())) + "</li>"
    )
    if meta.get("commit"):
        parts.append(f"<li>kit commit: <code>{esc(str(meta['commit']))}</code></li>")
    if (meta.get("reference") or {}).get("note"):
        parts.append(f"<li>how this reference run was made: {esc(meta['reference']['note'])}</li>")
    for name, run in meta.get("notebooks", {}).items():
        note = f" ({esc(run['note'])})" if run.get("note") else ""
        parts.append(f"<li><code>{esc(name)}</code>: {run['seconds']:.1f} s wall time{note}</li>")
    parts += [f"<li>{esc(line)}</li>" for line in _sitting_lines(meta)]
    parts.append("</ul>")
    parts += [_html_item(r, prose) for r in results]
    parts.append("</body></html>")
    for problem in unconverted:
        print(f"REPORT.html: {problem}", file=sys.stderr)
    return "\n".join(parts) + "\n"


def _html_item(r: ItemResult, prose: Callable[[str], str]) -> str:
    """One item's section of ``REPORT.html``: caption, status, values and the artefact."""
    esc = html.escape
    parts = [
        f"<h2 id='{r.item.artefact}'>{esc(r.item.key)}. {prose(r.item.caption)}</h2>",
        (
            f"<p style='color:{STATUS_COLOUR[r.status]}'><b>{esc(STATUS_LABEL[r.status])}"
            f"</b> — {prose(r.verdict)}</p>"
        ),
    ]
    if r.item.thesis_values:
        parts.append(f"<p>Thesis values: <code>{esc(_thesis_values(r.item))}</code></p>")
    _, ref, this, match = _columns(r)
    parts.append(
        f"<p>Reference run: {esc(ref)}. This run: {esc(this)}. Match: <b>{esc(match)}</b>.</p>"
    )
    if r.tolerance:
        parts.append(f"<p>Tolerance: {esc(r.tolerance)}.</p>")
    if r.status == "not run":
        parts.append(f"<p><b>Not run.</b> {esc(r.verdict)}</p>")
    elif r.status == "missing":
        parts.append(f"<p class='missing'>Missing. Run {esc(r.item.notebook)}.</p>")
    elif r.item.kind == "table":
        parts.append(pd.read_csv(r.files[0]).to_html(index=False, na_rep="", border=0))
    else:
        data = base64.b64encode(r.files[0].read_bytes()).decode()
        parts.append(f"<img alt='{esc(r.item.key)}' src='data:image/png;base64,{data}'>")
    return "\n".join(parts)


def _sitting_lines(meta: dict[str, Any]) -> list[str]:
    """The run's sittings (:mod:`thesis_lib.kit.sittings`) and each notebook's wall time summed
    over them, one line each, for the report's Run section."""
    lines = []
    for i, s in enumerate(meta.get("sittings") or [], start=1):
        cpu = (s.get("cpu") or {}).get("torch_dispatch", "?")
        names = ", ".join(n["name"].split("_")[0] for n in s.get("notebooks", [])) or "none"
        lines.append(
            f"sitting {i}: {s['started']}, {s['seconds'] / 60:.0f} min, {s.get('outcome')}, "
            f"commit {str(s.get('commit'))[:12]}, {s.get('cpu_model')} at {cpu}, notebooks {names}"
        )
    totals = meta.get("wall_time_per_notebook") or {}
    if len(meta.get("sittings") or []) > 1 and totals:
        lines.append(
            "wall time across the sittings: "
            + ", ".join(f"{name} {seconds / 60:.0f} min" for name, seconds in totals.items())
        )
    return lines


def _dispatch(meta: dict[str, Any]) -> str:
    """The CPU's ISA level as the run recorded it (``thesis_lib.common.cpu``), e.g. "torch dispatch AVX2"."""
    cpu = meta.get("cpu") or {}
    if not cpu:
        return "dispatch level not recorded"
    flags = ", ".join(cpu.get("isa_flags", [])) or "none"
    return f"torch dispatch {cpu.get('torch_dispatch')} (ISA flags: {flags})"


def _reference_line(meta: dict[str, Any]) -> str:
    ref = meta.get("compared_with")
    if not ref:
        return "No reference run was found to compare with."
    if ref.get("self"):
        return "This is the kit's thesis-scale reference run; other runs' reports compare with it."
    return (
        f"Compared with the reference run in `{ref['path']}` (budget {ref.get('budget')}, seed "
        f"{ref.get('seed')}, made from commit {str(ref.get('commit', '?'))[:12]})."
    )


def write_report(
    results_dir: str | Path, reference_dir: str | Path | None = REFERENCE_DIR
) -> tuple[Path, Path, list[ItemResult]]:
    """Write ``REPORT.md`` and ``REPORT.html`` in ``results_dir``; returns both paths and the items.

    ``reference_dir`` is the reference run to compare with (the committed one by
    default; None, or a folder without a run, for no comparison).
    """
    results_dir = Path(results_dir).resolve()
    ref_dir = Path(reference_dir).resolve() if reference_dir is not None else None
    if ref_dir is not None and not (ref_dir / "run_metadata.json").exists():
        ref_dir = None
    results = collect(results_dir, ref_dir)
    meta = _metadata(results_dir)
    if ref_dir is not None:
        ref_meta = compare.read_metadata(ref_dir)
        meta["compared_with"] = {
            "self": ref_dir == results_dir,
            "path": _display_path(ref_dir),
            "budget": ref_meta.get("budget"),
            "seed": ref_meta.get("seed"),
            "commit": ref_meta.get("commit"),
        }
    md_path, html_path = results_dir / "REPORT.md", results_dir / "REPORT.html"
    md_path.write_text(_markdown(results, meta))
    html_path.write_text(_html(results, meta))
    return md_path, html_path, results


def _display_path(path: Path) -> str:
    try:
        return str(path.relative_to(KIT_ROOT))
    except ValueError:
        return str(path)
