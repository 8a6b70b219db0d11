"""Algorithm 2 (POLICY-SEARCH-NEUROEVOLUTION) on the real race simulator at a tiny scale.

The control mapping of Section 7.4, batched evaluation against one controller at a
time (local envs and a ZeroMQ race server), the min over the two mirror tracks, the
real GA with elitism against random search, and exact resume.
"""

import numpy as np
import pytest
import torch

from environment.race.zeromq.server import RaceServerPool
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.ga import initial_population
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import (
    N_PARAMETERS,
    BatchedPolicyEvaluator,
    PolicyEvaluationConfig,
    builtin_driver_fitness,
    control_mapping,
    evaluate_population,
    evaluate_single,
    policy_search_neuroevolution,
)
from thesis_lib.policy_search.race_objective import race_fitness
from thesis_lib.policy_search.remote import ServedPolicyEvaluator, evaluate_controller_env

SHORT = PolicyEvaluationConfig(episode_steps=12)


@pytest.fixture(scope="module")
def cnn():
    torch.manual_seed(3)
    return CNNCompressor()


@pytest.fixture(scope="module")
def controllers():
    return np.random.default_rng(5).uniform(-1.5, 1.5, (3, N_PARAMETERS))


def test_control_mapping_of_section_7_4():
    outputs = np.array([[0.2, 0.4, 0.5], [3.0, 1.0, -2.0], [-3.0, -0.5, 7.0], [1.0, -1.0, 1.0]])
    expected = np.array([[0.3, 0.5], [1.0, 0.0], [-1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(control_mapping(outputs), expected)
    with pytest.raises(ValueError, match="3 outputs"):
        control_mapping(np.zeros((2, 2)))


@pytest.mark.invariance
def test_batched_evaluation_equals_one_controller_at_a_time(cnn, controllers):
    batched = evaluate_population(controllers, cnn, SHORT)
    assert batched.track_fitness.shape == (3, 2)
    for k, weights in enumerate(controllers):
        single = evaluate_single(weights, cnn, config=SHORT)
        env_fitness = evaluate_controller_env(weights, cnn, SHORT)
        # Bit for bit: a candidate's fitness does not depend on its batch-mates.
        np.testing.assert_array_equal(
            [single.track_fitness["track_a"], single.track_fitness["track_b"]],
            batched.track_fitness[k],
        )
        assert env_fitness == batched.fitness[k]
        assert single.poses["track_a"].shape == (SHORT.episode_steps + 1, 3)
        assert single.frames["track_b"].shape == (SHORT.episode_steps + 1, 64, 64)
        assert single.actions["track_a"].shape == (SHORT.episode_steps, 2)
        terms = single.terms["track_a"]
        assert race_fitness(terms) == pytest.approx(single.track_fitness["track_a"])


def test_fitness_is_the_minimum_over_the_two_tracks(cnn, controllers):
    result = evaluate_population(controllers, cnn, SHORT)
    np.testing.assert_array_equal(result.fitness, result.track_fitness.min(axis=1))
    # Random controllers do not drive the mirror tracks identically.
    assert np.abs(result.track_fitness[:, 0] - result.track_fitness[:, 1]).max() > 1e-6
    one_track = evaluate_population(controllers, cnn, SHORT.replace(tracks=("track_b",)))
    np.testing.assert_allclose(one_track.fitness, result.track_fitness[:, 1], atol=1e-9)


def test_served_evaluator_over_two_servers_equals_batched(cnn, controllers):
    """Two server sets race their shares in parallel threads; the fitness is the batched race's."""
    with RaceServerPool(2, episode_steps=SHORT.episode_steps) as pool:
        sets = [{track: client for track in SHORT.tracks} for client in pool.clients(timeout=10.0)]
        served = ServedPolicyEvaluator(sets, cnn, SHORT)
        fitness = served(controllers[:3])
        assert sorted(served.last_infos) == [0, 1, 2]
        with pytest.raises(ValueError, match="no env for track"):
            ServedPolicyEvaluator([{"track_a": sets[0]["track_a"]}], cnn, SHORT)
    np.testing.assert_array_equal(fitness, evaluate_population(controllers[:3], cnn, SHORT).fitness)


def test_remote_server_evaluation_equals_batched(cnn, controllers):
    with RaceServerPool(1, episode_steps=SHORT.episode_steps) as pool:
        (client,) = pool.clients(timeout=10.0)
        fitness = [evaluate_controller_env(w, cnn, SHORT, env=client) for w in controllers[:2]]
    batched = evaluate_population(controllers[:2], cnn, SHORT).fitness
    np.testing.assert_array_equal(fitness, batched)


def test_ga_with_elitism_is_monotone_and_beats_random_search(cnn):
    config = PolicyEvaluationConfig(episode_steps=20)
    hp = NeuroevolutionHyperparameters.rnn_thesis(
        0.2, 3, population_size=10, generations=5, elitism=1, seed=2
    )
    result = policy_search_neuroevolution(cnn, hp, config)
    best = result.logbook_frame()["max"].to_numpy()
    assert np.all(np.diff(best) >= 0)
    evaluations = int(result.logbook_frame()["nevals"].sum())
    drawn = np.random.default_rng(99).uniform(-1.5, 1.5, (evaluations, N_PARAMETERS))
    random_best = evaluate_population(drawn, cnn, config).fitness.max()  # random search
    assert result.best_fitness > random_best
    again = evaluate_population(result.best_individual, cnn, config).fitness[0]
    assert again == pytest.approx(result.best_fitness, abs=1e-9)


def test_same_seed_same_logbook_and_resume_is_exact(cnn, tmp_path):
    config = PolicyEvaluationConfig(episode_steps=8)
    hp = NeuroevolutionHyperparameters.rnn_thesis(0.2, 2, population_size=6, generations=3)
    full = policy_search_neuroevolution(cnn, hp, config)
    again = policy_search_neuroevolution(cnn, hp, config)
    assert list(full.logbook) == list(again.logbook)
    checkpoint = tmp_path / "rnn.npz"
    policy_search_neuroevolution(cnn, hp.replace(generations=1), config, checkpoint_path=checkpoint)
    resumed = policy_search_neuroevolution(cnn, hp, config, checkpoint_path=checkpoint, resume=True)
    assert resumed.resumed_from_generation == 1
    assert list(resumed.logbook) == list(full.logbook)
    np.testing.assert_array_equal(resumed.best_individual, full.best_individual)


@pytest.mark.invariance
def test_memoised_fitness_gives_the_run_that_scores_every_offspring(cnn):
    """BatchedPolicyEvaluator is deterministic, so the GA races each distinct genome once;
    the run is the same as one whose evaluator scores every invalidated offspring."""
    config = PolicyEvaluationConfig(episode_steps=8)
    hp = NeuroevolutionHyperparameters.rnn_thesis(0.02, 6, population_size=8, generations=4)
    raced = []
    memoised = BatchedPolicyEvaluator(cnn, config)
    assert memoised.deterministic

    def every_offspring(population):  # a plain callable: not deterministic, no memo
        raced.append(len(population))
        return memoised(population)

    full = policy_search_neuroevolution(cnn, hp, config, evaluator=every_offspring)
    rows_all = sum(raced)
    raced.clear()

    def counting(population):
        raced.append(len(population))
        return memoised(population)

    counting.deterministic = True
    memo = policy_search_neuroevolution(cnn, hp, config, evaluator=counting)
    assert list(memo.logbook) == list(full.logbook)
    np.testing.assert_array_equal(memo.best_individual, full.best_individual)
    assert sum(raced) < rows_all  # tournaments of 6 in 8: copies are common


def test_evaluator_interface_and_errors(cnn):
    evaluator = BatchedPolicyEvaluator(cnn, SHORT)
    population = initial_population(N_PARAMETERS, NeuroevolutionHyperparameters(seed=1))[:4]
    assert evaluator(population).shape == (4,)
    with pytest.raises(ValueError, match=r"\(N, 33\)"):
        evaluator(np.zeros((2, 32)))
    bad = population.copy()
    bad[1, 7] = np.nan
    with pytest.raises(ValueError, match="row 1, gene 7"):
        evaluator(bad)


def test_builtin_driver_reference():
    reference = builtin_driver_fitness(PolicyEvaluationConfig(episode_steps=50))
    assert reference["track_a"] == pytest.approx(reference["track_b"], abs=1e-6)
    assert 20 < reference["min"] < 60  # about 28 m at <= 10 km/h in 9.9 s, plus 0.2 * 10


def test_controller_figures(cnn, controllers):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from thesis_lib.results.plots.controller import (
        control_signals,
        controller_paths,
        drive_animation,
        figure_7_4,
        frame_strip,
    )

    run = evaluate_single(controllers[0], cnn, config=SHORT)
    assert len(run.paths) == 2 and run.paths[0].shape == (SHORT.episode_steps + 1, 2)
    frame = pd.DataFrame({"max": [1.0, 2.0], "mean": [0.5, 1.0]}, index=[0, 1])
    fig = figure_7_4({(0.02, 2): frame, (0.2, 10): frame}, {(0.2, 10): 330.7}, 5.0)
    assert len(fig.axes) == 2
    labels = [[line.get_label() for line in ax.lines] for ax in fig.axes]
    assert "thesis" in labels[1] and "thesis" not in labels[0]
    assert all("built-in driver" in names for names in labels)
    assert len(controller_paths(run).axes) == 2
    assert len(frame_strip(run, n_frames=4).axes) == 8
    signals = control_signals(run)
    np.testing.assert_allclose(signals.axes[0].lines[0].get_ydata(), run.actions["track_a"][:, 0])
    anim = drive_animation(run, every=4)
    assert "<script" in anim.to_jshtml()
    plt.close("all")


def test_fast_cnn_forward_gives_the_networks_features():
    from thesis_lib.networks import images_to_tensor
    from thesis_lib.policy_search.controller import cnn_features, prepare_cnn

    torch.manual_seed(8)
    model = CNNCompressor()
    frames = np.random.default_rng(0).integers(0, 256, (70, 64, 64), dtype=np.uint8)
    with torch.no_grad():
        expected = model(images_to_tensor(frames))
    assert (expected > 0).float().mean() > 0.2  # a network whose features are not all zero
    before = [p.clone() for p in model.parameters()]
    got = cnn_features(prepare_cnn(model), frames, normalise=False)
    np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=1e-5, atol=1e-6)
    for b, p in zip(before, model.parameters()):  # the caller's network is not changed
        assert torch.equal(b, p)
    fast = prepare_cnn(model)
    one_by_one = torch.cat([cnn_features(fast, frames[i : i + 1]) for i in range(len(frames))])
    np.testing.assert_array_equal(cnn_features(fast, frames).numpy(), one_by_one.numpy())


def test_grid_checkpoints_are_tied_to_the_cnn_they_were_made_with(cnn, tmp_path):
    """Re-running notebook 01 gives another CNN; its RNN runs must not resume the old ones."""
    from thesis_lib.experiments.chapter7_rnn import run_configuration_grid

    config = PolicyEvaluationConfig(episode_steps=6)
    hp = NeuroevolutionHyperparameters.rnn_thesis(0.2, 2, population_size=4, generations=1)
    torch.manual_seed(5)
    other_cnn = CNNCompressor()
    first = run_configuration_grid(cnn, hp, config, grid=[(0.2, 2)], checkpoint_dir=tmp_path)
    assert len(list(tmp_path.glob("rnn_seed0_mutpb0.20_tour2_*.npz"))) == 1
    resumed = run_configuration_grid(cnn, hp, config, grid=[(0.2, 2)], checkpoint_dir=tmp_path)
    assert resumed[(0.2, 2)].logbook_frame().equals(first[(0.2, 2)].logbook_frame())
    run_configuration_grid(other_cnn, hp, config, grid=[(0.2, 2)], checkpoint_dir=tmp_path)
    assert len(list(tmp_path.glob("rnn_seed0_mutpb0.20_tour2_*.npz"))) == 2


@pytest.mark.invariance
def test_grid_in_worker_processes_equals_the_sequential_grid(cnn, tmp_path):
    """workers=2 runs two configurations side by side; every run is the same computation."""
    from dataclasses import replace

    from thesis_lib.experiments.chapter7_rnn import evaluation_fingerprint, run_configuration_grid

    config = PolicyEvaluationConfig(episode_steps=6)
    hp = NeuroevolutionHyperparameters.rnn_thesis(0.2, 2, population_size=4, generations=2)
    grid = [(0.2, 2), (0.02, 2)]
    one = run_configuration_grid(cnn, hp, config, grid=grid, checkpoint_dir=tmp_path / "a")
    two = run_configuration_grid(
        cnn, hp, config, grid=grid, checkpoint_dir=tmp_path / "b", workers=2, progress=True
    )
    for key in grid:
        assert two[key].logbook_frame().equals(one[key].logbook_frame())
        np.testing.assert_array_equal(two[key].population, one[key].population)
        np.testing.assert_array_equal(two[key].best_individual, one[key].best_individual)
    with pytest.raises(ValueError, match="workers"):
        run_configuration_grid(cnn, hp, config, grid=grid, workers=0)
    # Other car physics give another fingerprint, so their checkpoints are never mixed.
    race = config.race_config()
    other = config.replace(race_overrides={"car": replace(race.car, runoff_drag=0.0)})
    assert evaluation_fingerprint(cnn, other) != evaluation_fingerprint(cnn, config)


def _spawned_children() -> list[int]:
    """PIDs of this process's spawned worker processes, read from /proc.

    (Not the multiprocessing resource tracker, which is a child too.)
    """
    import os
    from pathlib import Path

    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and b"spawn_main" in cmdline:
            pids.append(int(stat.parent.name))
    return pids


def _run_bounded(call, timeout_s: float) -> BaseException | None:
    """Run ``call`` in a thread; fail the test (instead of hanging) if it takes too long."""
    import threading

    outcome: list[BaseException | None] = []

    def target():
        try:
            call()
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout_s)
    timed_out = not outcome
    if timed_out:  # clean up before failing, so pytest itself can exit
        import os
        import signal

        for pid in _spawned_children():
            os.kill(pid, signal.SIGKILL)
        thread.join(10)
    assert not timed_out, f"the grid was still running after {timeout_s} s: a worker was waited for"
    return outcome[0]


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="reads /proc")
def test_a_failed_or_killed_grid_worker_is_reported_and_the_other_run_stopped(cnn, tmp_path):
    """One run fails (a corrupt checkpoint) or its process is killed: the grid raises at once
    and the other, still running configuration is terminated instead of waited for."""
    import os
    import signal
    import threading
    import time
    from concurrent.futures.process import BrokenProcessPool

    from thesis_lib.experiments.chapter7_rnn import evaluation_fingerprint, run_configuration_grid

    config = PolicyEvaluationConfig(episode_steps=20)
    hp = NeuroevolutionHyperparameters.rnn_thesis(0.2, 2, population_size=4, generations=10_000)
    grid = [(0.2, 2), (0.02, 2)]

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    tag = evaluation_fingerprint(cnn, config)
    (corrupt / f"rnn_seed0_mutpb0.20_tour2_{tag}.npz").write_bytes(b"not a checkpoint")
    raised = _run_bounded(
        lambda: run_configuration_grid(
            cnn, hp, config, grid=grid, checkpoint_dir=corrupt, workers=2
        ),
        timeout_s=60,
    )
    assert isinstance(raised, ValueError) and "not a readable" in str(raised)
    time.sleep(0.5)
    assert _spawned_children() == []

    killed = tmp_path / "killed"

    def kill_one_worker_once_running():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list(killed.glob("*.npz"))) < 2:
            time.sleep(0.1)
        children = _spawned_children()
        if children:
            os.kill(children[0], signal.SIGKILL)

    killer = threading.Thread(target=kill_one_worker_once_running, daemon=True)
    killer.start()
    raised = _run_bounded(
        lambda: run_configuration_grid(
            cnn, hp, config, grid=grid, checkpoint_dir=killed, workers=2
        ),
        timeout_s=90,
    )
    assert isinstance(raised, BrokenProcessPool)
    killer.join(timeout=5)
    time.sleep(0.5)
    assert _spawned_children() == []


