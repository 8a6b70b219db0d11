"""The (1+λ) evolution strategy finds the top of a simple hill, keeps to its evaluation
budget, repeats itself with the same seed, and refuses bad settings."""

import numpy as np
import pytest

from thesis_lib.course.evolution_strategy import SHRINK, one_plus_lambda

TOP = np.array([1.0, -2.0, 0.5, 3.0])


def hill(population):
    return -np.sum((population - TOP) ** 2, axis=1)


def test_it_climbs_to_the_top_of_a_hill():
    result = one_plus_lambda(hill, np.zeros(4), sigma=1.0, offspring=8, evaluations=2000)
    assert np.allclose(result.best, TOP, atol=0.05)
    assert result.best_fitness == pytest.approx(hill(result.best[None])[0])
    history = result.history
    assert history["best fitness"].is_monotonic_increasing  # the parent is never lost
    assert history["evaluations"].iloc[-1] <= 2000
    assert history["evaluations"].iloc[0] == 1 and history["sigma"].iloc[-1] < 1.0


def test_same_seed_same_run_and_the_budget_counts_every_evaluation():
    calls = []

    def counted(population):
        calls.append(len(population))
        return hill(population)

    a = one_plus_lambda(counted, np.zeros(4), offspring=5, evaluations=23, seed=3)
    assert calls == [1, 5, 5, 5, 5] and a.history["evaluations"].tolist() == [1, 6, 11, 16, 21]
    b = one_plus_lambda(hill, np.zeros(4), offspring=5, evaluations=23, seed=3)
    assert np.array_equal(a.best, b.best)


def test_step_size_shrinks_on_a_flat_objective():
    result = one_plus_lambda(lambda p: np.zeros(len(p)), np.zeros(2), sigma=1.0, evaluations=41)
    assert result.history["sigma"].iloc[-1] == pytest.approx(SHRINK**4)


def test_bad_settings_and_objectives_raise_clear_errors():
    with pytest.raises(ValueError, match="offspring"):
        one_plus_lambda(hill, np.zeros(4), offspring=0)
    with pytest.raises(ValueError, match="sigma"):
        one_plus_lambda(hill, np.zeros(4), sigma=0.0)
    with pytest.raises(ValueError, match="flat vector"):
        one_plus_lambda(hill, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="one fitness per row"):
        one_plus_lambda(lambda p: np.zeros(1), np.zeros(4), offspring=3, evaluations=10)


def test_cma_es_says_so_and_returns_none_without_cma(monkeypatch, capsys):
    import sys

    from thesis_lib.course.evolution_strategy import cma_es

    monkeypatch.setitem(sys.modules, "cma", None)  # import cma now raises ImportError
    assert cma_es(hill, np.zeros(4), 0.5, population_size=8, evaluations=80) is None
    assert "`cma` is not installed" in capsys.readouterr().out


def test_cma_es_climbs_the_hill_within_its_budget_and_stops_at_the_target():
    pytest.importorskip("cma")
    from thesis_lib.course.evolution_strategy import cma_es

    result = cma_es(hill, np.zeros(4), 1.0, population_size=8, evaluations=1600, seed=1)
    assert np.allclose(result.best, TOP, atol=0.05)
    assert result.best_fitness == pytest.approx(hill(result.best[None])[0])
    assert result.evaluations <= 1600 and result.history["best fitness"].is_monotonic_increasing
    early = cma_es(hill, np.zeros(4), 1.0, population_size=8, evaluations=1600, target=-1.0)
    assert early.best_fitness >= -1.0 and early.evaluations < result.evaluations
    with pytest.raises(ValueError, match="less than one generation"):
        cma_es(hill, np.zeros(4), 1.0, population_size=8, evaluations=7)
