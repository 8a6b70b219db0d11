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


def _fit_loop(every_iteration=False, copy=True, axis=1, loss_after_step=False):
    """A student's fit loop (notebook 03, Exercise 3): right with the defaults, else with
    one plausible mistake."""
    import torch

    def loop(q, q_target, optimizer, tuples, gamma, iterations, target_update_every):
        s, a, r, s_next = tuples
        losses = []
        for k in range(iterations):
            if every_iteration or k % target_update_every == 0:
                if copy:
                    q_target.load_state_dict(q.state_dict())
                with torch.no_grad():
                    y = r + gamma * q_target.q_all(s_next).max(dim=axis).values
            loss = ((q(s, a) - y) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(((q(s, a) - y) ** 2).mean().item() if loss_after_step else loss.item())
        return losses

    return loop


def test_fitted_q_loop_check(capsys):
    import torch

    from thesis_lib.course.checks import check_fitted_q_loop

    torch.manual_seed(5)
    state = torch.get_rng_state()
    assert check_fitted_q_loop(_fit_loop())
    assert torch.equal(torch.get_rng_state(), state)  # the check leaves the generator alone
    assert not check_fitted_q_loop(_fit_loop(every_iteration=True))  # α_freq ignored
    assert "first difference at iteration 1" in capsys.readouterr().out
    assert not check_fitted_q_loop(_fit_loop(copy=False))  # forgot Q̂ ← Q: stale targets
    assert "first difference at iteration 2" in capsys.readouterr().out
    assert not check_fitted_q_loop(_fit_loop(axis=0))  # max over the tuples, not the actions
    assert "raised RuntimeError" in capsys.readouterr().out
    assert not check_fitted_q_loop(_fit_loop(loss_after_step=True))  # the loss after the step
    assert not check_fitted_q_loop(lambda *args: None)  # no return
    assert "None" in capsys.readouterr().out
    with pytest.raises(TypeError, match="function itself"):
        check_fitted_q_loop("loop")


def _softmax(q, temperature):
    z = (q - q.max()) / temperature
    return np.exp(z) / np.exp(z).sum()


def test_softmax_probabilities_check(capsys):
    import torch

    from thesis_lib.course.checks import check_softmax_probabilities

    assert check_softmax_probabilities(_softmax)
    assert check_softmax_probabilities(lambda q, t: torch.softmax(torch.tensor(q) / t, 0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # exp(Q / T) without subtracting the maximum overflows at Q / T = 3000
        assert not check_softmax_probabilities(lambda q, t: np.exp(q / t) / np.exp(q / t).sum())
    assert "nan" in capsys.readouterr().out
    assert not check_softmax_probabilities(lambda q, t: _softmax(q * t, 1.0))  # Q * T, not Q / T
    assert not check_softmax_probabilities(lambda q, t: _softmax(q, 1.0))  # T forgotten


def test_action_constants_check_and_the_constants_are_the_q_differences():
    import torch

    from thesis_lib.course.checks import check_action_constants
    from thesis_lib.course.rcnfq_exercises import action_constants, published_networks

    def from_weights(net):
        return (net.dense2.weight @ net.dense1.weight[:, net.trunk_features :]).ravel()

    def on_a_black_frame(net):  # Q(s, ·) = h(s) + c: right up to the shared h(s)
        return net.q_all(torch.zeros(1, 1, 64, 64))[0]

    assert check_action_constants(from_weights)
    assert check_action_constants(on_a_black_frame)
    assert not check_action_constants(lambda net: net.dense1.weight[:, 1152:].sum(0))  # no w
    assert not check_action_constants(lambda net: from_weights(net).flip(0))  # actions reversed
    frames = torch.rand(5, 1, 64, 64)
    for net in published_networks():
        with torch.no_grad():
            q = net.q_all(frames).double().numpy()
        c = action_constants(net)
        assert np.allclose(q - q[:, :1], c - c[0], atol=1e-5)  # the same in every state


def test_training_tuples_check_and_the_reference_is_the_kits_split():
    from thesis_lib.course.checks import check_training_tuples
    from thesis_lib.course.rcnfq_exercises import training_tuples
    from thesis_lib.data.episodes import Episode, ExperienceSet
    from thesis_lib.rcnfq.fit import FitBatch

    def right(steps, replay, fraction):
        batches = steps if replay == "episode" else np.cumsum(steps)
        return [int(n) - int(n * fraction) for n in batches]

    assert check_training_tuples(right)
    assert not check_training_tuples(lambda s, r, f: right(s, "episode", f))  # never grows
    # 90 % rounded down: the kit rounds the validation tuples down instead (255 -> 230, not 229)
    assert not check_training_tuples(lambda s, r, f: [int(n * (1 - f)) for n in right(s, r, 0)])
    rng = np.random.default_rng(0)
    episodes = [
        Episode(np.zeros((n + 1, 64, 64), np.uint8), rng.integers(0, 4, n), np.zeros(n))
        for n in (25, 11, 17)
    ]
    for replay in ("episode", "accumulate"):
        kit = [
            FitBatch.prepare(
                ExperienceSet(episodes[(k if replay == "episode" else 0) : k + 1]).transitions(),
                0.1,
                4,
                "cpu",
            ).n_train
            for k in range(3)
        ]
        assert kit == training_tuples([25, 11, 17], replay, 0.1)


def test_left_out_share_check():
    from thesis_lib.course.checks import check_left_out_share

    assert check_left_out_share(lambda n: (1 - 1 / n) ** n)
    assert not check_left_out_share(lambda n: np.exp(-1))  # the limit, not the share at n
    assert not check_left_out_share(lambda n: 1 / n)  # one draw's miss
    draws = np.random.default_rng(0).integers(0, 20, (4000, 20))
    missed = np.mean([20 - len(np.unique(d)) for d in draws]) / 20
    assert missed == pytest.approx((1 - 1 / 20) ** 20, abs=0.01)


def test_episode_targets_are_the_bellman_targets_of_q_next():
    from thesis_lib.course.rcnfq_exercises import episode_targets
    from thesis_lib.data.episodes import Episode
    from thesis_lib.rcnfq.fit import FittedQ
    from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters

    rng = np.random.default_rng(3)
    episode = Episode(
        rng.integers(0, 256, (13, 64, 64), dtype=np.uint8),
        rng.integers(0, 4, 12),
        rng.normal(size=12),
    )
    rewards, q_next, targets = episode_targets(FittedQ(RCNFQHyperparameters(device="cpu")), episode)
    assert q_next.shape == (12, 4)
    assert np.allclose(targets, rewards + 0.99 * q_next.max(axis=1), atol=1e-5)
    assert not np.allclose(targets, rewards + 0.99 * q_next[:, 0], atol=1e-5)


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


def test_circuit_check(capsys):
    from environment.race.tracks import TRACK_A_WAYPOINTS
    from thesis_lib.course.checks import check_circuit

    hexagon = [(0, 0), (40, 0), (60, 20), (40, 45), (0, 45), (-20, 20)]
    assert check_circuit(TRACK_A_WAYPOINTS)
    assert check_circuit(hexagon[:4] + [(20, 30)] + hexagon[4:])  # a dent turns it right
    assert not check_circuit(hexagon)  # the exercise's waypoints as given: left turns only
    assert "no right turn" in capsys.readouterr().out
    assert not check_circuit([(0, 0), (30, 0), (30, 5), (0, 5)])  # the refused rectangle
    assert "refused it: track 'candidate': tightest turn radius 1.2 m" in capsys.readouterr().out


def test_server_restart_check(capsys):
    from thesis_lib.course.checks import check_server_restart

    before = [(101, "tcp://127.0.0.1:5001"), (102, "tcp://127.0.0.1:5002")]
    restarted_1 = [before[0], (103, "tcp://127.0.0.1:5003")]
    assert check_server_restart(before, restarted_1, [1])
    assert not check_server_restart(before, before, [])  # killed but not reaped (no wait)
    assert "returned [], expected [1]" in capsys.readouterr().out
    assert not check_server_restart(  # killed server 0 instead
        before, [(104, "tcp://127.0.0.1:5004"), before[1]], [0]
    )
    assert "server 0 changed" in capsys.readouterr().out


def test_bellman_backup_check(capsys):
    import dataclasses

    from thesis_lib.course import toy_mdp
    from thesis_lib.course.checks import check_bellman_backup

    def backup(mdp, q, future):
        return np.einsum("sap,sap->sa", mdp.transitions, mdp.rewards + mdp.gamma * future)

    assert check_bellman_backup(toy_mdp.bellman_optimality_backup)
    assert check_bellman_backup(lambda m, q: backup(m, q, np.where(m.terminal, 0, q.max(1))))
    assert not check_bellman_backup(lambda m, q: backup(m, q, q.max(1)))  # bootstraps the goal
    assert not check_bellman_backup(  # the random policy's backup: mean, not max
        lambda m, q: backup(m, q, np.where(m.terminal, 0, q.mean(1)))
    )
    assert not check_bellman_backup(  # the most likely s' only: the slip forgotten
        lambda m, q: toy_mdp.bellman_optimality_backup(
            dataclasses.replace(m, transitions=np.eye(m.n_states)[m.transitions.argmax(2)]), q
        )
    )
    assert "Bellman optimality backup: not yet" in capsys.readouterr().out


def test_q_learning_update_check(capsys):
    from thesis_lib.course import toy_mdp
    from thesis_lib.course.checks import check_q_learning_update

    def update(q, s, a, r, s_next, terminated, alpha, gamma, future=None, step=None):
        target = r + gamma * (0.0 if terminated else q[s_next].max() if future is None else future)
        delta = target - q[s, a]
        q[s, a] = target if step == "replace" else q[s, a] + alpha * delta
        return delta

    assert check_q_learning_update(toy_mdp.q_learning_update)
    assert check_q_learning_update(update)
    assert not check_q_learning_update(  # Q(s', a), the action just taken, not the max
        lambda q, s, a, r, sn, t, al, g: update(q, s, a, r, sn, t, al, g, future=q[sn, a])
    )
    assert not check_q_learning_update(  # α forgotten: Q(s, a) replaced by the target
        lambda q, s, a, r, sn, t, al, g: update(q, s, a, r, sn, t, al, g, step="replace")
    )
    assert not check_q_learning_update(  # bootstraps from the terminal goal
        lambda q, s, a, r, sn, t, al, g: update(q, s, a, r, sn, False, al, g)
    )
    assert not check_q_learning_update(  # updates but returns nothing
        lambda q, s, a, r, sn, t, al, g: (
            toy_mdp.q_learning_update(q, s, a, r, sn, t, al, g) and None
        )
    )
    assert "expected the TD error" in capsys.readouterr().out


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


def _generation(select_best=False, clone=True, coin=True, every_gene=False, invalidate=True):
    """A student's one generation (notebook 01, Exercise 2); the flags make it wrong."""
    from deap import tools

    def generation(population, toolbox, hp, rng, evaluate):
        if select_best:
            parents = tools.selBest(population, len(population))
        else:
            parents = toolbox.select(population, len(population))
        offspring = [toolbox.clone(p) for p in parents] if clone else list(parents)
        for i in range(1, len(offspring), 2):
            if rng.random() < hp.crossover_probability:
                toolbox.mate(offspring[i - 1], offspring[i])
                if invalidate:
                    del offspring[i - 1].fitness.values, offspring[i].fitness.values
        for child in offspring:
            if not coin or rng.random() < hp.mutation_probability:
                for j in range(len(child)):  # mutGaussian written out
                    if every_gene or rng.random() < hp.gene_mutation_probability:
                        child[j] += rng.gauss(hp.mutation_mean, hp.mutation_std)
                if invalidate:
                    del child.fitness.values
        evaluate([child for child in offspring if not child.fitness.valid])
        return offspring

    return generation


def test_one_generation_check(capsys):
    from thesis_lib.course.checks import check_one_generation
    from thesis_lib.neuroevolution.ga import one_generation

    assert check_one_generation(one_generation)
    assert check_one_generation(_generation())  # the gene loop written out draws the same
    assert not check_one_generation(_generation(clone=False))  # mutates the parents in place
    assert "clone the parents first" in capsys.readouterr().out
    assert not check_one_generation(_generation(every_gene=True))  # every gene mutated
    assert not check_one_generation(_generation(select_best=True))  # always the best
    assert not check_one_generation(_generation(coin=False))  # every individual mutated
    assert not check_one_generation(_generation(invalidate=False))  # stale fitness kept
    assert "stale fitness" in capsys.readouterr().out
    assert not check_one_generation(lambda *args: None)
    with pytest.raises(TypeError, match="function itself"):
        check_one_generation(None)


def test_a_student_generation_runs_the_kits_ga_to_the_same_end():
    from thesis_lib.neuroevolution.ga import neuroevolution
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    def objective(population):
        return -np.sum((population - 0.3) ** 2, axis=1)

    hp = NeuroevolutionHyperparameters(population_size=10, tournament_size=3, generations=6)
    kit = neuroevolution(5, objective, hp, progress=False)
    mine = neuroevolution(5, objective, hp, progress=False, generation=_generation())
    assert list(mine.logbook) == list(kit.logbook)
    assert np.array_equal(mine.population, kit.population)
    wrong = neuroevolution(5, objective, hp, progress=False, generation=_generation(coin=False))
    assert not np.array_equal(wrong.population, kit.population)


def test_keep_elites_check(capsys):
    from deap import tools

    from thesis_lib.course.checks import check_keep_elites
    from thesis_lib.neuroevolution.checkpoints import fitness_values
    from thesis_lib.neuroevolution.ga import keep_elites

    def replacing(order):
        def elites(parents, offspring, n):
            places = order(np.argsort(fitness_values(offspring)))[:n]
            kept = list(offspring)
            for place, elite in zip(places, tools.selBest(parents, n)):
                kept[place] = elite
            return kept

        return elites

    assert check_keep_elites(keep_elites)
    assert check_keep_elites(replacing(lambda order: order))  # elites in another order: fine
    assert not check_keep_elites(replacing(lambda order: order[::-1]))  # replaces the best
    assert not check_keep_elites(lambda parents, offspring, n: offspring + parents[:n])  # appends
    assert not check_keep_elites(
        lambda parents, offspring, n: tools.selBest(parents, n) + offspring[n:]  # the first n
    )
    assert "must stay as they are" in capsys.readouterr().out


def test_initial_population_check(capsys):
    from thesis_lib.course.checks import check_initial_population
    from thesis_lib.neuroevolution.ga import initial_population

    def drawn(variance=False, scheme=True):
        def initial(n_genes, hp):
            rng, shape = np.random.default_rng(hp.seed), (hp.population_size, n_genes)
            if hp.init_scheme == "uniform" or not scheme:
                return rng.uniform(-hp.init_bound, hp.init_bound, shape)
            std = np.sqrt(hp.init_std) if variance else hp.init_std
            return rng.normal(hp.init_mean, std, shape)

        return initial

    assert check_initial_population(initial_population)
    assert check_initial_population(drawn())
    assert not check_initial_population(drawn(variance=True))  # σ0 read as a variance
    assert not check_initial_population(drawn(scheme=False))  # always uniform
    assert not check_initial_population(  # the genes of an individual down a column
        lambda d, hp: np.random.default_rng(hp.seed).uniform(-1.5, 1.5, (d, hp.population_size)).T
    )
    assert not check_initial_population(lambda d, hp: np.zeros((d, hp.population_size)))
    assert "expected shape" in capsys.readouterr().out


def test_tournament_copies_agree_with_the_formula():
    from thesis_lib.course.ga_exercises import tournament_copies

    copies = tournament_copies(32, (2, 16), repeats=400, seed=0)
    for alpha1, mean in copies.items():
        assert abs(mean - 32 * (1 - (1 - 1 / 32) ** alpha1)) < 0.3
    assert copies[16] > 6 * copies[2]  # and not one number for every size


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


# ------------------------------------------------- notebook 02: the race loop and the GA's odds


def _race_loop(carry_state=True, keep_c=True, extra_steps=0, return_rewards=False):
    """A student's answer to notebook 02's Exercise 3, right or with one named mistake."""
    from thesis_lib.course.controller_exercises import elman_weights
    from thesis_lib.policy_search.controller import control_mapping

    def drive(genes, env, features, steps):
        w_in, w_rec, b_h, w_out, b_out = elman_weights(genes)
        frame, info = env.reset()
        h, actions, total_reward = np.zeros(3), [], 0.0
        for _ in range(steps + extra_steps):
            h_prev = h if carry_state else np.zeros(3)
            h = np.tanh(w_in @ features(frame) + w_rec @ h_prev + b_h)
            action = control_mapping(w_out @ h + b_out)
            frame, reward, _, _, info = env.step(action)
            actions.append(action)
            total_reward += reward
        if return_rewards:
            return total_reward  # the env's rewards add up to the race's score
        c = _c(np.array(actions)) if keep_c else 0.0
        return info["distance"] - 0.003 * info["damage"] + 0.2 * info["max_velocity"] - 100 * c

    return drive


def test_race_loop_check(capsys):
    from thesis_lib.course.checks import check_race_loop

    assert check_race_loop(_race_loop())
    assert check_race_loop(_race_loop(return_rewards=True))
    assert not check_race_loop(_race_loop(carry_state=False))  # h_{t-1} forgotten
    assert not check_race_loop(_race_loop(keep_c=False))  # the 100 c term dropped
    assert not check_race_loop(_race_loop(extra_steps=1))  # one control step too many
    assert "the kit's J" in capsys.readouterr().out
    assert not check_race_loop(lambda genes, env, features, steps: 1 / 0)
    assert "ZeroDivisionError" in capsys.readouterr().out


def test_the_race_loop_cases_move_and_remember():
    """The check's cases can catch the mistakes above: every car moves, and the steady
    controller's steering depends on its hidden state."""
    from thesis_lib.course.controller_exercises import (
        check_compressor,
        kit_race_fitness,
        race_loop_cases,
    )

    cnn = check_compressor()
    for name, genes, track, steps in race_loop_cases():
        assert abs(kit_race_fitness(genes, cnn, track, steps)) > 5, name
    steady = race_loop_cases()[0][1]
    assert np.abs(steady[9:18]).max() > 1  # W_rec


def _winner(fitness, k):
    f, n = np.sort(fitness), len(fitness)
    i = np.arange(1, n + 1)
    return float(np.sum(f * ((i / n) ** k - ((i - 1) / n) ** k)))


def test_winner_fitness_check(capsys):
    from thesis_lib.course.checks import check_winner_fitness

    assert check_winner_fitness(_winner)
    assert not check_winner_fitness(lambda f, k: float(np.mean(f)))  # selection ignored
    assert not check_winner_fitness(lambda f, k: float(np.max(f)))  # the best always wins
    # weights (i/n)^k that do not add up to one
    assert not check_winner_fitness(
        lambda f, k: float(np.sum(np.sort(f) * (np.arange(1, len(f) + 1) / len(f)) ** k))
    )
    # the first k after sorting instead of a random draw: the best of the k least fit
    assert not check_winner_fitness(lambda f, k: float(np.sort(f)[k - 1]))
    assert "expected 0.7500" in capsys.readouterr().out  # two individuals, tournament 2


def test_winner_fitness_agrees_with_deap_tournaments():
    import random

    from deap import creator, tools

    import thesis_lib.neuroevolution.ga  # noqa: F401  (creates the DEAP classes)

    fitness = np.random.default_rng(4).normal(0.0, 10.0, 20)
    population = [creator.NeuroevolutionIndividual([float(k)]) for k in range(20)]
    for ind, value in zip(population, fitness):
        ind.fitness.values = (float(value),)
    random.seed(1)
    for k in (1, 3):
        winners = [w.fitness.values[0] for w in tools.selTournament(population, 20_000, k)]
        assert abs(np.mean(winners) - _winner(fitness, k)) < 0.25


def test_best_lost_check(capsys):
    from thesis_lib.course.checks import check_best_lost

    assert check_best_lost(lambda a0, a1: (1 - 1 / a0) ** (a0 * a1))
    assert not check_best_lost(lambda a0, a1: (1 - a1 / a0) ** a0)  # drawn without replacement
    assert not check_best_lost(lambda a0, a1: 1 - (1 - 1 / a0) ** (a0 * a1))  # P(picked)
    assert not check_best_lost(lambda a0, a1: (1 - 1 / a0) ** a1)  # one tournament only
    assert "expected 0.1339" in capsys.readouterr().out  # α0 = 96, α1 = 2: about 13 %


def test_best_lost_agrees_with_deap_tournaments():
    import random

    from deap import creator, tools

    import thesis_lib.neuroevolution.ga  # noqa: F401  (creates the DEAP classes)

    population = [creator.NeuroevolutionIndividual([float(k)]) for k in range(10)]
    for k, ind in enumerate(population):
        ind.fitness.values = (float(k),)
    random.seed(2)
    lost = [
        all(s is not population[-1] for s in tools.selTournament(population, 10, tournsize=2))
        for _ in range(4000)
    ]
    assert abs(np.mean(lost) - 0.9**20) < 0.02


def test_evaluations_to_pass_check(capsys):
    from thesis_lib.course.checks import check_evaluations_to_pass
    from thesis_lib.course.controller_exercises import evaluations_to_pass

    assert check_evaluations_to_pass(evaluations_to_pass)

    def strictly_above(evaluations, best, target):  # > where the target is reached at =
        return next((n for n, b in zip(evaluations, best) if b > target), None)

    def generation(evaluations, best, target):  # the generation, not the evaluations
        return next((g for g, b in enumerate(best) if b >= target), None)

    def all_used(evaluations, best, target):  # the evaluations at the end of the run
        return evaluations[-1] if max(best) >= target else None

    def nan_if_never(evaluations, best, target):  # NaN instead of None
        return next((n for n, b in zip(evaluations, best) if b >= target), float("nan"))

    for wrong in (strictly_above, generation, all_used, nan_if_never):
        assert not check_evaluations_to_pass(wrong), wrong.__name__
    assert "expected None" in capsys.readouterr().out
