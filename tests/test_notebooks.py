"""The real notebooks execute end to end at the quick budget, through the same
runner as ``make reproduce``; and the runner reports a failing cell."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import nbformat
import pytest

from thesis_lib.kit import browser
from thesis_lib.kit.executed import stray_results
from thesis_lib.kit.notebooks import (
    NotebookFailed,
    discover,
    missing_requirement,
    run_notebook,
    run_notebooks,
)
from thesis_lib.kit.pages import markdown_math, notebook_page
from thesis_lib.kit.sittings import read_sittings


@pytest.mark.long_running(seconds=594)
def test_every_notebook_runs_at_the_quick_budget_and_its_report_lists_every_item(
    tmp_path, subtests
):
    """One test, not two sharing a fixture: under xdist a session fixture runs once per
    worker, so two tests reading it could execute the notebooks twice. A notebook whose
    requirement this machine lacks (notebook 04 without TORCS) is skipped and its items
    are reported as not run."""
    runs = run_notebooks("quick", seed=0, results_root=tmp_path)
    results_dir = tmp_path / "quick"
    runnable = [p.name for p in discover() if missing_requirement(p) is None]
    assert [r.notebook for r in runs] == runnable
    for run in runs:
        executed = json.loads((results_dir / run.notebook).read_text())
        errors = [
            o
            for c in executed["cells"]
            for o in c.get("outputs", [])
            if o.get("output_type") == "error"
        ]
        assert not errors
    meta = json.loads((results_dir / "run_metadata.json").read_text())
    assert meta["budget"] == "quick" and set(meta["notebooks"]) == {r.notebook for r in runs}
    assert meta["cpu"]["torch_dispatch"] and meta["cpu_model"]
    assert set(meta["skipped"]) == {p.name for p in discover()} - set(runnable)
    (sitting,) = meta["sittings"]
    assert sitting["outcome"] == "finished"
    assert [n["name"] for n in sitting["notebooks"]] == runnable
    _report_lists_every_thesis_item_as_produced_with_real_figures(results_dir, runnable)
    for run in runs:
        strays = stray_results(nbformat.read(results_dir / run.notebook, as_version=4))
        assert not strays, f"{run.notebook}: cells end in a bare value (cell, Out): {strays}"
    with subtests.test("the pages in headless Chromium"):
        _pages_show_their_equations_in_headless_chromium(results_dir, runs, tmp_path / "pages")


def _text(value):
    return "".join(value) if isinstance(value, list) else value


def _notebook(path, *sources):
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    params = nbformat.v4.new_code_cell('budget = "quick"\nseed = 0\nresults_dir = "."')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params] + [nbformat.v4.new_code_cell(s) for s in sources]
    nbformat.write(nb, path)
    return path


def test_failing_cell_stops_the_run_with_its_error_and_keeps_partial_output(tmp_path):
    nb = _notebook(
        tmp_path / "09_broken.ipynb",
        "print('before', budget, seed)",
        "raise ValueError('deliberate failure for the runner test')",
        "print('never')",
    )
    with pytest.raises(NotebookFailed) as failure:
        run_notebook(nb, "quick", 3, tmp_path / "out", timeout_s=120)
    message = str(failure.value)
    assert "ValueError" in message and "deliberate failure" in message
    partial = json.loads((tmp_path / "out" / "09_broken.ipynb").read_text())
    printed = "".join(
        _text(o.get("text", ""))
        for c in partial["cells"]
        if "before" in _text(c.get("source", ""))
        for o in c.get("outputs", [])
    )
    assert "before quick 3" in printed  # parameters were injected, earlier cells kept


@pytest.mark.long_running(seconds=30)
def test_each_sitting_of_a_run_is_recorded_with_its_notebooks(tmp_path):
    """A failed sitting and the one that resumes the run are both in run_metadata.json,
    and the notebooks' wall times add up across them (thesis_lib.kit.sittings)."""
    first = _notebook(tmp_path / "08_fine.ipynb", "print('fine')")
    flaky = _notebook(
        tmp_path / "09_flaky.ipynb",
        "import pathlib\nif not pathlib.Path(results_dir, 'go').exists(): raise SystemExit(3)",
    )
    with pytest.raises(NotebookFailed):
        run_notebooks("quick", 0, tmp_path, [first, flaky], timeout_s=120, write_summary=False)
    (tmp_path / "quick" / "go").touch()
    run_notebooks("quick", 0, tmp_path, [flaky], timeout_s=120, write_summary=False)
    meta = json.loads((tmp_path / "quick" / "run_metadata.json").read_text())
    failed, resumed = meta["sittings"]
    assert (failed["outcome"], resumed["outcome"]) == ("failed", "finished")
    assert [(n["name"], n["outcome"]) for n in failed["notebooks"]] == [
        ("08_fine.ipynb", "finished"),
        ("09_flaky.ipynb", "failed"),
    ]
    assert failed["commit"] == resumed["commit"] == meta["commit"]
    times = meta["wall_time_per_notebook"]
    assert times["09_flaky.ipynb"] == pytest.approx(
        failed["notebooks"][1]["seconds"] + resumed["notebooks"][0]["seconds"], abs=0.2
    )


