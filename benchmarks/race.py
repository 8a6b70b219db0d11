"""Benchmark of the pixel race simulator (environment/race), all figures from one run.

Prints, measured side by side on this machine:

1. single-env steps/s (PixelRace-v0, one control step incl. the 64x64 frame);
2. batched car-steps/s for 192 cars (RaceBatch, one array step for all);
3. the speed-up of the batch over a Python loop of 192 single envs;
4. steps/s of Gymnasium's CarRacing-v3 (box2d; install the ``bench`` extra),
   or "unavailable" with the reason;
5. a thesis-scale population race (Section 7.5): 96 controllers x 2 tracks =
   192 cars, with the policy's CNN forward on the 192 frames and an
   ElmanController step at every control step, split into render, physics,
   CNN and RNN time per control step, for this checkout and for the kit at
   ``--baseline`` (the code before the Chapter 7 speed work, exported from git
   and run in a subprocess), with the speed-up of each part.

Usage: ``python benchmarks/race.py [--steps 100] [--threads 2] [--baseline REV]``. Times are wall
clock and depend on what else runs on the machine; the ratios are what to
compare.
"""

from __future__ import annotations

import argparse
import subprocess
import time

import numpy as np
import torch

from environment.race.env import PixelRaceEnv
from environment.race.simulator import RaceBatch
from thesis_lib.policy_search.race_objective import race_fitness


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


PARTS = ("render", "physics", "cnn", "rnn")

BASELINE = "ae80c30"
"""The last commit before the float32 policy forward and the faster renderer."""


def population_race_split(control_steps: int) -> dict:
    """One thesis-scale generation's race (96 controllers x 2 tracks), timed by part.

    Written against the library's public API only, so that it runs unchanged on
    an older checkout of the kit (``--baseline``). Returns seconds per control
    step of each of :data:`PARTS` and the random population's best fitness.
    """
    from thesis_lib.networks import CNNCompressor, ElmanController
    from thesis_lib.policy_search.controller import (
        PolicyEvaluationConfig,
        cnn_features,
        control_mapping,
        prepare_cnn,
    )

    torch.set_num_threads(1)  # as PolicyEvaluationConfig.threads: one thread per evaluation
    config = PolicyEvaluationConfig(episode_steps=control_steps)
    torch.manual_seed(0)
    cnn = prepare_cnn(CNNCompressor())
    rnn = ElmanController(n_controllers=96 * len(config.tracks))
    batch = RaceBatch([t for t in config.tracks for _ in range(96)], config.race_config())
    frames = batch.reset()
    spent = dict.fromkeys(PARTS, 0.0)
    with torch.inference_mode():
        for _ in range(control_steps):
            t0 = time.perf_counter()
            features = cnn_features(cnn, frames, config.normalise_features)
            t1 = time.perf_counter()
            actions = control_mapping(rnn(features).numpy())
            t2 = time.perf_counter()
            batch.step(actions, observe=False)
            t3 = time.perf_counter()
            frames = batch.observe()
            t4 = time.perf_counter()
            for part, dt in zip(PARTS, (t4 - t3, t3 - t2, t1 - t0, t2 - t1)):
                spent[part] += dt
    fitness = race_fitness(batch.signals()).reshape(len(config.tracks), 96).min(axis=0)
    return {
        "per_step": {part: spent[part] / control_steps for part in PARTS},
        "best": float(fitness.max()),
    }


def baseline_split(revision: str, control_steps: int) -> dict:
    """:func:`population_race_split` on the kit as it was at ``revision`` (a git checkout).

    The older code is exported to a temporary folder and imported from there
    in a subprocess, so both code paths are measured in the same run.
    """
    import json
    import os
    import sys
    import tempfile
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    with tempfile.TemporaryDirectory() as folder:
        archive = subprocess.run(
            ["git", "-C", str(root), "archive", revision], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
        env = {**os.environ, "PYTHONPATH": folder}
        out = subprocess.run(
            [sys.executable, __file__, "--split-json", "--steps", str(control_steps)],
            env=env,
            check=True,
            capture_output=True,
            text=True,
            timeout=3600,
        ).stdout
    return json.loads(out.strip().splitlines()[-1])


def print_split(label: str, split: dict) -> None:
    per_step = split["per_step"]
    total = sum(per_step.values())
    parts = ", ".join(f"{p} {per_step[p] * 1000:.1f}" for p in PARTS)
    print(
        f"{label:<28} {total * 1000:6.1f} ms per control step ({parts} ms); "
        f"a 500-step generation {total * 500:.1f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps",
        type=int,
        default=100,
        help="control steps of the timed population race (each costs the same; 500 in a generation)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the networks")
    parser.add_argument(
        "--baseline",
        default=BASELINE,
        help="git revision whose population race is timed in the same run ('' to skip); "
        f"default {BASELINE}, the kit before the Chapter 7 speed work",
    )
    parser.add_argument("--split-json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.split_json:  # the baseline's subprocess: the population race only
        import json

        print(json.dumps(population_race_split(args.steps)))
        return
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
    current = population_race_split(args.steps)
    print(
        f"thesis-scale population race, 192 cars, measured over {args.steps} "
        "control steps (500 in a generation):"
    )
    print_split("this checkout", current)
    if args.baseline:
        try:
            before = baseline_split(args.baseline, args.steps)
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f"baseline {args.baseline}: unavailable ({exc}; a shallow clone lacks it)")
            return
        print_split(f"baseline {args.baseline}", before)
        old, new = sum(before["per_step"].values()), sum(current["per_step"].values())
        print(f"speed-up over the baseline:  {old / new:6.2f} x")
        for part in PARTS:
            print(f"  {part:<8} {before['per_step'][part] / current['per_step'][part]:6.2f} x")


if __name__ == "__main__":
    main()
