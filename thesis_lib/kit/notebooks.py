"""Execute the kit's notebooks in order with papermill.

Both ``make reproduce`` and the test suite use :func:`run_notebooks`. Each
notebook runs in its own papermill process (explicit ``python3`` kernel, cwd
``notebooks/``, absolute output path) under a per-notebook wall-clock timeout,
with the parameters ``budget``, ``seed`` and ``results_dir`` (and ``scheduler``, the
Dask cluster, for the notebooks that have it when one is given). The executed copy
goes to ``<results_root>/<budget>/``, each progress bar in it settled to one line, its final
state (:mod:`thesis_lib.kit.executed`; the terminal shows the bars live with
``log_output``). A failing notebook stops the run with the failing cell's error; its
partial output notebook is kept for inspection.
"""

from __future__ import annotations

import json
import os
import platform
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from environment.torcs.installation import installed
from thesis_lib.common.cpu import cpu_description, cpu_model
from thesis_lib.experiments.budgets import BUDGET_NAMES
from thesis_lib.kit.executed import settle_notebook_file
from thesis_lib.kit.report import write_report
from thesis_lib.kit.sittings import Sitting, read_sittings, wall_time_per_notebook
from thesis_lib.paths import KIT_ROOT, NOTEBOOKS_DIR, RESULTS_ROOT
from thesis_lib.results.registry import items_for

DEFAULT_TIMEOUT_S = {"quick": 20 * 60, "thesis": 12 * 60 * 60}
"""Per-notebook wall-clock limit. Quick runs are meant for CI and take minutes."""

_NUMBERED = re.compile(r"^(\d+)_.*\.ipynb$")


class NotebookFailed(RuntimeError):
    """A notebook raised in a cell or ran out of time."""

    def __init__(self, notebook: Path, output: Path, detail: str) -> None:
        super().__init__(f"{notebook.name} failed; partial output kept at {output}\n{detail}")
        self.notebook, self.output, self.detail = notebook, output, detail


@dataclass
class NotebookRun:
    notebook: str
    output: str
    seconds: float


def discover(notebooks_dir: Path = NOTEBOOKS_DIR) -> list[Path]:
    """Notebooks named ``NN_*.ipynb``, in numeric order."""
    found = [p for p in Path(notebooks_dir).glob("*.ipynb") if _NUMBERED.match(p.name)]
    return sorted(found, key=lambda p: (int(_NUMBERED.match(p.name).group(1)), p.name))


REQUIREMENTS = {
    "torcs": (
        lambda: installed(vision=True),
        (
            "TORCS is not installed on this machine; `make torcs` installs it "
            "(environment/torcs/README.md), then run this notebook again"
        ),
    )
}
"""What a notebook may declare it needs (``metadata.thesis_kit.requires``): a check, and
what a report says when the check fails."""


def missing_requirement(notebook: Path) -> str | None:
    """Why ``notebook`` cannot run on this machine, or None when it can."""
    meta = json.loads(Path(notebook).read_text()).get("metadata", {}).get("thesis_kit", {})
    for need in meta.get("requires", []):
        check, reason = REQUIREMENTS[need]
        if not check():
            return reason
    return None


def takes_parameter(notebook: Path, name: str) -> bool:
    """Whether the notebook's ``parameters`` cell assigns ``name``."""
    cells = json.loads(Path(notebook).read_text()).get("cells", [])
    pattern = re.compile(rf"^{re.escape(name)}\s*=", re.MULTILINE)
    return any(
        "parameters" in cell.get("metadata", {}).get("tags", [])
        and pattern.search("".join(cell.get("source", "")))
        for cell in cells
    )


def _failing_cell(output: Path) -> str:
    """The error of the first failing cell in an executed notebook, as text."""
    try:
        nb = json.loads(output.read_text())
    except (OSError, ValueError) as exc:
        return f"(could not read the partial output notebook: {exc})"
    for index, cell in enumerate(nb.get("cells", [])):
        for out in cell.get("outputs", []):
            if out.get("output_type") == "error":
                trace = "\n".join(out.get("traceback", []))
                trace = re.sub(r"\x1b\[[0-9;]*m", "", trace)  # strip ANSI colours
                source = "".join(cell.get("source", ""))
                return (
                    f"cell {index} raised {out.get('ename')}: {out.get('evalue')}\n"
                    f"--- cell source ---\n{source}\n--- traceback ---\n{trace}"
                )
    return "(no cell recorded an error; see papermill's output above)"


