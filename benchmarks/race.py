"""Benchmark of the pixel race simulator (environment/race), all figures from one run.

Prints, measured side by side on this machine:

1. single-env steps/s (PixelRace-v0, one control step incl. the 64x64 frame);
2. batched car-steps/s for 192 cars (RaceBatch, one array step for all);
3. the speed-up of the batch over a Python loop of 192 single envs;
4. steps/s of Gymnasium's CarRacing-v3 (box2d; install the ``bench`` extra),
   or "unavailable" with the reason;
5. a thesis-scale population race (Section 7.5): 96 controllers x 2 tracks =
   192 cars for ``--steps`` control steps (500, a generation's race), with the
   policy's CNN forward on the 192 frames and an ElmanController step at
   every control step: its time, its split into render, physics, CNN and
   RNN time per control step, and the random population's best fitness
   (the same to the last digit where two versions race the same bits);
6. the cost of one control step of the renderer, the physics and the CNN
   fitted as ``a + b * cars`` over batches of 2 to 192 cars: ``a`` is the fixed
   cost a step pays whatever the batch (the fitness memo's generations race
   only their 20-70 new genomes, where it dominates), ``b`` the cost per car.

5 and 6 are measured for this checkout and for the kit at each ``--baseline``
revision (default: 6e31b6f, the kit of issue 26's measurements, and f1c319d,
the last commit before the compiled race kernels), exported from git and run
in a subprocess in the same run, with the ratios.

Usage: ``python benchmarks/race.py [--steps 500] [--threads 2] [--baseline REV ...]``.
Times are wall clock and depend on what else runs on the machine; the ratios
are what to compare.
"""

from __future__ import annotations

import argparse
import subprocess
import time

import numpy as np
import torch

from environment.race.env import PixelRaceEnv
from environment.race.simulator import RaceBatch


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

BASELINES = ("6e31b6f", "f1c319d")
"""Revisions timed in the same run: the kit of issue 26's measurements, and the last
commit before the compiled race kernels (environment/race/draw.py, physics.py)."""

BATCH_SIZES = (1, 2, 4, 8, 16, 30, 64)
"""Cars per batch of the fixed-cost fit: the fitness memo's generations race 20-70 new
genomes (x 2 tracks), where the fixed cost matters (192 cars: the population race)."""


def _policy_api():
    """The policy's functions at this checkout or at an older one (they have moved)."""
    try:
        from thesis_lib.policy_search import controller
        from thesis_lib.policy_search.race_objective import race_fitness
    except ImportError:  # the kit before the policy_search package (e.g. 6e31b6f)
        from thesis_lib import controller, objective

        race_fitness = objective.race_fitness
    return controller, race_fitness


def population_race_split(control_steps: int) -> dict:
    """One thesis-scale generation's race (96 controllers x 2 tracks), timed by part.

    Written against the library's public API only, so that it runs unchanged on
    an older checkout of the kit (``--baseline``). Returns seconds per control
    step of each of :data:`PARTS`, the whole race's seconds and the random
    population's best fitness.
    """
    from thesis_lib.networks import CNNCompressor, ElmanController

    controller, race_fitness = _policy_api()
    torch.set_num_threads(1)  # as PolicyEvaluationConfig.threads: one thread per evaluation
    config = controller.PolicyEvaluationConfig(episode_steps=control_steps)
    torch.manual_seed(0)
    cnn = controller.prepare_cnn(CNNCompressor())
    rnn = ElmanController(n_controllers=96 * len(config.tracks))
    batch = RaceBatch([t for t in config.tracks for _ in range(96)], config.race_config())
    frames = batch.reset()
    spent = dict.fromkeys(PARTS, 0.0)
    start = time.perf_counter()
    with torch.inference_mode():
        for _ in range(control_steps):
            t0 = time.perf_counter()
            features = controller.cnn_features(cnn, frames, config.normalise_features)
            t1 = time.perf_counter()
            actions = controller.control_mapping(rnn(features).numpy())
            t2 = time.perf_counter()
            batch.step(actions, observe=False)
            t3 = time.perf_counter()
            frames = batch.observe()
            t4 = time.perf_counter()
            for part, dt in zip(PARTS, (t4 - t3, t3 - t2, t1 - t0, t2 - t1)):
                spent[part] += dt
    total = time.perf_counter() - start
    fitness = race_fitness(batch.signals()).reshape(len(config.tracks), 96).min(axis=0)
    return {
        "per_step": {part: spent[part] / control_steps for part in PARTS},
        "total": total,
        "best": float(fitness.max()),
    }


def fixed_cost(steps: int = 10, repeats: int = 5) -> dict:
    """Seconds per control step of the renderer, the physics and the CNN, fitted as
    ``a + b * cars`` over :data:`BATCH_SIZES` (the best of ``repeats`` runs of ``steps``
    control steps at each size, so that a busy machine's stalls are left out).

    ``a`` is the fixed cost of a step, paid whatever the batch; ``b`` the cost per car.
    Public API only, as :func:`population_race_split`.
    """
    from thesis_lib.networks import CNNCompressor

    controller, _ = _policy_api()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cnn = controller.prepare_cnn(CNNCompressor())
    times: dict[str, list[float]] = {"render": [], "physics": [], "cnn": []}
    for n in BATCH_SIZES:
        batch = RaceBatch([("track_a", "track_b")[i % 2] for i in range(n)])
        for part, seconds in _time_parts(batch, controller, cnn, steps, repeats).items():
            times[part].append(seconds)
    fit = {}
    for part, seconds in times.items():
        b, a = np.polyfit(BATCH_SIZES, seconds, 1)
        fit[part] = {"a": float(a), "b": float(b), "at_30": float(seconds[BATCH_SIZES.index(30)])}
    return fit


