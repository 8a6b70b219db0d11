"""The simulated robot testbed of Chapter 6: reward machine, physics, camera, env."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import environment  # noqa: F401  (registers RobotTrack-v0)
from environment.robot.arena import BLACK, RED, WHITE, YELLOW, Arena
from environment.robot.camera import to_grayscale
from environment.robot.env import RobotTrackEnv
from environment.robot.reward import CLIENT_2016_REWARDS, RewardConfig, RewardMachine
from environment.robot.robot import ACTIONS, RobotConfig, wheel_speeds
from environment.robot.sim import RobotSim, SimConfig, centreline_action

FORWARD, BACKWARD, LEFT, RIGHT = range(4)


def feed(machine, labels, bumper=False):
    return [machine.observe_frame(label, bumper) for label in labels]


# ----- reward machine (Section 6.5) -------------------------------------------------
def test_yellow_then_red_pays_plus_five_once():
    m = RewardMachine()
    rewards = feed(m, [WHITE, YELLOW, YELLOW, WHITE, WHITE, RED, RED, WHITE])
    assert rewards == [0, 0, 0, 0, 0, 5.0, 0, 0]
    assert m.end_step(False) == {"markers": 5.0, "bumper": 0.0, "reverse": 0.0}


def test_red_then_yellow_pays_minus_point_one():
    m = RewardMachine()
    assert sum(feed(m, [WHITE, RED, WHITE, YELLOW, WHITE])) == pytest.approx(-0.1)


def test_a_scored_pair_is_consumed_so_pairs_do_not_chain():
    # Correct way through two pairs: Y R ... Y R gives +5 twice, no -0.1 in between.
    m = RewardMachine()
    laps = [YELLOW, WHITE, RED, WHITE, WHITE, YELLOW, WHITE, RED]
    assert sum(feed(m, laps)) == pytest.approx(10.0)
    # Reversed: R Y ... R Y gives -0.1 twice, never +5.
    m.reset()
    assert sum(feed(m, laps[::-1])) == pytest.approx(-0.2)


def test_marker_memory_expires():
    m = RewardMachine(RewardConfig(marker_memory_frames=3))
    assert sum(feed(m, [YELLOW] + [WHITE] * 4 + [RED])) == 0.0
    assert m.state == "red"
    assert sum(feed(m, [WHITE] * 2 + [YELLOW])) == pytest.approx(-0.1)


def test_black_stripes_do_not_disturb_the_machine():
    m = RewardMachine()
    assert sum(feed(m, [YELLOW, BLACK, WHITE, BLACK, RED])) == 5.0


def test_bumper_and_reverse_parts_and_modes():
    m = RewardMachine(RewardConfig(bumper_mode="while_pressed"))
    feed(m, [WHITE, WHITE], bumper=True)
    assert m.end_step(True) == {"markers": 0.0, "bumper": -2.0, "reverse": -1.0}
    feed(m, [WHITE], bumper=True)  # still pressed: paid again while pressed
    assert m.end_step(False)["bumper"] == -2.0
    edge = RewardMachine()  # the default pays once per press
    feed(edge, [WHITE], bumper=True)
    assert edge.end_step(False)["bumper"] == -2.0
    feed(edge, [WHITE], bumper=True)  # held: no new press
    assert edge.end_step(False)["bumper"] == 0.0
    feed(edge, [WHITE], bumper=False)
    feed(edge, [WHITE], bumper=True)
    assert edge.end_step(False)["bumper"] == -2.0


def test_client_2016_preset():
    m = RewardMachine(CLIENT_2016_REWARDS)
    assert sum(feed(m, [RED, YELLOW])) == -2.0
    assert m.end_step(True)["reverse"] == 0.0
    with pytest.raises(ValueError, match="bumper_mode"):
        RewardConfig(bumper_mode="sometimes")


# ----- robot and arena (Sections 6.2, 6.4, 6.8) --------------------------------------
def test_wheel_speeds_follow_the_duty_cycles_with_mirrored_rear_motors():
    c = RobotConfig()
    np.testing.assert_allclose(wheel_speeds(FORWARD, c) / c.speed_per_duty, [80, 80, 80, 80])
    np.testing.assert_allclose(wheel_speeds(BACKWARD, c) / c.speed_per_duty, [-80, -80, -30, -30])
    np.testing.assert_allclose(wheel_speeds(LEFT, c) / c.speed_per_duty, [-80, 80, -80, 80])
    assert ACTIONS == ("forward", "backward", "left", "right")


def _sim_at(x, y, heading, seed=0):
    sim = RobotSim()
    sim.reset(np.random.default_rng(seed))
    sim.robot.place(x, y, heading)
    return sim


def test_actions_move_the_body_as_skid_steering_would():
    a = Arena()
    x, y, h = a.centreline_pose(0.3)
    fwd = _sim_at(x, y, h)
    fwd.step(FORWARD)
    assert fwd.pose()[0] - x > 0.02  # drives ahead (+x on the lower straight)
    back = _sim_at(x, y, h)
    back.step(BACKWARD)
    assert 0.005 < x - back.pose()[0] < fwd.pose()[0] - x  # reverses, slower
    left, right = _sim_at(x, y, h), _sim_at(x, y, h)
    left.step(LEFT)
    right.step(RIGHT)
    assert left.pose()[2] > 0.2 and right.pose()[2] < -0.2  # spin in place
    assert math.hypot(*(left.pose()[:2] - [x, y])) < 0.02


def test_driving_into_a_wall_presses_the_bumper_and_never_passes_through():
    a = Arena()
    x, _, _ = a.centreline_pose(0.3)
    sim = _sim_at(x, 0.18, -math.pi / 2)  # lower straight, facing the outer wall y = 0
    pressed, paid = [], []
    for _ in range(30):
        result = sim.step(FORWARD)
        pressed.append(result.bumper)
        paid.append(result.parts["bumper"])
        corners = sim.robot.body_corners(*sim.pose())
        assert not a.polygon_hits_wall(corners)
        assert min(cy for _, cy in corners) >= 0.0
    assert pressed[-1] and sum(pressed) > 20
    first = pressed.index(True)
    assert paid[first] == -2.0 and sum(paid) == -2.0  # one press, held: paid once (on_press)
    assert sim.pose()[1] == pytest.approx(RobotConfig().length / 2, abs=0.01)


def test_the_colour_sensor_reads_the_marker_lines():
    a = Arena()
    s_yellow = a.marker_positions[0]
    x, y, _ = a.centreline_pose(s_yellow)
    assert a.floor_label(x, y - 0.1) == YELLOW
    xr, yr, _ = a.centreline_pose(s_yellow + a.config.marker_pair_gap)
    assert a.floor_label(xr, yr - 0.1) == RED
    assert a.floor_label(x, y) == YELLOW  # marker lines are painted over the middle stripe
    xs, ys, _ = a.centreline_pose(s_yellow - 0.2)
    assert a.floor_label(xs, ys) == BLACK  # the middle stripe runs along the centreline


def _drive_a_lap(direction: int, seed: int = 0):
    """Follow the centreline with a pose-feedback controller until a lap is done."""
    sim = RobotSim()
    sim.reset(np.random.default_rng(seed))
    if direction < 0:
        st = sim.robot.state
        sim.robot.place(st.x, st.y, st.heading + math.pi)
    lap, progress, prev, total, parts = sim.arena.lap_length, 0.0, None, 0.0, []
    for _ in range(400):
        st = sim.robot.state
        s = float(sim.arena.track_coordinates(st.x, st.y)[0])
        if prev is not None:
            progress += (s - prev + lap / 2) % lap - lap / 2
        prev = s
        result = sim.step(centreline_action(sim, direction))
        total += result.reward
        parts.append(result.parts)
        if abs(progress) >= lap:
            break
    return progress, total, parts


def test_a_lap_the_correct_way_earns_reward_and_the_reverse_way_loses():
    n_pairs = len(Arena().marker_positions)
    progress, total, _ = _drive_a_lap(+1)
    assert progress >= Arena().lap_length
    assert total == pytest.approx(5.0 * n_pairs)
    progress, total, _ = _drive_a_lap(-1)
    assert progress <= -Arena().lap_length
    assert total == pytest.approx(-0.1 * n_pairs)


# ----- camera (Section 6.7) ----------------------------------------------------------
def test_camera_sees_stripes_markers_and_walls_in_grayscale():
    sim = RobotSim()
    a = sim.arena
    x, y, h = a.centreline_pose(a.marker_positions[0] - 0.25)
    sim.robot.place(x, y, h)
    gray = to_grayscale(sim.render_rgb())
    assert gray.shape == (64, 64) and gray.dtype == np.uint8
    bottom = gray[40:]
    assert bottom.max() > 220 and bottom.min() < 60  # white floor, black stripe
    assert ((bottom > 170) & (bottom < 205)).sum() > 20  # the yellow line
    assert ((gray > 110) & (gray < 135)).sum() > 20  # a wall face


def test_grayscale_is_bt601_luma():
    rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [240, 200, 20]]], dtype=np.uint8)
    np.testing.assert_array_equal(to_grayscale(rgb)[0], [76, 150, 29, 191])


# ----- Gymnasium environment -----------------------------------------------------------
def test_check_env_passes():
    env = RobotTrackEnv(max_episode_steps=20)
    check_env(env)


def test_registered_env_steps_and_truncates():
    env = gym.make("RobotTrack-v0", max_episode_steps=3)
    obs, info = env.reset(seed=1)
    assert obs.shape == (64, 64) and env.action_space.n == 4
    for t in range(3):
        obs, r, term, trunc, info = env.step(FORWARD)
        assert not term and trunc == (t == 2)
    assert set(info) >= {"colour", "bumper", "pose", "reward_parts", "collided"}
    assert r == pytest.approx(sum(info["reward_parts"].values()))
    env.close()


def _episode(seed, n=60, random_start=False):
    env = RobotTrackEnv(max_episode_steps=n, random_start=random_start)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    frames, rewards, poses = [obs], [], []
    for _ in range(n):
        obs, r, _, _, info = env.step(env.action_space.sample())
        frames.append(obs)
        rewards.append(r)
        poses.append(info["pose"])
    return np.array(frames), np.array(rewards), np.array(poses)


def test_same_seed_same_episode_and_other_seed_differs():
    a, b, c = _episode(3), _episode(3), _episode(4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[2], c[2])


def test_random_start_is_seeded_and_varies():
    p1 = _episode(5, n=1, random_start=True)[2][0]
    p2 = _episode(5, n=1, random_start=True)[2][0]
    p3 = _episode(6, n=1, random_start=True)[2][0]
    np.testing.assert_array_equal(p1, p2)
    assert np.abs(p1 - p3).max() > 0.01


def test_bad_action_and_preset_names_are_explained():
    env = RobotTrackEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="Discrete"):
        env.step(7)
    with pytest.raises(ValueError, match="preset"):
        RobotTrackEnv(rewards="nonsense")
    assert RobotTrackEnv(rewards="client2016").sim.config.rewards == CLIENT_2016_REWARDS


def test_random_episode_statistics_add_up():
    from environment.robot.env import random_episode

    stats = random_episode(n_steps=60, seed=0)
    assert sum(stats["action_counts"].values()) == 60
    assert stats["total_reward"] == pytest.approx(sum(stats["parts"].values()))
    assert stats["parts"]["reverse"] == pytest.approx(-1.0 * stats["action_counts"]["backward"])
    assert stats["average_reward"] == pytest.approx(stats["total_reward"] / 60)


def test_a_robot_meeting_a_wall_at_an_angle_scrapes_along_it():
    a = Arena()
    sim = _sim_at(0.6, 0.18, -math.pi / 4)  # heading down-right into the outer wall y = 0
    for _ in range(12):
        sim.step(FORWARD)
        assert not a.polygon_hits_wall(sim.robot.body_corners(*sim.pose()))
    x_at_wall = sim.pose()[0]
    for _ in range(6):
        sim.step(FORWARD)
    assert sim.robot.bumper_pressed()
    assert sim.pose()[0] - x_at_wall > 0.03  # keeps moving along +x, against the wall
    stuck = RobotSim(SimConfig(robot=RobotConfig(wall_slide=0.0)))
    stuck.reset(np.random.default_rng(0))
    stuck.robot.place(0.6, 0.18, -math.pi / 4)
    for _ in range(12):
        stuck.step(FORWARD)
    x_stuck = stuck.pose()[0]
    for _ in range(6):
        stuck.step(FORWARD)
    assert abs(stuck.pose()[0] - x_stuck) < 0.005