def _remove_previous_artefacts(notebook_name: str, results_dir: Path) -> None:
    """Delete this notebook's registry artefacts from an earlier run, so a report
    never shows a stale table or figure as produced by this run."""

    for entry in items_for(notebook_name):
        for name in (*entry.files, f"{entry.artefact}.json"):
            (results_dir / name).unlink(missing_ok=True)


def run_notebook(
    notebook: Path,
    budget: str,
    seed: int,
    results_dir: Path,
    timeout_s: float,
    log_output: bool = False,
    scheduler: str | None = None,
) -> NotebookRun:
    """Execute one notebook; raises :class:`NotebookFailed` on error or timeout.

    ``scheduler`` (``"local"`` or ``"tcp://host:8786"``) is passed to a notebook whose
    parameters cell has a ``scheduler`` knob (notebooks 01-03); the others run as they are.
    """
    results_dir = Path(results_dir).resolve()
    results_dir.mkdir(parents=True, exist_ok=True)
    output = results_dir / notebook.name
    _remove_previous_artefacts(notebook.name, results_dir)
    command = [
        sys.executable,
        "-m",
        "papermill",
        str(notebook.resolve()),
        str(output),
        "-k",
        "python3",
        "--cwd",
        str(notebook.resolve().parent),
        "--execution-timeout",
        str(int(timeout_s)),
        "-p",
        "budget",
        budget,
        "-p",
        "seed",
        str(seed),
        "-p",
        "results_dir",
        str(results_dir),
        "--no-progress-bar",
    ]
    if scheduler is not None and takes_parameter(notebook, "scheduler"):
        command += ["-p", "scheduler", scheduler]
    if log_output:
        command.append("--log-output")
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join(filter(None, [str(KIT_ROOT), os.environ.get("PYTHONPATH")])),
    )
    started = time.perf_counter()
    # A new session gives papermill and its kernel one process group to kill on timeout.
    # With log_output the cell outputs (progress bars included) stream to the terminal.
    capture = None if log_output else subprocess.PIPE
    proc = subprocess.Popen(
        command,
        env=env,
        start_new_session=True,
        stdout=capture,
        stderr=subprocess.STDOUT if capture else None,
        text=True,
    )
    try:
        log, _ = proc.communicate(timeout=timeout_s)
        seconds = time.perf_counter() - started
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise NotebookFailed(notebook, output, f"timed out after {timeout_s:.0f} s") from None
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    finally:
        _settle_progress_bars(output)
    if proc.returncode != 0:
        detail = _failing_cell(output) if output.exists() else (log or "")[-4000:]
        raise NotebookFailed(notebook, output, detail)
    return NotebookRun(notebook.name, str(output), seconds)


def _settle_progress_bars(output: Path) -> None:
    """Each progress bar of the executed copy as one line, its final state
    (:func:`thesis_lib.kit.executed.settle_notebook_file`); the terminal saw them live."""
    if not output.exists():
        return
    try:
        settle_notebook_file(output)
    except (OSError, ValueError) as exc:  # e.g. a copy cut short by a kill: kept as it is
        print(f"{output.name}: progress bars left as written ({exc})", file=sys.stderr)


