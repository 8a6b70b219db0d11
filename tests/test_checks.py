"""The exercises' answer checks accept right answers, reject wrong ones, and never
raise on a student's bug (so a scaffold cell runs as it is)."""

import warnings

import numpy as np
import pytest

from thesis_lib.course.checks import (
    check_bellman_targets,
    check_best_copies,
    check_control_change,
    check_discounted_return,
    check_discrimination_fitness,
    check_elman_step,
    check_mirror_pose,
    check_reward_total,
)


def test_discounted_return_check(capsys):
    assert check_discounted_return(lambda r, g: sum(x * g**k for k, x in enumerate(r)))
    assert not check_discounted_return(lambda r, g: float(sum(r)))  # forgot the discount
    assert "expected 4.900500" in capsys.readouterr().out  # the hint's case is shown
    assert not check_discounted_return(lambda r, g: sum(x * g ** (k + 1) for k, x in enumerate(r)))


def test_bellman_targets_check(capsys):
    assert check_bellman_targets(lambda r, q, g: r + g * q.max(axis=1))
    assert not check_bellman_targets(lambda r, q, g: r + g * q[:, 0])  # Q̂(s', a) not max
    assert not check_bellman_targets(lambda r, q, g: r + g * q.max(axis=0)[: len(r)])
    assert not check_bellman_targets(lambda r, q, g: np.zeros((len(r), 1)))  # wrong shape
    assert "expected shape" in capsys.readouterr().out


def test_a_student_bug_is_reported_not_raised(capsys):
    assert not check_discounted_return(lambda r, g: 1 / 0)
    assert not check_bellman_targets(lambda r, q, g: None)
    assert "ZeroDivisionError" in capsys.readouterr().out
    with pytest.raises(TypeError, match="function itself"):
        check_discounted_return(0.0)


# --------------------------------------------------------------------------- notebook 00


def _mirror(pose):
    x, y, h = pose
    return (x, -y, -h)


def test_mirror_pose_check(capsys):
    assert check_mirror_pose(_mirror)
    assert check_mirror_pose(lambda p: (p[0], -p[1], 2 * np.pi - p[2]))  # whole turns are fine
    assert not check_mirror_pose(lambda p: (p[0], -p[1], p[2]))  # heading not mirrored
    assert not check_mirror_pose(lambda p: (-p[0], p[1], np.pi - p[2]))  # the other axis
    assert not check_mirror_pose(lambda p: (p[0], -p[1], p[2] + np.pi))  # turned round
    assert not check_mirror_pose(lambda p: (p[0], -p[1]))  # heading forgotten
    assert "expected shape (3,)" in capsys.readouterr().out


def test_the_mirror_pose_is_the_pose_on_track_b():
    from environment.race.figures import default_pose
    from environment.race.tracks import builtin_tracks

    tracks = builtin_tracks()
    for s in (0.0, 40.0, 123.0, 300.0):
        pose_a = default_pose(tracks["track_a"], s)
        assert np.allclose(_mirror(pose_a), default_pose(tracks["track_b"], s))


def _total(events, rewards):
    return sum(n * getattr(rewards, name) for name, n in events.items())


def test_reward_total_check(capsys):
    from environment.robot.reward import THESIS_REWARDS

    assert check_reward_total(_total)
    assert not check_reward_total(lambda e, r: _total(e, THESIS_REWARDS))  # ignores the preset
    assert not check_reward_total(  # a reversed pair paid +0.1
        lambda e, r: _total(e, r) - 2 * e["red_then_yellow"] * r.red_then_yellow
    )
    assert not check_reward_total(lambda e, r: _total(e, r) - e["reverse"] * r.reverse)
    assert "client2016 constants: expected -73.0" in capsys.readouterr().out


# --------------------------------------------------------------------------- notebook 01


def test_best_copies_check(capsys):
    assert check_best_copies(lambda a0, a1: a0 * (1 - (1 - 1 / a0) ** a1))
    assert not check_best_copies(lambda a0, a1: a1)  # the approximation
    assert "α0 = 100, α1 = 50: expected 39.4994" in capsys.readouterr().out
    assert not check_best_copies(lambda a0, a1: a0 * (1 - (1 - 1 / a1) ** a0))  # α0, α1 swapped
    assert not check_best_copies(lambda a0, a1: (1 - 1 / a0) ** (a0 * a1))  # P(missed)


def test_best_copies_agree_with_deap_tournaments():
    import random

    from deap import creator, tools

    import thesis_lib.neuroevolution.ga  # noqa: F401  (creates the DEAP classes)

    individual = creator.NeuroevolutionIndividual
    population = [individual([float(k)]) for k in range(32)]
    for k, ind in enumerate(population):
        ind.fitness.values = (float(k),)
    random.seed(0)
    copies = [
        sum(s is population[-1] for s in tools.selTournament(population, 32, tournsize=16))
        for _ in range(400)
    ]
    assert abs(np.mean(copies) - 32 * (1 - (1 - 1 / 32) ** 16)) < 0.3


def _fitness(features):
    norms = np.linalg.norm(features, axis=1, keepdims=True)
    unit = np.divide(features, norms, out=np.zeros_like(features), where=norms > 0)
    i, j = np.triu_indices(len(unit), k=1)
    d = np.linalg.norm(unit[i] - unit[j], axis=1)
    return d.mean() + d.min()


