"""The robot <-> server loop over ZeroMQ between two processes (Sections 6.3, 6.6)."""

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from environment.plumbing.wire import WireError, decode, encode
from environment.robot.camera import to_grayscale
from environment.robot.link import RobotLink, RobotProtocolError, RobotSilentError, SimulatedRobot
from environment.robot.protocol import decode_frame, encode_frame, encode_jpeg
from environment.robot.sim import RobotSim

ANY = "tcp://127.0.0.1:*"
ROOT = Path(__file__).resolve().parents[1]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie counts as gone
        return f.read().split()[2] != "Z"


def test_hundred_steps_between_two_processes_and_a_clean_stop():
    rng = np.random.default_rng(0)
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, seed=1) as robot:
        first = link.next_step(timeout=20)
        assert first.action is None and first.reward is None and first.s_prime.shape == (64, 64)
        s, tuples = first.s_prime, []
        for t in range(100):
            a = int(rng.integers(4))
            link.send_action(a)
            s_prime, a_reported, r, info = link.next_step(timeout=10)
            assert a_reported == a and info["t"] == t + 1
            # Accelerated time: the frame returned is exactly the one the step names.
            assert info["frame"] == info["announced_frame"] == 5 * (t + 1)
            assert r == pytest.approx(sum(info["robot"]["reward_parts"].values()))
            tuples.append((s, a, r, s_prime))
            s = s_prime
        link.send_stop()
        assert robot.wait(10) == 0
    assert len(tuples) == 100
    assert all(t1[3] is t2[0] for t1, t2 in itertools.pairwise(tuples))  # s is the last s'
    assert len({frame.tobytes() for _, _, _, frame in tuples}) > 10  # the view changes
    assert robot.process.poll() == 0


def test_frames_over_the_wire_match_the_simulator_up_to_jpeg():
    rng = np.random.default_rng(2)
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, seed=3) as robot:
        data = link.collect(lambda s, t: int(rng.integers(4)), 12, timeout=20)
        assert robot.wait(10) == 0
    np.testing.assert_array_equal(data["s"][1:], data["s_prime"][:-1])
    sim = RobotSim()
    last = data["pose"][-1]
    sim.robot.place(*last)
    expected = to_grayscale(sim.render_rgb()).astype(int)
    assert np.abs(expected - data["s_prime"][-1]).mean() < 4  # JPEG quality 90


def test_realtime_mode_publishes_every_frame_and_stays_in_step():
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, realtime=True) as robot:
        link.next_step(timeout=20)
        for _ in range(6):
            link.send_action(0)
            _, a, _, info = link.next_step(timeout=5)
            assert a == 0 and info["frame"] >= info["announced_frame"]
        link.send_stop()
        assert robot.wait(10) == 0


def test_a_silent_robot_is_reported_within_the_timeout():
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, silent_after=3) as robot:
        link.next_step(timeout=20)
        for _ in range(3):
            link.send_action(2)
            link.next_step(timeout=5)
        link.send_action(2)
        start = time.monotonic()
        with pytest.raises(RobotSilentError, match="no step message .* within 1.0 s"):
            link.next_step(timeout=1.0)
        assert time.monotonic() - start < 6.0
        assert robot.failure() is None  # alive, just silent
    assert robot.process.poll() is not None  # and gone after the context


def test_a_dead_robot_is_reported_with_its_exit_status():
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link) as robot:
        link.next_step(timeout=20)
        link.send_action(0)
        robot.process.send_signal(signal.SIGKILL)
        robot.process.wait(5)
        with pytest.raises(RobotSilentError, match="exited with status -9"):
            link.next_step(timeout=30)


def test_no_robot_at_all_is_reported():
    with RobotLink.bind(ANY, ANY) as link, pytest.raises(RobotSilentError, match="no step yet"):
        link.next_step(timeout=0.3)


