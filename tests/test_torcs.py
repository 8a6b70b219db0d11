"""The real TORCS 1.3.7 as an SCR server (environment/torcs): handshake, sensors, episodes,
pixels, restarts, TORCS's own robots in pass-through, the centrelines, the training images and
Section 7.5's race signals. The tests that need TORCS are skipped, with one line that says to
run `make torcs`, when it is not installed; the others always run."""

from __future__ import annotations

import glob
import math
import os
import re
import time

import numpy as np
import pytest
from PIL import Image

from environment.race.scr import client as scr_client
from environment.race.scr.protocol import parse_groups
from environment.race.textures import luminance
from environment.torcs import capture, scale, tracks
from environment.torcs import launcher as L
from environment.torcs.runs import run_text_race
from thesis_lib.data.images import track_labels, training_images

needs_torcs = pytest.mark.skipif(
    not L.installed(), reason="TORCS for the kit is not installed: run `make torcs`"
)
needs_pixels = pytest.mark.skipif(
    not L.installed(vision=True), reason="pixel mode needs kit_hook.so and Xvfb: run `make torcs`"
)

BASE = 3400
"""First UDP port; each pytest-xdist worker takes its own block of 20."""


def _port(offset: int) -> int:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return BASE + 20 * int("".join(c for c in worker if c.isdigit()) or 0) + offset


@pytest.fixture(scope="module")
def text_server():
    if not L.installed():
        pytest.skip("TORCS for the kit is not installed: run `make torcs`")
    with L.TorcsInstance(_port(0)) as instance:
        yield instance


def test_handshake_and_every_sensor(text_server):
    with L.ScrClient(text_server.port) as client:
        fields = L.parse_message(client.identify())
        # SCR's sensor sizes written out again, not read from the client's SENSOR_SIZES: this is
        # the independent statement of the protocol that both the client and TORCS must meet.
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


@needs_torcs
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


@needs_torcs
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


@needs_torcs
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


@needs_pixels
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


# --------------------------------------------------------------------------- no TORCS needed


def _vision_message(pixels: str) -> str:
    return f"(angle 0.5)(speedX 3)(img {pixels})(time 1.25)"


@pytest.mark.parametrize(
    "pixels",
    [
        " ".join(str(v % 256) for v in range(12288)),  # what servers send
        " ".join(f"{v % 256}.4" for v in range(12288)),  # not integers: rounded
        "nan " + " ".join("1" for _ in range(12287)),  # not finite: the group is dropped
        "x " + " ".join("1" for _ in range(12287)),  # not a number: dropped
        "  ".join("7" for _ in range(12288)),  # other spacing
        "99999999999999999999 -99999999999999999999 " + " ".join("3" for _ in range(12286)),
        " ".join("1" for _ in range(100)),  # the wrong size
        "",
    ],
    ids=["integers", "floats", "nan", "word", "double-spaces", "huge", "short", "empty"],
)
def test_fast_img_parsing_gives_what_the_per_value_parser_gave(pixels):
    """ScrRaceEnv reads the img group with numpy; every field (and the frame it makes, or
    the error it raises) is what parse_groups' per-value floats gave."""
    text = _vision_message(pixels)
    slow, fast = parse_groups(text)[0], scr_client._parse_fields(text)
    assert list(fast) == list(slow)
    for name in slow:
        if name != "img":
            assert fast[name] == slow[name]
    if "img" in slow:
        try:
            expected = scr_client._image(slow["img"], "here")
        except scr_client.ServerError:  # the wrong size: the same error
            with pytest.raises(scr_client.ServerError, match="sent img with"):
                scr_client._image(fast["img"], "here")
        else:
            assert np.array_equal(scr_client._image(fast["img"], "here"), expected)


@pytest.mark.parametrize(
    "text",
    [
        "(angle 0.31)(gear 1)(track 1 2.5 200 -3e-05)(opponents 200 200)",
        "(angle 0.31)(bad x)(track 1 2)",  # a malformed group is skipped
        "(angle nan)(speedX 1.5)",  # not JSON: read group by group
        "(angle 0.5)()(z 1)",
    ],
)
def test_fast_message_parsing_gives_what_the_per_value_parser_gave(text):
    """parse_message reads the numbers with one json.loads; every field is the value
    parse_groups' per-value floats give (NaN where it gives NaN), malformed groups
    skipped."""
    fields = L.parse_message(text)
    expected = {name: v for name, v in _per_value(text).items()}
    assert list(fields) == list(expected)
    for name, values in expected.items():
        assert np.array_equal(np.asarray(fields[name], float), values, equal_nan=True), name