def _descendants(pid: int) -> list[int]:
    table = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True, check=True)
    children: dict[int, list[int]] = {}
    for line in table.stdout.splitlines():
        child, parent = map(int, line.split())
        children.setdefault(parent, []).append(child)
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


@pytest.mark.long_running(seconds=40)
def test_a_killed_sitting_is_recorded_as_interrupted_and_the_next_one_appended(tmp_path):
    """A run killed mid-notebook (the machine switched off) leaves its sitting marked
    "interrupted" with the notebook it was in; the sitting that resumes is added after it."""
    slow = _notebook(tmp_path / "09_slow.ipynb", "import time\ntime.sleep(120)")
    script = (
        "import sys; from thesis_lib.kit.notebooks import run_notebooks; "
        "run_notebooks('quick', 0, sys.argv[1], [sys.argv[2]], timeout_s=300, write_summary=False)"
    )
    sittings = tmp_path / "quick" / "sittings.json"
    run = subprocess.Popen(
        [sys.executable, "-c", script, str(tmp_path), str(slow)], start_new_session=True
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "09_slow" not in (
            sittings.read_text() if sittings.exists() else ""
        ):
            time.sleep(0.2)
        time.sleep(3)  # papermill and its kernel are up
    finally:
        # as a switched-off machine would: the run, papermill and the kernel (each in its
        # own process group) die at once
        for pid in [run.pid, *_descendants(run.pid)]:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
        run.wait(10)
    (killed,) = read_sittings(tmp_path / "quick")
    assert killed["outcome"] == "interrupted" and killed["ended"] is None
    assert [(n["name"], n["outcome"]) for n in killed["notebooks"]] == [("09_slow.ipynb", None)]
    fine = _notebook(tmp_path / "08_fine.ipynb", "print('fine')")
    run_notebooks("quick", 0, tmp_path, [fine], timeout_s=120, write_summary=False)
    assert [s["outcome"] for s in read_sittings(tmp_path / "quick")] == ["interrupted", "finished"]


@pytest.mark.long_running(seconds=21)
def test_notebook_over_its_time_limit_is_stopped(tmp_path):
    nb = _notebook(tmp_path / "09_slow.ipynb", "import time\ntime.sleep(600)")
    with pytest.raises(NotebookFailed, match="timed out|Timeout|timeout"):
        run_notebook(nb, "quick", 0, tmp_path / "out", timeout_s=20)


def _report_lists_every_thesis_item_as_produced_with_real_figures(results_dir, runnable):
    """Issue 7: the quick run produces every registry item of the notebooks that ran (the
    others' are listed as not run), and no figure is blank."""
    import numpy as np
    from PIL import Image

    from thesis_lib.results.registry import REGISTRY

    report = (results_dir / "REPORT.md").read_text()
    assert "MISSING" not in report, "the quick run left thesis items missing"
    assert (results_dir / "REPORT.html").exists()
    for entry in REGISTRY.values():
        assert f"## {entry.key}." in report
        if entry.notebook not in runnable:
            assert not any((results_dir / name).exists() for name in entry.files)
            continue
        for name in entry.files:
            assert (results_dir / name).exists(), f"{entry.key}: {name} was not produced"
        if entry.kind == "figure":
            with Image.open(results_dir / entry.files[0]) as image:
                assert image.format == "PNG"
                pixels = np.asarray(image.convert("L"), dtype=float)
            assert pixels.var() > 25.0, f"{entry.key}: the figure is (nearly) blank"


def _pages_show_their_equations_in_headless_chromium(results_dir, runs, pages):
    """Issue 28: each executed notebook's page (``notebook_page``) and REPORT.html, rendered
    in headless Chromium, show no raw LaTeX, and each page whose markdown has equations has
    ``<math>`` elements. Without Chromium this part is skipped (``make browser``), in CI failed."""
    if browser.chromium() is None:
        if os.environ.get("CI"):
            pytest.fail(f"CI renders the pages in headless Chromium: {browser.INSTALL}")
        pytest.skip(f"Chromium is not installed: {browser.INSTALL}")
    pages.mkdir()
    expects_math = {results_dir / "REPORT.html": False}
    for run in runs:
        page = pages / run.notebook.replace(".ipynb", ".html")
        assert notebook_page(results_dir / run.notebook, page) == [], page.name
        cells = nbformat.read(results_dir / run.notebook, as_version=4).cells
        expects_math[page] = any(
            markdown_math(c.source) for c in cells if c.cell_type == "markdown"
        )
    for page, math in expects_math.items():
        rendered = browser.read_rendered(browser.rendered_dom(page))
        assert browser.page_problems(rendered, math) == [], page.name


def test_the_executed_copy_keeps_one_line_per_progress_bar(tmp_path):
    """Issue 28: tqdm's redraws, each its own stream output while the notebook runs, are
    settled to one line per bar, its final state, in the saved copy."""
    loop = (
        "import time\nfrom tqdm import tqdm\nfor run in range(3):\n"
        "    for _ in tqdm(range(8), desc=f'run {run}', leave=False, mininterval=0):\n"
        "        time.sleep(0.06)"
    )
    nb = _notebook(tmp_path / "09_bars.ipynb", loop, "print('after')")
    run_notebook(nb, "quick", 0, tmp_path / "out", timeout_s=120)
    executed = nbformat.read(tmp_path / "out" / "09_bars.ipynb", as_version=4)
    (cell,) = [c for c in executed.cells if "tqdm(" in c.source]
    assert [o.get("name") for o in cell.outputs] == ["stderr"]
    lines = cell.outputs[0].text.split("\n")
    assert [line.split(":")[0] for line in lines] == ["run 0", "run 1", "run 2"]
    assert all("8/8" in line for line in lines), lines


SOLUTIONS = sorted((discover()[0].parent / "solutions").glob("*.ipynb"))


@pytest.mark.long_running
@pytest.mark.parametrize("path", SOLUTIONS, ids=[p.name for p in SOLUTIONS])
def test_exercise_solutions_run_at_the_quick_budget(path, tmp_path):
    """The worked solutions execute, and their own checks (asserts) hold."""
    run = run_notebook(path, "quick", 0, tmp_path, timeout_s=900)
    executed = json.loads((tmp_path / run.notebook).read_text())
    printed = "".join(
        _text(o.get("text", "")) for c in executed["cells"] for o in c.get("outputs", [])
    )
    assert "not yet" not in printed, "a worked solution fails its own check_ function"
