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


def test_arena_map_draws_the_given_path_itself():
    poses, _ = drive_path(60, seed=1)
    fig = plot_arena(poses)
    lines = {line.get_label(): line for line in fig.axes[0].lines}
    path, start = lines["robot path"], lines["start"]
    np.testing.assert_array_equal(path.get_xdata(), poses[:, 0])
    np.testing.assert_array_equal(path.get_ydata(), poses[:, 1])
    np.testing.assert_array_equal([start.get_xdata()[0], start.get_ydata()[0]], poses[0, :2])
    plt.close(fig)


def test_camera_view_panels_show_the_frames_themselves():
    views = camera_views()
    fig = plot_camera_views(views)
    shown = [ax.images[0].get_array() for ax in fig.axes if ax.images]
    for (_, frame), image in zip(views, shown, strict=True):
        np.testing.assert_array_equal(np.asarray(image), frame)
    plt.close(fig)


def test_reward_machine_diagram_follows_its_reward_config():
    from matplotlib.patches import Circle, FancyArrowPatch

    from environment.robot.reward import RewardConfig

    config = RewardConfig(
        yellow_then_red=7.0,
        red_then_yellow=-0.5,
        bumper=-3.0,
        reverse=-0.25,
        bumper_mode="while_pressed",
        marker_memory_frames=12,
    )
    fig = plot_reward_machine(config)
    ax = fig.axes[0]
    texts = " ".join(t.get_text() for t in ax.texts)
    for expected in ("+7", "-0.5", "-3", "-0.25", "per step while pressed", "after 12 frames"):
        assert expected in texts, f"{expected!r} missing from the diagram's texts: {texts!r}"
    for default in ("+5", "-0.1", "-2 ", "per press"):
        assert default not in texts, f"the diagram still shows the default {default!r}"
    states = [p for p in ax.patches if isinstance(p, Circle)]
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(states) == 3 and len(arrows) == 4  # none, yellow, red; two ways between each
    faces = sorted(tuple(np.round(p.get_facecolor()[:3], 2)) for p in states)
    assert faces == sorted([(1.0, 1.0, 1.0), (0.94, 0.78, 0.08), (0.78, 0.13, 0.12)])
    plt.close(fig)
