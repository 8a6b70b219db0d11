"""The online loop of Algorithm 3 (thesis_lib.rcnfq_online) and make-experience, at tiny scale."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from environment.robot import link as robot_link
from thesis_lib.data import load_experience
from thesis_lib.rcnfq import FittedQ
from thesis_lib.rcnfq_online import OnlineConfig, ZmqTransport, evaluate_policy, run_online

ROOT = Path(__file__).resolve().parents[1]


def tiny(**overrides) -> OnlineConfig:
    settings = {
        "episodes": 2,
        "episode_length": 30,
        "epsilon_schedule": (1.0, 0.5),
        "iteration_scale": 0.004,  # batch1: 4 iterations, target every 1
        "seed": 3,
        "torch_threads": 1,
    }
    settings.update(overrides)
    return OnlineConfig(**settings)


def weights(agent: FittedQ) -> list[torch.Tensor]:
    return [t.detach().cpu() for t in agent.q.state_dict().values()]


def test_inprocess_and_zmq_transports_give_the_same_episodes():
    inproc = run_online(tiny(), progress=False)
    zmq_run = run_online(tiny(transport="zmq"), progress=False)
    assert not robot_link._LIVE_ROBOTS, "the simulated robot process outlived the run"
    for run in (inproc, zmq_run):
        assert [e.n_steps for e in run.experience] == [30, 30]
        assert [len(h.train_loss) for h in run.histories] == [4]
        first, second = run.experience.episodes
        assert np.isnan(first.q_predicted).all()  # ε = 1: every action random
        greedy = ~np.isnan(second.q_predicted)
        assert 0 < greedy.sum() < 30  # ε = 0.5: some greedy, some random
        assert second.epsilon.tolist() == [0.5] * 30
    # same seeds, same JPEG round trip, same actions: the same data either way
    for a, b in zip(inproc.experience.episodes, zmq_run.experience.episodes):
        assert a.equals(b)


def test_a_resumed_run_ends_exactly_where_an_uninterrupted_one_ends(tmp_path):
    config = tiny()
    whole = run_online(config, tmp_path / "whole", progress=False)
    partial = run_online(config, tmp_path / "crashed", progress=False, stop_after_stage=2)
    assert partial.experience.n_episodes == 1 and len(partial.histories) == 1
    resumed = run_online(config, tmp_path / "crashed", progress=False)
    assert resumed.experience.equals(whole.experience)
    assert [h.validation_loss for h in resumed.histories] == [
        h.validation_loss for h in whole.histories
    ]
    for a, b in zip(weights(resumed.agent), weights(whole.agent)):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="another config"):
        run_online(tiny(seed=4), tmp_path / "crashed", progress=False)


def test_make_experience_quick_is_loadable_and_deterministic(tmp_path):
    def make(out: Path) -> dict:
        command = [sys.executable, "-m", "thesis_lib.data", "make-experience", "--budget", "quick"]
        command += ["--episode-length", "80", "--seed", "5", "--out", str(out), "--no-progress"]
        done = subprocess.run(
            command, check=False, cwd=ROOT, capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr
        assert "episode 4: ε = 0.2, 80 steps" in done.stdout
        return json.loads((out / "manifest.json").read_text())

    first, second = make(tmp_path / "a"), make(tmp_path / "b")
    assert [e["sha256"] for e in first["episodes"]] == [e["sha256"] for e in second["episodes"]]
    assert first["counts"] == {"episodes": 4, "steps": 320, "frames": 324}
    assert [f["learning_rate"] for f in first["fits"]] == [1e-3, 2.5e-5, 2.5e-5]
    assert [f["full_batch"] for f in first["fits"]] == [True, True, False]
    data = load_experience(tmp_path / "a")  # verifies every sha256
    assert np.allclose([e.epsilon[0] for e in data], [1.0, 0.5, 0.5, 0.2])
    assert not (tmp_path / "a.checkpoint").exists()


def test_a_learned_q_beats_the_random_policy_on_the_simulated_robot():
    # 2000 random steps (ε = 1), then 4 epochs of mini-batch RMSprop (η = 1e-3) with
    # the target refreshed every epoch: enough to learn that "backward" costs -1.
    config = OnlineConfig(
        episodes=1,
        episode_length=2000,
        epsilon_schedule=(1.0,),
        fit_after_last=True,
        fit_presets=("batch1",),
        fit_overrides={"full_batch": False, "learning_rate": 1e-3},
        iteration_scale=0.004,
        seed=0,
        torch_threads=1,
    )
    untrained = evaluate_policy(FittedQ(config.fit_hyperparameters(0)), 300, seed=11)
    run = run_online(config, progress=False)
    greedy = evaluate_policy(run.agent, 300, seed=11, epsilon=0.0)
    random = evaluate_policy(None, 300, seed=11)
    assert random["average_reward"] < -0.2
    # the same network before the fit reverses most of the time: the fit made the difference
    assert untrained["average_reward"] < random["average_reward"]
    assert greedy["average_reward"] > random["average_reward"] + 0.2
    assert greedy["action_counts"][1] < 10  # it (nearly) never reverses


def test_the_committed_sample_loads_and_says_how_it_was_made():
    sample = ROOT / "data" / "experience_tuples"
    data = load_experience(sample)  # verifies the sha256s
    manifest = json.loads((sample / "manifest.json").read_text())
    assert (
        manifest["command"] == "python -m thesis_lib.data make-experience --budget quick --seed 0"
    )
    assert [e.n_steps for e in data] == [250] * 4
    assert np.isnan(data.episodes[0].q_predicted).all()
    assert (~np.isnan(data.episodes[3].q_predicted)).mean() > 0.6  # ε = 0.2


def test_a_dead_robot_is_reported_within_seconds_and_leaves_no_process():
    transport = ZmqTransport(tiny(transport="zmq", step_timeout=5.0))
    try:
        frame = transport.start_episode(seed=1)
        assert frame.shape == (64, 64) and frame.dtype == np.uint8
        transport.robot.process.kill()
        transport.robot.process.wait(5.0)
        with pytest.raises(robot_link.RobotSilentError, match="exited with status"):
            transport.step(0)
    finally:
        transport.close()
    assert not robot_link._LIVE_ROBOTS


def test_one_link_serves_a_second_simulated_robot_after_the_first_exits():
    with robot_link.RobotLink.bind("tcp://127.0.0.1:*", "tcp://127.0.0.1:*") as link:
        for seed in (0, 1):
            with robot_link.SimulatedRobot(link, seed=seed) as robot:
                data = link.collect(lambda s, t: 0, 5)
                assert robot.wait(5.0) == 0
                assert data["a"].tolist() == [0] * 5
