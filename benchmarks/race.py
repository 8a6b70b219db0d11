"""Benchmark of the pixel race simulator (environment/race), all figures from one run.

Prints, measured side by side on this machine:

1. single-env steps/s (PixelRace-v0, one control step incl. the 64x64 frame);
2. batched car-steps/s for 192 cars (RaceBatch, one array step for all);
3. the speed-up of the batch over a Python loop of 192 single envs;
4. steps/s of Gymnasium's CarRacing-v3 (box2d; install the ``bench`` extra),
   or "unavailable" with the reason;
5. a thesis-scale population evaluation (Section 7.5): 96 controllers x 2
   tracks = 192 cars x 500 control steps, with a CNNCompressor forward on the
   192 frames and an ElmanController step at every control step, split into
   simulation and network time.

Usage: ``python benchmarks/race.py [--steps 500] [--threads 2]``. Times are wall
clock and depend on what else runs on the machine; the ratios are what to
compare.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from environment.race.env import PixelRaceEnv
from environment.race.simulator import RaceBatch
from thesis_lib.objective import race_fitness


def timed(fn, repeat: int) -> float:
    start = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - start) / repeat


def single_env_rate(steps: int) -> float:
    env = PixelRaceEnv(track="track_a")
    env.reset(seed=0)
    action = np.array([0.1, 1.0], dtype=np.float32)
    env.step(action)
    return 1.0 / timed(lambda: env.step(action), steps)


def batch_rate(n_cars: int, steps: int) -> float:
    batch = RaceBatch(["track_a", "track_b"] * (n_cars // 2))
    actions = np.tile([[0.1, 1.0], [-0.1, 1.0]], (n_cars // 2, 1))
    batch.step(actions)
    return n_cars / timed(lambda: batch.step(actions), steps)


def loop_of_single_envs_rate(n_cars: int, rounds: int) -> float:
    envs = [PixelRaceEnv(track=("track_a", "track_b")[i % 2]) for i in range(n_cars)]
    for e in envs:
        e.reset(seed=0)
    action = np.array([0.1, 1.0], dtype=np.float32)

    def one_round():
        for e in envs:
            e.step(action)

    one_round()
    return n_cars / timed(one_round, rounds)


def car_racing_rate(steps: int) -> tuple[float | None, str]:
    try:
        import gymnasium

        env = gymnasium.make("CarRacing-v3")
    except Exception as exc:  # noqa: BLE001 - report any reason box2d is missing
        return None, f"unavailable ({type(exc).__name__}: {exc})"
    env.reset(seed=0)
    action = np.array([0.0, 0.5, 0.0], dtype=np.float32)
    for _ in range(60):  # CarRacing's zoom-in frames
        env.step(action)
    rate = 1.0 / timed(lambda: env.step(action), steps)
    env.close()
    return rate, "CarRacing-v3 (96x96 RGB, 50 Hz physics, one step = 1/50 s)"


def population_evaluation(control_steps: int) -> dict:
    from thesis_lib.networks import CNNCompressor, ElmanController, preprocess_frames

    torch.manual_seed(0)
    cnn = CNNCompressor().eval()
    # channels_last makes the 2x2 convolutions and poolings of Table 7.1 2-3x faster
    # on this CPU than the default layout; the features agree to float rounding.
    fast_cnn = CNNCompressor().eval()
    fast_cnn.load_state_dict(cnn.state_dict())
    fast_cnn = fast_cnn.to(memory_format=torch.channels_last)
    probe = preprocess_frames(torch.from_numpy(RaceBatch(["track_a"]).observe()))
    with torch.no_grad():
        layout_error = (
            (cnn(probe) - fast_cnn(probe.contiguous(memory_format=torch.channels_last))).abs().max()
        )
    rnn = ElmanController(n_controllers=192)  # 96 controllers, each raced on both tracks
    batch = RaceBatch(["track_a", "track_b"] * 96)
    start = time.perf_counter()
    obs = batch.reset(seed=0)
    rnn.reset()
    net_time = 0.0
    with torch.no_grad():
        for _ in range(control_steps):
            t0 = time.perf_counter()
            frames = preprocess_frames(torch.from_numpy(obs)).contiguous(
                memory_format=torch.channels_last
            )
            features = fast_cnn(frames)
            out = rnn(features.reshape(192, 3)).numpy()
            net_time += time.perf_counter() - t0
            actions = np.stack([(out[:, 0] + out[:, 1]) / 2, out[:, 2]], axis=1)
            obs, _ = batch.step(actions)
    total = time.perf_counter() - start
    fitness = race_fitness(batch.signals()).reshape(96, 2).min(axis=1)
    return {
        "total": total,
        "networks": net_time,
        "simulation": total - net_time,
        "best": fitness.max(),
        "layout_error": float(layout_error),
    }


def cnn_layout_rates(repeat: int = 5) -> tuple[float, float]:
    """Seconds per CNNCompressor forward of 192 frames: default layout, channels_last."""
    from thesis_lib.networks import CNNCompressor, preprocess_frames

    cnn = CNNCompressor().eval()
    x = preprocess_frames(torch.randint(0, 256, (192, 64, 64), dtype=torch.uint8))
    xc = x.contiguous(memory_format=torch.channels_last)
    cl = CNNCompressor().eval().to(memory_format=torch.channels_last)
    with torch.no_grad():
        cnn(x)
        cl(xc)
        plain = timed(lambda: cnn(x), repeat)
        fast = timed(lambda: cl(xc), repeat)
    return plain, fast


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=500, help="control steps of the population run"
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the networks")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    single = single_env_rate(200)
    batched = batch_rate(192, 20)
    looped = loop_of_single_envs_rate(192, 2)
    racing, racing_note = car_racing_rate(200)
    print(f"torch threads for networks: {args.threads} (renderer: 1)")
    print(f"single PixelRace-v0 env:        {single:8.1f} control steps/s (incl. 64x64 frame)")
    print(f"batch of 192 cars (RaceBatch):  {batched:8.1f} car-steps/s")
    print(f"loop of 192 single envs:        {looped:8.1f} car-steps/s")
    print(f"speed-up batch / loop:          {batched / looped:8.1f} x")
    if racing is None:
        print(f"CarRacing-v3:                   {racing_note}")
    else:
        print(f"CarRacing-v3:                   {racing:8.1f} steps/s  [{racing_note}]")
        print(f"single PixelRace / CarRacing:   {single / racing:8.2f} x")
        print(f"batched PixelRace / CarRacing:  {batched / racing:8.1f} x (car-steps per step)")
    plain, fast = cnn_layout_rates()
    print(
        f"CNNCompressor on 192 frames:    {plain * 1000:8.1f} ms default layout, "
        f"{fast * 1000:.1f} ms channels_last ({plain / fast:.1f} x)"
    )
    pop = population_evaluation(args.steps)
    print(
        f"population evaluation, 192 cars x {args.steps} control steps with CNN + RNN: "
        f"{pop['total']:.2f} s (simulation {pop['simulation']:.2f} s, networks {pop['networks']:.2f} s); "
        f"best min-over-tracks fitness of the random population {pop['best']:.1f} "
        f"(CNN in channels_last; max feature difference to the default layout {pop['layout_error']:.1e})"
    )


if __name__ == "__main__":
    main()
