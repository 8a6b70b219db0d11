"""The Section 7.2 objective: batched features equal the plain CNNCompressor, the
fitness equals a direct scipy pdist computation, and degenerate features stay finite."""

import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist

from thesis_lib.common.flat_params import model_to_vector, vector_to_model
from thesis_lib.data.images import synthetic_road_images as road_images
from thesis_lib.networks import CNNCompressor, images_to_tensor
from thesis_lib.neuroevolution.compressor import (
    CompressorObjective,
    compressor_fitness,
    discrimination_fitness,
    single_features,
)
from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS, population_features


@pytest.fixture(scope="module")
def images():
    return images_to_tensor(road_images(10))


def test_parameter_count_matches_table_7_1():
    assert N_PARAMETERS == model_to_vector(CNNCompressor()).size == 993


def test_batched_features_equal_the_per_individual_network(images):
    population = np.random.default_rng(1).uniform(-1.5, 1.5, (7, N_PARAMETERS))
    batched = population_features(population, images)
    assert batched.shape == (7, 10, 3)
    # float32 sums of up to 40 terms in another order than conv2d's: about 1e-5 apart
    for k, vector in enumerate(population):
        torch.testing.assert_close(
            batched[k], single_features(vector, images), rtol=1e-4, atol=1e-4
        )
    # a trained-looking network (torch's default init) goes through the same layout
    model = CNNCompressor()
    torch.nn.init.normal_(model.layers[0].weight)
    vector = model_to_vector(model)
    with torch.no_grad():
        expected = model(images)
    torch.testing.assert_close(population_features(vector[None], images)[0], expected)


def test_shared_individuals_and_filters_are_computed_once_with_the_same_result(images):
    """An evolved population repeats whole individuals and first-layer filters; the batched
    objective computes each distinct one once, and every individual still gets its own
    network's features."""
    rng = np.random.default_rng(4)
    base = rng.uniform(-1.5, 1.5, (4, N_PARAMETERS))
    shared = base.copy()
    shared[1, :20] = shared[0, :20]  # filters 0-4 of individual 1 copied from individual 0
    shared[2, 40:50] = shared[3, 40:50]  # the first layer's biases copied
    population = np.concatenate([shared, shared[[0, 2]], base[[1]]])  # whole copies too
    batched = population_features(population, images)
    for k, vector in enumerate(population):
        torch.testing.assert_close(
            batched[k], single_features(vector, images), rtol=1e-4, atol=1e-4
        )
    torch.testing.assert_close(batched[4], batched[0], rtol=0, atol=0)
    torch.testing.assert_close(batched[5], batched[2], rtol=0, atol=0)
    # the order of the population does not matter either
    order = rng.permutation(len(population))
    torch.testing.assert_close(population_features(population[order], images), batched[order])


def test_chunking_does_not_change_the_result(images):
    population = np.random.default_rng(2).uniform(-1.5, 1.5, (5, N_PARAMETERS))
    whole = compressor_fitness(population, images)
    tiny_chunks = compressor_fitness(population, images, chunk_elements=1)
    np.testing.assert_allclose(tiny_chunks, whole, rtol=1e-6)


def _scipy_fitness(features: np.ndarray) -> float:
    norms = np.linalg.norm(features, axis=1, keepdims=True)
    unit = np.divide(features, norms, out=np.zeros_like(features), where=norms > 0)
    distances = pdist(unit, metric="euclidean")
    return distances.mean() + distances.min()


def test_objective_matches_scipy_pdist(images):
    population = np.random.default_rng(3).uniform(-1.5, 1.5, (6, N_PARAMETERS))
    fitness = compressor_fitness(population, images)
    features = population_features(population, images).double().numpy()
    expected = [_scipy_fitness(f) for f in features]
    np.testing.assert_allclose(fitness, expected, rtol=1e-6)
    one = float(discrimination_fitness(single_features(population[0], images))[0])
    assert one == pytest.approx(expected[0], rel=1e-4)  # float32 sums
    # bounded: each normalised non-negative pair is at most sqrt(2) apart
    assert np.all((fitness >= 0) & (fitness <= 2 * np.sqrt(2)))