def _time_parts(batch: RaceBatch, controller, cnn, steps: int, repeats: int) -> dict:
    """Best of ``repeats`` mean seconds per call over ``steps`` calls of each part."""
    actions = np.array([[(0.1, -0.1)[i % 2], 1.0] for i in range(batch.num_cars)])
    frames = batch.reset()
    parts = {
        "physics": lambda: batch.step(actions, observe=False),
        "render": batch.observe,
        "cnn": lambda: controller.cnn_features(cnn, frames),
    }
    best = {}
    with torch.inference_mode():
        for part, fn in parts.items():
            fn()
            best[part] = min(timed(fn, steps) for _ in range(repeats))
    return best


def baseline_figures(revision: str, control_steps: int) -> dict:
    """:func:`population_race_split` and :func:`fixed_cost` on the kit at ``revision``.

    The older code is exported with ``git archive`` to a temporary folder and
    imported from there in a subprocess running this file, so both code paths
    are measured in the same run.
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
            [sys.executable, __file__, "--json", "--steps", str(control_steps)],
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
        f"{label:<18} {split['total']:6.1f} s; {total * 1000:5.1f} ms per control step "
        f"({parts} ms); best fitness {split['best']:.12g}"
    )


def print_fixed(label: str, fit: dict) -> None:
    cols = "  ".join(f"{fit[p]['a'] * 1e3:6.2f} ms + {fit[p]['b'] * 1e6:6.1f} us/car" for p in fit)
    both = (fit["render"]["a"] + fit["physics"]["a"]) * 1e3
    at_30 = (fit["render"]["at_30"] + fit["physics"]["at_30"]) * 1e3
    print(
        f"{label:<18} {cols}   render + physics: fixed {both:5.2f} ms, at 30 cars {at_30:5.2f} ms"
    )


def print_comparison(current: dict, others: dict[str, dict]) -> None:
    """The population race and the fixed costs of this checkout and each baseline, with ratios."""
    steps = current["steps"]
    print(
        f"\nthesis-scale population race, 192 cars x {steps} control steps (500 in a generation):"
    )
    print_split("this checkout", current["race"])
    for revision, figures in others.items():
        print_split(f"baseline {revision}", figures["race"])
    for revision, figures in others.items():
        ratios = ", ".join(
            f"{p} {figures['race']['per_step'][p] / current['race']['per_step'][p]:.2f}x"
            for p in PARTS
        )
        speedup = figures["race"]["total"] / current["race"]["total"]
        print(f"  speed-up over {revision}: {speedup:5.2f}x ({ratios})")
    print(
        "\ncost of one control step, fitted as a + b * cars over "
        f"{', '.join(map(str, BATCH_SIZES))} cars (best of 5 runs per size):"
    )
    print(f"{'':<18} {'render':^28}  {'physics':^28}  {'cnn':^28}")
    print_fixed("this checkout", current["fixed"])
    for revision, figures in others.items():
        print_fixed(f"baseline {revision}", figures["fixed"])
    for revision, figures in others.items():
        old, new = figures["fixed"], current["fixed"]
        per_car = ", ".join(f"{p} {old[p]['b'] / new[p]['b']:.1f}x" for p in ("render", "physics"))
        both = ("render", "physics")
        at_30 = sum(old[p]["at_30"] for p in both) / sum(new[p]["at_30"] for p in both)
        fixed = [sum(f[p]["a"] for p in both) * 1e3 for f in (old, new)]
        print(
            f"  {revision} / this checkout: per car {per_car}; render + physics at 30 cars "
            f"{at_30:.1f}x; their fixed cost {fixed[0]:.2f} ms -> {fixed[1]:.2f} ms"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps",
        type=int,
        default=500,
        help="control steps of the timed population race (500: a whole generation's race)",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the networks")
    parser.add_argument(
        "--baseline",
        nargs="*",
        default=list(BASELINES),
        help="git revisions timed in the same run (none: skip); "
        f"default {' '.join(BASELINES)} (see BASELINES)",
    )
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.json:  # a baseline's subprocess: the population race and the fixed costs only
        import json

        print(json.dumps({"race": population_race_split(args.steps), "fixed": fixed_cost()}))
        return
    torch.set_num_threads(args.threads)

    single = single_env_rate(200)
    batched = batch_rate(192, 20)
    looped = loop_of_single_envs_rate(192, 2)
    racing, racing_note = car_racing_rate(200)
    print(f"torch threads for networks: {args.threads} (race loops: serial)")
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
    current = {"steps": args.steps, "race": population_race_split(args.steps)}
    current["fixed"] = fixed_cost()
    others = {}
    for revision in args.baseline:
        try:
            others[revision] = baseline_figures(revision, args.steps)
        except (OSError, subprocess.CalledProcessError) as exc:
            print(f"baseline {revision}: unavailable ({exc}; a shallow clone lacks it)")
    print_comparison(current, others)


if __name__ == "__main__":
    main()
