"""Chapter 7's items get their status from the rule next to them: a scaled-down run
is never "reproduced", and each rule decides on constructed runs as stated."""

import json
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from thesis_lib.results.chapter7_items import save_figure_7_3, save_figure_7_4


def status(results, stem) -> str:
    return json.loads((results / f"{stem}.json").read_text())["status"]


def curve_run(points, mean_share=0.7) -> SimpleNamespace:
    """A 101-generation run whose maximum passes through ``points`` {generation: fitness}
    (linear in between) and whose mean is ``mean_share`` of it (a callable of the
    generation, or a number)."""
    generations = np.arange(101)
    maximum = np.interp(generations, list(points), list(points.values()))
    share = mean_share(generations) if callable(mean_share) else mean_share
    frame = pd.DataFrame({"max": maximum, "mean": share * maximum}, index=generations)
    return SimpleNamespace(best_fitness=float(maximum.max()), logbook_frame=lambda: frame)


def thesis_like_grid(changes: dict | None = None) -> dict:
    """The four configurations behaving as Section 7.6.2 describes (driver 275, threshold
    250): 0.20/10 best and near it by generation 12, 0.02/2 second with its mean closing
    in, 0.20/2 collapsing for good after generation 8, 0.02/10's mean far from its max."""
    grid = {
        (0.20, 10): {0: 80, 5: 260, 12: 269.8, 39: 270, 100: 270},
        (0.02, 2): {0: 70, 8: 255, 100: 265},
        (0.20, 2): {0: 75, 8: 262, 15: 120, 23: 78, 100: 90},
        (0.02, 10): {0: 60, 9: 252, 100: 258},
    }
    means = {(0.02, 2): lambda g: 0.6 + 0.38 * g / 100, (0.02, 10): 0.75}
    changes = changes or {}
    grid.update({k: v for k, v in changes.items() if k != "means"})
    means.update(changes.get("means", {}))
    return {k: curve_run(points, means.get(k, 0.7)) for k, points in grid.items()}


@pytest.mark.parametrize(
    "changes, driver, scaled_down, expected",
    [
        ({}, 275.0, None, "reproduced"),  # every claim holds; the best is 98 % of the driver
        ({}, 400.0, None, "differs"),  # 270 is 68 % of a driver of 400
        ({(0.02, 10): {0: 60, 9: 252, 100: 280}}, 275.0, None, "differs"),  # 0.02/10 best
        ({}, 275.0, "Quick run", "differs"),
    ],
)
def test_figure_7_4_needs_a_thesis_best_configuration_near_the_driver_and_every_claim(
    tmp_path, changes, driver, scaled_down, expected
):
    runs = thesis_like_grid(changes)
    _, verdict = save_figure_7_4(runs, driver, 250.0, tmp_path, scaled_down)
    assert status(tmp_path, "figure_7_4") == expected
    assert f"{max(r.best_fitness for r in runs.values()):.1f}" in verdict


@pytest.mark.parametrize(
    "changes, failing",
    [
        ({}, set()),
        ({(0.02, 10): {0: 60, 15: 252, 100: 258}}, {"passed_threshold_early"}),  # at 15, not 10
        ({(0.02, 2): {0: 70, 8: 255, 100: 275}}, {"best_020_10", "second_002_2"}),
        ({(0.02, 10): {0: 60, 9: 252, 100: 268}}, {"second_002_2"}),
        ({(0.20, 10): {0: 80, 5: 260, 12: 262, 39: 270, 100: 270}}, {"early_near_best_020_10"}),
        ({(0.20, 2): {0: 75, 8: 262, 23: 78, 60: 200, 100: 90}}, {"collapse_020_2"}),  # recovers
        ({(0.20, 2): {0: 75, 8: 262, 23: 200, 100: 210}}, {"collapse_020_2"}),  # a dip, no collapse
        ({"means": {(0.02, 10): lambda g: np.where(g == 50, 0.95, 0.75)}}, {"mean_far_002_10"}),
    ],
)
def test_each_claim_of_figure_7_4_is_tested_on_its_own(tmp_path, changes, failing):
    _, verdict = save_figure_7_4(thesis_like_grid(changes), 275.0, 250.0, tmp_path, None)
    values = json.loads((tmp_path / "figure_7_4.json").read_text())["values"]
    decided = {k.removeprefix("claim "): v for k, v in values.items() if k.startswith("claim ")}
    assert len(decided) == 6 and "cannot be tested" not in decided.values()
    assert {k for k, v in decided.items() if v == "does not hold"} == failing
    assert f"{6 - len(failing)} of 6 testable claims" in verdict


def test_a_short_or_partial_grid_says_which_claims_it_cannot_test(tmp_path):
    short = {
        k: SimpleNamespace(
            best_fitness=r.best_fitness, logbook_frame=lambda r=r: r.logbook_frame().iloc[:11]
        )
        for k, r in thesis_like_grid().items()
    }
    _, verdict = save_figure_7_4(short, 275.0, 250.0, tmp_path, "Quick run")
    values = json.loads((tmp_path / "figure_7_4.json").read_text())["values"]
    assert values["claim passed_threshold_early"] == "holds"  # 10 generations are enough
    for name in ("best_020_10", "second_002_2", "early_near_best_020_10", "collapse_020_2"):
        assert values[f"claim {name}"] == "cannot be tested", name
    assert values["claim mean_far_002_10"] == "cannot be tested"
    assert "fewer than 12" in verdict and "collapse came at generation 23" in verdict
    assert "too small a budget to rank" in verdict
    one = {(0.20, 10): thesis_like_grid()[(0.20, 10)]}  # e.g. the TORCS notebook's one run
    _, verdict = save_figure_7_4(one, 275.0, 250.0, tmp_path, None)
    values = json.loads((tmp_path / "figure_7_4.json").read_text())["values"]
    assert values["claim early_near_best_020_10"] == "holds"
    assert values["claim collapse_020_2"] == "cannot be tested" and "0.20/2 did not run" in verdict
    assert values["claim passed_threshold_early"] == "cannot be tested"  # not every one ran
    assert status(tmp_path, "figure_7_4") == "reproduced"  # every claim it can test holds
    late = {(0.20, 10): curve_run({0: 80, 5: 260, 12: 262, 39: 270, 100: 270})}
    save_figure_7_4(late, 275.0, 250.0, tmp_path, None)
    assert status(tmp_path, "figure_7_4") == "differs"  # 262 by generation 12: 97 % of 270


