"""Speed of the simulated robot testbed (Chapter 6), measured side by side.

Prints simulated time steps per second (camera rendering included):

* in-process: ``RobotTrackEnv`` stepped with random actions;
* its parts: physics + reward machine alone, and one camera render;
* over ZeroMQ: the simulated robot process driven by ``RobotLink`` in
  accelerated time (only each step's last frame rendered and sent), and with
  every frame rendered and sent (``publish_all_frames``);

and the CPU time a 5000-step episode takes in-process. With ``--episode`` it
also runs full random-action episodes (epsilon = 1) and prints the reward per
step and its parts, to compare with Table 8.4's episode 1 (-0.476).

Usage: ``PYTHONPATH=. python benchmarks/robot.py [--steps 1000] [--episode]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from environment.robot.env import RobotTrackEnv, random_episode
from environment.robot.link import RobotLink, SimulatedRobot
from environment.robot.reward import CLIENT_2016_REWARDS, RewardConfig
from environment.robot.sim import RobotSim

ANY = "tcp://127.0.0.1:*"


def in_process(steps: int) -> tuple[float, float]:
    env = RobotTrackEnv(max_episode_steps=steps + 1)
    env.reset(seed=0)
    env.action_space.seed(0)
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step(env.action_space.sample())
    return steps / (time.perf_counter() - wall), (time.process_time() - cpu) / steps


def physics_only(steps: int) -> float:
    sim = RobotSim()
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for a in rng.integers(4, size=steps):
        sim.step(int(a))
    return steps / (time.perf_counter() - start)


def render_only(frames: int) -> float:
    sim = RobotSim()
    start = time.perf_counter()
    for _ in range(frames):
        sim.render_rgb()
    return frames / (time.perf_counter() - start)


def over_zeromq(steps: int, **options) -> float:
    rng = np.random.default_rng(0)
    with RobotLink.bind(ANY, ANY) as link, SimulatedRobot(link, **options) as robot:
        link.next_step(timeout=30)  # process start-up is not timed
        start = time.perf_counter()
        for _ in range(steps):
            link.send_action(int(rng.integers(4)))
            link.next_step(timeout=10)
        rate = steps / (time.perf_counter() - start)
        link.send_stop()
        robot.wait(10)
    return rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1000, help="time steps per measurement")
    p.add_argument("--episode", action="store_true", help="also run full 5000-step random episodes")
    args = p.parse_args()
    n = args.steps
    env_rate, cpu_per_step = in_process(n)
    phys = physics_only(n)
    render = render_only(n)
    zmq_rate = over_zeromq(n)
    zmq_all = over_zeromq(max(n // 2, 1), publish_all_frames=True)
    print(f"time steps per second ({n} steps each, random actions):")
    print(f"  in-process RobotTrackEnv        {env_rate:8.0f}  (1.00x)")
    print(f"  physics + rewards, no camera    {phys:8.0f}  ({phys / env_rate:.2f}x)")
    print(f"  camera renders per second       {render:8.0f}")
    print(f"  ZeroMQ, accelerated             {zmq_rate:8.0f}  ({zmq_rate / env_rate:.2f}x)")
    print(f"  ZeroMQ, every frame sent        {zmq_all:8.0f}  ({zmq_all / env_rate:.2f}x)")
    print(f"  real robot pace (30 fps / 5)    {30 / 5:8.0f}  ({6 / env_rate:.4f}x)")
    print(f"CPU time of a 5000-step in-process episode: {5000 * cpu_per_step:.1f} s")
    if args.episode:
        print("\nrandom-action episodes of 5000 steps, seed 0 (Table 8.4 episode 1: -0.476):")
        variants = {
            "thesis, bumper on press (default)": None,
            "thesis, bumper while pressed": RewardConfig(bumper_mode="while_pressed"),
            "2016 client constants": CLIENT_2016_REWARDS,
        }
        for name, rewards in variants.items():
            r = random_episode(5000, seed=0, rewards=rewards)
            parts = ", ".join(f"{k} {v / r['steps']:+.3f}" for k, v in r["parts"].items())
            print(
                f"  {name:36s} avg {r['average_reward']:+.3f}/step "
                f"(total {r['total_reward']:+.1f}; {parts}; bumper down "
                f"{100 * r['bumper_step_fraction']:.1f}% of steps)"
            )


if __name__ == "__main__":
    main()