def test_known_features_give_the_hand_computed_fitness():
    # three orthogonal unit vectors: every pair at sqrt(2), so mean + min = 2 sqrt(2)
    eye = torch.eye(3)[None] * torch.tensor([2.0, 5.0, 0.1])[:, None]
    assert discrimination_fitness(eye).item() == pytest.approx(2 * np.sqrt(2))


def test_all_zero_and_partly_zero_features_give_finite_fitness(images):
    zeros = np.zeros((1, N_PARAMETERS))  # every ReLU output is 0
    assert compressor_fitness(zeros, images).tolist() == [0.0]
    partly = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 3.0, 4.0]]])
    value = discrimination_fitness(partly).item()
    assert np.isfinite(value)
    assert value == pytest.approx(_scipy_fitness(partly[0].numpy().astype(float)))


def test_objective_rejects_bad_input(images):
    with pytest.raises(ValueError, match=r"\(N, 993\)"):
        compressor_fitness(np.zeros((3, 992)), images)
    bad = np.zeros((2, N_PARAMETERS))
    bad[1, 7] = np.nan
    with pytest.raises(ValueError, match="row 1, gene 7"):
        compressor_fitness(bad, images)
    with pytest.raises(TypeError, match="uint8"):
        images_to_tensor(np.zeros((2, 64, 64), dtype=np.float32))


def test_images_to_tensor_scales_to_unit_interval():
    tensor = images_to_tensor(np.array([[[0, 255], [51, 102]]], dtype=np.uint8))
    assert tensor.shape == (1, 1, 2, 2) and tensor.dtype == torch.float32
    assert tensor.flatten().tolist() == pytest.approx([0.0, 1.0, 0.2, 0.4])


def test_objective_class_accepts_uint8_and_gives_unit_features():
    raw = road_images(5, seed=4)
    objective = CompressorObjective(raw)
    population = np.random.default_rng(5).uniform(-1.5, 1.5, (3, N_PARAMETERS))
    np.testing.assert_array_equal(
        objective(population), compressor_fitness(population, images_to_tensor(raw))
    )
    features = objective.features(population[0])
    norms = np.linalg.norm(features, axis=1)
    assert features.shape == (5, 3)
    assert np.all((np.abs(norms - 1) < 1e-5) | (norms == 0))


def test_saved_compressor_loads_back_with_the_same_features(tmp_path, images):
    from thesis_lib.neuroevolution.compressor import BEST_CNN_FILE, load_compressor, save_compressor

    vector = np.random.default_rng(6).uniform(-1.5, 1.5, N_PARAMETERS)
    path = save_compressor(vector, tmp_path / BEST_CNN_FILE)
    expected = single_features(vector, images)
    for source in (path, path.with_suffix(".npy")):
        with torch.no_grad():
            torch.testing.assert_close(load_compressor(source)(images), expected)
    with pytest.raises(FileNotFoundError, match="01_cnn_compressor_evolution"):
        load_compressor(tmp_path / "missing.pt")


def test_mutation_sweep_gives_one_seeded_run_per_probability(tmp_path):
    from thesis_lib.common.seeding import sub_seed
    from thesis_lib.experiments.chapter7_cnn import run_mutation_sweep
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    hp = NeuroevolutionHyperparameters(population_size=6, tournament_size=2, generations=2)
    raw = road_images(4, seed=7)
    runs = run_mutation_sweep(raw, hp, (0.1, 0.5), seed=3, checkpoint_dir=tmp_path)
    assert list(runs) == [0.1, 0.5]
    assert [r.hyperparameters.seed for r in runs.values()] == [sub_seed(3, 0), sub_seed(3, 1)]
    assert [r.hyperparameters.mutation_probability for r in runs.values()] == [0.1, 0.5]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "cnn_seed3_mutpb0.10.npz",
        "cnn_seed3_mutpb0.50.npz",
    ]
    again = run_mutation_sweep(raw, hp, (0.1, 0.5), seed=3, checkpoint_dir=tmp_path)
    assert again[0.5].resumed_from_generation == 2  # finished runs are read back, not re-run
    assert list(again[0.5].logbook) == list(runs[0.5].logbook)


