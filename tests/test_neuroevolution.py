"""Algorithm 1 on the real objective at a tiny scale: it beats random search, elitism
makes the best monotone, a resumed run is exact, and bad settings fail clearly."""

import functools

import numpy as np
import pandas as pd
import pytest
from deap import creator

from thesis_lib.common.evaluators import ProcessPoolEvaluator
from thesis_lib.common.flat_params import model_to_vector
from thesis_lib.data.images import synthetic_road_images as road_images
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.checkpoints import load_checkpoint
from thesis_lib.neuroevolution.compressor import CompressorObjective
from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS
from thesis_lib.neuroevolution.ga import initial_population, neuroevolution
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import N_PARAMETERS as RNN_PARAMETERS
from thesis_lib.policy_search.controller import BatchedPolicyEvaluator, PolicyEvaluationConfig
from thesis_lib.policy_search.remote import evaluate_controller_env
from thesis_lib.results.plots.evolution import feature_scatter, fitness_by_mutation, fitness_panels
from thesis_lib.results.tables import best_fitness_by_mutation, neuroevolution_hyperparameters

TINY = NeuroevolutionHyperparameters(
    population_size=16, tournament_size=4, generations=6, mutation_probability=0.3, seed=11
)


@pytest.fixture(scope="module")
def objective():
    return CompressorObjective(road_images(8, seed=1))


def test_ga_beats_random_search_with_the_same_evaluations():
    # A GA run at this scale is noisy, so compare the average over three seeds.
    objective = CompressorObjective(road_images(12, seed=1))
    ga_best, random_best = [], []
    for seed in range(3):
        hp = NeuroevolutionHyperparameters(
            population_size=30,
            tournament_size=10,
            generations=15,
            mutation_probability=0.2,
            seed=seed,
        )
        result = neuroevolution(N_PARAMETERS, objective, hp, progress=False)
        evaluations = int(result.logbook_frame()["nevals"].sum())
        candidates = initial_population(
            N_PARAMETERS, hp.replace(population_size=evaluations, seed=100 + seed)
        )
        ga_best.append(result.best_fitness)
        random_best.append(objective(candidates).max())
        assert result.best_fitness == pytest.approx(objective(result.best_individual[None])[0])
    assert np.mean(ga_best) > np.mean(random_best) + 0.05


def test_elitism_makes_the_best_fitness_monotone(objective):
    result = neuroevolution(
        N_PARAMETERS, objective, TINY.replace(elitism=1, mutation_probability=0.9), progress=False
    )
    maxima = result.logbook_frame()["max"].to_numpy()
    assert np.all(np.diff(maxima) >= 0)
    assert result.best_fitness == maxima[-1]


def test_logbook_and_result_shapes(objective):
    result = neuroevolution(N_PARAMETERS, objective, TINY, progress=False)
    frame = result.logbook_frame()
    assert list(frame.index) == list(range(7))
    assert list(frame.columns) == ["nevals", "max", "mean", "min", "std"]
    assert frame.loc[0, "nevals"] == 16 and (frame["nevals"].iloc[1:] <= 16).all()
    assert result.generation_best.shape == (7, N_PARAMETERS)
    np.testing.assert_allclose(result.generation_best_fitness, frame["max"])
    assert result.hall_of_fame.shape[0] <= TINY.hall_of_fame_size
    assert np.all(np.diff(result.hall_of_fame_fitness) <= 0)
    assert result.best_fitness == frame["max"].max()
    assert result.wall_time_s > 0


def test_same_seed_same_run_and_resumption_is_exact(objective, tmp_path):
    straight = neuroevolution(N_PARAMETERS, objective, TINY, progress=False)
    again = neuroevolution(N_PARAMETERS, objective, TINY, progress=False)
    assert list(again.logbook) == list(straight.logbook)

    checkpoint = tmp_path / "run.npz"
    first = neuroevolution(
        N_PARAMETERS,
        objective,
        TINY.replace(generations=3),
        checkpoint_path=checkpoint,
        progress=False,
    )
    assert len(first.logbook) == 4
    state, _ = load_checkpoint(checkpoint)
    assert state.generation == 3
    # disturb every global generator: resumption must restore them from the file
    np.random.seed(123)
    resumed = neuroevolution(
        N_PARAMETERS, objective, TINY, checkpoint_path=checkpoint, resume=True, progress=False
    )
    assert resumed.resumed_from_generation == 3
    assert list(resumed.logbook) == list(straight.logbook)
    np.testing.assert_array_equal(resumed.population, straight.population)
    np.testing.assert_array_equal(resumed.hall_of_fame, straight.hall_of_fame)
    np.testing.assert_array_equal(resumed.generation_best, straight.generation_best)
    assert not list(tmp_path.glob("*.tmp"))  # atomic writes leave no temporary file


