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


def grid_run(best: float) -> SimpleNamespace:
    frame = pd.DataFrame({"max": np.linspace(best / 2, best, 11), "mean": np.linspace(0, best, 11)})
    return SimpleNamespace(best_fitness=best, logbook_frame=lambda: frame)


@pytest.mark.parametrize(
    "bests, scaled_down, expected",
    [
        ({(0.02, 2): 240.0, (0.20, 10): 200.0}, None, "reproduced"),  # a thesis best, >= 80 %
        ({(0.02, 2): 200.0, (0.20, 10): 150.0}, None, "differs"),  # 200 / 275 < 80 %
        ({(0.02, 10): 260.0, (0.20, 10): 200.0}, None, "differs"),  # not one of the thesis's two
        ({(0.02, 2): 240.0, (0.20, 10): 200.0}, "Quick run", "differs"),
    ],
)
def test_figure_7_4_needs_a_thesis_best_configuration_near_the_driver(
    tmp_path, bests, scaled_down, expected
):
    runs = {key: grid_run(best) for key, best in bests.items()}
    _, verdict = save_figure_7_4(runs, 275.0, 250.0, tmp_path, scaled_down)
    assert status(tmp_path, "figure_7_4") == expected
    assert f"{max(bests.values()):.1f}" in verdict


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
