"""Chapter 8's items get their status from the rule next to them: a scaled-down run
is never "reproduced", and each rule decides on constructed runs as stated."""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest

from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.summaries import curve_roughness
from thesis_lib.results.chapter8_items import (
    save_batch_modes,
    save_figure_8_7,
    save_rewards,
    smoothest_curve,
)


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


def test_table_8_5_and_figure_8_6_reproduce_when_their_claims_hold_on_the_kit_run(tmp_path):
    from test_chapter8 import q_summary

    from thesis_lib.results.chapter8_items import save_q_predictions

    table, _ = save_q_predictions(q_summary(), tmp_path, None)
    assert status(tmp_path, "table_8_5") == status(tmp_path, "figure_8_6") == "reproduced"
    assert {"kit greedy_share", "thesis greedy_share (inferred)", "kit greedy_mean"} <= set(table)
    meta = json.loads((tmp_path / "table_8_5.json").read_text())
    assert meta["values"]["claim single_favourite"] == "holds"
    assert meta["values"]["last_episode_greedy_favourite"] == "left"
    assert "on the thesis's own numbers every one holds" in meta["verdict"]
    assert "thesis: 'left' on 99.5% of the greedy steps" in meta["verdict"]
    assert "greedy shares are inferred from its counts" in meta["verdict"]  # why -0.5% occurs
    save_q_predictions(q_summary(favourite_share=0.6), tmp_path, None)
    assert status(tmp_path, "table_8_5") == "differs"
    assert status(tmp_path, "figure_8_6") == "reproduced"  # its own claims still hold
    save_q_predictions(q_summary(means=(-0.4, -1.2, -0.9)), tmp_path, None)
    assert status(tmp_path, "figure_8_6") == "differs"
    save_q_predictions(q_summary(), tmp_path, "Quick run", wiring="published")
    meta = json.loads((tmp_path / "table_8_5_2016_wiring.json").read_text())
    assert meta["key"] == "Table 8.5 (2016 wiring)" and meta["status"] == "differs"
    assert meta["verdict"].startswith("Quick run: 2 of 2 testable claims hold")
    assert (tmp_path / "figure_8_6_2016_wiring.png").exists()


def test_the_2016_wiring_items_come_from_one_run_of_the_loop_with_that_wiring(tmp_path):
    """A tiny run of the whole loop with wiring="published" and every side fit: each fit
    used the 2016 wiring, and save_run_items saves every "(2016 wiring)" item of a run."""
    from thesis_lib.experiments.chapter8 import side_fits, variant_config
    from thesis_lib.rcnfq.online import OnlineConfig, run_online
    from thesis_lib.results.chapter8_items import save_run_items, save_table_8_2_2016
    from thesis_lib.results.registry import REGISTRY, WIRING_ITEMS, wiring_key

    base = OnlineConfig(episode_length=24, iteration_scale=0.002, seed=1, torch_threads=1)
    config = variant_config(base, wiring="published")
    settings = {
        "sweep_iterations": 2,
        "sweep_every": 1,
        "subset_steps": None,
        "no_dropout_iterations": 2,
        "no_dropout_every": 1,
    }
    fits = side_fits(config, settings)
    run = run_online(config, tmp_path / "run", side_fits=tuple(fits.values()), progress=False)
    histories = [*run.histories, *run.side_histories.values()]
    assert len(histories) == 3 + len(fits)
    assert {h.hyperparameters["wiring"] for h in histories} == {"published"}
    made = save_run_items(run, fits, [-0.4, -0.35], tmp_path, "Quick run", "published")
    save_table_8_2_2016(tmp_path)
    for key in WIRING_ITEMS:
        entry = REGISTRY[wiring_key(key, "published")]
        assert all((tmp_path / name).exists() for name in entry.files), entry.key
        meta = json.loads((tmp_path / f"{entry.artefact}.json").read_text())
        assert meta["status"] == "differs", entry.key  # a quick run, or Table 8.2's activation
        assert entry.thesis_values == REGISTRY[key].thesis_values
    assert set(made) == {wiring_key(k, "published") for k in WIRING_ITEMS} - {
        "Table 8.2 (2016 wiring)"
    }
    assert not list(tmp_path.glob("table_8_5.*"))  # the default wiring's items are untouched
    plt.close("all")


def _sweep(smooth_rate: float) -> dict:
    """Eight 400-iteration curves, all noisy except the mini-batch one at ``smooth_rate``."""
    rng = np.random.default_rng(0)
    sweep = {}
    for lr in (1e-3, 2.5e-4, 1e-4, 2.5e-5):
        for full in (True, False):
            curve = np.linspace(1.3, 1.0, 400)
            if lr != smooth_rate or full:
                curve = curve + rng.normal(0, 0.05, 400)
            sweep[(lr, full)] = history(curve)
    return sweep


@pytest.mark.parametrize("smooth_rate, claim", [(2.5e-5, "holds"), (1e-3, "does not hold")])
def test_figure_8_2_names_the_smoothest_curve_against_the_thesis(smooth_rate, claim):
    text, values = smoothest_curve(_sweep(smooth_rate))
    assert values["smoothest"] == f"{smooth_rate:g} mini"
    assert values["claim smoothest_at_2.5e-5"] == claim
    assert "thesis 1.07 at epoch 396" in text
    # iteration 396 of the 2.5e-5 curves is read where the curve is that long
    assert {k for k in values if k.startswith("loss at 396")} == {
        "loss at 396 full batch",
        "loss at 396 mini batch",
    }


def test_curve_roughness_is_scale_free_and_orders_jagged_above_smooth():
    smooth = np.linspace(2.0, 1.0, 100)
    jagged = smooth + np.where(np.arange(100) % 2, 0.1, -0.1)
    assert curve_roughness(jagged) > 5 * curve_roughness(smooth)
    assert curve_roughness(10 * jagged) == pytest.approx(curve_roughness(jagged))
    assert np.isnan(curve_roughness([1.0]))


@pytest.mark.parametrize(
    "mini_bests, full_bests, expected, phrase",
    [
        ([0.90, 0.92, 0.91], [1.00, 0.98, 0.99], "reproduced", "every mini-batch seed beat"),
        ([0.90, 1.05, 0.91], [1.00, 0.98, 0.99], "differs", "within the seeds' spread"),
        ([1.10, 1.05, 1.08], [1.00, 0.98, 0.99], "differs", "full batch lower on average"),
    ],
)
def test_batch_mode_figures_test_the_ordering_against_the_seeds_spread(
    tmp_path, mini_bests, full_bests, expected, phrase
):
    fulls = [history(np.linspace(1.2, b, 50)) for b in full_bests]
    minis = [history(np.linspace(1.2, b, 50)) for b in mini_bests]
    save_batch_modes({"Figure 8.3": (fulls, minis)}, tmp_path, None)
    plt.close("all")
    sidecar = json.loads((tmp_path / "figure_8_3.json").read_text())
    assert sidecar["status"] == expected
    assert phrase in sidecar["verdict"]
    assert sidecar["values"]["mini_best_per_seed"] == pytest.approx(mini_bests)
