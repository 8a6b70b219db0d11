"""The Chapter 6 figure functions run and draw what they claim (Figures 6.1b, 6.2)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from environment.robot.arena import Arena
from environment.robot.figures import (
    camera_views,
    drive_path,
    plot_arena,
    plot_camera_views,
    plot_reward_machine,
)


def test_arena_map_with_a_path_that_goes_round_the_track():
    poses, actions = drive_path(120, seed=0)
    assert poses.shape == (121, 3) and actions.shape == (120,)
    s, _ = Arena().track_coordinates(poses[:, 0], poses[:, 1])
    assert np.ptp(s) > 2.0  # covers half a lap or more
    fig = plot_arena(poses)
    assert len(fig.axes[0].lines) >= 8 + 2  # 8 wall faces, path, start
    plt.close(fig)


def test_camera_views_include_turning_right_and_differ():
    views = camera_views()
    titles = [t for t, _ in views]
    assert any("turning right" in t for t in titles)
    frames = np.array([g for _, g in views])
    assert frames.shape[1:] == (64, 64) and frames.dtype == np.uint8
    assert len({f.tobytes() for f in frames}) == len(frames)
    fig = plot_camera_views(views)
    assert len([ax for ax in fig.axes if ax.images]) == len(views)
    plt.close(fig)


def test_reward_machine_diagram_names_the_rewards():
    fig = plot_reward_machine()
    texts = " ".join(t.get_text() for t in fig.axes[0].texts)
    assert "+5" in texts and "-0.1" in texts and "-2" in texts
    plt.close(fig)
