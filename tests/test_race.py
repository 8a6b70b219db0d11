"""Tests of the pixel race simulator (Chapter 5; Sections 7.2, 7.4, 7.5)."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import environment  # noqa: F401  (registers PixelRace-v0)
from environment.race.driver import PurePursuitDriver
from environment.race.render import Renderer, downsample_luminance
from environment.race.reward import race_score
from environment.race.simulator import RaceBatch, RaceConfig
from environment.race.tracks import (
    builtin_tracks,
    get_track,
    make_track,
    mirror_track,
    register_mirror_pair,
    register_track,
    registered_tracks,
)
from environment.race.vector import PixelRaceVectorEnv
from thesis_lib.policy_search.race_objective import race_fitness


@pytest.fixture(scope="module")
def tracks():
    return builtin_tracks()


@pytest.fixture(scope="module")
def renderer(tracks):
    return Renderer([tracks["track_a"], tracks["track_b"]])


def random_poses(track, n, seed=0):
    rng = np.random.default_rng(seed)
    p, t = track.point_at(rng.uniform(0, track.length, n))
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
    p = p + rng.uniform(-3, 3, (n, 1)) * normal
    heading = np.arctan2(t[:, 1], t[:, 0]) + rng.uniform(-0.4, 0.4, n)
    return np.column_stack([p, heading])


def test_check_env_passes():
    env = gymnasium.make("PixelRace-v0", track="track_b", render_mode="rgb_array")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == (64, 64) and obs.dtype == np.uint8
    assert {"distance", "damage", "speed", "max_velocity"} <= set(info)
    assert env.render().shape == (256, 256, 3)


def test_tracks_are_mirror_images_with_turns_both_ways(tracks):
    a, b = tracks["track_a"], tracks["track_b"]
    np.testing.assert_array_equal(b.points, a.points * [1, -1])
    np.testing.assert_allclose(b.curvature, -a.curvature, atol=1e-12)
    # Both directions of turn occur, with several radii; a lap is 250-400 m.
    assert (a.curvature > 1 / 30).any() and (a.curvature < -1 / 30).any()
    assert 250 < a.length < 400
    xa, ya, ha = a.start_pose
    xb, yb, hb = b.start_pose
    assert (xb, yb, hb) == pytest.approx((xa, -ya, -ha))


def test_mirrored_pose_gives_mirrored_frame(tracks, renderer):
    pose_a = random_poses(tracks["track_a"], 8)
    pose_b = pose_a * [1, -1, -1]
    frame_a = renderer.render(pose_a, np.zeros(8, int))
    frame_b = renderer.render(pose_b, np.ones(8, int))
    diff = np.abs(frame_b.astype(int) - frame_a[:, :, ::-1].astype(int))
    # Exact but for float rounding, which can flip an odd edge pixel.
    assert (diff > 2).mean() < 0.002 and diff.mean() < 0.3
    # ... and the frames are not trivially symmetric themselves.
    assert np.abs(frame_a.astype(int) - frame_a[:, :, ::-1]).mean() > 2


def test_a_single_env_frame_is_the_batch_frame_of_the_same_car(tracks):
    """The GA races cars in batches of 192 and the replays race one env: same pixels."""
    poses = np.concatenate(
        [random_poses(tracks["track_a"], 96, seed=1), random_poses(tracks["track_b"], 96, seed=2)]
    )
    batch = RaceBatch(["track_a"] * 96 + ["track_b"] * 96)
    batch.reset(poses=poses)
    frames = batch.observe()
    for car in (0, 17, 95, 96, 150, 191):
        env = gymnasium.make("PixelRace-v0", track=("track_a", "track_b")[car // 96]).unwrapped
        env.reset(seed=0)
        env.batch.reset(poses=poses[car : car + 1])
        np.testing.assert_array_equal(env.batch.observe()[0], frames[car])
        env.close()


def test_full_view_downsampled_matches_fast_path(tracks, renderer):
    pose = random_poses(tracks["track_a"], 6, seed=1)
    full = renderer.render(pose, np.zeros(6, int), size=256, channels="rgb")
    reference = downsample_luminance(full).astype(int)
    fast4 = renderer.render(pose, np.zeros(6, int), size=64, supersample=4).astype(int)
    fast1 = renderer.render(pose, np.zeros(6, int), size=64).astype(int)
    assert np.abs(fast4 - reference).max() <= 1  # same samples, luminance rounding only
    err = np.abs(fast1 - reference)
    assert err.mean() < 4.0 and np.median(err) <= 1  # one sample per pixel: edges alias


def test_frames_show_road_walls_and_sky(tracks, renderer):
    pose = np.array([tracks["track_a"].start_pose])
    rgb = renderer.render(pose, [0], size=256, channels="rgb")[0].astype(int)
    top, bottom = rgb[5], rgb[-5]
    assert top[:, 2].mean() > top[:, 0].mean() + 30  # blue sky at the top
    assert np.abs(bottom[80] - bottom[80].mean()).max() < 25  # grey asphalt beside the centre line
    luma = renderer.render(pose, [0])[0]
    assert luma.std() > 15  # the 64x64 view carries structure


def test_builtin_driver_laps_both_tracks_without_damage(tracks):
    batch = RaceBatch(["track_a", "track_b"])
    driver = PurePursuitDriver()
    lap = tracks["track_a"].length
    for _ in range(int(lap / (10 / 3.6) / batch.config.control_dt) + 15):
        batch.step(driver.act(batch), observe=False)
    sig = batch.signals()
    assert (sig["distance"] > lap).all()
    assert (sig["damage"] == 0).all() and (sig["collisions"] == 0).all()
    assert np.abs(sig["lateral_offset"]).max() < 1.0
    assert sig["max_velocity"] == pytest.approx([10.0, 10.0])


def test_wall_hit_gives_damage_and_no_tunnelling(tracks):
    cfg = RaceConfig(speed_limit_kmh=None)
    batch = RaceBatch(["track_a"], cfg)
    a = tracks["track_a"]
    x, y, h = a.start_pose
    batch.reset(poses=[[x + 10, y, h + np.radians(60)]])  # aimed at the left wall
    limit = a.wall_offset - cfg.car.radius
    max_d = 0.0
    for _ in range(40):
        batch.step(np.array([[0.0, 1.0]]), observe=False)
        max_d = max(max_d, abs(batch.signals()["lateral_offset"][0]))
    sig = batch.signals()
    assert sig["damage"][0] > 0 and sig["collisions"][0] > 0
    assert max_d <= limit + 1e-9
    assert sig["max_velocity"][0] > 15  # the 10 km/h limit is off
    # A harder hit costs more damage.
    slow = RaceBatch(["track_a"], RaceConfig(speed_limit_kmh=5.0))
    slow.reset(poses=[[x + 10, y, h + np.radians(60)]])
    for _ in range(40):
        slow.step(np.array([[0.0, 1.0]]), observe=False)
    assert 0 < slow.signals()["damage"][0] < sig["damage"][0]


def test_run_off_slows_the_car_so_leaving_the_asphalt_costs_distance(tracks):
    """Off the asphalt the car tops out near 5 km/h at full throttle (CarParams.runoff_drag)."""
    a = tracks["track_a"]
    x, y, h = a.start_pose
    side = np.array([-np.sin(h), np.cos(h)])  # to the left of the start line
    off = 0.5 * a.width + 0.5  # centre half a metre off the asphalt, clear of the wall
    batch = RaceBatch(["track_a", "track_a"])
    batch.reset(poses=[[x, y, h], [x + off * side[0], y + off * side[1], h]])
    for _ in range(15):  # 3 s at full throttle along the start straight
        _, sig = batch.step(np.array([[0.0, 1.0], [0.0, 1.0]]), observe=False)
    assert not sig["off_track"][0] and sig["off_track"][1]
    assert sig["speed"][0] == pytest.approx(10.0)
    assert 4.0 < sig["speed"][1] < 6.0
    assert sig["distance"][1] < 0.75 * sig["distance"][0]
    # runoff_drag = 0 gives the plain rolling resistance back: the governor speed again.
    from dataclasses import replace

    cfg = RaceConfig()
    free = RaceBatch(["track_a"], replace(cfg, car=replace(cfg.car, runoff_drag=0.0)))
    free.reset(poses=[[x + off * side[0], y + off * side[1], h]])
    for _ in range(15):
        _, sig = free.step(np.array([[0.0, 1.0]]), observe=False)
    assert sig["off_track"][0] and sig["speed"][0] == pytest.approx(10.0)


def test_driving_backwards_gives_negative_distance():
    batch = RaceBatch(["track_a", "track_b"])
    batch.reset(backwards=[True, False])
    for _ in range(20):
        batch.step(np.array([[0.0, 1.0], [0.0, 1.0]]), observe=False)
    dist = batch.signals()["distance"]
    assert dist[0] < -5 and dist[1] > 5
    assert dist[0] == pytest.approx(-dist[1], rel=0.05)


def test_same_seed_and_actions_give_identical_frames_and_signals():
    rng = np.random.default_rng(3)
    actions = np.column_stack([rng.uniform(-1, 1, (12, 4)).ravel(), rng.uniform(0, 1, 48)])
    actions = actions.reshape(12, 4, 2)
    runs = []
    for _ in range(2):
        batch = RaceBatch(["track_a", "track_b", "track_a", "track_b"])
        frames = [batch.reset(seed=7)]
        for act in actions:
            frames.append(batch.step(act)[0])
        runs.append((np.stack(frames), batch.signals()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    for key in runs[0][1]:
        np.testing.assert_array_equal(runs[0][1][key], runs[1][1][key])
    assert len({f.tobytes() for f in runs[0][0][:, 0]}) > 5  # the car moved


def test_fitness_formula_of_section_7_5():
    sig = {
        "distance": [300.0],
        "damage": [1000.0],
        "max_velocity": [10.0],
        "control_change": [0.05],
    }
    assert race_fitness(sig)[0] == pytest.approx(300 - 3 + 2 - 5)


def test_default_reward_score_is_the_section_7_5_fitness_to_the_bit():
    rng = np.random.default_rng(0)
    sig = {
        "distance": rng.normal(100, 80, 500),
        "damage": rng.exponential(500, 500),
        "max_velocity": rng.uniform(0, 10, 500),
        "control_change": rng.exponential(0.05, 500),
    }
    sig["distance"][:3] = (0.0, -0.0, 1e-300)
    np.testing.assert_array_equal(race_score(sig).view(np.int64), race_fitness(sig).view(np.int64))


def test_control_change_is_mean_absolute_change_per_step():
    batch = RaceBatch(["track_a"])
    for act in ([0.0, 1.0], [0.5, 1.0], [0.5, 0.0], [2.0, 0.0]):  # 2.0 clips to 1.0
        batch.step(np.array([act]), observe=False)
    sig = batch.signals()
    assert sig["control_change_sum"][0] == pytest.approx(0.25 + 0.5 + 0.25)
    assert sig["control_change"][0] == pytest.approx(1.0 / 4)


def test_episode_length_and_unit_are_parameters():
    env = gymnasium.make("PixelRace-v0", episode_steps=30, episode_unit="physics")
    env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        *_, truncated, _info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        steps += 1
    assert steps == 4  # 30 physics steps = ceil(30 / 9) control steps
    default = RaceConfig()
    assert default.episode_control_steps == 500 and default.control_dt == pytest.approx(0.198)


def test_returns_sum_to_the_race_fitness():
    env = gymnasium.make("PixelRace-v0", episode_steps=25)
    env.reset(seed=0)
    total = 0.0
    for k in range(25):
        _, r, terminated, truncated, info = env.step(
            np.array([0.3 * np.sin(k), 1.0], dtype=np.float32)
        )
        total += r
    assert truncated and not terminated
    assert total == pytest.approx(info["fitness"])


def test_track_chosen_per_episode():
    env = gymnasium.make("PixelRace-v0", track="track_a")
    obs_a, info_a = env.reset(seed=0)
    obs_b, info_b = env.reset(seed=0, options={"track": "track_b"})
    assert info_a["track"] == "track_a" and info_b["track"] == "track_b"
    assert (obs_b.astype(int) != obs_a[:, ::-1]).mean() < 0.002


def test_make_vec_gives_the_batched_env():
    env = gymnasium.make_vec(
        "PixelRace-v0",
        num_envs=6,
        vectorization_mode="vector_entry_point",
        tracks=["track_a", "track_b"] * 3,
        episode_steps=2,
    )
    assert isinstance(env.unwrapped, PixelRaceVectorEnv)
    obs, infos = env.reset(seed=0)
    assert obs.shape == (6, 64, 64) and obs.dtype == np.uint8
    # Mirror twins steer in mirrored directions, so they keep mirrored views.
    actions = np.tile(np.array([[0.2, 1.0], [-0.2, 1.0]], dtype=np.float32), (3, 1))
    env.step(actions)
    obs, _rewards, terminated, truncated, infos = env.step(actions)
    assert truncated.all() and not terminated.any()
    assert infos["distance"].shape == (6,)
    assert (np.abs(obs[1].astype(int) - obs[0][:, ::-1]) > 2).mean() < 0.002
    env.close()


def test_user_track_and_clear_errors():
    square = [(0, 0), (60, 0), (80, 20), (80, 60), (60, 80), (0, 80), (-20, 60), (-20, 20)]
    user = make_track("square", square)
    twin = mirror_track(user, "square_mirror")
    assert twin.length == pytest.approx(user.length)
    with pytest.raises(ValueError, match="apart"):
        make_track("pinched", [(0, 0), (60, 0), (60, 10), (0, 10)])
    with pytest.raises(KeyError, match="known tracks"):
        RaceBatch(["no_such_track"])
    batch = RaceBatch(["track_a"])
    with pytest.raises(ValueError, match="shape"):
        batch.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="not finite"):
        batch.step(np.array([[np.nan, 0.0]]))


def test_mirror_of_an_unregistered_track_races_and_sees_the_flipped_view():
    """Exercise 2 of notebook 00: only the mirror is registered, its original never is."""
    square = [(0, 0), (60, 0), (80, 20), (80, 60), (60, 80), (0, 80), (-20, 60), (-20, 20)]
    original = make_track("never_registered", square)
    register_track(mirror_track(original, "never_registered_mirror"))
    assert "never_registered" not in registered_tracks()
    env = gymnasium.make("PixelRace-v0", track="never_registered_mirror")
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, _, info = env.step(np.array([0.0, 1.0], np.float32))
    env.close()
    assert info["distance"] > 0 and not terminated
    pose = random_poses(original, 6)
    view = Renderer([original]).render(pose, np.zeros(6, int))
    twin = Renderer([get_track("never_registered_mirror")]).render(
        pose * [1, -1, -1], np.zeros(6, int)
    )
    diff = np.abs(twin.astype(int) - view[:, :, ::-1].astype(int))
    assert (diff > 2).mean() < 0.002 and diff.mean() < 0.3


def test_register_mirror_pair_registers_a_track_and_its_exact_mirror():
    square = [(0, 0), (60, 0), (80, 20), (80, 60), (60, 80), (0, 80), (-20, 60), (-20, 20)]
    names = register_mirror_pair(make_track("pair_square", square), "pair_square_mirror")
    assert names == ("pair_square", "pair_square_mirror")
    original, twin = (get_track(name) for name in names)
    np.testing.assert_array_equal(twin.points, original.points * [1, -1])
    assert twin.mirror_of == "pair_square"
    with pytest.raises(ValueError, match="built-in track name"):
        register_mirror_pair(make_track("track_a", square), "elsewhere")


def test_committed_training_images_are_what_the_capture_script_makes():
    from pathlib import Path

    from environment.race.capture import capture_training_images
    from thesis_lib.data.images import training_images as load_training_images

    committed = load_training_images(Path(__file__).parent.parent / "data" / "training_images")
    fresh = capture_training_images()
    assert committed.shape == (40, 64, 64) and committed.dtype == np.uint8
    np.testing.assert_array_equal(committed, np.stack(list(fresh.values())))
    assert next(iter(fresh)) == "track_a_00" and list(fresh)[-1] == "track_b_19"
    # Track B's images are the mirror images of track A's, and the 20 differ from each other.
    assert np.abs(committed[20:].astype(int) - committed[:20, :, ::-1]).mean() < 0.5
    assert len({im.tobytes() for im in committed}) == 40