def test_variant_settings_reach_the_ga_the_evaluation_and_the_car():
    from environment.race.simulator import CarParams
    from thesis_lib.experiments.chapter7_rnn import variant_settings

    hp = NeuroevolutionHyperparameters(population_size=4, tournament_size=2, generations=1)
    new_hp, config = variant_settings(
        hp, SHORT, elitism=1, normalise_features=False, runoff_drag=0.0
    )
    assert new_hp == hp.replace(elitism=1)
    assert config.normalise_features is False and config.episode_steps == SHORT.episode_steps
    assert config.race_config().car == CarParams(runoff_drag=0.0)
    assert variant_settings(hp, SHORT) == (hp, SHORT)
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['runof_drag'\]"):
        variant_settings(hp, SHORT, runof_drag=0.0)
    with pytest.raises(ValueError, match="episode_steps"):
        variant_settings(hp, SHORT, episode_steps=0)


def test_run_variant_runs_algorithm_2_with_the_change(cnn):
    from thesis_lib.experiments.chapter7_rnn import run_variant

    hp = NeuroevolutionHyperparameters(population_size=4, tournament_size=2, generations=1)
    run = run_variant(cnn, hp, SHORT, elitism=1, episode_steps=6)
    assert run.hyperparameters == hp.replace(elitism=1)
    assert run.generation_best_fitness[1] >= run.generation_best_fitness[0]


