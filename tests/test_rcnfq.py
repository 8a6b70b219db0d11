"""RC-NFQ (Algorithm 3): targets, training behaviour, exact resume, action selection."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from thesis_lib.data.episodes import Episode, ExperienceSet, Transitions
from thesis_lib.networks import QNetwork, preprocess_frames
from thesis_lib.rcnfq.fit import FittedQ, KerasRMSprop, pattern_set
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters, preset
from thesis_lib.rcnfq.policy import select_action
from thesis_lib.rcnfq.summaries import episode_mean_q, q_prediction_summary, reward_summary


def random_transitions(n: int, seed: int = 0) -> Transitions:
    rng = np.random.default_rng(seed)
    episode = Episode(
        rng.integers(0, 256, (n + 1, 64, 64), dtype=np.uint8),
        rng.integers(0, 4, n),
        rng.normal(size=n),
    )
    return ExperienceSet([episode]).transitions()


def hp(**kwargs) -> RCNFQHyperparameters:
    base = {"device": "cpu", "chunk_size": 64, "seed": 0}
    return RCNFQHyperparameters(**{**base, **kwargs})


def test_pattern_set_equals_direct_per_sample_targets():
    torch.manual_seed(1)
    target = QNetwork(dropout=0.25)
    data = random_transitions(12, seed=3)
    frames = torch.as_tensor(data.frames)
    rewards = torch.as_tensor(data.rewards)
    nxt = torch.as_tensor(data.next_index)
    y = pattern_set(target, frames, rewards, nxt, gamma=0.99, chunk_size=5)
    target.eval()
    with torch.no_grad():
        for i in range(len(data)):
            s_next = preprocess_frames(frames[nxt[i]].unsqueeze(0))
            per_action = [float(target(s_next, torch.tensor([a]))) for a in range(4)]
            assert y[i].item() == pytest.approx(data.rewards[i] + 0.99 * max(per_action), abs=1e-5)
    assert target.training is False  # pattern_set restores the mode it found


def test_full_batch_is_one_step_whatever_the_chunk_size():
    data = random_transitions(40)
    states = []
    for chunk in (7, 1000):
        agent = FittedQ(hp(iterations=1, chunk_size=chunk, dropout=0.0))
        agent.fit(data, progress=False, restore_best=False)
        states.append(agent.q.state_dict())
    for name in states[0]:
        torch.testing.assert_close(states[0][name], states[1][name], rtol=1e-4, atol=1e-6)


def test_keras_rmsprop_puts_epsilon_inside_the_square_root():
    p = torch.nn.Parameter(torch.tensor([1.0]))
    opt = KerasRMSprop([p], lr=0.1, rho=0.9, eps=1e-6)
    p.grad = torch.tensor([2.0])
    opt.step()
    a = 0.1 * 4.0
    assert p.item() == pytest.approx(1.0 - 0.1 * 2.0 / np.sqrt(a + 1e-6), rel=1e-6)


def overfit_losses(dropout: float) -> np.ndarray:
    data = random_transitions(22, seed=5)  # 20 training tuples, gamma 0: fixed targets y = r
    settings = hp(iterations=160, target_update_every=1000, gamma=0.0, dropout=dropout)
    agent = FittedQ(replace(settings, learning_rate=1e-4))
    return np.array(agent.fit(data, progress=False).train_loss)


def test_dropout_off_overfits_while_dropout_on_does_not():
    off = overfit_losses(0.0)
    on = overfit_losses(0.25)
    assert off[0] > 0.5
    assert off[-10:].mean() < 0.02 * off[0]  # memorised: training loss -> ~0 (Figure 8.7)
    assert on[-10:].mean() > 10 * off[-10:].mean()  # same budget: dropout keeps it up


def learnable_problem(n: int = 200, seed: int = 0) -> Transitions:
    """Bright images earn +1, dark ones -1; s' = s, so every target is a function of s."""
    rng = np.random.default_rng(seed)
    bright = rng.random(n) < 0.5
    level = np.where(bright, 190, 60)[:, None, None]
    frames = np.clip(level + rng.normal(0, 20, (n, 64, 64)), 0, 255).astype(np.uint8)
    rewards = np.where(bright, 1.0, -1.0)
    return Transitions(  # s' = s: each frame is its own successor
        frames=frames,
        state_index=np.arange(n),
        actions=rng.integers(0, 4, n),
        rewards=rewards.astype(np.float32),
        next_index=np.arange(n),
    )


