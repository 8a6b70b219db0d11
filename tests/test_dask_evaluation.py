"""Fitness and independent runs on Dask (thesis_lib.common.dask), on a LocalCluster of
2 single-thread worker processes bound to 127.0.0.1; every result is compared with the
in-process one, bit for bit."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import torch

from thesis_lib.common.dask import DaskEvaluator, NoWorkersError, busy_worker, connect
from thesis_lib.data.images import training_images
from thesis_lib.experiments.budgets import rcnfq_settings
from thesis_lib.experiments.chapter8 import side_fits, sweep_name
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.checkpoints import checkpoint_progress
from thesis_lib.neuroevolution.compressor import CompressorObjective
from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS as CNN_PARAMETERS
from thesis_lib.neuroevolution.ga import neuroevolution
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import N_PARAMETERS as RNN_PARAMETERS
from thesis_lib.policy_search.controller import BatchedPolicyEvaluator, PolicyEvaluationConfig
from thesis_lib.rcnfq.online import OnlineConfig, run_online

pytestmark = pytest.mark.dask


@pytest.fixture(scope="module")
def client():
    with connect("local", n_workers=2) as client:
        yield client


def cnn() -> CNNCompressor:
    torch.manual_seed(0)
    return CNNCompressor()


def rnn_population(n: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.5, 1.5, (n, RNN_PARAMETERS))


def test_local_cluster_binds_to_localhost_with_single_thread_workers(client):
    assert client.scheduler.address.startswith("tcp://127.0.0.1:")
    assert sorted(client.nthreads().values()) == [1, 1]
    assert all(address.startswith("tcp://127.0.0.1:") for address in client.nthreads())


@pytest.mark.invariance
def test_a_cnn_generation_has_the_in_process_fitness_for_any_chunking(client):
    images = training_images()
    population = np.random.default_rng(0).uniform(-1.5, 1.5, (12, CNN_PARAMETERS))
    population[7] = population[2]  # a duplicate, as in an evolved population
    expected = CompressorObjective(images)(population)
    for chunks in (1, 3):
        with DaskEvaluator(
            client, CompressorObjective(images), chunks_per_worker=chunks
        ) as evaluator:
            assert len(evaluator.chunks(len(population))) == 2 * chunks
            assert np.array_equal(evaluator(population), expected)


@pytest.mark.invariance
def test_an_rnn_generation_of_short_races_has_the_in_process_fitness(client):
    config = PolicyEvaluationConfig(episode_steps=25)
    population = rnn_population(7)
    expected = BatchedPolicyEvaluator(cnn(), config)(population)
    assert np.unique(expected).size > 3  # the races differ, so the order is checked
    with DaskEvaluator(
        client, BatchedPolicyEvaluator(cnn(), config), chunks_per_worker=2
    ) as evaluator:
        assert np.array_equal(evaluator(population), expected)
        # and a whole GA run on it is the in-process run (DEAP's draws are the run's own)
        hp = NeuroevolutionHyperparameters.rnn_thesis(
            population_size=6, tournament_size=2, generations=2
        )
        here = neuroevolution(RNN_PARAMETERS, BatchedPolicyEvaluator(cnn(), config), hp)
        there = neuroevolution(RNN_PARAMETERS, evaluator, hp)
    assert list(there.logbook) == list(here.logbook)
    assert np.array_equal(there.population, here.population)


def test_killing_a_worker_during_a_generation_gives_the_same_fitness(client):
    config = PolicyEvaluationConfig(episode_steps=60)
    population = rnn_population(8, seed=2)
    expected = BatchedPolicyEvaluator(cnn(), config)(population)
    with DaskEvaluator(
        client, BatchedPolicyEvaluator(cnn(), config), chunks_per_worker=2
    ) as evaluator:
        futures = evaluator.submit(population)
        victim = busy_worker(client, futures)
        pid = client.run(os.getpid, workers=[victim])[victim]
        os.kill(pid, signal.SIGKILL)
        fitness = evaluator.gather(futures)
        assert not any(f.status == "error" for f in futures)
    assert np.array_equal(fitness, expected)
    assert victim not in client.nthreads()  # that worker is gone (its nanny starts a new one)
    client.wait_for_workers(2, timeout=60)


def test_no_worker_left_says_so_and_the_checkpoint_keeps_the_last_full_generation(tmp_path):
    images = training_images()
    hp = NeuroevolutionHyperparameters.cnn_thesis(
        population_size=6, tournament_size=2, generations=1
    )
    checkpoint = tmp_path / "run.npz"
    with connect("local", n_workers=1) as lonely:
        evaluator = DaskEvaluator(lonely, CompressorObjective(images), no_workers_grace_s=1.0)
        neuroevolution(CNN_PARAMETERS, evaluator, hp, checkpoint_path=checkpoint, progress=False)
        lonely.cluster.scale(0)
        deadline = time.monotonic() + 30
        while lonely.nthreads() and time.monotonic() < deadline:
            time.sleep(0.1)
        with pytest.raises(NoWorkersError, match="has had no worker for 1 s"):
            neuroevolution(
                CNN_PARAMETERS,
                evaluator,
                hp.replace(generations=3),
                checkpoint_path=checkpoint,
                resume=True,
                progress=False,
            )
    assert checkpoint_progress(checkpoint)[0] == 1


@pytest.mark.invariance
def test_the_figure_8_2_grid_on_the_cluster_has_the_local_histories(client, tmp_path):
    config = OnlineConfig(
        episodes=2,
        episode_length=24,
        epsilon_schedule=(1.0, 0.5),
        iteration_scale=0.002,
        seed=3,
        torch_threads=1,
        fit_after_last=True,
    )
    settings = {**rcnfq_settings("quick"), "sweep_iterations": 2, "sweep_every": 1}
    grid = tuple(fit for name, fit in side_fits(config, settings).items() if "sweep_lr" in name)
    assert len(grid) == 8  # Table 8.3's four learning rates, full and mini batch
    local = run_online(config, tmp_path / "local", side_fits=grid, progress=False)
    remote = run_online(config, tmp_path / "dask", side_fits=grid, progress=False, scheduler=client)
    assert set(remote.side_histories) == {fit.name for fit in grid}
    for name, history in local.side_histories.items():
        assert remote.side_histories[name].train_loss == history.train_loss
        assert remote.side_histories[name].validation_loss == history.validation_loss
    assert [h.train_loss for h in remote.histories] == [h.train_loss for h in local.histories]
    assert remote.side_histories[sweep_name(1e-3, True)].iterations_done == 2


def test_the_sweeps_of_notebooks_01_and_02_on_the_cluster_have_the_local_results(client, tmp_path):
    from thesis_lib.experiments.chapter7_cnn import run_mutation_sweep
    from thesis_lib.experiments.chapter7_rnn import run_configuration_grid

    images = training_images()
    hp = NeuroevolutionHyperparameters.cnn_thesis(population_size=6, tournament_size=2)
    hp = hp.replace(generations=2)
    local = run_mutation_sweep(images, hp, (0.1, 0.5), seed=1)
    remote = run_mutation_sweep(
        images, hp, (0.1, 0.5), seed=1, checkpoint_dir=tmp_path / "cnn", scheduler=client
    )
    assert (tmp_path / "cnn" / "cnn_seed1_mutpb0.10.npz").is_file()
    config = PolicyEvaluationConfig(episode_steps=8)
    grid = ((0.02, 2), (0.2, 2))
    rnn_hp = NeuroevolutionHyperparameters.rnn_thesis(
        population_size=4, tournament_size=2, generations=1
    )
    local_grid = run_configuration_grid(cnn(), rnn_hp, config, grid, seed=2)
    remote_grid = run_configuration_grid(cnn(), rnn_hp, config, grid, seed=2, scheduler=client)
    for mine, theirs in ((local, remote), (local_grid, remote_grid)):
        assert list(mine) == list(theirs)
        for key in mine:
            assert list(theirs[key].logbook) == list(mine[key].logbook)
            assert np.array_equal(theirs[key].population, mine[key].population)


def test_make_reproduce_passes_the_scheduler_to_notebooks_01_to_04_only():
    from thesis_lib.kit.notebooks import discover, takes_parameter

    assert {n.name[:2]: takes_parameter(n, "scheduler") for n in discover()} == {
        "00": False,
        "01": True,
        "02": True,
        "03": True,
        "04": True,  # Algorithm 2's races on a cluster of TORCS workers
    }
