"""Tests of the ZeroMQ race servers and their client (Section 5.3.1)."""

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from environment.race.env import PixelRaceEnv
from environment.race.zeromq.client import RemotePixelRaceEnv
from environment.race.zeromq.server import RaceServerPool
from environment.race.zeromq.transport import ServerError, ServerTimeout


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie still answers kill(0); read its state.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture(scope="module")
def pool():
    with RaceServerPool(2) as p:
        yield p


def test_two_servers_run_at_once_and_stop_cleanly():
    with RaceServerPool(2) as p:
        pids = [s.process.pid for s in p.servers]
        assert len(set(pids)) == 2
        assert all(e.startswith("tcp://127.0.0.1:") for e in p.endpoints)
        envs = p.clients()
        assert [e.ping() for e in envs] == pids
        for env, track in zip(envs, ["track_a", "track_b"]):
            obs, info = env.reset(seed=0, options={"track": track})
            obs, *_ = env.step(np.array([0.0, 1.0]))
            assert obs.shape == (64, 64) and info["track"] == track
    assert [s.process.returncode for s in p.servers] == [0, 0]
    assert not any(pid_alive(pid) for pid in pids)


def test_remote_env_matches_local_env(pool):
    remote = pool.servers[0].client()
    local = PixelRaceEnv(track="track_b")
    obs_r, _ = remote.reset(seed=1, options={"track": "track_b"})
    obs_l, _ = local.reset(seed=1)
    np.testing.assert_array_equal(obs_r, obs_l)
    for k in range(5):
        action = np.array([np.sin(k), 0.8])
        obs_r, r_r, *_, info_r = remote.step(action)
        obs_l, r_l, *_, info_l = local.step(action)
        np.testing.assert_array_equal(obs_r, obs_l)
        assert r_r == pytest.approx(r_l) and info_r["distance"] == pytest.approx(info_l["distance"])


def test_bad_request_is_refused_and_server_survives(pool):
    env = pool.servers[1].client()
    env.reset(seed=0)
    with pytest.raises(ServerError, match="action must have 2 values"):
        env._conn.request({"cmd": "step"}, {"action": np.zeros(3)})
    with pytest.raises(ServerError, match="unknown cmd"):
        env._conn.request({"cmd": "warp"})
    assert env.ping() == pool.servers[1].process.pid


def test_killed_server_is_reported_not_waited_on_and_restarted():
    with RaceServerPool(1) as p:
        server = p.servers[0]
        env = server.client(timeout=30.0)
        anonymous = RemotePixelRaceEnv(server.endpoint, timeout=1.0)  # knows no process
        env.reset(seed=0)
        server.process.kill()
        server.process.wait()
        start = time.monotonic()
        with pytest.raises(ServerError, match="died with exit code"):
            env.step(np.array([0.0, 1.0]))
        assert time.monotonic() - start < 2.0  # noticed long before the 30 s timeout
        start = time.monotonic()
        with pytest.raises(ServerTimeout, match="did not answer"):
            anonymous.reset(seed=0)
        assert time.monotonic() - start < 3.0
        assert p.ensure_alive() == [0]
        obs, _ = server.client().reset(seed=0)
        assert obs.shape == (64, 64)


def test_server_does_not_outlive_a_crashed_parent(tmp_path):
    script = textwrap.dedent(
        """
        import os, sys
        from environment.race.zeromq.server import RaceServer
        server = RaceServer().start()
        print(server.process.pid, flush=True)
        os._exit(3)  # crash: no __exit__, no atexit
        """
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    out = subprocess.run(
        [sys.executable, "-c", script],
        check=False,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert out.returncode == 3, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 5.0
    while pid_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not pid_alive(pid)