def test_a_replay_reports_its_check_the_driver_ratio_and_the_asphalt():
    from thesis_lib.policy_search.controller import ControllerRun

    terms = {
        t: {"distance": 250.0, "collisions": 0.0, "ever_off_track": off}
        for t, off in (("track_a", 0.0), ("track_b", 3.0))
    }
    run = ControllerRun(
        tracks=("track_a", "track_b"),
        fitness=240.0,
        track_fitness={"track_a": 250.0, "track_b": 240.0},
        terms=terms,
        poses={},
        frames={},
        actions={"track_a": np.zeros((500, 2)), "track_b": np.zeros((500, 2))},
        outputs={},
    )
    assert not run.stays_on_track
    text = run.summary(ga_fitness=240.0, driver_fitness=300.0)
    assert "identical" in text and "80% of the built-in driver" in text
    assert "off the asphalt (of 500): track_a 0, track_b 3" in text
    assert "DIFFERENT by +1.00e+00" in run.summary(239.0, 300.0)
    table = run.terms_table()
    assert table["track"].tolist() == ["track_a", "track_b"]
    assert table["fitness"].tolist() == [250.0, 240.0]


def test_evolution_settings_follow_the_budgets_and_section_7_6_2():
    from thesis_lib.experiments.budgets import RNN_EVOLUTION
    from thesis_lib.experiments.chapter7_rnn import evolution_settings

    hp, config = evolution_settings("quick")
    quick = RNN_EVOLUTION["quick"]
    assert (hp.population_size, hp.generations) == (quick["population_size"], quick["generations"])
    assert config.episode_steps == quick["episode_steps"] and config.speed_limit_kmh == 10.0
    assert hp == NeuroevolutionHyperparameters.rnn_thesis(population_size=20, generations=10)
    thesis_hp, thesis_config = evolution_settings("thesis")
    assert (thesis_hp.population_size, thesis_config.episode_steps) == (96, 500)
    assert (thesis_hp.elitism, thesis_hp.init_scheme) == (0, "uniform")
    with pytest.raises(ValueError, match="budget must be one of"):
        evolution_settings("medium")


