"""The online loop of Algorithm 3 (thesis_lib.rcnfq.online) and make-experience, at tiny scale."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from environment.robot import link as robot_link
from thesis_lib.data.episodes import ExperienceSet
from thesis_lib.data.kit_format import load_experience, write_experience
from thesis_lib.rcnfq.fit import FittedQ
from thesis_lib.rcnfq.hyperparameters import preset
from thesis_lib.rcnfq.online import (
    OnlineConfig,
    RunFolder,
    SideFit,
    evaluate_policy,
    make_transport,
    run_online,
)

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
        assert np.isnan(first.q_taken).all()  # ... and the network did not run
        greedy = ~np.isnan(second.q_predicted)
        assert 0 < greedy.sum() < 30  # ε = 0.5: some greedy, some random
        assert second.epsilon.tolist() == [0.5] * 30
        # Q of the action taken on every step, random ones too, by the network that acted
        q = run.agent.q_values(second.states)[np.arange(30), second.actions]
        np.testing.assert_allclose(second.q_taken, q, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(second.q_taken[greedy], second.q_predicted[greedy])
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


def test_a_run_folder_from_before_q_taken_gets_it_back_from_the_agents_that_acted(tmp_path):
    config = tiny()
    whole = run_online(config, tmp_path / "run", progress=False)
    folder = RunFolder(tmp_path / "run", config)
    for i in range(config.episodes):  # make the folder look as an older kit wrote it
        episode = folder.episode(i)[0].episodes[0]
        episode.q_taken = None
        write_experience(
            ExperienceSet([episode]), folder.episode_dir(i), generator="old", overwrite=True
        )
    assert load_experience(folder.episode_dir(1)).episodes[0].q_taken is None
    again = run_online(config, tmp_path / "run", progress=False)  # reads everything back
    for old, new in zip(whole.experience.episodes, again.experience.episodes, strict=True):
        np.testing.assert_allclose(new.q_taken, old.q_taken, rtol=1e-5, atol=1e-6)
    assert np.isnan(again.experience.episodes[0].q_taken).all()  # ε = 1: no network ran
    # recorded data (a replay) was driven by no agent of the run: nothing is recovered
    recorded = ExperienceSet([folder.episode(i)[0].episodes[0] for i in range(2)])
    replay = run_online(config, tmp_path / "replay", recorded=recorded, progress=False)
    assert all(e.q_taken is None for e in replay.experience.episodes)


@pytest.mark.long_running(seconds=32)
def test_make_experience_quick_is_loadable_and_deterministic(tmp_path):
    def make(out: Path) -> dict:
        command = [sys.executable, "-m", "thesis_lib.experiments.chapter8", "make-experience"]
        command += ["--budget", "quick"]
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
    assert [f["training_tuples"] for f in first["fits"]] == [72] * 3  # one episode each (8.3.1)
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
    assert manifest["command"] == (
        "python -m thesis_lib.experiments.chapter8 make-experience --budget quick --seed 0"
    )
    assert manifest["online_config"]["replay"] == "episode"
    assert [e.n_steps for e in data] == [250] * 4
    assert np.isnan(data.episodes[0].q_predicted).all()
    assert (~np.isnan(data.episodes[3].q_predicted)).mean() > 0.6  # ε = 0.2
    # Table 8.5's statistic: Q of the action taken on every step once the network runs
    assert np.isnan(data.episodes[0].q_taken).all()
    assert not any(np.isnan(e.q_taken).any() for e in data.episodes[1:])
    greedy = ~np.isnan(data.episodes[3].q_predicted)
    assert np.array_equal(data.episodes[3].q_taken[greedy], data.episodes[3].q_predicted[greedy])


def test_a_dead_robot_is_reported_within_seconds_and_leaves_no_process():
    transport = make_transport(tiny(transport="zmq", step_timeout=5.0))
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


def test_each_fit_sees_its_own_episode_by_default_and_all_of_d_when_accumulating(tmp_path):
    three = {"episodes": 3, "epsilon_schedule": (1.0, 0.5, 0.5)}
    per_episode = run_online(tiny(**three), tmp_path / "episode", progress=False)
    assert per_episode.config.replay == "episode"  # Section 8.3.1 is the default
    assert [(h.n_train, h.n_validation) for h in per_episode.histories] == [(27, 3), (27, 3)]
    accumulated = run_online(tiny(replay="accumulate", **three), tmp_path / "all", progress=False)
    assert [(h.n_train, h.n_validation) for h in accumulated.histories] == [(27, 3), (54, 6)]
    # the first fit sees the same batch either way; the second does not
    assert per_episode.histories[0].train_loss == accumulated.histories[0].train_loss
    assert per_episode.histories[1].train_loss != accumulated.histories[1].train_loss


def two_side_fits() -> tuple[SideFit, ...]:
    common = {"iterations": 3, "target_update_every": 2, "seed": 3, "device": "cpu"}
    return (
        SideFit("mini", 0, preset("comparison", full_batch=False, samples=8, **common)),
        SideFit("no_dropout", 0, preset("no_dropout", samples=8, **common), max_steps=20),
    )


@pytest.mark.invariance
def test_one_and_two_workers_give_identical_histories(tmp_path):
    config = tiny()
    runs = [
        run_online(config, tmp_path / f"w{w}", side_fits=two_side_fits(), workers=w, progress=False)
        for w in (1, 2)
    ]
    one, two = runs
    assert [h.train_loss for h in one.histories] == [h.train_loss for h in two.histories]
    assert set(one.side_histories) == {"mini", "no_dropout"}
    for name in one.side_histories:
        assert one.side_histories[name].train_loss == two.side_histories[name].train_loss
        assert one.side_histories[name].validation_loss == two.side_histories[name].validation_loss
    assert one.side_histories["no_dropout"].n_train == 18  # its batch cut to 20 steps
    for a, b in zip(weights(one.agent), weights(two.agent)):
        assert torch.equal(a, b)


def test_a_finished_fit_made_with_other_settings_is_refused(tmp_path):
    config = tiny()
    run_online(config, tmp_path, side_fits=two_side_fits(), progress=False)
    changed = two_side_fits()[0]
    changed = SideFit(changed.name, 0, preset("comparison", iterations=4, device="cpu", seed=3))
    with pytest.raises(ValueError, match="other hyperparameters"):
        run_online(config, tmp_path, side_fits=(changed,), progress=False)


def test_a_killed_fit_worker_is_reported_and_the_other_workers_stop(tmp_path):
    import multiprocessing
    import os
    import signal
    import time
    from concurrent.futures.process import BrokenProcessPool

    from thesis_lib.rcnfq.jobs import FitRunner
    from thesis_lib.rcnfq.online import RunFolder

    config = tiny(episodes=1, epsilon_schedule=(1.0,), fit_after_last=True)
    run_online(config, tmp_path, progress=False, stop_after_stage=1)  # episode 1 only
    folder = RunFolder(tmp_path, config)
    folder.agent_before_fit(0, FittedQ(config.fit_hyperparameters(0)))
    long = preset("comparison", iterations=100_000, device="cpu", seed=3)
    jobs = [folder.fit_job(f"long_{i}", 0, long) for i in range(2)]
    start = time.monotonic()
    progress = Path(jobs[0].folder) / "progress.json"
    before = {p.pid for p in multiprocessing.active_children()}

    def fit_workers() -> list:
        return [p for p in multiprocessing.active_children() if p.pid not in before]

    broken = pytest.raises(BrokenProcessPool)
    with broken, FitRunner(workers=2, progress=False) as runner:
        futures = [runner.submit(job) for job in jobs]
        while not progress.exists():
            assert time.monotonic() - start < 120, "the worker never started"
            time.sleep(0.2)
        os.kill(json.loads(progress.read_text())["pid"], signal.SIGKILL)
        runner.result(futures[0], poll_s=0.2)
    assert time.monotonic() - start < 180
    deadline = time.monotonic() + 10
    while fit_workers() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not fit_workers(), "a fit worker outlived the failed run"


def test_recorded_episodes_are_replayed_without_a_robot(tmp_path):
    recorded = load_experience(ROOT / "data" / "experience_tuples")  # 4 x 250 steps
    config = tiny(
        episodes=4, epsilon_schedule=(1.0, 0.5, 0.5, 0.2), episode_length=250, transport="zmq"
    )
    run = run_online(config, tmp_path, recorded=recorded, progress=False)
    assert not robot_link._LIVE_ROBOTS  # the ZeroMQ robot was never started
    assert run.experience.equals(recorded)
    assert [(h.n_train, h.n_validation) for h in run.histories] == [(225, 25)] * 3
    assert [i["average_reward"] for i in run.episode_info] == pytest.approx(
        [float(e.rewards.mean()) for e in recorded.episodes]
    )
    again = run_online(config, tmp_path, recorded=recorded, progress=False)  # read back
    assert [h.train_loss for h in again.histories] == [h.train_loss for h in run.histories]


def test_a_recorded_episode_replays_to_the_robot_path_it_drove(tmp_path):
    from dataclasses import replace as with_

    from thesis_lib.rcnfq.online import replay_poses
    from thesis_lib.results.plots.rcnfq import robot_drive_animation

    config = tiny(random_start=True)
    run = run_online(config, tmp_path, progress=False)
    episode = run.experience.episodes[1]  # ε = 0.5, after a fit
    poses = replay_poses(config, 1, episode)
    assert poses.shape == (episode.n_steps + 1, 3)
    assert np.ptp(poses[:, :2], axis=0).max() > 0.01  # the robot moved
    assert np.array_equal(replay_poses(config, 1, episode, steps=10), poses[:11])
    tampered = with_(episode, frames=episode.frames.copy())
    tampered.frames[5] ^= 1
    with pytest.raises(ValueError, match="frame 5 differs"):
        replay_poses(config, 1, tampered)
    with pytest.raises(ValueError, match="does not replay"):
        replay_poses(config, 0, episode)  # another episode's seed
    anim = robot_drive_animation({"episode 2": (episode.frames, poses)}, every=10)
    anim.save(tmp_path / "drive.gif", writer="pillow", fps=2, dpi=30)
    assert (tmp_path / "drive.gif").stat().st_size > 1000
    from PIL import Image

    from thesis_lib.results.plots.rcnfq import save_robot_drive

    gif = save_robot_drive(config, run.experience, tmp_path / "both.gif", steps=20)
    assert gif == tmp_path / "both.gif"
    with Image.open(gif) as image:  # steps 0-20 of episodes 1 and 2, side by side
        assert image.n_frames == 21 and image.width > image.height / 2
