"""Tests of the Chapter 5 figure functions (Figures 5.1 and 5.2)."""

import matplotlib

matplotlib.use("Agg")

import numpy as np

from environment.race.figures import driver_paths, figure_5_1, figure_5_2


def test_figure_5_1_shows_full_view_and_its_64x64_luminance():
    fig = figure_5_1()
    full, small = (ax.images[0].get_array() for ax in fig.axes[:2])
    assert full.shape == (256, 256, 3) and small.shape == (64, 64)
    lum = np.asarray(full, dtype=float) @ [0.299, 0.587, 0.114]
    assert abs(lum.mean() - np.asarray(small, dtype=float).mean()) < 1.0


def test_figure_5_2_draws_both_mirror_layouts_with_paths():
    paths = driver_paths(control_steps=20)
    np.testing.assert_allclose(paths[1], paths[0] * [1, -1], atol=1e-9)
    fig = figure_5_2(paths=paths)
    assert [ax.get_title().split()[0] for ax in fig.axes] == ["track_a", "track_b"]
    ya, yb = (ax.get_ylim() for ax in fig.axes)
    assert ya[1] > 50 and yb[0] < -50  # B is A reflected in the x axis
