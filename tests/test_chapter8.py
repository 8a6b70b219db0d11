"""Chapter 8's plan and verdict rules (thesis_lib.experiments.chapter8), on constructed histories."""

import numpy as np
import pytest

from thesis_lib.experiments.budgets import rcnfq_settings, scaled_down_label
from thesis_lib.experiments.chapter8 import (
    batch_mode_name,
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


def test_the_thesis_plan_is_29800_iterations_and_runs_the_figure_8_7_twin_once():
    config = experiment_config("thesis")
    fits = side_fits(config, rcnfq_settings("thesis"))
    loop = sum(config.fit_hyperparameters(k).iterations for k in range(config.n_fits()))
    assert loop == 1000 + 1650 + 1650
    # the sweep, the two other batch modes, 2 more seeds x 2 modes x 2 batches, Figure 8.7
    sides = 8 * 1000 + 2 * 1650 + 2 * 2 * 2 * 1650 + 1000
    assert sum(f.hyperparameters.iterations for f in fits.values()) == sides
    assert loop + sides == 29800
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
    # ... and both modes again with 2 more fit seeds each (3 seeds per mode), on the same batch
    for k in (1, 2):
        kept = experiment_config("thesis").fit_hyperparameters(k)
        for full in (True, False):
            again = [fits[batch_mode_name(k, full, j)] for j in (1, 2)]
            assert [f.hyperparameters.full_batch for f in again] == [full, full]
            assert [f.hyperparameters.seed for f in again] == [kept.seed + 1, kept.seed + 2]
            assert all(f.after_episode == k and f.max_steps is None for f in again)
        assert batch_mode_name(k, True, 3) not in fits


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


def q_summary(favourite_share=1.0, means=(-0.4, -0.9, -1.2), forward=(0.1, 0.9), last_width=0.5):
    """A constructed Table 8.5 summary: episode 1 random, then episodes 2-4 with the
    per-episode mean Q ``means`` (Q uniform within ±0.5, ±``last_width`` in the last
    episode), 'left' taking ``favourite_share`` of the greedy steps, and forward's (mean
    offset, max) in the last episode against left's (0, 0.5)."""
    import pandas as pd

    from thesis_lib.rcnfq.summaries import q_prediction_summary

    rng = np.random.default_rng(0)
    actions, greedy_q, taken_q = [rng.integers(0, 4, 400)], [np.full(400, np.nan)], [None]
    for k, mean in enumerate(means):
        random = rng.random(400) < 0.5
        greedy_pick = np.where(rng.random(400) < favourite_share, 2, 0)
        acts = np.where(random, rng.integers(0, 4, 400), greedy_pick)
        width = last_width if k == len(means) - 1 else 0.5
        q = mean + rng.uniform(-width, width, 400)
        if k == len(means) - 1:
            q[acts == 2] = np.clip(q[acts == 2], None, mean + 0.5)
            q[acts == 0] = np.clip(q[acts == 0] + forward[0], None, mean + forward[1])
        actions.append(acts)
        greedy_q.append(np.where(random, np.nan, q))
        taken_q.append(q)
    summary = q_prediction_summary(actions, greedy_q, taken_q)
    assert isinstance(summary, pd.DataFrame)
    return summary


def test_the_thesis_numbers_pass_its_own_claims_about_table_8_5_and_figure_8_6():
    from thesis_lib.experiments.chapter8 import figure_8_6_claims, table_8_5_claims
    from thesis_lib.results.registry import thesis_q_frame

    claims = table_8_5_claims(thesis_q_frame()) + figure_8_6_claims(thesis_q_frame())
    assert [c.holds for c in claims] == [True, True, True, True]
    assert "'left' on 99.5% of the greedy steps" in claims[0].numbers
    assert "'left' (4231 steps)" in claims[1].numbers  # forward against left, as the thesis says
    assert "-0.461 (episode 2) -> -1.030 (episode 3) -> -1.176 (episode 4)" in claims[2].numbers


@pytest.mark.parametrize(
    "change, failing",
    [
        ({}, set()),
        ({"favourite_share": 0.6}, {"single_favourite"}),
        ({"means": (-0.4, -1.2, -0.9)}, {"means_fall"}),
        ({"forward": (-0.3, 0.9)}, {"forward_higher"}),  # higher max, lower mean
        ({"forward": (0.1, 0.2)}, {"forward_higher"}),  # higher mean, lower max
        ({"last_width": 0.1}, {"range_stays_wide"}),
    ],
)
def test_each_claim_of_table_8_5_and_figure_8_6_fails_on_its_own(change, failing):
    from thesis_lib.experiments.chapter8 import figure_8_6_claims, table_8_5_claims

    summary = q_summary(**change)
    claims = table_8_5_claims(summary) + figure_8_6_claims(summary)
    assert {c.name for c in claims if c.holds is False} == failing
    assert all(c.holds is not None for c in claims)


def test_claims_without_predictions_cannot_be_tested():
    from thesis_lib.experiments.chapter8 import figure_8_6_claims, table_8_5_claims
    from thesis_lib.rcnfq.summaries import q_prediction_summary

    summary = q_prediction_summary([np.array([0, 1, 2, 3])], [np.full(4, np.nan)])  # ε = 1
    claims = table_8_5_claims(summary) + figure_8_6_claims(summary)
    assert [c.holds for c in claims] == [None, None, None, None]
    assert "no greedy step" in claims[0].numbers