def _per_value(text: str) -> dict[str, np.ndarray]:
    out = {}
    for group in text[1:-1].split(")("):
        parts = group.split()
        try:
            out[parts[0]] = np.array([float(v) for v in parts[1:]])
        except (ValueError, IndexError):
            continue
    return out


def test_race_file_places_the_grid_and_names_the_driver():
    text = L.race_xml("g-track-1", grid_distance=0, module="inferno", idx=3)
    assert 'name="distance to start" val="0"' in text
    assert '<attstr name="module" val="inferno"/>' in text and 'name="idx" val="3"' in text
    with pytest.raises(ValueError, match="grid_distance"):
        L.race_xml("g-track-1", grid_distance=-1)


def test_summary_of_a_recorded_race():
    """The Section 7.5 terms after N steps, from a hand-made record of 20 steps."""
    steer = [0.0, 0.2] * 10
    signals = {
        "time": [0.02 * k for k in range(21)],
        "distRaced": [-25.0 + k for k in range(21)],
        "distFromStart": [2032.0 + k for k in range(21)],
        "damage": [0.0] * 20 + [30.0],
        "speedX": [float(k) for k in range(21)],
        "trackPos": [0.0] * 21,
        "steer": steer,
        "accel": [1.0] * 20,
        "applied": [1.0, 0.0] * 10,
    }
    record = {"driver": "simple", "track": "t", "speed_limit_kmh": 10.0, "signals": signals}
    s = scale.summarise(record, 20)
    assert s["distance"] == 20.0 and s["dist_raced"] == -5.0 and s["damage"] == 30.0
    assert s["max_speed_kmh"] == 20.0 and s["max_speed_ms"] == pytest.approx(20 / 3.6)
    assert s["control_change_sum"] == pytest.approx(19 * 0.1)  # (|0.2| + 0) / 2 per step
    assert s["control_change_mean"] == pytest.approx(19 * 0.1 / 20)
    assert s["control_change_sum_5hz"] == 0.0  # steps 0 and 10 have the same steering
    assert s["applied_control_change_mean"] == pytest.approx(19 * 0.6 / 20)
    assert scale.summarise(record, 10)["distance"] == 10.0
    with pytest.raises(ValueError, match="n must be"):
        scale.summarise(record, 21)


@needs_torcs
def test_grid_distance_zero_starts_the_car_on_the_line():
    """Section 5.3.1's start "exactly at the starting line": distRaced starts at 0, not -25 m."""
    settings = L.TorcsSettings(grid_distance=0)
    with L.TorcsInstance(_port(9), settings), L.ScrClient(_port(9)) as client:
        fields = L.parse_message(client.identify())
        assert fields["distRaced"][0] == pytest.approx(0.0, abs=0.05)
        assert fields["distFromStart"][0] == pytest.approx(0.0, abs=0.05)
        client.step(meta=1)


# --------------------------------------------------------------------------- TORCS's own robots


def _results_lap_time(run_dir) -> float:
    (results,) = glob.glob(str(run_dir / "local/results/race/*.xml"))
    with open(results) as f:
        text = f.read()
    return float(re.search(r'name="best lap time" val="([^"]+)"', text).group(1))


@needs_torcs
@pytest.mark.parametrize("driver", ["inferno:3", "bt:2"])
def test_a_robot_in_pass_through_races_as_it_does_alone(driver):
    """kit_scr lets a TORCS robot drive (the same car1-trb1) and reports the car over SCR:
    its first lap takes the time of the robot racing alone, to the millisecond."""
    module, index = driver.split(":")
    settings = L.TorcsSettings(laps=1)
    race = L.race_xml("g-track-1", laps=1, module=module, idx=int(index))
    alone = _results_lap_time(run_text_race(settings, f"alone-{module}-{_port(5)}", race=race))
    settings = L.TorcsSettings(laps=1, driver=driver)
    with L.TorcsInstance(_port(5), settings), L.ScrClient(_port(5), timeout=10) as client:
        fields = L.parse_message(client.identify())
        for _ in range(5000):
            reply = client.step(accelmax=1.0)
            if reply.startswith("***"):
                break
            fields = L.parse_message(reply)
    assert reply == "***shutdown***"  # the race's one lap is over
    assert fields["lastLapTime"][0] == pytest.approx(alone, abs=1e-3)
    assert 40 < alone < 60 and fields["damage"][0] == 0
    assert {"steerCmd", "accelCmd", "brakeCmd", "gearCmd"} <= set(fields)