def test_the_robot_dies_with_its_parent():
    script = (
        "import time, sys\n"
        "from environment.robot.link import RobotLink, SimulatedRobot\n"
        "link = RobotLink.bind('tcp://127.0.0.1:*', 'tcp://127.0.0.1:*')\n"
        "robot = SimulatedRobot(link).start()\n"
        "link.next_step(timeout=20)\n"
        "print(robot.process.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env)
    try:
        robot_pid = int(parent.stdout.readline())
        assert _pid_alive(robot_pid)
        parent.kill()  # SIGKILL: no atexit, no context exit; only the child's own watch
        parent.wait(5)
        deadline = time.monotonic() + 10
        while _pid_alive(robot_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _pid_alive(robot_pid)
    finally:
        parent.kill()
        parent.stdout.close()


def test_link_misuse_and_bad_messages_are_explained():
    with RobotLink.bind(ANY, ANY) as link:
        with pytest.raises(RuntimeError, match="next_step"):
            link.send_action(0)
        with pytest.raises(OSError, match="cannot bind"):
            RobotLink.bind(link.frame_address, ANY)
    gray = np.full((64, 64, 3), 200, np.uint8)
    frame = decode_frame(encode_frame({"frame": 7, "step": 1}, encode_jpeg(gray)))
    assert (
        frame.frame == 7 and frame.gray.shape == (64, 64) and abs(int(frame.gray[0, 0]) - 200) <= 2
    )
    assert decode_frame(encode_jpeg(gray)).frame == -1  # a bare JPEG is an unstamped frame
    with pytest.raises(WireError, match="expected"):
        decode_frame(b"GIF89a....")
    with pytest.raises(WireError, match="JPEG"):
        decode_frame(encode_frame({"frame": 1}, b"not a jpeg"))
    assert issubclass(RobotProtocolError, RuntimeError)


def _run_over_zeromq(seed: int, actions: list[int]) -> np.ndarray:
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, seed=seed) as robot:
        data = link.collect(lambda s, t: actions[t], len(actions), timeout=20)
        assert robot.wait(10) == 0
    return data["s_prime"]


def test_same_seed_same_frames_over_zeromq():
    actions = [0, 0, 2, 0, 3, 1, 0, 0, 2, 2]
    a, b = _run_over_zeromq(7, actions), _run_over_zeromq(7, actions)
    np.testing.assert_array_equal(a, b)


def _minimal_robot_step(link: RobotLink, header: dict):
    """A hand-written robot side: a REQ socket sending one step message."""
    ctx = zmq.Context.instance()
    req = ctx.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.connect(link.step_address)
    req.send_multipart(encode({"type": "step", "protocol": 1, **header}))
    return req


def test_a_step_without_its_frame_is_reported():
    with RobotLink.bind(ANY, ANY) as link:
        req = _minimal_robot_step(link, {"step": 0, "frame": 5, "action": None, "reward": None})
        try:
            with pytest.raises(RobotSilentError, match="naming frame 5, but no frame"):
                link.next_step(timeout=0.5)
        finally:
            req.close(0)


def test_a_minimal_robot_sending_bare_jpegs_is_understood():
    stop = threading.Event()
    with RobotLink.bind(ANY, ANY) as link:

        def publish():
            pub = zmq.Context.instance().socket(zmq.PUB)
            pub.setsockopt(zmq.LINGER, 0)
            pub.connect(link.frame_address)
            jpeg = encode_jpeg(np.full((64, 64, 3), 90, np.uint8))
            while not stop.is_set():
                pub.send(jpeg)
                time.sleep(0.02)
            pub.close(0)

        thread = threading.Thread(target=publish, daemon=True)
        thread.start()
        req = _minimal_robot_step(link, {"step": 3, "frame": -1, "action": 1, "reward": -1.0})
        try:
            s_prime, a, r, info = link.next_step(timeout=5)
            assert (a, r, info["t"], info["frame"]) == (1, -1.0, 3, -1)
            assert abs(int(s_prime.mean()) - 90) <= 2
            link.send_action(3)
            assert req.poll(5000)
            assert decode(req.recv_multipart())[0] == {"type": "action", "step": 3, "action": 3}
        finally:
            stop.set()
            thread.join(2)
            req.close(0)