def test_validation_loss_falls_in_the_first_target_period_and_best_is_kept():
    data = learnable_problem()
    agent = FittedQ(hp(iterations=25, target_update_every=25, learning_rate=1e-3))
    history = agent.fit(data, progress=False)
    assert history.target_updates == [0]
    assert history.n_validation == 20 and history.n_train == 180  # the last 10%
    assert min(history.validation_loss[-5:]) < 0.5 * history.validation_loss[0]
    assert history.best_validation_loss == min(history.validation_loss)
    assert np.isfinite(agent.q_values(data.frames[:3])).all()


def test_restored_best_parameters_reproduce_the_best_validation_loss():
    data = learnable_problem(100, seed=2)
    agent = FittedQ(hp(iterations=8, target_update_every=4, learning_rate=1e-3))
    history = agent.fit(data, progress=False)
    # rebuild the targets of the best iteration's period and score the restored Q on them
    period_start = max(k for k in history.target_updates if k <= history.best_iteration)
    replay = FittedQ(hp(iterations=period_start, target_update_every=4, learning_rate=1e-3))
    if period_start:
        replay.fit(data, progress=False, restore_best=False)
    target = replay.q
    frames = torch.as_tensor(data.frames)
    y = pattern_set(
        target, frames, torch.as_tensor(data.rewards), torch.as_tensor(data.next_index), 0.99
    )
    val = torch.arange(90, 100)
    agent.q.eval()
    with torch.no_grad():
        pred = agent.q(preprocess_frames(frames[val]), torch.as_tensor(data.actions)[val])
    assert float((pred - y[val]).pow(2).mean()) == pytest.approx(
        history.best_validation_loss, rel=1e-4
    )


@pytest.mark.parametrize("full_batch", [False, True])
def test_resume_is_exact(tmp_path, full_batch):
    data = random_transitions(60, seed=7)
    settings = hp(iterations=6, target_update_every=2, full_batch=full_batch, samples=16)
    whole = FittedQ(settings)
    expected = whole.fit(data, progress=False)

    first = FittedQ(settings)
    partial = first.fit(data, progress=False, checkpoint_dir=tmp_path, stop_after=3)
    assert partial.iterations_done == 3
    torch.rand(100)  # disturb the global RNG: the checkpoint must restore it
    resumed_agent = FittedQ(settings)
    resumed = resumed_agent.fit(data, progress=False, checkpoint_dir=tmp_path)

    assert resumed.train_loss == expected.train_loss
    assert resumed.validation_loss == expected.validation_loss
    assert resumed.target_updates == expected.target_updates == [0, 2, 4]
    assert resumed.best_iteration == expected.best_iteration
    for name, value in whole.q.state_dict().items():
        assert torch.equal(value, resumed_agent.q.state_dict()[name]), name
    # the interrupted object itself can also carry on from the (now finished) checkpoint
    assert (
        first.fit(data, progress=False, checkpoint_dir=tmp_path).train_loss == expected.train_loss
    )


def test_the_same_object_resumes_after_stop_after(tmp_path):
    data = random_transitions(40, seed=8)
    settings = hp(iterations=4, target_update_every=2)
    expected = FittedQ(settings).fit(data, progress=False)
    agent = FittedQ(settings)
    agent.fit(data, progress=False, checkpoint_dir=tmp_path, stop_after=2)
    agent.fit(data, progress=False, checkpoint_dir=tmp_path, stop_after=1)  # no step backwards
    history = agent.fit(data, progress=False, checkpoint_dir=tmp_path)
    assert history.train_loss == expected.train_loss


def test_checkpoint_of_another_fit_is_refused(tmp_path):
    data = random_transitions(30)
    FittedQ(hp(iterations=2, target_update_every=1)).fit(
        data, progress=False, checkpoint_dir=tmp_path, stop_after=1
    )
    with pytest.raises(ValueError, match="different fit"):
        FittedQ(hp(iterations=2, target_update_every=1, learning_rate=5e-4)).fit(
            data, progress=False, checkpoint_dir=tmp_path
        )


def test_same_seed_same_history():
    data = random_transitions(30)
    runs = [
        FittedQ(hp(iterations=3, full_batch=False, samples=8)).fit(data, progress=False)
        for _ in range(2)
    ]
    assert runs[0].train_loss == runs[1].train_loss