def test_figure_7_3_needs_fitness_and_feature_spread_to_grow(tmp_path):
    rng = np.random.default_rng(0)
    tight = rng.normal(0.5, 0.01, (40, 3))
    spread = rng.uniform(0, 1, (40, 3))

    class Objective:
        def features(self, individual):
            return individual

    def run(last_features, fitness):
        generations = [tight] * 10 + [last_features]
        return SimpleNamespace(generation_best=generations, generation_best_fitness=fitness)

    labels = [0] * 20 + [1] * 20
    rising = np.linspace(0.5, 1.0, 11)
    save_figure_7_3(run(spread, rising), Objective(), labels, 0.2, tmp_path, None)
    assert status(tmp_path, "figure_7_3") == "reproduced"
    save_figure_7_3(run(spread, rising), Objective(), labels, 0.2, tmp_path, "Quick run")
    assert status(tmp_path, "figure_7_3") == "differs"
    save_figure_7_3(run(tight * 0.9, rising), Objective(), labels, 0.2, tmp_path, None)
    assert status(tmp_path, "figure_7_3") == "differs"  # the features did not spread out


def test_figure_7_2_at_the_thesis_scale_reports_the_seed_spread(tmp_path):
    from thesis_lib.results.chapter7_items import save_figure_7_2
    from thesis_lib.results.tables import sweep_summary

    def run(best, seed):
        frame = pd.DataFrame(
            {"max": np.linspace(0.5, best, 5), "mean": np.linspace(0.2, best - 0.1, 5)}
        ).assign(nevals=10)
        return SimpleNamespace(
            best_fitness=best,
            generation_best_fitness=list(frame["max"]),
            logbook_frame=lambda: frame,
            hyperparameters=SimpleNamespace(seed=seed),
            wall_time_s=1.0,
        )

    sweeps = {
        0: {0.05: run(0.90, 1), 0.20: run(1.26, 2)},
        1: {0.05: run(0.85, 3), 0.20: run(1.10, 4)},
    }
    save_figure_7_2(sweeps, sweep_summary(sweeps), 0, 1.006, tmp_path, None, "A note.")
    meta = json.loads((tmp_path / "figure_7_2.json").read_text())
    assert meta["status"] == "reproduced"  # seed 0's best, 1.26, reaches 1.25
    assert "over 2 seeds the best fitness at 0.20 was 1.180" in meta["verdict"]
    assert meta["verdict"].endswith("A note.")
    save_figure_7_2(sweeps, sweep_summary(sweeps), 1, 1.006, tmp_path, None)
    assert status(tmp_path, "figure_7_2") == "differs"  # seed 1's best is 1.10


def test_the_grid_tables_of_notebook_02():
    from thesis_lib.results.tables import figure_7_4_comparison, grid_wall_times

    def run(best):
        frame = pd.DataFrame({"max": [100.0, 240.0, best], "mean": [50.0, 90.0, 100.0]})
        return SimpleNamespace(
            best_fitness=best,
            generation_best_fitness=list(frame["max"]),
            logbook_frame=lambda: frame.assign(nevals=96),
            hyperparameters=SimpleNamespace(generations=2),
            wall_time_s=30.0,
        )

    runs = {(0.02, 2): run(260.0), (0.20, 10): run(245.0)}
    wall = grid_wall_times(runs)
    assert wall["evaluations"].tolist() == [288, 288] and wall["seconds / generation"][0] == 10.0
    table = figure_7_4_comparison(runs, driver_fitness=275.0, threshold=250.0).set_index(
        ["mutpb α3", "tournament α1"]
    )
    assert table.loc[(0.02, 2), "kit first gen ≥ threshold"] == 2
    assert table.loc[(0.20, 10), "kit first gen ≥ threshold"] == "not reached"
    assert table.loc[(0.02, 2), "kit first gen ≥ 90% driver"] == 2  # 247.5
    assert table.loc[(0.20, 10), "kit / driver"] == round(245 / 275, 3)
    assert table.loc[(0.20, 10), "thesis best"] != "-"  # the thesis ran this configuration


def test_notebook_02_loads_the_named_compressor_or_evolves_a_small_one(tmp_path, capsys):
    from thesis_lib.experiments.chapter7_cnn import load_or_evolve_compressor
    from thesis_lib.neuroevolution.compressor import save_compressor
    from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS

    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_or_evolve_compressor(tmp_path / "missing.pt", tmp_path)
    saved = save_compressor(np.linspace(-1, 1, N_PARAMETERS), tmp_path / "mine.pt")
    cnn, origin = load_or_evolve_compressor(saved, tmp_path)
    assert origin == str(saved) and sum(p.numel() for p in cnn.parameters()) == N_PARAMETERS
    cnn, origin = load_or_evolve_compressor(None, tmp_path / "empty")
    assert "evolved here" in origin and "NOTE" in capsys.readouterr().out