def test_config_description_names_the_races():
    text = PolicyEvaluationConfig(episode_steps=120).description()
    assert text == "races of 120 control steps (24 s) on track_a, track_b"


def test_save_best_controller_saves_the_fittest_configuration(cnn, tmp_path):
    import json

    from thesis_lib.experiments.chapter7_rnn import run_variant, save_best_controller

    hp = NeuroevolutionHyperparameters(population_size=4, tournament_size=2, generations=1)
    runs = {(0.02, 2): run_variant(cnn, hp, SHORT, seed=1), (0.2, 2): run_variant(cnn, hp, SHORT)}
    key = max(runs, key=lambda k: runs[k].best_fitness)
    replay = evaluate_single(runs[key].best_individual, cnn, config=SHORT)
    paths = save_best_controller(runs, replay, SHORT, tmp_path, "quick", 0, 30.5, "best_cnn.pt")
    assert [p.name for p in paths] == ["rnn_best_controller.npy", "rnn_best_controller.json"]
    np.testing.assert_array_equal(np.load(paths[0]), runs[key].best_individual)
    record = json.loads(paths[1].read_text())
    assert record["fitness"] == runs[key].best_fitness == replay.fitness
    assert (record["mutation_probability"], record["tournament_size"]) == key
    assert record["episode_steps"] == 12 and record["builtin_driver_fitness"] == 30.5
    assert record["track_fitness"] == replay.track_fitness and record["cnn"] == "best_cnn.pt"
    assert record["stays_on_track"] == replay.stays_on_track