def test_resuming_with_other_hyperparameters_is_refused(objective, tmp_path):
    checkpoint = tmp_path / "run.npz"
    neuroevolution(
        N_PARAMETERS,
        objective,
        TINY.replace(generations=1),
        checkpoint_path=checkpoint,
        progress=False,
    )
    with pytest.raises(ValueError, match="tournament_size: checkpoint 4 vs now 2"):
        neuroevolution(
            N_PARAMETERS,
            objective,
            TINY.replace(tournament_size=2),
            checkpoint_path=checkpoint,
            resume=True,
            progress=False,
        )


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"population_size": 1}, "population_size = 1"),
        ({"tournament_size": 17}, "tournament_size = 17.*population size α0 = 16"),
        ({"crossover_probability": 1.5}, "crossover_probability = 1.5"),
        ({"mutation_probability": -0.1}, "mutation_probability = -0.1"),
        ({"gene_mutation_probability": 2}, "gene_mutation_probability = 2"),
        ({"init_scheme": "normal"}, "init_scheme = 'normal'"),
        ({"elitism": 16}, "elitism = 16"),
        ({"generations": -1}, "generations = -1"),
        ({"population_size": 2.5}, "population_size = 2.5.*integer"),
    ],
)
def test_bad_hyperparameters_raise_clear_errors(changes, message):
    with pytest.raises(ValueError, match=message):
        TINY.replace(**changes)


def test_evaluator_errors_name_the_problem():
    with pytest.raises(ValueError, match=r"shape \(16,\)"):
        neuroevolution(5, lambda pop: np.zeros(3), TINY, progress=False)
    with pytest.raises(ValueError, match="NaN fitness .* row 0"):
        neuroevolution(5, lambda pop: np.full(len(pop), np.nan), TINY, progress=False)


def test_gaussian_initialisation_uses_mu0_sigma0():
    hp = TINY.replace(init_scheme="gaussian", init_mean=2.0, init_std=0.5, population_size=400)
    pop = initial_population(50, hp)
    assert abs(pop.mean() - 2.0) < 0.02 and abs(pop.std() - 0.5) < 0.02
    uniform = initial_population(50, TINY.replace(population_size=400))
    assert uniform.min() >= -1.5 and uniform.max() <= 1.5 and uniform.std() > 0.8


def test_process_pool_gives_the_batched_fitness():
    """Algorithm 2's per-controller path in worker processes scores as the batched race."""
    cnn = CNNCompressor()
    config = PolicyEvaluationConfig(episode_steps=6)
    population = initial_population(RNN_PARAMETERS, TINY.replace(population_size=4))
    fn = functools.partial(evaluate_controller_env, cnn=model_to_vector(cnn), config=config)
    with ProcessPoolEvaluator(fn, processes=2) as pool:
        pooled = pool(population)
    assert pool._executor is None  # closed on leaving the block
    np.testing.assert_array_equal(pooled, BatchedPolicyEvaluator(cnn, config)(population))


def test_creator_classes_are_created_once():
    import importlib

    import thesis_lib.neuroevolution.ga as module

    before = creator.NeuroevolutionIndividual
    importlib.reload(module)
    assert creator.NeuroevolutionIndividual is before


def test_table_4_1_and_comparison_table():
    table = neuroevolution_hyperparameters(NeuroevolutionHyperparameters.cnn_thesis(0.2))
    values = dict(zip(table["Hyperparameter"], table.iloc[:, -1]))
    assert values["α0"] == "100" and values["α1"] == "10" and values["α3"] == "0.2"
    assert values["σ1"] == "1.5" and values["indpb"] == "0.05"
    rnn = NeuroevolutionHyperparameters.rnn_thesis(0.02, 2)
    assert (rnn.population_size, rnn.gene_mutation_probability, rnn.tournament_size) == (96, 0.1, 2)
    comparison = best_fitness_by_mutation({0.05: 1.1, 0.2: 1.3})
    assert comparison["thesis best fitness"].isna().tolist() == [True, False]
    assert comparison["kit / thesis best"].tolist() == pytest.approx([1.1 / 1.3, 1.0])


