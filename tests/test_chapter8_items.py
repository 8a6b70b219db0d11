"""Chapter 8's items get their status from the rule next to them: a scaled-down run
is never "reproduced", and each rule decides on constructed runs as stated."""

import json

import numpy as np
import pytest

from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.results.chapter8_items import save_batch_modes, save_figure_8_7, save_rewards


def history(validation, train=None, iterations=None) -> FitHistory:
    validation = np.asarray(validation, dtype=float)
    train = validation + 0.1 if train is None else np.asarray(train, dtype=float)
    h = FitHistory(n_train=4500, n_validation=500, target_updates=[0])
    for k, (t, v) in enumerate(zip(train, validation)):
        h.record(k, float(t), float(v))
    return h


def status(results, stem) -> str:
    return json.loads((results / f"{stem}.json").read_text())["status"]


@pytest.mark.parametrize(
    "mini_best, scaled_down, expected",
    [(0.9, None, "reproduced"), (1.1, None, "differs"), (0.9, "Quick run", "differs")],
)
def test_batch_mode_figures_reproduce_only_when_mini_wins_at_the_thesis_scale(
    tmp_path, mini_best, scaled_down, expected
):
    full = history(np.linspace(1.2, 1.0, 50))
    mini = history(np.linspace(1.2, mini_best, 50))
    pairs = {"Figure 8.3": (full, mini), "Figure 8.4": (full, mini)}
    table, figures = save_batch_modes(pairs, tmp_path, scaled_down)
    assert len(table) == 2 and len(figures) == 2
    assert status(tmp_path, "figure_8_3") == status(tmp_path, "figure_8_4") == expected


def test_rewards_reproduce_only_when_the_last_episode_beats_every_random_episode(tmp_path):
    rewards = [np.full(100, r, dtype=np.float32) for r in (-0.4, -0.3, -0.3, -0.2)]
    save_rewards(rewards, [-0.38, -0.35], tmp_path, None)
    assert status(tmp_path, "table_8_4") == status(tmp_path, "figure_8_5") == "reproduced"
    save_rewards(rewards, [-0.38, -0.15], tmp_path, None)  # one random episode did better
    assert status(tmp_path, "table_8_4") == "differs"
    save_rewards(rewards, [-0.38, -0.35], tmp_path, "Quick run")
    assert status(tmp_path, "table_8_4") == "differs"
    save_rewards(rewards, None, tmp_path, None)  # a replay: no robot for a random baseline
    meta = json.loads((tmp_path / "table_8_4.json").read_text())
    assert meta["status"] == "regenerated" and "not compared" in meta["verdict"]


def test_figure_8_7_needs_the_pattern_without_dropout_and_not_with_it(tmp_path):
    k = np.arange(100)
    overfit = history(0.5 + 0.01 * k, train=np.exp(-k / 20))
    regular = history(np.linspace(1, 0.4, 100), train=np.linspace(1, 0.5, 100))
    save_figure_8_7(overfit, regular, tmp_path, None)
    assert status(tmp_path, "figure_8_7") == "reproduced"
    save_figure_8_7(overfit, overfit, tmp_path, None)  # the dropout twin overfits too
    assert status(tmp_path, "figure_8_7") == "differs"
    save_figure_8_7(regular, regular, tmp_path, None)
    assert status(tmp_path, "figure_8_7") == "differs"