def test_fitness_ceiling_is_exact_for_three_images_and_near_one_for_forty():
    from thesis_lib.neuroevolution.compressor import fitness_ceiling, fitness_ceiling_restarts

    # three images can sit on the three corners of the positive octant: 2 sqrt(2)
    assert fitness_ceiling(3, restarts=1, steps=400) == pytest.approx(2 * np.sqrt(2), abs=1e-3)
    each = fitness_ceiling_restarts(3, restarts=2, steps=400)
    assert len(each) == 2 and max(each) == fitness_ceiling(3, restarts=2, steps=400)
    forty = fitness_ceiling(40, restarts=1, steps=1000)
    assert 0.9 < forty < 1.1  # far below the thesis's 1.30 (see notebook 01)


def test_without_the_last_relu_features_match_the_network_without_relu_4(images):
    """The hypothesis-check variant drops exactly ReLU 4 of Table 7.1, nothing else."""
    population = np.random.default_rng(3).uniform(-1.5, 1.5, (4, N_PARAMETERS))
    variant = population_features(population, images, final_relu=False)
    published = population_features(population, images)
    assert (variant < 0).any() and (published >= 0).all()
    for k, vector in enumerate(population):
        model = CNNCompressor()
        vector_to_model(vector, model)
        layers = list(model.layers)
        del layers[-2]  # ReLU 4
        with torch.no_grad():
            expected = torch.nn.Sequential(*layers)(images).flatten(1)
        torch.testing.assert_close(variant[k], expected, rtol=1e-5, atol=1e-5)
    objective = CompressorObjective(images, final_relu=False)
    assert objective(population).shape == (4,)


def test_a_score_function_replaces_the_section_7_2_objective(images):
    population = np.random.default_rng(4).uniform(-1.5, 1.5, (3, N_PARAMETERS))
    seen = []

    def mean_plus_min(features):
        seen.append(features.shape)
        return float(discrimination_fitness(torch.as_tensor(features)[None])[0])

    same = CompressorObjective(images, score=mean_plus_min)(population)
    assert np.allclose(same, CompressorObjective(images)(population))
    assert seen == [(images.shape[0], 3)] * 3  # once per individual, raw (n_images, 3)
    raw = population_features(population, images).double().numpy()
    norms = CompressorObjective(images, score=lambda f: np.linalg.norm(f))(population)
    assert np.allclose(norms, np.linalg.norm(raw, axis=(1, 2)))  # not normalised
    with pytest.raises(TypeError, match="score must be a function"):
        CompressorObjective(images, score=1.0)


def test_run_variant_takes_hyperparameters_and_objective_settings_by_name(images):
    from thesis_lib.experiments.chapter7_cnn import run_variant
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    hp = NeuroevolutionHyperparameters(population_size=6, tournament_size=2, generations=1)
    run = run_variant(images, hp, elitism=1, init_scheme="gaussian")
    assert run.hyperparameters == hp.replace(elitism=1, init_scheme="gaussian")
    flat = run_variant(images, hp, score=lambda features: 0.5)
    assert flat.best_fitness == 0.5 and flat.hyperparameters == hp
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['elitsm'\]"):
        run_variant(images, hp, elitsm=1)
    with pytest.raises(ValueError, match="tournament_size"):
        run_variant(images, hp, tournament_size=50)  # refused before anything runs


def test_separation_describes_how_an_individual_spreads_the_images(images):
    objective = CompressorObjective(images)
    vector = np.random.default_rng(6).uniform(-1.5, 1.5, N_PARAMETERS)
    summary = objective.separation(vector, close=0.1)
    unit = objective.features(vector)
    distances = pdist(unit)
    assert summary["fitness"] == pytest.approx(objective(vector[None])[0], rel=1e-6)
    assert summary["min distance"] == pytest.approx(distances.min(), abs=1e-6)
    assert summary["pairs closer than 0.1"] == int((distances < 0.1).sum())
    assert summary["images at zero"] == int((np.abs(unit).sum(axis=1) == 0).sum())
    all_zero = objective.separation(np.zeros(N_PARAMETERS))
    assert all_zero["images at zero"] == len(unit) and all_zero["fitness"] == 0.0