def test_discrimination_fitness_check(capsys):
    assert check_discrimination_fitness(_fitness)
    assert "correct on all" in capsys.readouterr().out

    def raw(features):  # no normalisation: the printed formula
        i, j = np.triu_indices(len(features), k=1)
        d = np.linalg.norm(features[i] - features[j], axis=1)
        return d.mean() + d.min()

    def with_diagonal(features):  # pairs i <= j: the minimum is always 0
        norms = np.linalg.norm(features, axis=1, keepdims=True)
        unit = features / np.where(norms > 0, norms, 1.0)
        d = np.linalg.norm(unit[:, None] - unit[None], axis=-1)
        return d.mean() + d.min()

    def zero_gives_nan(features):
        unit = features / np.linalg.norm(features, axis=1, keepdims=True)
        i, j = np.triu_indices(len(unit), k=1)
        d = np.linalg.norm(unit[i] - unit[j], axis=1)
        return d.mean() + d.min()

    assert not check_discrimination_fitness(raw)
    assert not check_discrimination_fitness(with_diagonal)
    with np.errstate(invalid="ignore", divide="ignore"):
        assert not check_discrimination_fitness(zero_gives_nan)
    assert "expected 2.828427" in capsys.readouterr().out  # the hint's three axes


# --------------------------------------------------------------------------- notebook 02


def test_elman_step_check(capsys):
    assert check_elman_step(lambda x, h, wi, wr, b: np.tanh(wi @ x + wr @ h + b))
    assert not check_elman_step(lambda x, h, wi, wr, b: wi @ x + wr @ h + b)  # no tanh
    assert not check_elman_step(lambda x, h, wi, wr, b: np.tanh(wi @ x + b))  # no memory
    assert not check_elman_step(lambda x, h, wi, wr, b: np.tanh(wi.T @ x + wr.T @ h + b))
    assert not check_elman_step(lambda x, h, wi, wr, b: np.tanh(wi @ x + wr @ h + b)[None])
    assert "expected shape (3,)" in capsys.readouterr().out


def test_the_elman_step_is_one_step_of_the_kits_controller():
    import torch

    from thesis_lib.networks import ElmanController

    rng = np.random.default_rng(0)
    vector = rng.uniform(-1.5, 1.5, 33)
    w_in, w_rec, b_h = vector[:9].reshape(3, 3), vector[9:18].reshape(3, 3), vector[18:21]
    controller = ElmanController()
    controller.load_population(torch.as_tensor(vector[None]))
    controller.reset()
    h = np.zeros(3)
    for x in rng.normal(size=(4, 3)):
        controller(torch.as_tensor(x))
        h = np.tanh(w_in @ x + w_rec @ h + b_h)
        assert np.allclose(controller.hidden[0].numpy(), h, atol=1e-5)


def _c(actions):
    return np.abs(np.diff(actions, axis=0)).mean(axis=1).sum() / len(actions)


def test_control_change_check(capsys):
    assert check_control_change(_c)
    assert not check_control_change(lambda a: np.abs(np.diff(a, axis=0)).mean(axis=1).sum())
    assert "expected 0.375000" in capsys.readouterr().out  # the hint's zig-zag
    with warnings.catch_warnings():  # K = 1: the mean of no differences
        warnings.simplefilter("ignore", RuntimeWarning)
        assert not check_control_change(lambda a: np.abs(np.diff(a, axis=0)).mean(axis=1).mean())
    assert not check_control_change(lambda a: np.abs(np.diff(a, axis=0)).sum() / len(a))


def test_the_control_change_is_the_race_simulators():
    from environment.race.simulator import RaceBatch

    rng = np.random.default_rng(1)
    actions = np.column_stack([rng.uniform(-1, 1, 7), rng.uniform(0, 1, 7)])
    batch = RaceBatch(["track_a"])
    batch.reset()
    for a in actions:
        batch.step(a[None], observe=False)
    assert np.isclose(batch.signals()["control_change"][0], _c(actions))


def test_new_checks_report_a_student_bug_instead_of_raising(capsys):
    for check in (
        check_mirror_pose,
        check_reward_total,
        check_best_copies,
        check_discrimination_fitness,
        check_elman_step,
        check_control_change,
    ):
        assert not check(lambda *args: "not a number")
        assert not check(lambda *args: [1.0, [2.0]])  # ragged: not numbers at all
        with pytest.raises(TypeError, match="function itself"):
            check(None)
    assert "not yet" in capsys.readouterr().out


def test_elman_step_gaps_are_zero_for_the_right_step_and_not_for_a_wrong_one():
    from thesis_lib.course.checks import elman_step_gaps

    genes = np.random.default_rng(2).uniform(-1.5, 1.5, 33)
    features = np.random.default_rng(3).uniform(0, 1, (8, 3))

    def right(x, h, w_in, w_rec, b_h):
        return np.tanh(w_in @ x + w_rec @ h + b_h)

    def no_feedback(x, h, w_in, w_rec, b_h):
        return np.tanh(w_in @ x + b_h)

    gaps = elman_step_gaps(right, genes, features)
    assert len(gaps) == 8 and max(gaps) < 1e-5  # the kit steps in float32
    wrong = elman_step_gaps(no_feedback, genes, features)
    assert wrong[0] < 1e-5 and max(wrong[1:]) > 1e-2  # h_0 = 0 hides the bug at step one
