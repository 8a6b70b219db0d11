"""Tests of the kit's SCR (TORCS Simulated Car Racing) server and client env."""

import socket
import threading

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from environment.race.driver import PurePursuitDriver
from environment.race.env import PixelRaceEnv
from environment.race.scr.client import SENSOR_SIZES, ScrRaceEnv, parse_sensors
from environment.race.scr.protocol import (
    DEFAULT_ANGLES,
    IDENTIFIED,
    RESTART,
    SHUTDOWN,
    Action,
    format_init,
    parse_groups,
)
from environment.race.scr.sensors import pose_from_sensors
from environment.race.scr.server import ScrRace, ScrServer, ScrServerPool
from environment.race.simulator import RaceBatch
from environment.race.textures import luminance
from environment.race.tracks import builtin_tracks
from environment.race.zeromq.server import RaceServer
from environment.race.zeromq.transport import ServerTimeout
from thesis_lib.networks import CNNCompressor
from thesis_lib.policy_search.controller import N_PARAMETERS, PolicyEvaluationConfig
from thesis_lib.policy_search.remote import evaluate_controller_scr


def free_consecutive_ports(n: int) -> int:
    """A port p with p, p+1, ..., p+n-1 free for UDP on loopback (probed by binding)."""
    for _ in range(50):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        first = probe.getsockname()[1]
        held = [probe]
        try:
            for k in range(1, n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                held.append(s)
                s.bind(("127.0.0.1", first + k))
            return first
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise RuntimeError(f"found no {n} consecutive free UDP ports")


class RawClient:
    """A bare UDP SCR client: sends text, receives text, every wait bounded."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(timeout)
        self.sock.connect(("127.0.0.1", port))

    def send(self, data: str | bytes) -> None:
        self.sock.send(data.encode() if isinstance(data, str) else data)

    def receive(self) -> str:
        return self.sock.recv(65536).decode().rstrip("\x00")

    def identify(self, angles=DEFAULT_ANGLES) -> dict:
        self.send(format_init("SCR", angles))
        assert self.receive() == IDENTIFIED
        return parse_sensors(self.receive(), "test")

    def act(self, action: Action) -> dict:
        self.send(action.message())
        return parse_sensors(self.receive(), "test")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="module")
def pool():
    with ScrServerPool(["track_a", "track_b"], port=free_consecutive_ports(2)) as p:
        yield p


@pytest.fixture(scope="module")
def vision_server():
    with ScrServer(track="track_a", port=0, vision=True) as s:
        yield s


def test_pool_binds_loopback_on_consecutive_ports(pool):
    a, b = pool.servers
    assert b.port == a.port + 1 and a.host == "127.0.0.1"
    assert a.process.pid != b.process.pid and a.alive() and b.alive()


def test_handshake_answers_identified_and_uses_the_clients_angles(pool):
    client = RawClient(pool.servers[0].port)
    try:
        side = client.identify([90.0] * 19)  # all rays to the right, from the axis
        np.testing.assert_allclose(side["track"], 4.0, atol=1e-3)  # half of the 8 m width
        ahead = client.identify([0.0] * 19)
        assert np.ptp(ahead["track"]) == 0 and ahead["track"][0] > 30
        default = client.identify()  # the default angles, -90 ... 90
        np.testing.assert_allclose(default["track"][[0, 18]], 4.0, atol=1e-3)
        assert default["track"][9] == ahead["track"][0]
        client.send("SCR(init)")  # no angles: the defaults
        assert client.receive() == IDENTIFIED
        assert (
            parse_sensors(client.receive(), "test")["track"].tolist() == default["track"].tolist()
        )
    finally:
        client.close()


def test_sensor_message_holds_every_field_with_its_size(pool):
    client = RawClient(pool.servers[0].port)
    try:
        client.identify()
        client.send(Action(accel=1.0).message())
        fields, problems = parse_groups(client.receive())
    finally:
        client.close()
    assert problems == []
    assert {k: len(fields[k]) for k in SENSOR_SIZES} == SENSOR_SIZES
    assert set(fields) - set(SENSOR_SIZES) == {"lap"}
    assert fields["opponents"] == [200.0] * 36 and fields["racePos"] == [1.0]
    assert fields["gear"] == [1.0] and fields["speedX"][0] > 0 and fields["curLapTime"] == [0.022]
    assert fields["distRaced"] == fields["distFromStart"] and fields["lap"] == [0.0]


def on_straight(race: ScrRace, offset: float, heading_offset: float = 0.0) -> None:
    """The car 25 m down the start straight, ``offset`` m left of the axis."""
    point, tangent = race.track.point_at(np.array([25.0]))
    normal = np.array([-tangent[0, 1], tangent[0, 0]])
    xy = point[0] + offset * normal
    heading = np.arctan2(tangent[0, 1], tangent[0, 0]) + heading_offset
    race.batch.reset(poses=np.array([[xy[0], xy[1], heading]]))


def test_track_pos_is_zero_on_the_axis_and_one_at_the_edges():
    race = ScrRace("track_a")
    for offset, expected in [(0.0, 0.0), (4.0, 1.0), (-4.0, -1.0), (2.0, 0.5)]:
        on_straight(race, offset)
        assert race.sensors()["trackPos"] == pytest.approx(expected, abs=1e-9)


def test_perpendicular_track_ray_measures_the_distance_to_the_edge():
    race = ScrRace("track_a")
    race.start(angles=[-90.0] + [0.0] * 17 + [90.0])  # -90 is left, +90 right
    on_straight(race, 1.5)
    left, right = race.sensors()["track"][[0, 18]]
    assert left == pytest.approx(2.5, abs=1e-3) and right == pytest.approx(5.5, abs=1e-3)
    on_straight(race, 0.0, heading_offset=0.3)  # angle: axis minus heading
    assert race.sensors()["angle"] == pytest.approx(-0.3, abs=1e-6)
    on_straight(race, 5.0)  # on the grass
    sensors = race.sensors()
    assert sensors["trackPos"] > 1 and (sensors["track"] == -1).all()
    assert (sensors["focus"] == -1).all()


def test_dist_raced_equals_the_zeromq_env_distance_for_the_same_actions(pool):
    actions = [np.array([np.sin(k), 0.8]) for k in range(12)]
    with RaceServer() as zmq_server:
        remote = zmq_server.client(timeout=30.0)
        remote.reset(seed=0, options={"track": "track_a"})
        expected = [remote.step(a)[4] for a in actions]
    env = pool.servers[0].client()
    env.reset()
    for a, want in zip(actions, expected):
        info = env.step(a)[4]
        assert info["distance"] == pytest.approx(want["distance"], abs=1e-9)
        assert info["damage"] == want["damage"] and info["max_velocity"] == pytest.approx(
            want["max_velocity"]
        )
    env.close()


@pytest.mark.long_running(seconds=21)
def test_builtin_driver_laps_both_tracks_through_scr_as_when_run_directly(pool):
    tracks = builtin_tracks()
    lap = tracks["track_a"].length
    steps = int(lap / (10 / 3.6) / 0.198) + 15
    batch = RaceBatch(["track_a", "track_b"])
    driver = PurePursuitDriver()
    for _ in range(steps):
        batch.step(driver.act(batch), observe=False)
    direct = batch.signals()
    for i, server in enumerate(pool.servers):
        track = tracks[server.settings.track]
        env = server.client()
        info = env.reset()[1]
        positions = []
        for _ in range(steps):
            sensors = info["sensors"]
            pose = pose_from_sensors(track, sensors)
            speed = [abs(sensors["speedX"])]
            action = driver.act_on(track, pose, [sensors["distFromStart"]], speed)[0]
            info = env.step(action)[4]
            positions.append(info["sensors"]["trackPos"])
        env.close()
        assert info["distance"] > lap
        assert info["distance"] == pytest.approx(direct["distance"][i], abs=1e-3)
        assert info["damage"] == direct["damage"][i] == 0
        assert info["sensors"]["lap"] == 1 and 130 < info["sensors"]["lastLapTime"] < 150
        assert max(np.abs(positions)) < 0.25


def test_vision_frames_equal_the_envs_render(vision_server):
    env = vision_server.client(observation="rgb")
    local = PixelRaceEnv(track="track_a", render_mode="rgb_array", render_size=64)
    obs, _ = env.reset()
    local.reset()
    np.testing.assert_array_equal(obs, local.render())
    for k in range(3):
        action = np.array([0.5 * np.sin(k), 1.0])
        obs = env.step(action)[0]
        luma_obs = local.step(action)[0]
        np.testing.assert_array_equal(obs, local.render())
    # The luminance observation is BT.601 of the frame, within 2 levels of PixelRace-v0's.
    assert np.abs(luminance(obs).astype(int) - luma_obs).max() <= 2
    env.close()


def test_meta_restart_restarts_the_race(pool):
    client = RawClient(pool.servers[1].port)
    try:
        client.identify()
        for _ in range(30):
            sensors = client.act(Action(accel=1.0))
        assert sensors["distRaced"] > 0.5
        client.send(Action(accel=1.0, meta=1).message())
        assert client.receive() == RESTART
        sensors = client.identify()
        assert sensors["distRaced"] == 0 and sensors["curLapTime"] == 0
    finally:
        client.close()
    env = pool.servers[1].client()
    env.reset()
    assert env.step([0.0, 1.0])[4]["distance"] > 0
    assert env.reset()[1]["distance"] == 0  # reset() sends meta 1
    env.close()


GARBAGE = [
    b"",
    b"\xff\xfe\x00\x80",
    b"(((",
    b")))(",
    b"(accel)",
    b"(accel nan)(steer inf)",
    b"(accel 1e999)",
    b"(steer 0.1 0.2)",
    b"(foo 1)(foo 2)",
    b"(foo 1)",
    b"(gear x)(meta y)",
    b"accel 1",
    b"(" + b"9" * 60000 + b")",
]


def test_garbage_datagrams_do_not_crash_the_server_and_are_logged_once(pool):
    server = pool.servers[0]
    client = RawClient(server.port)
    stranger = RawClient(server.port, timeout=0.3)
    try:
        client.identify()
        for junk in GARBAGE:  # each counts as an action that changes nothing
            client.send(junk)
            assert "distRaced" in parse_sensors(client.receive(), "test")
        stranger.send(b"(accel 1)")  # not identified: ignored, no answer
        with pytest.raises(TimeoutError):
            stranger.receive()
        for _ in range(20):  # out of range: clipped to accel 1, steer -1 (full right)
            sensors = client.act(Action(accel=5.0, steer=-7.0, gear=99))
        assert sensors["angle"] > 0.01 and sensors["speedX"] > 1
        client.send("SCR(init 1 2 3)")  # a wrong number of angles: the defaults
        assert client.receive() == IDENTIFIED
        assert len(parse_sensors(client.receive(), "test")["track"]) == 19
    finally:
        client.close()
        stranger.close()
    assert server.alive()
    log = server.log_text()
    assert log.count("unknown action field (foo ...) ignored") == 1
    assert "steer outside [-1, 1] was clipped" in log and "not ASCII" in log


def test_two_servers_run_in_parallel(pool):
    results = {}

    def drive(server, sign):
        env = server.client()
        env.reset()
        for k in range(40):
            info = env.step([sign * 0.4 * np.sin(k / 5), 1.0])[4]
        env.close()
        results[server.settings.track] = info

    threads = [threading.Thread(target=drive, args=(s, sg)) for s, sg in zip(pool.servers, (1, -1))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert set(results) == {"track_a", "track_b"}
    # Mirror tracks, mirrored steering: the same race.
    a, b = results["track_a"], results["track_b"]
    assert a["distance"] == pytest.approx(b["distance"], abs=1e-6) and a["distance"] > 10
    assert a["sensors"]["trackPos"] == pytest.approx(-b["sensors"]["trackPos"], abs=1e-6)


def test_timing_modes_keep_the_previous_action_and_the_race_ends_with_shutdown():
    with (
        ScrServer(port=0, action_timeout=0.05, max_ticks=40) as sync,
        ScrServer(port=0, timing="realtime") as realtime,
    ):
        for server in (sync, realtime):
            client = RawClient(server.port)
            client.identify()
            client.send(Action(accel=1.0).message())
            speeds = [parse_sensors(client.receive(), "t")["speedX"] for _ in range(6)]
            assert np.all(np.diff(speeds) > 0)  # ticking on without answers, still accelerating
            client.close()
        client = RawClient(sync.port)
        client.identify()
        for _ in range(40):
            sensors = client.act(Action(accel=1.0))
        assert sensors["curLapTime"] == pytest.approx(40 * 0.022)
        client.send(Action(accel=1.0).message())
        assert client.receive() == SHUTDOWN
        client.close()
        env = sync.client()
        env.reset()
        truncated = [env.step([0.0, 1.0])[3] for _ in range(5)]
        assert truncated == [False] * 4 + [True]  # 5 x 9 ticks > 40
        assert env.reset()[1]["distance"] == 0  # a new race after the shutdown
        env.close()


def test_check_env_and_a_timeout_names_host_and_port(pool):
    env = pool.servers[0].client()
    check_env(env)
    env.close()
    port = free_consecutive_ports(1)
    silent = ScrRaceEnv(port=port, timeout=0.5)
    with pytest.raises(ServerTimeout, match=f"127.0.0.1:{port}"):
        silent.reset()
    silent.close()


def test_controller_evaluated_through_scr_matches_the_direct_race(vision_server):
    torch.manual_seed(0)
    cnn = CNNCompressor()
    weights = np.random.default_rng(0).normal(0, 1, N_PARAMETERS)
    config = PolicyEvaluationConfig(tracks=("track_a",), episode_steps=15)
    from thesis_lib.policy_search.controller import evaluate_single

    direct = evaluate_single(weights, cnn, tracks=("track_a",), config=config)
    run = evaluate_controller_scr(weights, cnn, port=vision_server.port, config=config)
    assert run["control_step"] == 15
    assert run["distance"] == pytest.approx(direct.terms["track_a"]["distance"], abs=0.05)
    assert run["fitness"] == pytest.approx(direct.fitness, abs=1.0)
