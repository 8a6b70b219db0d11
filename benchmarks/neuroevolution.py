"""EVALUATE-FITNESS-PARALLEL (Algorithm 1): batched population evaluation vs a per-individual loop.

Section "cnn": one generation of the Section 7.6.1 compressor run -- 100
individuals x 40 images -- scored (a) by a Python loop that loads each
individual into a ``CNNCompressor`` and runs one forward pass over the 40
images, and (b) by :func:`thesis_lib.neuroevolution.compressor.compressor_fitness`, which runs
the whole population through one stacked network, computing identical
individuals and identical first-layer filters once. Two generations are
measured: generation 0 (random, all different: the stacked network alone) and
generation 30 of a real run (evolved in the benchmark, full of shared genes, as
every later generation of the thesis runs is). Both sides are measured in the
same run, interleaved, and the best of several repeats is reported, with the
speed-up. The two fitness vectors are also checked to agree.

Section "rnn": one generation of Algorithm 2 (Section 7.6.2) -- 96 RNN
controllers, each racing once on both mirror tracks -- evaluated (a) one
controller at a time on single ``PixelRaceEnv`` episodes (the thesis's
one-controller-per-TORCS shape, without the network hops) and (b) as ONE
``RaceBatch`` of 192 cars with one CNN forward per control step
(:func:`thesis_lib.policy_search.controller.evaluate_population`). Both sides race the same
``--steps`` control steps (default 50, so the per-controller side finishes in
a couple of minutes); the output also scales both times to the thesis's 500
steps (linear: every control step costs the same) and checks the fitness agrees.

Section "memo": two short Algorithm 2 runs (96 controllers, 10 generations of
``--steps``-step races, mutation probability / tournament 0.02/10 and 0.20/2),
each once scoring every invalidated offspring and once with the fitness memo of
:mod:`thesis_lib.neuroevolution.ga` (each distinct genome raced once), interleaved:
the controllers raced, the wall times, the speed-up and whether the two logbooks
are identical (they must be).

Section "dask" (``--scheduler local`` or ``--scheduler tcp://host:8786``): one
thesis-scale generation of Algorithm 2 (96 controllers x 2 tracks, ``--steps``
control steps) (a) on the in-process batched evaluator with 2 torch threads and
(b) on a :class:`~thesis_lib.common.dask.DaskEvaluator` over a LocalCluster of
2 single-thread workers (or the given cluster), interleaved in the same run, best
of ``--repeats // 3``; the ratio (b)/(a) is the cluster's overhead (goal <= 1.15x).
Then one more generation on the cluster with a worker killed as soon as its chunk
runs: the extra wall time over (b) is the time to recover from a lost worker. The
fitness of every cluster generation is checked to equal the in-process one.

Run: ``PYTHONPATH=. python benchmarks/neuroevolution.py [--repeats 5] [--threads N]
[--only cnn|rnn|memo] [--steps 50] [--cnn results/quick/best_cnn.pt] [--scheduler local]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch

from thesis_lib.common.flat_params import vector_to_model
from thesis_lib.data.images import synthetic_road_images, training_images
from thesis_lib.networks import CNNCompressor, images_to_tensor
from thesis_lib.neuroevolution.compressor import compressor_fitness, discrimination_fitness
from thesis_lib.neuroevolution.compressor_forward import N_PARAMETERS


def _best_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - start)
    return best, result


def _images() -> tuple[torch.Tensor, str]:
    try:
        return images_to_tensor(training_images()), "data/training_images (40 images)"
    except (FileNotFoundError, ValueError):
        return images_to_tensor(synthetic_road_images(40)), "40 synthetic road images"


def _evolved_population(images: torch.Tensor, generations: int, population_size: int) -> np.ndarray:
    """The population after ``generations`` of a real Section 7.6.1 run (mutpb 0.20, seed 0)."""
    from thesis_lib.neuroevolution.compressor import CompressorObjective
    from thesis_lib.neuroevolution.ga import neuroevolution
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters

    hp = NeuroevolutionHyperparameters(
        population_size=population_size, generations=generations, mutation_probability=0.20
    )
    return neuroevolution(N_PARAMETERS, CompressorObjective(images), hp, progress=False).population


def _compare_cnn(label: str, population: np.ndarray, images: torch.Tensor, repeats: int) -> dict:
    model = CNNCompressor()

    def loop() -> np.ndarray:
        out = np.empty(len(population))
        with torch.no_grad():
            for k, vector in enumerate(population):
                features = vector_to_model(vector, model)(images)
                out[k] = float(discrimination_fitness(features)[0])
        return out

    def batched() -> np.ndarray:
        return compressor_fitness(population, images)

    loop(), batched()  # warm-up
    t_loop = t_batched = float("inf")
    for _ in range(repeats):  # interleaved so both see the same machine load
        t, fit_loop = _best_time(loop, 1)
        t_loop = min(t_loop, t)
        t, fit_batched = _best_time(batched, 1)
        t_batched = min(t_batched, t)
    agree = float(np.max(np.abs(fit_loop - fit_batched)))
    distinct = len(np.unique(population, axis=0))
    print(f"[cnn] {label} ({distinct} distinct individuals of {len(population)})")
    print(f"[cnn]   per-individual loop of forward passes : {t_loop * 1000:8.1f} ms")
    print(f"[cnn]   batched (one stacked network)         : {t_batched * 1000:8.1f} ms")
    print(
        f"[cnn]   speed-up                              : {t_loop / t_batched:8.1f}x (goal >= 10x)"
    )
    print(f"[cnn]   max |fitness difference|              : {agree:.2e}")
    return {"loop_s": t_loop, "batched_s": t_batched, "speedup": t_loop / t_batched}


def bench_cnn(repeats: int, population_size: int = 100, generations: int = 30) -> dict:
    """Generation 0 (random, every individual different) and a later generation of a real run.

    The batched objective computes identical individuals and identical first-layer
    filters once (crossover copies whole blocks of genes), which an evolved
    population is full of; the loop runs every individual's network as it is.
    """
    images, source = _images()
    print(
        f"[cnn] one generation: {population_size} individuals x {images.shape[0]} images "
        f"({source}), torch threads {torch.get_num_threads()}, best of {repeats}"
    )
    random = np.random.default_rng(0).uniform(-1.5, 1.5, (population_size, N_PARAMETERS))
    first = _compare_cnn("generation 0, uniform in [-1.5, 1.5]", random, images, repeats)
    evolved = _evolved_population(images, generations, population_size)
    later = _compare_cnn(
        f"generation {generations} of a run (mutpb 0.20, tournament 10, seed 0)",
        evolved,
        images,
        repeats,
    )
    return {"generation_0": first, f"generation_{generations}": later}


def _benchmark_cnn(cnn_path: str | None) -> tuple[CNNCompressor, str]:
    """The compressor a race benchmark drives with, and what it is: an evolved one from
    ``--cnn``, else a seeded random one."""
    if cnn_path:
        from thesis_lib.neuroevolution.compressor import load_compressor

        return load_compressor(cnn_path), cnn_path
    torch.manual_seed(0)
    return CNNCompressor(), "a random CNN (pass --cnn for an evolved one)"


def bench_rnn(
    repeats: int, steps: int = 50, cnn_path: str | None = None, population_size: int = 96
) -> dict[str, float]:
    from thesis_lib.policy_search.controller import N_PARAMETERS as RNN_PARAMETERS
    from thesis_lib.policy_search.controller import PolicyEvaluationConfig, evaluate_population
    from thesis_lib.policy_search.remote import evaluate_controller_env

    cnn, source = _benchmark_cnn(cnn_path)
    config = PolicyEvaluationConfig(episode_steps=steps)
    population = np.random.default_rng(0).uniform(-1.5, 1.5, (population_size, RNN_PARAMETERS))

    def loop() -> np.ndarray:
        return np.array([evaluate_controller_env(w, cnn, config) for w in population])

    def batched() -> np.ndarray:
        return evaluate_population(population, cnn, config).fitness

    evaluate_population(population[:2], cnn, config)  # warm-up (track textures, torch)
    t_loop = t_batched = float("inf")
    for _ in range(max(1, repeats // 3)):  # the loop is slow; interleaved, best of a few
        t, fit_loop = _best_time(loop, 1)
        t_loop = min(t_loop, t)
        t, fit_batched = _best_time(batched, 1)
        t_batched = min(t_batched, t)
    agree = float(np.max(np.abs(fit_loop - fit_batched)))
    scale = 500 / steps
    cars = population_size * len(config.tracks)
    print(
        f"[rnn] one generation: {population_size} controllers x {len(config.tracks)} tracks = "
        f"{cars} races of {steps} control steps (both sides the same steps), CNN: {source}, "
        f"best of {max(1, repeats // 3)}"
    )
    print(f"[rnn]   per-controller PixelRaceEnv episodes  : {t_loop:8.2f} s")
    print(f"[rnn]   batched (one RaceBatch of {cars} cars)  : {t_batched:8.2f} s")
    print(
        f"[rnn]   speed-up                              : {t_loop / t_batched:8.1f}x (goal >= 10x)"
    )
    print(
        f"[rnn]   scaled to 500 control steps (x{scale:.1f})    : per-controller {t_loop * scale:.1f} s, "
        f"batched {t_batched * scale:.1f} s per generation (thesis-scale goal < 3 s)"
    )
    print(f"[rnn]   max |fitness difference|              : {agree:.2e}")
    return {"loop_s": t_loop, "batched_s": t_batched, "speedup": t_loop / t_batched}


def bench_dask(
    scheduler: str, repeats: int, steps: int = 50, cnn_path: str | None = None
) -> dict[str, float]:
    import os
    import signal

    from thesis_lib.common.dask import DaskEvaluator, busy_worker, connect
    from thesis_lib.policy_search.controller import N_PARAMETERS as RNN_PARAMETERS
    from thesis_lib.policy_search.controller import BatchedPolicyEvaluator, PolicyEvaluationConfig

    cnn, source = _benchmark_cnn(cnn_path)
    population = np.random.default_rng(0).uniform(-1.5, 1.5, (96, RNN_PARAMETERS))
    config = PolicyEvaluationConfig(episode_steps=steps)
    in_process = BatchedPolicyEvaluator(cnn, config.replace(threads=2))
    rounds = max(1, repeats // 3)
    with connect(scheduler, n_workers=2) as client:
        workers = client.nthreads()
        with DaskEvaluator(client, BatchedPolicyEvaluator(cnn, config)) as on_cluster:
            on_cluster(population[:4])  # warm-up on the workers (track textures, torch)
            in_process(population[:4])
            t_local = t_dask = float("inf")
            for _ in range(rounds):  # interleaved, so both see the same machine load
                t, expected = _best_time(lambda: in_process(population), 1)
                t_local = min(t_local, t)
                t, fitness = _best_time(lambda: on_cluster(population), 1)
                t_dask = min(t_dask, t)
                assert np.array_equal(fitness, expected), "cluster fitness differs"
            start = time.perf_counter()
            futures = on_cluster.submit(population)
            victim = busy_worker(client, futures)
            os.kill(client.run(os.getpid, workers=[victim])[victim], signal.SIGKILL)
            fitness = on_cluster.gather(futures)
            t_killed = time.perf_counter() - start
            assert np.array_equal(fitness, expected), "fitness differs after the kill"
            back = len(client.nthreads())  # the nanny restarts the killed worker meanwhile
    print(
        f"[dask] one generation: 96 controllers x 2 tracks, {steps} control steps, CNN: {source}; "
        f"cluster {scheduler}: {len(workers)} workers x {sorted(set(workers.values()))} thread(s); "
        f"best of {rounds}"
    )
    print(f"[dask]   in-process batched, 2 torch threads    : {t_local:8.2f} s")
    print(f"[dask]   DaskEvaluator, one chunk per worker    : {t_dask:8.2f} s")
    print(
        f"[dask]   overhead (cluster / in-process)        : {t_dask / t_local:8.2f}x (goal <= 1.15x)"
    )
    print(
        f"[dask]   generation with a worker killed        : {t_killed:8.2f} s "
        f"(recovery {t_killed - t_dask:+.2f} s over an undisturbed generation)"
    )
    print(f"[dask]   workers at the end of that generation  : {back} of {len(workers)}")
    print("[dask]   fitness identical to in-process        : yes (every generation checked)")
    return {"local_s": t_local, "dask_s": t_dask, "killed_s": t_killed}


def bench_memo(
    steps: int = 50, generations: int = 10, cnn_path: str | None = None
) -> dict[str, float]:
    """Algorithm 2 runs with and without the fitness memo (thesis_lib.neuroevolution.ga):
    the rows raced, the wall time and whether the logbooks agree."""
    from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
    from thesis_lib.policy_search.controller import (
        BatchedPolicyEvaluator,
        PolicyEvaluationConfig,
        policy_search_neuroevolution,
    )

    cnn, source = _benchmark_cnn(cnn_path)
    config = PolicyEvaluationConfig(episode_steps=steps)
    evaluator = BatchedPolicyEvaluator(cnn, config)
    print(
        f"[memo] Algorithm 2, population 96, {generations} generations of {steps}-step races "
        f"on both tracks, CNN: {source}"
    )
    out = {}
    for mutpb, tournament in ((0.02, 10), (0.20, 2)):
        hp = NeuroevolutionHyperparameters.rnn_thesis(
            mutpb, tournament, population_size=96, generations=generations
        )
        timing = {}
        for memo in (False, True):
            rows: list[int] = []

            def counted(population, rows=rows):
                rows.append(len(population))
                return evaluator(population)

            counted.deterministic = memo
            start = time.perf_counter()
            run = policy_search_neuroevolution(cnn, hp, config, evaluator=counted)
            timing[memo] = (time.perf_counter() - start, sum(rows), list(run.logbook))
        (t_all, n_all, log_all), (t_memo, n_memo, log_memo) = timing[False], timing[True]
        print(
            f"[memo]   {mutpb:.2f}/{tournament:<2}: every offspring {n_all} controllers raced in "
            f"{t_all:.1f} s; memo {n_memo} in {t_memo:.1f} s; speed-up {t_all / t_memo:.2f}x; "
            f"logbooks {'identical' if log_all == log_memo else 'DIFFER'}"
        )
        out[f"{mutpb:.2f}/{tournament}"] = t_all / t_memo
    return out


SECTIONS: dict[str, Callable[[argparse.Namespace], dict[str, float]]] = {
    "cnn": lambda args: bench_cnn(args.repeats),
    "rnn": lambda args: bench_rnn(args.repeats, args.steps, args.cnn),
    "memo": lambda args: bench_memo(args.steps, cnn_path=args.cnn),
    "dask": lambda args: bench_dask(args.scheduler, args.repeats, args.steps, args.cnn),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--only", choices=sorted(SECTIONS), default=None)
    parser.add_argument(
        "--steps", type=int, default=50, help="control steps per race in the rnn section"
    )
    parser.add_argument("--cnn", default=None, help="evolved compressor (.pt/.npy) for rnn")
    parser.add_argument(
        "--scheduler",
        default=None,
        help="run the dask section (only it, unless --only says otherwise): 'local' or an address",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    only = args.only or ("dask" if args.scheduler else None)
    if only == "dask" and not args.scheduler:
        parser.error("the dask section needs --scheduler local (or a scheduler address)")
    for name, section in SECTIONS.items():
        if only in (None, name) and (name != "dask" or args.scheduler):
            section(args)


if __name__ == "__main__":
    main()
