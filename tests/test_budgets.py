"""The notebooks' shared start and budget labels (thesis_lib.experiments.budgets)."""

import random

import numpy as np
import pytest
import torch

from thesis_lib.experiments.budgets import scaled_down_label, start_notebook


def test_start_notebook_resolves_and_creates_the_folder_and_seeds_everything(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    results_dir, show_progress, device = start_notebook("quick", 7, "results/quick")
    assert results_dir == (tmp_path / "results" / "quick") and results_dir.is_dir()
    assert show_progress is False and device.type in {"cpu", "cuda"}
    drawn = (random.random(), np.random.rand(), torch.rand(1).item())
    random.seed(7), np.random.seed(7), torch.manual_seed(7)
    assert drawn == (random.random(), np.random.rand(), torch.rand(1).item())
    assert (
        f"budget=quick, seed=7, device={device}, results in {results_dir}"
        in capsys.readouterr().out
    )


def test_start_notebook_shows_progress_at_the_thesis_budget_unless_told(tmp_path):
    assert start_notebook("thesis", 0, tmp_path).show_progress is True
    assert start_notebook("thesis", 0, tmp_path, show_progress=False).show_progress is False
    assert start_notebook("quick", 0, tmp_path, show_progress=True).show_progress is True


def test_start_notebook_refuses_an_unknown_budget_or_seed(tmp_path):
    with pytest.raises(
        ValueError, match=r"budget must be one of \['quick', 'thesis'\], got 'fast'"
    ):
        start_notebook("fast", 0, tmp_path)
    with pytest.raises(TypeError, match="seed must be an int"):
        start_notebook("quick", "0", tmp_path)


def test_scaled_down_label_names_a_quick_run_and_is_none_at_the_thesis_budget():
    assert scaled_down_label("quick", "population 32") == "Quick run (population 32)"
    assert scaled_down_label("thesis", "population 32") is None
    assert scaled_down_label("quick") == "Quick run"
    with pytest.raises(ValueError, match="budget must be one of"):
        scaled_down_label("Quick", "population 32")