def test_epsilon_greedy_statistics_and_q_predicted():
    rng = np.random.default_rng(0)
    q = np.array([0.0, 1.0, 0.5, 0.2])
    picks = [select_action(q, 0.3, rng) for _ in range(20000)]
    actions = np.array([a for a, _ in picks])
    predicted = np.array([p for _, p in picks])
    random = np.isnan(predicted)
    assert random.mean() == pytest.approx(0.3, abs=0.015)
    assert np.all(predicted[~random] == 1.0) and np.all(actions[~random] == 1)
    counts = np.bincount(actions[random], minlength=4) / random.sum()
    np.testing.assert_allclose(counts, 0.25, atol=0.02)
    assert all(np.isnan(select_action(q, 1.0, rng)[1]) for _ in range(50))
    assert select_action(q, 0.0, rng) == (1, 1.0)


def test_softmax_selection_follows_the_boltzmann_distribution():
    rng = np.random.default_rng(1)
    q = np.array([0.0, 1.0, 0.5, -1.0])
    actions = [select_action(q, 0.0, rng, softmax_temperature=0.5) for _ in range(20000)]
    freq = np.bincount([a for a, _ in actions], minlength=4) / len(actions)
    p = np.exp(q / 0.5) / np.exp(q / 0.5).sum()
    np.testing.assert_allclose(freq, p, atol=0.015)
    assert all(pred == q[a] for a, pred in actions[:100])


def test_agent_act_records_q_of_greedy_action():
    agent = FittedQ(hp())
    frame = np.full((64, 64), 100, dtype=np.uint8)
    action, predicted = agent.act(frame, 0.0, np.random.default_rng(0))
    q = agent.q_values(frame)
    assert action == int(np.argmax(q)) and predicted == pytest.approx(q[action])


def test_hyperparameters_are_validated():
    with pytest.raises(ValueError, match="gamma"):
        RCNFQHyperparameters(gamma=1.5)
    with pytest.raises(ValueError, match="sampling"):
        RCNFQHyperparameters(sampling="with replacement")
    with pytest.raises(ValueError, match="target_update_every"):
        RCNFQHyperparameters(target_update_every=0)
    with pytest.raises(KeyError, match="unknown RC-NFQ preset"):
        preset("batch9")


def test_presets_match_chapter_8():
    b1, b2, b3, nd = preset("batch1"), preset("batch2"), preset("batch3"), preset("no_dropout")
    assert (b1.iterations, b1.full_batch, b1.learning_rate, b1.target_update_every) == (
        1000,
        True,
        1e-3,
        200,
    )
    assert (b2.iterations, b2.learning_rate, b2.target_update_every) == (1650, 2.5e-5, 400)
    assert b3.full_batch is False
    assert (nd.dropout, nd.full_batch, nd.learning_rate) == (0.0, False, 2.5e-4)


def test_too_few_tuples_for_a_validation_split():
    with pytest.raises(ValueError, match="too few"):
        FittedQ(hp()).fit(random_transitions(5), progress=False)


def test_episode_summaries():
    rewards = reward_summary([np.array([1.0, -1.0, 0.5]), np.array([-0.5])])
    assert rewards["total_reward"].tolist() == [0.5, -0.5]
    actions = [np.array([0, 0, 2, 1]), np.array([3, 3])]
    greedy_q = [np.array([0.5, np.nan, -1.0, np.nan]), np.full(2, np.nan)]  # ep 2: ε = 1
    taken_q = [np.array([0.5, 0.3, -1.0, 0.2]), np.full(2, np.nan)]
    q = q_prediction_summary(actions, greedy_q, taken_q).set_index(["episode", "action"])
    forward, backward = q.loc[(1, "forward")], q.loc[(1, "backward")]
    # the thesis's statistic: every step that took forward, random ones too
    assert (forward["mean"], forward["min"], forward["max"]) == pytest.approx((0.4, 0.3, 0.5))
    assert (forward["action_count"], forward["q_steps"]) == (2, 2)
    # the greedy-only view: forward's one greedy step, half of the episode's two
    assert (forward["greedy_mean"], forward["greedy_count"], forward["greedy_share"]) == (
        0.5,
        1,
        0.5,
    )
    assert backward["mean"] == pytest.approx(0.2) and np.isnan(backward["greedy_mean"])
    assert backward["greedy_share"] == 0.0
    right = q.loc[(2, "right")]  # the network did not run: counted, no statistics
    assert right["action_count"] == 2 and np.isnan(right["mean"]) and right["q_steps"] == 0
    assert np.isnan(right["greedy_share"])
    means = episode_mean_q(q.reset_index())
    assert means[1] == pytest.approx((0.5 + 0.3 - 1.0 + 0.2) / 4) and np.isnan(means[2])
    assert episode_mean_q(q.reset_index(), "greedy_")[1] == pytest.approx(-0.25)
    only_greedy = q_prediction_summary(actions[:1], greedy_q[:1])  # 2016 data: no q_taken
    assert only_greedy["mean"].isna().all() and only_greedy["greedy_mean"].notna().any()