def test_seeded_sweeps_are_the_single_seed_sweeps_side_by_side(tmp_path):
    from thesis_lib.experiments.chapter7_cnn import run_mutation_sweep, run_seeded_sweeps
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    hp = NeuroevolutionHyperparameters(population_size=6, tournament_size=2, generations=2)
    raw = road_images(4, seed=7)
    sweeps = run_seeded_sweeps(raw, hp, (0.1, 0.5), seeds=(3, 4), checkpoint_dir=tmp_path)
    assert list(sweeps) == [3, 4] and all(list(s) == [0.1, 0.5] for s in sweeps.values())
    alone = run_mutation_sweep(raw, hp, (0.1, 0.5), seed=4)
    assert [r.best_fitness for r in sweeps[4].values()] == [r.best_fitness for r in alone.values()]
    assert len(list(tmp_path.glob("cnn_seed4_*.npz"))) == 2


def test_save_best_compressor_saves_the_fittest_run_and_where_it_came_from(tmp_path, images):
    import json

    from thesis_lib.experiments.chapter7_cnn import run_variant, save_best_compressor
    from thesis_lib.neuroevolution.compressor import load_compressor
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    hp = NeuroevolutionHyperparameters(population_size=6, tournament_size=2, generations=1)
    runs = {0.1: run_variant(images, hp, seed=1), 0.5: run_variant(images, hp, seed=2)}
    best_p = max(runs, key=lambda p: runs[p].best_fitness)
    paths = save_best_compressor(runs, tmp_path, "quick", 0, 1.006, "data/training_images/")
    assert [p.name for p in paths] == ["best_cnn.pt", "best_cnn.npy", "best_cnn.json"]
    np.testing.assert_array_equal(
        np.load(paths[1]), runs[best_p].best_individual.astype(np.float32)
    )
    with torch.no_grad():
        features = load_compressor(paths[0])(images)
    torch.testing.assert_close(features, single_features(runs[best_p].best_individual, images))
    record = json.loads(paths[2].read_text())
    assert record["fitness"] == runs[best_p].best_fitness
    assert record["mutation_probability"] == best_p and record["fitness_ceiling"] == 1.006
    assert record["run_seed"] == runs[best_p].hyperparameters.seed
    assert list(record)[:3] == ["fitness", "mutation_probability", "budget"]
    assert record["initialisation"].startswith("uniform in [-1.5, 1.5]")


def test_the_ceiling_arrangements_score_the_restarts_and_are_drawn():
    import matplotlib.pyplot as plt

    from thesis_lib.neuroevolution.compressor import (
        arrangement_fitness,
        ceiling_arrangements,
        fitness_ceiling_restarts,
    )
    from thesis_lib.results.plots.ceiling import ceiling_figure, corner_arrangement

    points = ceiling_arrangements(6, restarts=2, steps=200, seed=4)
    assert [p.shape for p in points] == [(6, 3), (6, 3)] and all((p >= 0).all() for p in points)
    scores = [arrangement_fitness(p) for p in points]
    assert scores == fitness_ceiling_restarts(6, restarts=2, steps=200, seed=4)
    # the corner arrangement: pairs across the axes sqrt(2) apart, within one 0 apart
    assert arrangement_fitness(corner_arrangement(6)) == pytest.approx(12 / 15 * np.sqrt(2))
    fig = ceiling_figure(points[0], {"α3 = 0.2": [0.5, 0.6]}, 1.30)
    assert len(fig.axes) == 3 and f"= {scores[0]:.3f}" in fig.axes[1].get_title()
    plt.close(fig)
    with pytest.raises(ValueError, match=r"\(n_images, 3\)"):
        ceiling_figure(np.zeros((6, 2)), {}, 1.30)
