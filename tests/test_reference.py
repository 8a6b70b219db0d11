"""The committed thesis-scale reference run (data/reference/thesis) and how one is made."""

import json
import re
import subprocess

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from thesis_lib.kit.compare import read_tolerances
from thesis_lib.kit.reference import make_reference
from thesis_lib.paths import KIT_ROOT, REFERENCE_DIR
from thesis_lib.results.artefacts import save_figure, save_table
from thesis_lib.results.registry import REGISTRY


def _reference_items():
    """The registry items of the notebooks the reference ran: every item of notebooks 00-04,
    both Q-network wirings' among them."""
    ran = json.loads((REFERENCE_DIR / "run_metadata.json").read_text())["notebooks"]
    return [e for e in REGISTRY.values() if e.notebook in ran]


def test_the_reference_lists_all_items_and_every_file_it_names_exists():
    report = (REFERENCE_DIR / "REPORT.md").read_text()
    items = _reference_items()
    assert len(items) >= 23  # every item of notebooks 00-03
    assert f"{len(items)} of {len(items)} thesis tables and figures" in report
    for entry in items:
        assert f"## {entry.key}." in report, entry.key
        sidecar = json.loads((REFERENCE_DIR / f"{entry.artefact}.json").read_text())
        assert sidecar["status"] in ("reproduced", "differs", "regenerated"), entry.key
        for name in entry.files:
            assert (REFERENCE_DIR / name).exists(), name
    named = re.findall(r"\]\(([^)]+)\)", report)  # the figures it shows
    assert len(named) >= sum(e.kind == "figure" for e in items)
    for name in named:
        assert (REFERENCE_DIR / name).exists(), f"REPORT.md names {name}, which is not there"
    meta = json.loads((REFERENCE_DIR / "run_metadata.json").read_text())
    assert meta["budget"] == "thesis"
    for notebook, run in meta["notebooks"].items():
        page = REFERENCE_DIR / run["output"]
        assert page.suffix == ".html" and page.exists(), notebook
        assert "<img" in page.read_text(), f"{page.name} shows no outputs"
        assert run["seconds"] > 0
    assert not list(REFERENCE_DIR.glob("*.ipynb")), "executed notebooks are kept as HTML pages"


def test_every_reference_figure_is_a_valid_picture_with_something_on_it():
    figures = sorted(REFERENCE_DIR.glob("*.png"))
    assert len(figures) >= sum(e.kind == "figure" for e in _reference_items())
    for path in figures:
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            pixels = np.asarray(image.convert("L"), dtype=float)
        assert pixels.size > 100 * 100 and pixels.std() > 1.0, f"{path.name} is blank"


def test_the_reference_is_small_and_was_made_from_a_commit_of_this_history():
    size = sum(p.stat().st_size for p in REFERENCE_DIR.rglob("*") if p.is_file())
    # 20 MB is issue 29's limit for the reference with both wirings and notebook 04 (the one
    # of 509b4eb, without them, is 14.6 MB).
    assert size <= 20e6, f"the reference is {size / 1e6:.1f} MB (at most 20 MB)"
    commit = json.loads((REFERENCE_DIR / "run_metadata.json").read_text())["commit"]
    assert re.fullmatch(r"[0-9a-f]{40}", commit), f"not a clean commit: {commit!r}"

    def git(*args):
        return subprocess.run(
            ["git", "-C", str(KIT_ROOT), *args], capture_output=True, text=True, check=False
        )

    if git("rev-parse", "--is-inside-work-tree").returncode != 0:
        pytest.skip("not a git checkout")
    if git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        pytest.skip("a shallow clone may not hold the reference's commit")
    ancestor = git("merge-base", "--is-ancestor", commit, "HEAD")
    assert ancestor.returncode == 0, f"the reference's commit {commit} is not an ancestor of HEAD"


REFERENCE_COMMIT_IN_THE_TEXTS = re.compile(r"made (?:on [0-9-]+ )?from commit `([0-9a-f]{7,40})`")
"""How the README and data/README.md name the commit the reference was made from."""


def test_the_readmes_name_the_commit_the_reference_was_made_from():
    """Stale texts fail here: a regenerated reference's commit must reach both READMEs."""
    commit = json.loads((REFERENCE_DIR / "run_metadata.json").read_text())["commit"]
    for readme in (KIT_ROOT / "README.md", KIT_ROOT / "data" / "README.md"):
        named = REFERENCE_COMMIT_IN_THE_TEXTS.findall(readme.read_text())
        assert named, f"{readme.name} does not say which commit the reference was made from"
        for short in named:
            assert commit.startswith(short), (
                f"{readme.relative_to(KIT_ROOT)} says the reference was made from {short}, "
                f"run_metadata.json says {commit[:7]}: update the text with the new numbers"
            )


ABSOLUTE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|root|home|Users|var|mnt)/[\w.-]+")
"""A path of the machine that made a run (its run folder, its clone of the kit)."""


def _absolute_paths(folder):
    found = {}
    for path in sorted(folder.iterdir()):
        if path.suffix in (".html", ".json", ".md", ".csv"):
            hits = ABSOLUTE_PATH.findall(path.read_text())
            if hits:
                found[path.name] = sorted(set(hits))[:3]
    return found


def test_the_reference_names_no_folder_of_the_machine_that_made_it():
    leaks = _absolute_paths(REFERENCE_DIR)
    assert not leaks, f"absolute paths in the reference: {leaks}"


