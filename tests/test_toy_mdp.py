"""The toy MDP of notebook 00's Part 0: value iteration's Q* solves the Bellman
optimality equation, Q-learning and fitted Q iteration get near it by the stated
tolerances, and a position-only observation of the rolling corridor loses return that
two stacked positions win back."""

import matplotlib
import numpy as np
import pytest

from thesis_lib.course import toy_mdp
from thesis_lib.course.toy_mdp_plots import (
    plot_discount_weights,
    plot_errors,
    plot_q_table,
    plot_returns,
)

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def corridor():
    mdp = toy_mdp.corridor()
    q_star, changes = toy_mdp.value_iteration(mdp)
    return mdp, q_star, changes


def test_the_corridor_is_a_proper_mdp():
    mdp = toy_mdp.corridor(slip=0.1)
    assert np.allclose(mdp.transitions.sum(axis=2), 1.0)
    assert mdp.transitions[2, toy_mdp.RIGHT, 3] == pytest.approx(0.9)
    assert mdp.transitions[2, toy_mdp.RIGHT, 1] == pytest.approx(0.1)
    assert mdp.transitions[0, toy_mdp.LEFT, 0] == pytest.approx(0.9)  # the wall keeps it in
    assert mdp.rewards[4, toy_mdp.RIGHT, 5] == 1.0 and mdp.rewards[3, toy_mdp.RIGHT, 4] == -0.1
    with pytest.raises(ValueError, match="slip must be in"):
        toy_mdp.corridor(slip=0.7)


def test_returns_backward_are_the_discounted_sums_of_the_definition():
    mdp = toy_mdp.corridor()
    episode = toy_mdp.sample_episode(mdp, toy_mdp.uniform_policy, np.random.default_rng(0))
    r, gamma = episode["r"], mdp.gamma
    direct = [sum(gamma**k * r[t + k] for k in range(len(r) - t)) for t in range(len(r))]
    assert np.allclose(toy_mdp.returns_backward(r, gamma), direct)
    assert episode["terminated"][-1] and not episode["terminated"][:-1].any()
    assert np.array_equal(episode["s"][1:], episode["s_next"][:-1])


def test_value_iteration_solves_the_bellman_optimality_equation(corridor):
    mdp, q_star, changes = corridor
    residual = toy_mdp.bellman_optimality_backup(mdp, q_star) - q_star
    assert np.abs(residual).max() < 1e-10
    assert changes[-1] <= 1e-12 and changes[1] < changes[0]
    assert (q_star[:-1, toy_mdp.RIGHT] > q_star[:-1, toy_mdp.LEFT]).all()  # go right
    # Q* is the value of its own greedy policy, and beats the random policy everywhere
    greedy = toy_mdp.greedy_policy(q_star)
    assert np.allclose(toy_mdp.policy_q(mdp, greedy), q_star, atol=1e-10)
    uniform = np.full((mdp.n_states, mdp.n_actions), 0.5)
    v_uniform = (toy_mdp.policy_q(mdp, uniform) * uniform).sum(axis=1)
    assert (v_uniform[:-1] < q_star.max(axis=1)[:-1] - 0.1).all()


def test_policy_q_agrees_with_monte_carlo_returns():
    mdp = toy_mdp.corridor()
    uniform = np.full((mdp.n_states, mdp.n_actions), 0.5)
    exact = toy_mdp.start_value(mdp, toy_mdp.policy_q(mdp, uniform), uniform)
    rng = np.random.default_rng(1)
    episodes = [toy_mdp.sample_episode(mdp, toy_mdp.uniform_policy, rng) for _ in range(2000)]
    sampled = np.mean([toy_mdp.returns_backward(e["r"], mdp.gamma)[0] for e in episodes])
    assert sampled == pytest.approx(exact, abs=0.03)