def test_figures_and_tables_of_chapter_8(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from thesis_lib.results import tables
    from thesis_lib.results.plots import rcnfq as plots

    data = learnable_problem(60)
    history = FittedQ(hp(iterations=6, target_update_every=2)).fit(data, progress=False)
    fig = plots.figure_8_1(history)
    detail = fig.axes[1]
    # (b) marks the last iteration before each later update green and the first after it red
    offsets = [c.get_offsets() for c in detail.collections]
    assert [list(o[:, 0]) for o in offsets[:2]] == [[1, 3], [2, 4]]
    assert offsets[2][0, 0] == history.best_iteration
    figures = [
        fig,
        plots.figure_8_2({(1e-3, True): history, (1e-3, False): history}),
        plots.figure_8_3(history, history),
        plots.figure_8_5([-0.3, -0.2]),
        plots.figure_8_7(history),
    ]
    summary = q_prediction_summary(
        [np.array([0, 1, 2, 3])],
        [np.array([0.1, np.nan, 0.3, 0.4])],
        [np.array([0.1, 0.2, 0.3, 0.4])],
    )
    figures.append(plots.figure_8_6(summary))
    panels = figures[-1].axes
    assert [a.get_title().split(": ")[-1] for a in panels] == [
        "all steps",
        "greedy steps only",
        "all steps",
    ]
    # the all-steps panel has a bar for backward (a random step), the greedy panel not
    assert len(panels[0].get_legend_handles_labels()[1]) == 4
    assert panels[1].get_legend_handles_labels()[1] == ["forward", "left", "right"]
    for k, figure in enumerate(figures):
        figure.savefig(tmp_path / f"f{k}.png")
        plt.close(figure)

    t42 = tables.table_4_2(preset("batch2"))
    assert t42["Hyperparameter"].tolist()[:3] == ["γ", "α_lr", "α_freq"]
    assert t42.set_index("Field").loc["learning_rate", "Value"] == "2.5e-05"
    t83 = tables.table_8_3({(2.5e-5, True): history})
    row = t83[t83["Learning Rate"] == 2.5e-5].iloc[0]
    assert (
        row["kit full-batch"] == history.best_validation_loss and row["thesis full-batch"] == 1.00
    )
    assert len(t83) == 4 and np.isnan(row["kit mini-batch"])
    t84 = tables.table_8_4([np.array([-1.0, 0.0])])
    assert t84.loc[0, "kit total reward"] == -1.0 and t84.loc[0, "thesis total reward"] == -2381.5
    t85 = tables.table_8_5(summary)
    left4 = t85[(t85.Episode == 4) & (t85.Action == "left")].iloc[0]
    assert left4["thesis action_count"] == 4231 and left4["thesis min"] == -2.19
    # (4231 - 0.2 * 5000 / 4) / (0.8 * 5000): the greedy share the thesis's counts imply
    assert left4["thesis greedy_share (inferred)"] == pytest.approx(0.99525)
    first = t85[(t85.Episode == 1) & (t85.Action == "forward")].iloc[0]
    assert first["kit mean"] == pytest.approx(0.1) and first["thesis action_count"] == 1296
    back = t85[(t85.Episode == 1) & (t85.Action == "backward")].iloc[0]
    assert back["kit mean"] == pytest.approx(0.2) and np.isnan(back["kit greedy_mean"])
    assert back["kit greedy_share"] == pytest.approx(0.0)
    assert t85.columns[-3:].tolist() == ["kit greedy_mean", "kit greedy_min", "kit greedy_max"]


def test_save_and_load_keep_the_q_function(tmp_path):
    data = random_transitions(30)
    agent = FittedQ(hp(iterations=2, target_update_every=1))
    agent.fit(data, progress=False)
    agent.save(tmp_path / "agent.pt")
    again = FittedQ.load(tmp_path / "agent.pt", device="cpu")
    frames = data.frames[:5]
    np.testing.assert_array_equal(agent.q_values(frames), again.q_values(frames))
    assert again.histories[0].train_loss == agent.histories[0].train_loss
    assert again.hyperparameters == agent.hyperparameters


def test_bootstrap_sampling_draws_with_replacement_and_is_reproducible():
    data = random_transitions(60, seed=9)
    settings = hp(iterations=3, full_batch=False, samples=16, sampling="bootstrap")
    agent = FittedQ(settings)
    rows = agent._iteration_rows(54, torch.Generator().manual_seed(0))
    assert len(rows) == 54 and len(torch.unique(rows)) < 54  # some tuples twice, some never
    epoch = FittedQ(hp(iterations=3, full_batch=False, samples=16))._iteration_rows(
        54, torch.Generator().manual_seed(0)
    )
    assert sorted(epoch.tolist()) == list(range(54))  # an epoch uses every tuple once
    runs = [FittedQ(settings).fit(data, progress=False).train_loss for _ in range(2)]
    assert runs[0] == runs[1]
    assert (
        runs[0]
        != FittedQ(hp(iterations=3, full_batch=False, samples=16))
        .fit(data, progress=False)
        .train_loss
    )


def test_experience_q_summary_reads_every_episode_and_tolerates_no_predictions():
    from types import SimpleNamespace

    from thesis_lib.rcnfq.summaries import experience_q_summary

    episodes = [
        SimpleNamespace(
            actions=np.array([0, 0, 2]),
            q_predicted=np.array([0.5, np.nan, -1.0]),
            q_taken=np.array([0.5, 0.7, -1.0]),
            n_steps=3,
        ),
        SimpleNamespace(actions=np.array([1, 1]), q_predicted=None, q_taken=None, n_steps=2),
        SimpleNamespace(actions=np.array([3]), q_predicted=np.array([0.1]), n_steps=1),  # no field
    ]
    q = experience_q_summary(SimpleNamespace(episodes=episodes))
    first = q[(q.episode == 1) & (q.action == "forward")].iloc[0]
    assert (first["mean"], first["max"], first["action_count"]) == (0.6, 0.7, 2)
    assert first["greedy_max"] == 0.5
    second = q[(q.episode == 2) & (q.action == "backward")].iloc[0]
    assert second["action_count"] == 2 and np.isnan(second["mean"])
    third = q[(q.episode == 3) & (q.action == "right")].iloc[0]
    assert np.isnan(third["mean"]) and third["greedy_mean"] == pytest.approx(0.1)


def test_the_2016_wiring_has_one_greedy_action_in_every_state():
    """Without the ReLU after Dense 256, Q(s, a) = h(s) + c_a: the gaps between actions
    are the same in every state, so the argmax never depends on the state."""
    torch.manual_seed(0)
    frames = torch.as_tensor(np.random.default_rng(0).integers(0, 256, (64, 64, 64), np.uint8))
    greedy = {}
    for wiring in ("thesis", "published"):
        net = QNetwork(wiring=wiring).eval()
        with torch.no_grad():
            q = net.q_all(preprocess_frames(frames)).numpy()
        gaps = q - q[:, :1]
        greedy[wiring] = set(np.argmax(q, axis=1).tolist())
        if wiring == "published":
            np.testing.assert_allclose(gaps, np.broadcast_to(gaps[0], gaps.shape), atol=1e-5)
        else:
            assert np.ptp(gaps, axis=0).max() > 1e-3  # the ReLU makes the gaps state-dependent
    assert len(greedy["published"]) == 1


def test_recover_q_taken_fills_in_an_old_episode_from_the_agent_that_acted():
    from thesis_lib.rcnfq.summaries import recover_q_taken

    agent = FittedQ(hp())
    rng = np.random.default_rng(4)
    frames = rng.integers(0, 256, (41, 64, 64), dtype=np.uint8)
    picks = [agent.act(frame, 0.5, rng) for frame in frames[:-1]]
    old = Episode(
        frames,
        [a for a, _ in picks],
        np.zeros(40),
        epsilon=np.full(40, 0.5),
        q_predicted=np.array([p for _, p in picks]),
    )
    recovered = recover_q_taken(old, agent, network_ran=True)
    q = agent.q_values(frames[:-1])
    np.testing.assert_allclose(recovered.q_taken, q[np.arange(40), old.actions], rtol=1e-5)
    greedy = ~np.isnan(old.q_predicted)
    assert 0 < greedy.sum() < 40
    np.testing.assert_array_equal(recovered.q_taken[greedy], old.q_predicted[greedy])
    random = Episode(frames, old.actions, np.zeros(40), q_predicted=np.full(40, np.nan))  # ε = 1
    assert np.isnan(recover_q_taken(random, agent, network_ran=False).q_taken).all()
    stranger = FittedQ(hp(seed=1))  # another network did not act in this episode
    with pytest.warns(UserWarning, match="not the network that acted"):
        assert recover_q_taken(old, stranger, network_ran=True).q_taken is None