def test_figures_have_one_line_per_run():
    frame = pd.DataFrame({"max": [0.5, 0.7, 0.8], "mean": [0.2, 0.3, 0.5]})
    runs = {p: frame for p in (0.05, 0.1, 0.2, 0.3, 0.4, 0.5)}
    fig = fitness_by_mutation(runs)
    assert [len(ax.lines) for ax in fig.axes[:2]] == [7, 6]  # + thesis reference line
    grid = fitness_panels({f"({c})": frame for c in "abcd"})
    assert sum(ax.get_visible() for ax in grid.axes) == 4
    # one run (notebook 04's Figure 7.4) is one panel, not half an empty grid, and a short
    # run's axis counts whole generations
    short = pd.DataFrame({"max": np.linspace(0, 1, 21), "mean": np.linspace(0, 0.5, 21)})
    single = fitness_panels({"(a)": short})
    assert len(single.axes) == 1 and single.get_size_inches()[0] == pytest.approx(5.2)
    single.canvas.draw()
    ticks = [t for t in single.axes[0].get_xticks() if 0 <= t <= 20]
    assert len(ticks) >= 3 and all(float(t).is_integer() for t in ticks), ticks
    features = {0: np.random.default_rng(0).random((8, 3)), 5: np.eye(3).repeat(3, 0)[:8]}
    assert len(feature_scatter(features, labels=[0, 1] * 4).axes) == 2
    with pytest.raises(ValueError, match="lacks column"):
        fitness_by_mutation({0.1: frame[["max"]]})


def test_seeds_are_drawn_as_their_mean_with_a_band_from_lowest_to_highest():
    low = pd.DataFrame({"max": [0.5, 0.6], "mean": [0.2, 0.3]})
    high = low + 0.2
    fig = fitness_by_mutation({0.2: [low, high], 0.5: [low, high]}, thesis_best=None)
    assert np.allclose(fig.axes[0].lines[0].get_ydata(), [0.6, 0.7])  # the mean of the seeds
    assert len(fig.axes[0].collections) == 2  # one band per mutation probability
    assert "mean of 2 seeds" in fig._suptitle.get_text()
    assert not fitness_by_mutation({0.2: low}).axes[0].collections  # one seed: no band


def test_the_seed_spread_of_the_best_fitness():
    from types import SimpleNamespace

    from thesis_lib.results.tables import seed_spread, sweep_summary

    def run(best, seed):
        frame = pd.DataFrame({"max": [best], "mean": [best / 2], "nevals": [10]})
        return SimpleNamespace(
            best_fitness=best,
            generation_best_fitness=[best],
            logbook_frame=lambda: frame,
            hyperparameters=SimpleNamespace(seed=seed),
            wall_time_s=1.0,
        )

    sweeps = {0: {0.2: run(0.9, 10), 0.5: run(0.8, 11)}, 1: {0.2: run(1.0, 20), 0.5: run(0.7, 21)}}
    summary = sweep_summary(sweeps)
    assert len(summary) == 4 and summary["evaluations"].tolist() == [10] * 4
    spread = seed_spread(summary).set_index("mutation probability")
    assert spread.loc[0.2, "mean best"] == pytest.approx(0.95)
    assert spread.loc[0.2, "sd"] == pytest.approx(np.std([0.9, 1.0], ddof=1))
    assert (spread.loc[0.5, "lowest"], spread.loc[0.5, "highest"]) == (0.7, 0.8)


def test_compare_runs_sets_runs_side_by_side(objective):
    from thesis_lib.neuroevolution.ga import compare_runs

    runs = {
        "plain": neuroevolution(N_PARAMETERS, objective, TINY, progress=False),
        "elitism": neuroevolution(N_PARAMETERS, objective, TINY.replace(elitism=1), progress=False),
    }
    table = compare_runs(runs)
    assert list(table.index) == ["plain", "elitism"]
    assert table.loc["elitism", "largest fall of max"] == 0.0  # elitism: the max never falls
    for name, run in runs.items():
        frame = run.logbook_frame()
        assert table.loc[name, "best fitness"] == round(run.best_fitness, 4)
        assert table.loc[name, "final mean"] == round(frame["mean"].iloc[-1], 4)
        assert table.loc[name, "evaluations"] == frame["nevals"].sum()
    assert NeuroevolutionHyperparameters.field_names() >= {"elitism", "tournament_size", "seed"}


