"""Chapter 7 on the real TORCS (notebook 04): J raced on TORCS, the scale table, the report's items.

The tests that race need TORCS (``make torcs``); without it they skip and the rest run.
"""

import json

import numpy as np
import pytest

from environment.torcs.installation import installed
from thesis_lib.experiments.chapter7_torcs import closest_reading, driver_fitness, scale_table
from thesis_lib.kit import notebooks as runner
from thesis_lib.kit.report import collect
from thesis_lib.networks import CNNCompressor
from thesis_lib.policy_search.race_objective import race_fitness
from thesis_lib.policy_search.torcs import TorcsObjective, torcs_config
from thesis_lib.results.registry import NB_TORCS, REGISTRY, items_for

needs_torcs = pytest.mark.skipif(
    not installed(vision=True), reason="TORCS is not installed: run `make torcs`"
)


def _row(**changes):
    row = {
        "driver": "simple",
        "track": "g-track-1",
        "speed_limit_kmh": 10.0,
        "steps": 500,
        "time": 10.57,
        "distance": 28.5,
        "damage": 100.0,
        "max_speed_kmh": 10.5,
        "control_change_mean": 0.01,
        "control_change_mean_5hz": 0.02,
    }
    return {**row, **changes}


def test_the_scale_table_scores_each_race_with_the_section_7_5_fitness():
    rows = [_row(), _row(driver="bt:2", distance=300.0, steps=5000, time=105.8)]
    table = scale_table(rows)
    per_step = race_fitness(
        {"distance": 28.5, "damage": 100.0, "max_velocity": 10.5, "control_change": 0.01}
    )
    assert table.loc[0, "fitness (c per step)"] == pytest.approx(float(per_step), abs=0.01)
    assert table.loc[0, "fitness (c at 5 Hz)"] == pytest.approx(float(per_step) - 1.0, abs=0.01)
    assert closest_reading(table)["driver"] == "bt:2"  # 300 + 2.1 - ... is nearest 330.7


def test_torcs_items_have_their_own_files_and_belong_to_notebook_04():
    torcs = items_for(NB_TORCS)
    assert {i.key for i in torcs} >= {"Figure 7.2 (TORCS)", "Figure 7.4 (TORCS)"}
    assert REGISTRY["Figure 7.4 (TORCS)"].artefact == "figure_7_4_torcs"
    assert REGISTRY["Kit table: transfer (TORCS)"].kind == "table"
    assert len({i.artefact for i in REGISTRY.values()}) == len(REGISTRY)  # no two share a file


def test_a_notebook_that_needs_torcs_is_reported_not_run_without_it(tmp_path, monkeypatch):
    notebook = tmp_path / "04_x.ipynb"
    notebook.write_text(
        json.dumps({"cells": [], "metadata": {"thesis_kit": {"requires": ["torcs"]}}})
    )
    monkeypatch.setitem(runner.REQUIREMENTS, "torcs", (lambda: False, "run `make torcs`"))
    assert runner.missing_requirement(notebook) == "run `make torcs`"
    monkeypatch.setitem(runner.REQUIREMENTS, "torcs", (lambda: True, "run `make torcs`"))
    assert runner.missing_requirement(notebook) is None
    results = tmp_path / "quick"
    results.mkdir()
    meta = {"budget": "quick", "seed": 0, "skipped": {NB_TORCS: "run `make torcs`"}}
    (results / "run_metadata.json").write_text(json.dumps(meta))
    states = {r.item.key: r for r in collect(results)}
    assert states["Figure 7.4 (TORCS)"].status == "not run"
    assert states["Figure 7.4 (TORCS)"].verdict == "run `make torcs`"
    assert not states["Figure 7.4 (TORCS)"].produced
    assert states["Figure 7.4"].status == "missing"  # other notebooks' items are still missing


@needs_torcs
def test_a_controller_scores_the_same_on_torcs_alone_and_in_any_batch():
    """Every race restarts its TORCS car, so a row's fitness depends on that row only."""
    rng = np.random.default_rng(0)
    population = rng.uniform(-1.5, 1.5, (3, 33))
    config = torcs_config(episode_steps=12)
    with TorcsObjective.of(CNNCompressor(), config, base_port=3301) as objective:
        together = objective(population)
        infos = objective.last_infos
        alone = objective(population[2:3])
        reversed_ = objective(population[::-1])
    assert alone[0] == together[2]
    np.testing.assert_array_equal(reversed_[::-1], together)
    assert set(infos[0]) == set(config.tracks)
    for track_infos in infos.values():
        for info in track_infos.values():
            assert -1.0 < info["distance"] < 20.0  # since the start of the race, not the line
    assert together == pytest.approx(
        [min(race_fitness(i) for i in infos[k].values()) for k in range(3)]
    )


@needs_torcs
def test_the_simple_driver_drives_both_tracks_under_the_limit():
    result = driver_fitness(torcs_config(episode_steps=40), base_port=3331)
    infos = result["infos"]
    assert result["fitness"] == min(result["per_track"].values())
    for info in infos.values():
        assert 10.0 < info["distance"] < 25.0  # 40 x 0.18 s at up to 10 km/h
        assert info["max_velocity"] < 12.0


@needs_torcs
@pytest.mark.dask
def test_a_dask_cluster_of_two_torcs_workers_scores_as_one_process():
    """Each worker starts its own TORCS instances (ports offset by its pid) on first use."""
    from thesis_lib.common.dask import DaskEvaluator, connect

    population = np.random.default_rng(1).uniform(-1.5, 1.5, (4, 33))
    config = torcs_config(episode_steps=8)
    cnn = CNNCompressor()
    with TorcsObjective.of(cnn, config, base_port=3361) as here:
        expected = here(population)
    objective = TorcsObjective.of(cnn, config, base_port=3401, offset_ports_by_pid=True)
    with connect("local", n_workers=2) as client, DaskEvaluator(client, objective) as evaluator:
        np.testing.assert_array_equal(evaluator(population), expected)
        assert len(evaluator.chunks(len(population))) == 2  # one chunk per TORCS worker


@needs_torcs
def test_a_torcs_instance_that_dies_between_races_is_relaunched_and_the_next_race_runs():
    """The GA's client survives its server's death between two races (the watcher relaunches
    it; the next reset identifies again) instead of failing the whole run."""
    from environment.race.scr.client import ScrRaceEnv
    from environment.torcs.instance import TorcsInstance
    from environment.torcs.runs import TorcsSettings

    with TorcsInstance(3391, TorcsSettings()) as instance:
        env = ScrRaceEnv(port=instance.port, episode_steps=5, timeout=30.0)
        try:
            env.reset()
            for _ in range(5):
                env.step(np.array([0.0, 1.0]))
            before = instance.launches
            instance.kill()
            assert instance.wait_restarted(before)
            _, info = env.reset()
            for _ in range(5):
                _, _, _, _, info = env.step(np.array([0.0, 1.0]))
            assert info["distance"] > 0.5 and info["control_step"] == 5
        finally:
            env.close()