def test_q_learning_gets_within_0_1_of_q_star(corridor):
    mdp, q_star, _ = corridor
    rng = np.random.default_rng(0)
    q, errors = toy_mdp.q_learning(mdp, 1000, alpha=0.1, epsilon=0.3, rng=rng, q_star=q_star)
    assert len(errors) == 1000 and errors[0] > 0.5
    assert errors[-1] < 0.1 and toy_mdp.max_error(mdp, q, q_star) == errors[-1]


def test_q_learning_update_moves_q_by_alpha_times_the_td_error():
    q = np.array([[0.0, 0.5], [0.2, 0.7]])
    delta = toy_mdp.q_learning_update(q, 0, 1, -0.1, 1, False, alpha=0.5, gamma=0.9)
    assert delta == pytest.approx(-0.1 + 0.9 * 0.7 - 0.5)
    assert q[0, 1] == pytest.approx(0.5 + 0.5 * delta) and q[1, 1] == 0.7
    assert toy_mdp.q_learning_update(q, 1, 0, 1.0, 0, True, 1.0, 0.9) == pytest.approx(0.8)


def test_fitted_q_iteration_from_random_data_gets_within_0_05_of_q_star(corridor):
    mdp, q_star, _ = corridor
    data = toy_mdp.random_dataset(mdp, 200, np.random.default_rng(0))
    assert 0.4 < data["a"].mean() < 0.6  # the behaviour policy is uniform, not greedy
    q, history = toy_mdp.fitted_q_iteration(data, mdp.n_states, mdp.n_actions, mdp.gamma, 60)
    assert toy_mdp.max_error(mdp, q, q_star) < 0.05
    assert toy_mdp.max_error(mdp, history[0], q_star) > 0.5  # one iteration sees one step
    assert (q[:-1].argmax(axis=1) == toy_mdp.RIGHT).all()  # the greedy policy is optimal


def test_two_frames_are_the_last_two_positions_along_real_episodes():
    mdp = toy_mdp.rolling_corridor()
    seen = toy_mdp.two_frames()
    rng = np.random.default_rng(3)
    for _ in range(50):
        e = toy_mdp.sample_episode(mdp, toy_mdp.uniform_policy, rng, max_steps=30)
        x = np.concatenate([e["s"][:1], e["s_next"]]) // 2
        v0 = 1 if e["s"][0] % 2 else -1
        previous = np.concatenate([[x[0] - v0], x[:-1]])  # it starts already rolling
        assert np.array_equal(seen[np.concatenate([e["s"][:1], e["s_next"]])], previous * 6 + x)


def test_one_frame_aliases_states_whose_best_actions_differ_and_loses_return():
    mdp = toy_mdp.rolling_corridor()
    q_star, _ = toy_mdp.value_iteration(mdp)
    moving_left, moving_right = toy_mdp.rolling_state(2, -1), toy_mdp.rolling_state(2, 1)
    assert toy_mdp.one_frame()[moving_left] == toy_mdp.one_frame()[moving_right]
    assert q_star[moving_left].argmax() == toy_mdp.REVERSE
    assert q_star[moving_right].argmax() == toy_mdp.COAST
    data = toy_mdp.random_dataset(mdp, 100, np.random.default_rng(0))
    observations = {"one": toy_mdp.one_frame(), "two": toy_mdp.two_frames()}
    returns = toy_mdp.aliasing_study(mdp, observations, data)
    assert returns["two"] == pytest.approx(returns["optimal"], abs=1e-9)
    assert returns["one"] < returns["optimal"] - 0.1


def test_the_plots_draw_what_they_say(corridor):
    mdp, q_star, changes = corridor
    assert len(plot_discount_weights((0.5, 0.9)).axes[0].lines) == 2 + 2  # curves + horizons
    assert len(plot_q_table(mdp, {"Q*": q_star, "Q": q_star}, "t").axes[0].lines) == 4
    assert len(plot_errors({"value iteration": changes}, "sweep", "t").axes[0].lines) == 1
    assert len(plot_returns({"a": 0.5, "b": 0.25}, "t").axes[0].patches) == 2