@pytest.fixture(scope="module")
def two_runs(objective):
    hp = NeuroevolutionHyperparameters(population_size=6, tournament_size=2, generations=3)
    return {
        p: neuroevolution(N_PARAMETERS, objective, hp.replace(mutation_probability=p, seed=k))
        for k, p in enumerate((0.1, 0.5))
    }


def test_stacked_logbooks_label_every_generation_of_every_run(two_runs):
    from thesis_lib.neuroevolution.ga import stacked_logbooks

    keyed = {(7, p): run for p, run in two_runs.items()}
    frame = stacked_logbooks(keyed, ("seed", "mutation_probability"))
    assert len(frame) == 2 * 4 and list(frame.columns[-2:]) == ["seed", "mutation_probability"]
    assert frame.index.tolist() == [0, 1, 2, 3] * 2 and (frame["seed"] == 7).all()
    late = frame[frame["mutation_probability"] == 0.5]
    assert late["max"].tolist() == two_runs[0.5].logbook_frame()["max"].tolist()
    with pytest.raises(ValueError, match="key parts"):
        stacked_logbooks(keyed, ("seed",))


def test_best_fitness_of_sweep_and_the_final_relu_table(two_runs):
    from thesis_lib.results.tables import best_fitness_of_sweep, final_relu_hypothesis

    table = best_fitness_of_sweep(two_runs, ceiling=2.0)
    assert table["kit best fitness"].tolist() == [r.best_fitness for r in two_runs.values()]
    generations = [int(np.argmax(r.generation_best_fitness)) for r in two_runs.values()]
    assert table["generation of kit best"].tolist() == generations
    assert table["kit / ceiling"].tolist() == [r.best_fitness / 2.0 for r in two_runs.values()]
    hypothesis = final_relu_hypothesis(0.83, 1.07, 1.30)
    assert hypothesis["kit best fitness"].tolist() == [0.83, 1.07, 1.30]
    assert hypothesis["network"].iloc[1] == "without ReLU 4"


def test_show_table_displays_the_markdown_table(monkeypatch):
    import IPython.display

    from thesis_lib.results.tables import show_table

    shown = []
    monkeypatch.setattr(IPython.display, "display", shown.append)
    show_table(pd.DataFrame({"a": [1.5], "b": ["x"]}))
    assert [type(s).__name__ for s in shown] == ["Markdown"]
    assert shown[0].data.strip() == "| a | b |\n|---|---|\n| 1.5 | x |"


def test_neuroevolution_runs_one_generation_once_per_generation(objective):
    from thesis_lib.neuroevolution.ga import one_generation

    calls = []

    def counted(population, toolbox, hp, rng, evaluate):
        calls.append(len(population))
        return one_generation(population, toolbox, hp, rng, evaluate)

    kit = neuroevolution(N_PARAMETERS, objective, TINY, progress=False)
    run = neuroevolution(N_PARAMETERS, objective, TINY, progress=False, generation=counted)
    assert calls == [TINY.population_size] * TINY.generations
    assert list(run.logbook) == list(kit.logbook)  # the loop neuroevolution runs is this one


def test_keep_elites_puts_copies_of_the_best_parents_in_the_worst_places():
    from thesis_lib.neuroevolution.checkpoints import fitness_values, individuals_from
    from thesis_lib.neuroevolution.ga import keep_elites

    parents = individuals_from(np.arange(10.0).reshape(5, 2), np.array([5.0, 9.0, 1.0, 7.0, 3.0]))
    offspring = individuals_from(-np.ones((5, 2)), np.array([4.0, 0.0, 6.0, -1.0, 2.0]))
    kept = keep_elites(parents, offspring, 2)
    assert fitness_values(kept).tolist() == [4.0, 9.0, 6.0, 7.0, 2.0]  # places 1 and 3
    assert kept[1] is not parents[1] and list(kept[1]) == list(parents[1])  # a copy
    assert fitness_values(offspring).tolist() == [4.0, 0.0, 6.0, -1.0, 2.0]  # not changed