@needs_torcs
def test_a_robot_that_drives_another_car_is_refused():
    with pytest.raises(L.TorcsError, match="drives car1-ow1"):
        L.TorcsInstance(_port(6), L.TorcsSettings(driver="inferno:1"))
    with pytest.raises(ValueError, match="MODULE:INDEX"):
        L.TorcsInstance(_port(6), L.TorcsSettings(driver="inferno"))


@needs_torcs
def test_scale_signals_with_and_without_the_speed_limit():
    """Section 7.5's terms after 500 and 550 robot steps: repeatable, and the 10 km/h limit
    keeps the distance near 10 km/h x 10.5 s = 29 m, for the simple driver and inferno."""
    rows = scale.measure_scale(
        drivers=("simple", "inferno:3"), tracks=("g-track-1",), port=_port(7)
    )
    assert len(rows) == 2 * 2 * 2
    again = scale.measure_scale(drivers=("simple",), tracks=("g-track-1",), port=_port(7))
    assert again == rows[:4]
    by = {(r["driver"], r["speed_limit_kmh"], r["steps"]): r for r in rows}
    for driver in ("simple", "inferno:3"):
        slow, slow_550 = by[(driver, 10.0, 500)], by[(driver, 10.0, 550)]
        fast = by[(driver, None, 500)]
        assert slow["time"] == pytest.approx(10.5, abs=0.2)  # 500 periods, ~5% of them 22 ms
        assert 25 < slow["distance"] < 33 and slow["max_speed_kmh"] < 11.5
        assert slow_550["distance"] > slow["distance"] and slow["damage"] == 0
        assert fast["distance"] > 120 and fast["max_speed_kmh"] > 55
    assert by[("inferno:3", None, 500)]["distance"] > 300  # a racing robot, 200 km/h


# --------------------------------------------------------------------------- tracks, images


@needs_torcs
def test_centrelines_of_the_training_tracks():
    """The centreline from TORCS's segments: the track's length, closed, and the mirror's is
    the original reflected across the start axis (to 1 mm)."""
    lines = tracks.training_track_centrelines()
    a, b = lines["g-track-1"], lines["g-track-1-mirror"]
    assert a["length"] == pytest.approx(2057.559, abs=0.01) and a["segments"] == 301
    assert tracks.polyline_length(a) == pytest.approx(a["length"], abs=0.05)
    assert a["distance"][0] == 0 and np.all(np.diff(a["distance"]) > 0)
    assert np.diff(a["distance"]).max() <= 1.0 + 1e-6

    def local(line):  # coordinates in the frame of the start point and heading
        x, y = line["x"] - line["x"][0], line["y"] - line["y"][0]
        h = math.atan2(line["y"][1] - line["y"][0], line["x"][1] - line["x"][0])
        return x * math.cos(h) + y * math.sin(h), -x * math.sin(h) + y * math.cos(h)

    (ua, va), (ub, vb) = local(a), local(b)
    assert np.abs(ua - ub).max() < 1e-3 and np.abs(va + vb).max() < 1e-3
    assert np.ptp(va) > 300 and np.ptp(ua) > 300  # a course of 600 m by 650 m


@needs_pixels
def test_training_image_capture_is_deterministic_and_loads(tmp_path):
    """3 frames per track, 30 m apart: the same bytes twice; the kit's loader reads them
    with their track labels; the grayscale is the BT.601 luminance of the RGB frame."""
    first, second = tmp_path / "a", tmp_path / "b"
    for out in (first, second):
        capture.save_training_images(out, per_track=3, span=90.0, port=_port(8))
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 6 + 6 + 1
    for f in files:
        assert (first / f).read_bytes() == (second / f).read_bytes(), f
    images, names = training_images(first, expected_count=6, return_names=True)
    assert names == [f"track_{t}_{k:02d}.png" for t in "ab" for k in range(3)]
    assert list(track_labels(names)) == [0, 0, 0, 1, 1, 1]
    rgb = np.asarray(Image.open(first / "rgb" / names[1]))
    assert rgb.shape == (64, 64, 3) and np.array_equal(luminance(rgb), images[1])
    assert np.abs(images[0].astype(int) - images[2]).mean() > 3  # the view changed
    # the mirror track's world (road and scenery) is the original's mirror image: above the
    # car's bonnet (rows 44+, not mirrored) track_b_k is track_a_k flipped left to right
    for k in range(3):
        a, b = images[k, :44].astype(int), images[3 + k, :44].astype(int)
        flipped, straight = np.abs(a[:, ::-1] - b).mean(), np.abs(a - b).mean()
        assert flipped < 4 and flipped < 0.6 * straight, (k, flipped, straight)
