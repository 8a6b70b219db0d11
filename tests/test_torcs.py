"""The real TORCS 1.3.7 as an SCR server (environment/torcs): handshake, sensors, episodes, pixels, restarts."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from environment.torcs import launcher as L

if not L.installed():
    pytest.skip("TORCS for the kit is not installed: run `make torcs`", allow_module_level=True)

BASE = 3400
"""First UDP port; each pytest-xdist worker takes its own block of 20."""


def _port(offset: int) -> int:
    import os

    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return BASE + 20 * int("".join(c for c in worker if c.isdigit()) or 0) + offset


@pytest.fixture(scope="module")
def text_server():
    with L.TorcsInstance(_port(0)) as instance:
        yield instance


def test_handshake_and_every_sensor(text_server):
    with L.ScrClient(text_server.port) as client:
        fields = L.parse_message(client.identify())
        sizes = {
            "angle": 1,
            "curLapTime": 1,
            "damage": 1,
            "distFromStart": 1,
            "distRaced": 1,
            "focus": 5,
            "fuel": 1,
            "gear": 1,
            "lastLapTime": 1,
            "opponents": 36,
            "racePos": 1,
            "rpm": 1,
            "speedX": 1,
            "speedY": 1,
            "speedZ": 1,
            "track": 19,
            "trackPos": 1,
            "wheelSpinVel": 4,
            "z": 1,
        }
        for name, n in sizes.items():
            assert len(fields[name]) == n, name
        # on the starting grid of g-track-1: 25 m before the line, on the axis, at rest
        assert abs(fields["trackPos"][0]) < 0.05
        assert abs(fields["angle"][0]) < 0.01
        assert fields["distRaced"][0] == pytest.approx(-25.0, abs=0.5)
        assert fields["distFromStart"][0] == pytest.approx(2057.56 - 25.0, abs=0.5)
        assert abs(fields["speedX"][0]) < 1.0 and fields["damage"][0] == 0
        assert fields["opponents"] == [200.0] * 36 and fields["racePos"] == [1.0]
        track = fields["track"]
        # the main road is 15 m wide: 7.5 m to each side at +-90 degrees; the grid is in
        # g-track-1's last turn (a left turn of radius 70 m): left rays reach further
        assert track[0] == pytest.approx(7.5, abs=0.3) and track[18] == pytest.approx(7.5, abs=0.3)
        assert track[9] == pytest.approx(34.0, abs=2.0)  # ahead: sqrt(2 * 77 m * 7.5 m)
        assert track[5] > track[13] and track[8] > track[10]
        assert 0.2 < fields["z"][0] < 0.6
        client.step(meta=1)


def test_track_rangefinders_match_torcs_geometry():
    """The robot's ray walk through the segments equals a 2 cm march that asks robottools
    (RtTrackGlobal2Local) whether each point is on the road: within 1 cm, over 300 ticks."""
    settings = L.TorcsSettings(extra_env={"KIT_SCR_CHECK_RAYS": "1"})
    with L.TorcsInstance(_port(4), settings) as instance:
        with L.ScrClient(instance.port, timeout=20) as client:
            fields = L.parse_message(client.identify())
            for tick in range(300):
                steer = max(
                    -1.0, min(1.0, (fields["angle"][0] - 0.5 * fields["trackPos"][0]) / 0.37)
                )
                fields = L.parse_message(client.step(accel=0.7, gear=1, steer=steer))
            assert client.step(meta=1) == "***restart***"
        deadline = time.monotonic() + 5
        while "largest gap" not in instance.log_tail(4000) and time.monotonic() < deadline:
            time.sleep(0.05)
        line = [x for x in instance.log_tail(4000).splitlines() if "largest gap" in x][-1]
        assert float(line.split()[-2]) <= 0.011


def test_a_lap_driven_through_scr(text_server):
    """A simple controller keeps the car on the road for a whole lap (2057 m) without damage."""
    with L.ScrClient(text_server.port, timeout=10) as client:
        fields = L.parse_message(client.identify())
        gear, lap_seen = 1, None
        for tick in range(20000):
            angle, pos = fields["angle"][0], fields["trackPos"][0]
            assert abs(pos) < 1.0, f"off the road at tick {tick}"
            steer = max(-1.0, min(1.0, (angle - 0.5 * pos) / 0.366519))
            gear = (
                gear + 1
                if fields["rpm"][0] > 7000 and gear < 6
                else (gear - 1 if fields["rpm"][0] < 3000 and gear > 1 else gear)
            )
            reply = client.step(
                accel=1.0 if fields["speedX"][0] < 80 else 0.0, gear=gear, steer=steer
            )
            fields = L.parse_message(reply)
            if fields["lastLapTime"][0] > 0:
                lap_seen = fields["lastLapTime"][0]
                break
        assert lap_seen is not None and 60 < lap_seen < 200
        assert fields["distRaced"][0] > 2057 - 25 - 1
        assert fields["damage"][0] == 0
        assert client.step(meta=1) == "***restart***"


def test_meta_restart_gives_the_same_episode(text_server):
    """(meta 1) ends the episode; the next one (a fresh TORCS) replays identically."""
    runs = []
    for _ in range(2):
        with L.ScrClient(text_server.port) as client:
            fields = L.parse_message(client.identify())
            for tick in range(300):
                fields = L.parse_message(
                    client.step(accel=0.8, gear=1, steer=0.05 * math.sin(tick / 20))
                )
            runs.append(fields)
            assert client.step(meta=1) == "***restart***"
    assert runs[0] == runs[1]
    assert runs[0]["distRaced"][0] > 0


def test_a_dead_instance_is_restarted(text_server):
    before = text_server.launches
    text_server.kill()
    assert text_server.wait_restarted(before, timeout=10)
    with L.ScrClient(text_server.port) as client:
        assert "speedX" in L.parse_message(client.identify())
        client.step(meta=1)


def test_a_vanished_client_does_not_hang_torcs():
    settings = L.TorcsSettings(action_timeout=0.05, client_timeout=0.5)
    with L.TorcsInstance(_port(1), settings) as instance:
        client = L.ScrClient(instance.port)
        client.identify()
        for _ in range(5):
            client.step(accel=0.5)
        process, before = instance.process, instance.launches
        client.close()  # the client vanishes without a word
        t0 = time.monotonic()
        process.wait(timeout=10)  # TORCS ends its race by itself
        assert time.monotonic() - t0 < 5
        assert "the client fell silent" in instance.log_tail(4000)
        assert instance.wait_restarted(before, timeout=10)  # and the launcher starts the next


def test_missing_install_names_make_torcs(monkeypatch, tmp_path):
    monkeypatch.setenv("THESIS_KIT_TORCS_HOME", str(tmp_path))
    with pytest.raises(L.TorcsNotInstalled, match="make torcs"):
        L.check_installed()


def test_mirror_track_is_a_mirror_image():
    """On the mirror of g-track-1 the grid sees the mirrored rangefinders."""
    if not (L.kit_home() / "data" / "tracks" / "road" / "g-track-1-mirror").exists():
        pytest.skip("no mirror track: run `make torcs`")
    first = {}
    for track in ("g-track-1", "g-track-1-mirror"):
        instance = L.TorcsInstance(_port(2), L.TorcsSettings(track=track))
        with instance, L.ScrClient(instance.port) as client:
            fields = L.parse_message(client.identify())
            for _ in range(400):  # drive into the first (left) turn
                fields = L.parse_message(client.step(accel=0.6, gear=1))
            first[track] = fields
            client.step(meta=1)
    a, b = first["g-track-1"], first["g-track-1-mirror"]
    assert np.allclose(a["track"], b["track"][::-1], atol=0.05)
    assert a["trackPos"][0] == pytest.approx(-b["trackPos"][0], abs=0.01)
    assert a["angle"][0] == pytest.approx(-b["angle"][0], abs=0.001)
    # the car itself is not exactly symmetric (lap times differ by ~0.01%): 0.2 m in 92 m
    assert a["distRaced"][0] == pytest.approx(b["distRaced"][0], abs=0.5)


@pytest.mark.skipif(
    not L.installed(vision=True), reason="pixel mode needs kit_hook.so and Xvfb: run `make torcs`"
)
def test_pixel_frames_move_and_repeat():
    """64x64 frames change as the car moves and are identical for identical actions."""
    settings = L.TorcsSettings(vision=True)
    with L.TorcsInstance(_port(3), settings) as instance:
        episodes = []
        for _ in range(2):
            with L.ScrClient(instance.port, timeout=20) as client:
                fields = L.parse_message(client.identify(timeout=20))
                frames = [fields["img"]]
                for tick in range(150):
                    fields = L.parse_message(client.step(accel=1.0, gear=1))
                    frames.append(fields["img"])
                episodes.append((frames, fields["distRaced"][0]))
                assert client.step(meta=1) == "***restart***"  # a restart in place
        (frames_a, dist_a), (frames_b, dist_b) = episodes
        assert frames_a[0].shape == (64, 64, 3) and frames_a[0].dtype == np.uint8
        assert (
            frames_a[0][:16].mean(axis=(0, 1))[2] > frames_a[0][:16].mean(axis=(0, 1))[0]
        )  # sky on top
        assert np.abs(frames_a[-1].astype(int) - frames_a[0]).mean() > 5  # the view moved
        assert dist_a == dist_b
        assert all(np.array_equal(x, y) for x, y in zip(frames_a, frames_b))
