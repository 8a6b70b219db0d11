"""Chapter 8's plan and verdict rules (thesis_lib.experiments.chapter8), on constructed histories."""

import numpy as np
import pytest

from thesis_lib.experiments.budgets import rcnfq_settings, scaled_down_label
from thesis_lib.experiments.chapter8 import (
    beats_random,
    experiment_config,
    overfitting_pattern,
    side_fits,
    sweep_name,
    with_dropout_name,
)
from thesis_lib.rcnfq.history import FitHistory


def history(train, validation) -> FitHistory:
    h = FitHistory()
    for k, (t, v) in enumerate(zip(train, validation)):
        h.record(k, float(t), float(v))
    return h


def test_the_thesis_pattern_of_figure_8_7_is_recognised():
    k = np.arange(100)
    train = 1.0 * np.exp(-k / 20)  # falls towards 0
    validation = 0.5 + 0.01 * k  # lowest at once, then rises
    ok, text = overfitting_pattern(history(train, validation))
    assert ok and "lowest 0.500 at iteration 0" in text


@pytest.mark.parametrize(
    "train, validation, why",
    [
        (np.linspace(1, 0.5, 100), 0.5 + 0.01 * np.arange(100), "training loss only halves"),
        (np.exp(-np.arange(100) / 20), np.linspace(1, 0.4, 100), "validation keeps improving"),
        (np.exp(-np.arange(100) / 20), 0.5 + 1e-3 * (np.arange(100) - 60) ** 2, "late best"),
        (np.exp(-np.arange(100) / 20), np.r_[0.5, np.full(99, 0.52)], "validation flat"),
    ],
)
def test_curves_without_the_pattern_are_not_called_reproduced(train, validation, why):
    ok, _ = overfitting_pattern(history(train, validation))
    assert not ok, why


def test_the_last_episode_must_beat_every_random_episode_not_just_episode_1():
    assert beats_random(-0.10, [-0.40, -0.38])
    assert not beats_random(-0.39, [-0.40, -0.38])  # beats one random episode, not all
    with pytest.raises(ValueError, match="at least one"):
        beats_random(0.0, [])


def test_the_thesis_plan_is_16600_iterations_and_runs_the_figure_8_7_twin_once():
    config = experiment_config("thesis")
    fits = side_fits(config, rcnfq_settings("thesis"))
    loop = sum(config.fit_hyperparameters(k).iterations for k in range(config.n_fits()))
    assert loop == 1000 + 1650 + 1650
    assert sum(f.hyperparameters.iterations for f in fits.values()) == 8 * 1000 + 2 * 1650 + 1000
    # at the thesis budget the dropout-on twin of Figure 8.7 is the sweep's η = 2.5e-4 mini fit
    assert "with_dropout" not in fits and with_dropout_name(fits) == sweep_name(2.5e-4, False)
    twin = fits[with_dropout_name(fits)].hyperparameters
    no_dropout = fits["no_dropout"].hyperparameters
    assert (twin.dropout, no_dropout.dropout) == (0.25, 0.0)
    assert (twin.iterations, twin.learning_rate, twin.full_batch) == (
        no_dropout.iterations,
        no_dropout.learning_rate,
        no_dropout.full_batch,
    )
    # Figures 8.3/8.4: the batch mode the thesis did not keep
    assert fits["other_batch_mode_2"].hyperparameters.full_batch is False
    assert fits["other_batch_mode_3"].hyperparameters.full_batch is True


def test_the_quick_plan_runs_its_own_dropout_twin():
    fits = side_fits(experiment_config("quick"), rcnfq_settings("quick"))
    assert with_dropout_name(fits) == "with_dropout"
    assert fits["with_dropout"].hyperparameters.iterations == 150
    assert all(f.max_steps == 150 for n, f in fits.items() if n.startswith("sweep"))


def test_variant_config_sets_loop_and_fit_settings_and_refuses_unknown_names():
    from thesis_lib.experiments.chapter8 import experiment_config, variant_config, variant_name

    base = experiment_config("quick", 0)
    changed = variant_config(base, replay="accumulate", wiring="published")
    assert changed.replay == "accumulate" and base.replay == "episode"
    assert changed.fit_overrides == {"wiring": "published"}
    assert all(changed.fit_hyperparameters(k).wiring == "published" for k in range(3))
    assert variant_config(base) == base
    with pytest.raises(ValueError, match="unknown setting.*wirring"):
        variant_config(base, wirring="published")
    with pytest.raises(ValueError, match="sampling"):
        variant_config(base, sampling="sometimes")  # refused before anything runs
    with pytest.raises(ValueError, match="replay"):
        variant_config(base, replay="all")
    assert variant_name() == "baseline"
    assert variant_name(wiring="published", replay="accumulate") == (
        "replay=accumulate,wiring=published"
    )
    assert "/" not in variant_name(softmax_temperature="a/b")


def test_scaled_down_label_of_chapter_8():
    assert scaled_down_label("thesis", iteration_scale=1.0) is None
    assert (
        scaled_down_label("thesis", iteration_scale=0.1) == "Scaled-down run (iteration_scale 0.1)"
    )
    assert scaled_down_label("quick", iteration_scale=0.02) == "Quick run"