def test_make_reference_keeps_results_leaves_out_checkpoints_and_reports_itself(tmp_path):
    run = tmp_path / "results" / "thesis"
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure("Figure 7.2", fig, run, status="differs", verdict="v", values={"best_fitness": 0.9})
    plt.close(fig)
    save_table("Table 7.1", pd.DataFrame({"a": [1]}), run, status="reproduced", verdict="v")
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "cnn.npz").write_bytes(b"x")
    (run / "best_cnn.pt").write_bytes(b"x")
    (run / "best_cnn.npy").write_bytes(b"x")
    fits = run / "rcnfq_online_checkpoint" / "fits" / "fit_0"
    fits.mkdir(parents=True)
    history = {"train_loss": [1.0, 0.5], "validation_loss": [2.0, 1.5], "target_updates": [1]}
    (fits / "history.json").write_text(json.dumps(history))
    wiring_2016 = run / "rcnfq_online_checkpoint_2016_wiring"
    wiring_2016.mkdir()
    (wiring_2016 / "episode_000.json").write_text(json.dumps({"episode": 1, "steps": 5}))
    import nbformat

    notebook = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("print('hi')")
    cell.outputs = [nbformat.v4.new_output("stream", name="stderr", text="gen 1\rgen 9\n")]
    gif = nbformat.v4.new_output("display_data", data={"image/gif": "R0lGODlh", "text/plain": "x"})
    params = nbformat.v4.new_code_cell(f'results_dir = "{run}"')
    notebook.cells = [nbformat.v4.new_markdown_cell("# Title"), cell, params]
    notebook.cells[1].outputs.append(gif)
    nbformat.write(notebook, run / "01_x.ipynb")
    (run / "run_metadata.json").write_text(
        json.dumps(
            {
                "budget": "thesis",
                "seed": 0,
                "notebooks": {"01_x.ipynb": {"seconds": 1.0, "output": "01_x.ipynb"}},
            }
        )
    )
    (run / "rnn_best_controller.json").write_text(json.dumps({"cnn": str(run / "best_cnn.pt")}))
    out = tmp_path / "reference"
    files = {p.name for p in make_reference(run, out, note="made in a test")}
    assert json.loads((out / "rnn_best_controller.json").read_text()) == {
        "cnn": "results/thesis/best_cnn.pt"
    }
    assert not _absolute_paths(out), "the machine's paths are named relative to the kit"
    assert {"figure_7_2.png", "figure_7_2.json", "table_7_1.csv", "best_cnn.npy"} <= files
    assert {"REPORT.md", "REPORT.html", "rcnfq_fit_histories.csv.gz", "run_metadata.json"} <= files
    assert "best_cnn.pt" not in files and not (out / "checkpoints").exists()
    assert "01_x.ipynb" not in files
    page = (out / "01_x.html").read_text()
    assert "Title" in page and "gen 9" in page and "gen 1" not in page
    assert "data:image/gif;base64,R0lGODlh" in page  # the animation survives
    histories = pd.read_csv(out / "rcnfq_fit_histories.csv.gz")
    assert list(histories["target_update"]) == [False, True]
    assert pd.read_csv(out / "rcnfq_2016_wiring_episodes.csv")["steps"].tolist() == [5]
    assert not (out / "rcnfq_2016_wiring_fit_histories.csv.gz").exists()  # that run had no fits
    assert "This is the kit's thesis-scale reference run" in (out / "REPORT.md").read_text()
    meta = json.loads((out / "run_metadata.json").read_text())
    assert meta["reference"]["note"] == "made in a test"
    assert meta["notebooks"]["01_x.ipynb"]["output"] == "01_x.html"
    with Image.open(run / "figure_7_2.png") as a, Image.open(out / "figure_7_2.png") as b:
        assert np.array_equal(np.asarray(a), np.asarray(b))  # lossless
    (run / "run_metadata.json").write_text(json.dumps({"budget": "quick", "seed": 0}))
    with pytest.raises(ValueError, match="thesis-budget"):
        make_reference(run, out)


def test_progress_bars_settle_to_what_a_terminal_shows():
    from thesis_lib.kit.executed import settled_progress

    assert settled_progress("gen 1\rgen 2\rgen 3\ndone\n") == "gen 3\ndone\n"
    assert settled_progress("plain\ntext") == "plain\ntext"
    assert settled_progress("\rbar 50%\rbar 100%\r") == "bar 100%"


def test_the_thesis_tolerance_table_covers_notebooks_00_and_01():
    """data/tolerances/thesis.json (three thesis-scale runs of notebooks 00 and 01) holds a rule
    for every item of those notebooks, measured at more than one seed and dispatch level."""
    table = read_tolerances("thesis")
    assert table is not None and table["budget"] == "thesis"
    items = {e.key for e in REGISTRY.values() if e.notebook.startswith(("00_", "01_"))}
    assert items <= set(table["items"]), sorted(items - set(table["items"]))
    runs = table["runs"]
    assert len({r["seed"] for r in runs}) >= 2 and len({r["torch_dispatch"] for r in runs}) >= 2
    assert table["items"]["Figure 7.2"]["best_fitness"]["width"][0] > 0  # seeds differ
    assert table["items"]["Table 7.1"]["total_parameters"]["width"] == [0.0]  # must be identical
