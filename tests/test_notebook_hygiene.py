"""Committed notebooks carry no outputs and exactly one papermill 'parameters' cell."""

import json
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


SOLUTIONS_DIR = REPO / "notebooks" / "solutions"


def tracked_notebooks() -> list[Path]:
    listed = subprocess.run(
        ["git", "ls-files", "*.ipynb"], cwd=REPO, capture_output=True, text=True, check=False
    ).stdout.split()
    on_disk = sorted((REPO / "notebooks").glob("*.ipynb")) + sorted(SOLUTIONS_DIR.glob("*.ipynb"))
    return sorted({REPO / p for p in listed} | set(on_disk))


ALL_NOTEBOOKS = tracked_notebooks()
SOLUTIONS = [p for p in ALL_NOTEBOOKS if p.parent == SOLUTIONS_DIR]
NOTEBOOKS = [p for p in ALL_NOTEBOOKS if p not in SOLUTIONS]


def test_there_are_notebooks():
    assert NOTEBOOKS, "notebooks/ holds no notebooks"


@pytest.mark.parametrize("path", ALL_NOTEBOOKS, ids=[p.name for p in ALL_NOTEBOOKS])
def test_notebook_is_clean(path):
    nb = json.loads(path.read_text())
    cells = nb["cells"]
    dirty = [i for i, c in enumerate(cells) if c.get("outputs") or c.get("execution_count")]
    assert not dirty, f"{path.name}: cells {dirty} carry outputs; strip them before committing"
    tagged = [
        i for i, c in enumerate(cells) if "parameters" in c.get("metadata", {}).get("tags", [])
    ]
    assert len(tagged) == 1, f"{path.name}: {len(tagged)} cells tagged 'parameters', need exactly 1"
    source = "".join(cells[tagged[0]]["source"])
    for name in ("budget", "seed", "results_dir"):
        assert f"{name} =" in source, f"{path.name}: parameters cell lacks {name!r}"
    assert nb["metadata"]["kernelspec"]["name"] == "python3"
    assert nb["metadata"]["language_info"]["name"] == "python"


def test_notebooks_are_the_registry_chapters_numbered_in_reading_order():
    from thesis_lib.results.registry import REGISTRY

    names = [p.name for p in NOTEBOOKS]
    assert {p.parent for p in NOTEBOOKS} == {REPO / "notebooks"}, "a notebook outside notebooks/"
    numbers = [name.split("_", 1)[0] for name in names]
    assert numbers == [f"{k:02d}" for k in range(len(names))], (
        f"notebooks must be numbered 00, 01, ... without gaps or repeats; got {names}"
    )
    made_by = {entry.notebook for entry in REGISTRY.values()}
    assert made_by <= set(names), (
        f"the registry names notebooks that do not exist: {made_by - set(names)}"
    )
    without_items = [n for n in names if n not in made_by]
    assert not without_items, f"notebooks that make no thesis table or figure: {without_items}"


def test_every_notebook_on_disk_is_tracked_by_git():
    listed = subprocess.run(
        ["git", "ls-files", "notebooks/*.ipynb"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    if listed.returncode != 0:
        pytest.skip(f"not a git checkout: {listed.stderr.strip()}")
    tracked = {REPO / p for p in listed.stdout.split()}
    untracked = [p.name for p in ALL_NOTEBOOKS if p not in tracked]
    assert not untracked, f"notebooks not committed (a fresh clone would lack them): {untracked}"


def test_each_solutions_notebook_answers_a_notebook_with_exercises():
    assert SOLUTIONS, "notebooks/solutions/ holds no solutions"
    for path in SOLUTIONS:
        number, rest = path.name.split("_", 1)
        assert rest.endswith("_solutions.ipynb"), f"{path.name}: name it NN_<notebook>_solutions"
        chapter = REPO / "notebooks" / (rest.removesuffix("_solutions.ipynb") + ".ipynb")
        chapter = chapter.with_name(f"{number}_{chapter.name}")
        assert chapter in NOTEBOOKS, f"{path.name} answers no notebook ({chapter.name} is missing)"
        text = chapter.read_text()
        assert "## Exercises" in text, f"{chapter.name} has no Exercises section to answer"
        assert f"solutions/{path.name}" in text, f"{chapter.name} does not point to {path.name}"
