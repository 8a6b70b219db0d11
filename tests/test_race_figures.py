"""Tests of the Chapter 5 figure functions (Figures 5.1 and 5.2)."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from environment.race.figures import (
    default_pose,
    driver_paths,
    figure_5_1,
    figure_5_2,
    mirror_views,
)
from environment.race.tracks import builtin_tracks
from thesis_lib.results.plots.evolution import image_row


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


def test_default_pose_takes_a_track_or_its_name():
    pose = default_pose("track_a", 100.0)
    np.testing.assert_array_equal(pose, default_pose(builtin_tracks()["track_a"], 100.0))
    assert pose.shape == (3,) and abs(pose[0]) + abs(pose[1]) > 10  # not the start line


def test_mirror_views_agree_only_for_the_mirrored_pose():
    pose = default_pose("track_a", 100.0)
    views, gap = mirror_views(pose, pose * [1, -1, -1])
    assert list(views) == ["track_a", "track_a flipped", "track_b, your pose"]
    np.testing.assert_array_equal(views["track_a flipped"], views["track_a"][:, ::-1])
    assert all(v.shape == (64, 64) for v in views.values()) and gap < 0.3
    _, unchanged = mirror_views(pose, pose)
    assert unchanged > 10  # the notebook's hint: about 43 grey levels


def test_image_row_titles_each_frame_by_its_key():
    frames = {"a": np.zeros((64, 64), np.uint8), "b": np.full((64, 64), 255, np.uint8)}
    fig = image_row(frames, inches=2.0)
    assert [ax.get_title() for ax in fig.axes] == ["a", "b"]
    assert fig.get_size_inches()[0] == 4.0
    assert fig.axes[1].images[0].get_array().max() == 255
    with pytest.raises(ValueError, match="no frames"):
        image_row({})