def run_notebooks(
    budget: str = "quick",
    seed: int = 0,
    results_root: Path = RESULTS_ROOT,
    notebooks: list[Path] | None = None,
    timeout_s: float | None = None,
    log_output: bool = False,
    write_summary: bool = True,
    scheduler: str | None = None,
) -> list[NotebookRun]:
    """Execute every notebook (or the given ones) in order, printing a line each.

    Writes ``run_metadata.json`` beside the outputs with the budget, seed,
    machine and wall time per notebook, and the sittings of the run so far
    (:mod:`thesis_lib.kit.sittings`: a thesis-budget run that stops resumes from its
    checkpoints in the next sitting, and each sitting's commit, CPU and time are kept), and at the end (also after a failure)
    ``REPORT.md`` and ``REPORT.html`` (see :mod:`thesis_lib.kit.report`).
    """
    if budget not in BUDGET_NAMES:
        raise ValueError(f"budget must be one of {BUDGET_NAMES}, got {budget!r}")
    notebooks = discover() if notebooks is None else [Path(n) for n in notebooks]
    if not notebooks:
        raise FileNotFoundError(f"no NN_*.ipynb notebooks found in {NOTEBOOKS_DIR}")
    timeout_s = timeout_s or DEFAULT_TIMEOUT_S[budget]
    results_dir = (Path(results_root) / budget).resolve()
    runs: list[NotebookRun] = []
    total = len(notebooks)
    try:
        with Sitting(results_dir, kit_commit()) as sitting:
            for index, notebook in enumerate(notebooks, start=1):
                reason = missing_requirement(notebook)
                if reason:
                    print(f"[{index}/{total}] {notebook.name} not run: {reason}", flush=True)
                    _write_metadata(results_dir, budget, seed, runs, {notebook.name: reason})
                    continue
                print(
                    f"[{index}/{total}] {notebook.name} (budget={budget}, seed={seed}) ...",
                    flush=True,
                )
                sitting.notebook_started(notebook.name)
                started = time.perf_counter()
                try:
                    run = run_notebook(
                        notebook, budget, seed, results_dir, timeout_s, log_output, scheduler
                    )
                except NotebookFailed:
                    sitting.notebook_ended(notebook.name, time.perf_counter() - started, "failed")
                    raise
                sitting.notebook_ended(notebook.name, run.seconds)
                runs.append(run)
                print(f"[{index}/{total}] {notebook.name} done in {run.seconds:.1f} s", flush=True)
                _write_metadata(results_dir, budget, seed, runs, {})
    finally:
        # Also after a failure: the report then lists what the run did not produce.
        _write_metadata(results_dir, budget, seed, [], {})
        if write_summary:
            _report(results_dir)
    print(f"Results for budget '{budget}' are in {results_dir}", flush=True)
    return runs


def _report(results_dir: Path) -> None:

    md_path, html_path, items = write_report(results_dir)
    missing = [i.item.key for i in items if not i.produced]
    print(
        f"Report: {md_path} and {html_path.name} "
        f"({len(items) - len(missing)}/{len(items)} thesis items produced)",
        flush=True,
    )
    if missing:
        print("Missing from this run: " + ", ".join(missing), flush=True)


def _write_metadata(
    results_dir: Path, budget: str, seed: int, runs: list[NotebookRun], skipped: dict[str, str]
) -> None:
    """``run_metadata.json``: the machine, and per notebook its wall time and commit, or
    (``skipped``) why it did not run."""
    results_dir.mkdir(parents=True, exist_ok=True)
    meta_path = results_dir / "run_metadata.json"
    previous, not_run = {}, {}
    if meta_path.exists():
        try:
            stored = json.loads(meta_path.read_text())
            previous, not_run = stored.get("notebooks", {}), stored.get("skipped", {})
        except ValueError:
            previous, not_run = {}, {}
    not_run.update(skipped)
    for r in runs:
        not_run.pop(r.notebook, None)
    commit = kit_commit()
    sittings = read_sittings(results_dir)
    previous.update(
        {
            r.notebook: {
                "seconds": round(r.seconds, 1),
                "output": _relative(r.output, results_dir),
                "commit": commit,
            }
            for r in runs
        }
    )
    meta = {
        "budget": budget,
        "seed": seed,
        "commit": commit,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "cpu": cpu_description(),
        "notebooks": previous,
        "skipped": not_run,
        "sittings": sittings,
        "wall_time_per_notebook": wall_time_per_notebook(sittings),
    }
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")


def _relative(path: str | Path, folder: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(folder))
    except ValueError:
        return str(path)


def kit_commit() -> str:
    """The kit's git commit (``<sha>``, ``<sha>-dirty`` with uncommitted changes to
    tracked files, or ``unknown`` outside a git checkout): the code a run's results
    came from."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(KIT_ROOT), *args],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout.strip()

    try:
        sha = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{sha}-dirty" if dirty else sha
