"""Benchmark: one RC-NFQ iteration (Algorithm 3) against this CPU's limit, and notebook 03's time.

Everything is measured side by side in one run, on random 64x64 frames (the cost
does not depend on the pixel values), with N = 4500 training tuples (90 % of one
5000-step episode, Section 8.3.1) and 500 validation tuples:

1. the machine's floor: fp32 and bf16 GEMM rates (2048 x 2048) at the fit's thread
   count, and the floating-point work of one full-batch iteration counted from the
   network's shapes, so ``floor = FLOP / fp32 GEMM rate``;
2. one full-batch iteration of :meth:`thesis_lib.rcnfq.fit.FittedQ.fit` (forward and
   backward on all training tuples, one RMSprop step, the validation loss), with
   the kit's GEMM trunk (:mod:`thesis_lib.conv_gemm`; its compiled loops and torch's
   elementwise operations each), the same with the trunk layer by layer
   (``nn.Conv2d``, the code before it), that trunk with ``torch.nn.Dropout`` instead
   of :class:`~thesis_lib.dropout.FastDropout`, with dropout off, and in bf16
   autocast;
3. a mini-batch iteration (one epoch of α_samples = 128);
4. the pattern set, trunk once per state (the kit) and once per action (2016);
5. bf16 against fp32 on the best validation losses of a short fit;
6. each matrix product of one 512-tuple chunk, timed alone on 1 thread, against the
   square GEMM's rate (:func:`gemm_shapes`): where the GEMM time of an iteration goes;
7. on 1 thread, the code before the compiled loops and ``index_select`` against the
   kit's, timed in pairs (:func:`paired_ratio`): the GEMM trunk's elementwise steps
   as torch operations (full batch), and also a mini-batch's rows gathered by
   indexing;
8. the estimated wall time of notebook 03 at ``budget="thesis"`` under the
   Section 8.3.1 protocol, both Q-network wirings (the notebook runs the loop with Table
   8.2's and then with the 2016 code's), for 1 and 2 workers (fits on 1 thread each), from
   the measured 1-thread iteration times and the notebook's schedule of fits.

    PYTHONPATH=. python benchmarks/rcnfq.py [--threads 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import heapq
import statistics
import time
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from thesis_lib import conv_gemm
from thesis_lib.data.episodes import Episode, ExperienceSet
from thesis_lib.experiments.budgets import rcnfq_settings
from thesis_lib.experiments.chapter8 import experiment_config, side_fits
from thesis_lib.networks import QNetwork, preprocess_frames
from thesis_lib.rcnfq import fit as fit_module
from thesis_lib.rcnfq.checkpoint import FitState
from thesis_lib.rcnfq.fit import FitBatch, FittedQ, pattern_set
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (allocations, lazy init)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def paired_ratio(before, after, rounds: int = 8) -> tuple[float, float, float]:
    """Median, min and max over ``rounds`` of time(before) / time(after), the two run one
    right after the other in each round: a machine whose speed drifts (a shared host)
    slows both of a pair alike, where medians timed one after the other would not."""
    before(), after()
    ratios = []
    for _ in range(rounds):
        start = time.perf_counter()
        before()
        middle = time.perf_counter()
        after()
        ratios.append((middle - start) / (time.perf_counter() - middle))
    return statistics.median(ratios), min(ratios), max(ratios)


def gemm_rate(dtype: torch.dtype, size: int = 2048, repeats: int = 5) -> float:
    a = torch.randn(size, size).to(dtype)
    b = torch.randn(size, size).to(dtype)
    return 2 * size**3 / timed(lambda: a @ b, repeats)


def iteration_flop(n_train: int, n_validation: int) -> float:
    """Multiply-adds x 2 of one full-batch iteration, from the Q-network's layer shapes.

    Forward: every layer. Backward: the weight gradient of every layer and the input
    gradient of every layer but the first (the frames need none).
    """
    net = QNetwork()
    conv1, conv2 = net.trunk[0], net.trunk[3]
    macs_conv1 = 16 * 15 * 15 * conv1.weight[0].numel()
    macs_conv2 = 32 * 6 * 6 * conv2.weight[0].numel()
    macs_dense = net.dense1.weight.numel() + net.dense2.weight.numel()
    forward = macs_conv1 + macs_conv2 + macs_dense
    backward = macs_conv1 + 2 * (macs_conv2 + macs_dense)
    return 2.0 * (n_train * (forward + backward) + n_validation * forward)


def random_batch(n: int, seed: int = 0) -> ExperienceSet:
    rng = np.random.default_rng(seed)
    episode = Episode(
        rng.integers(0, 256, (n + 1, 64, 64), dtype=np.uint8),
        rng.integers(0, 4, n),
        rng.normal(size=n).astype(np.float32),
    )
    return ExperienceSet([episode])


def one_iteration(
    hp: RCNFQHyperparameters,
    data: ExperienceSet,
    dropout_class=None,
    gemm_trunk: bool = True,
    compiled: bool | None = None,
    indexing: bool = False,
):
    """A closure running one training + validation iteration of ``FittedQ`` on ``data``.

    ``gemm_trunk=False`` runs the conv trunk layer by layer (``nn.Conv2d``, the code
    before :mod:`thesis_lib.conv_gemm`); ``compiled`` sets ``conv_gemm.COMPILED``: True
    runs the GEMM trunk's elementwise steps as its compiled loops, False as torch
    operations (the code before the loops, the same bits), None as the kit chooses (the
    loops on one thread); ``indexing=True`` gathers a mini-batch's rows by
    ``tensor[rows]`` instead of ``index_select`` (the code before, the same bytes)."""
    agent = FittedQ(hp)
    if not gemm_trunk:
        agent.q.uses_gemm_trunk = lambda: False
    if dropout_class is not None:
        for model in (agent.q, agent.q_target):
            for module in model.modules():
                if isinstance(module, nn.Dropout):
                    module.__class__ = dropout_class
    batch = FitBatch.prepare(data.transitions(), hp.validation_fraction, 4, agent.device)
    targets = pattern_set(agent.q_target, batch.frames, batch.rewards, batch.next_index, hp.gamma)
    from thesis_lib.rcnfq.fit import make_optimizer
    from thesis_lib.rcnfq.history import FitHistory

    fit = FitState(make_optimizer(agent.q, hp), torch.Generator().manual_seed(0), FitHistory(), {})

    take = fit_module._take

    def run() -> None:
        conv_gemm.COMPILED = compiled
        if indexing:
            fit_module._take = lambda tensor, rows: tensor[rows]
        try:
            agent._train_iteration(batch, targets, fit)
            agent._validation_loss(batch, targets)
        finally:
            conv_gemm.COMPILED, fit_module._take = None, take

    return run


def gemm_shapes(chunk: int, repeats: int) -> list[tuple[str, float, float]]:
    """The matrix products of one chunk of ``chunk`` tuples in a training iteration (forward
    and backward of the GEMM trunk and the Dense 256 layer), each timed alone: (name,
    seconds, FLOP). Their shapes are fixed by Table 8.1 (K = 64 or 256, N = 16 or 32 in the
    convolutions), which is why they run below the square GEMM's rate."""
    p1, w1 = torch.randn(chunk * 225, 64), torch.randn(16, 64)
    p2, w2 = torch.randn(chunk * 36, 256), torch.randn(32, 256)
    x, w3 = torch.randn(chunk, 1152), torch.randn(256, 1152)
    dz1, dz2, dy = (
        torch.randn(chunk * 225, 16),
        torch.randn(chunk * 36, 32),
        torch.randn(chunk, 256),
    )
    conv1, conv2, dense = (
        2 * chunk * 225 * 64 * 16,
        2 * chunk * 36 * 256 * 32,
        2 * chunk * 1152 * 256,
    )
    products = [
        ("conv 1 forward (B*225 x 64) @ (64 x 16)", lambda: p1 @ w1.t(), conv1),
        ("conv 1 weight gradient", lambda: dz1.t() @ p1, conv1),
        ("conv 2 forward (B*36 x 256) @ (256 x 32)", lambda: p2 @ w2.t(), conv2),
        ("conv 2 weight gradient", lambda: dz2.t() @ p2, conv2),
        ("conv 2 input gradient (B*36 x 32) @ (32 x 256)", lambda: dz2 @ w2, conv2),
        ("Dense 256 forward (B x 1152) @ (1152 x 256)", lambda: x @ w3.t(), dense),
        ("Dense 256 weight gradient", lambda: dy.t() @ x, dense),
        ("Dense 256 input gradient", lambda: dy @ w3, dense),
    ]
    return [(name, timed(fn, repeats), flop) for name, fn, flop in products]


def notebook_schedule(full_s: float, mini_s: float, workers: int) -> float:
    """Fitting time of notebook 03 at budget='thesis' on ``workers`` processes.

    Fits become ready as the loop reaches them (fit k and its side fits after episode
    k); each worker takes the next ready fit in submission order, as the pool does.
    """
    config = experiment_config("thesis")
    fits = side_fits(config, rcnfq_settings("thesis"))
    cost = {}
    for k in range(config.n_fits()):
        hp = config.fit_hyperparameters(k)
        cost[f"fit_{k}"] = (k, hp.iterations * (full_s if hp.full_batch else mini_s))
    for name, fit in fits.items():
        hp = fit.hyperparameters
        cost[name] = (fit.after_episode, hp.iterations * (full_s if hp.full_batch else mini_s))
    free = [0.0] * workers
    heapq.heapify(free)
    loop_done = 0.0
    finish = 0.0
    for k in range(config.n_fits()):
        released = loop_done
        for name, (after, seconds) in cost.items():
            if after != k:
                continue
            start = max(heapq.heappop(free), released)
            heapq.heappush(free, start + seconds)
            finish = max(finish, start + seconds)
            if name == f"fit_{k}":
                loop_done = start + seconds
    return finish


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--threads", type=int, default=2, help="threads of the floor comparison")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--episode-seconds",
        type=float,
        default=25.0,
        help="seconds per 5000-step episode (benchmarks/robot.py), for the estimate",
    )
    args = parser.parse_args()

    torch.manual_seed(0)
    data = random_batch(5000)
    hp = RCNFQHyperparameters(device="cpu")
    flop = iteration_flop(4500, 500)

    torch.set_num_threads(args.threads)
    fp32, bf16 = gemm_rate(torch.float32), gemm_rate(torch.bfloat16)
    floor = flop / fp32
    t_fast = timed(one_iteration(hp, data), args.repeats)
    t_loops = timed(one_iteration(hp, data, compiled=True), args.repeats)
    t_ops = timed(one_iteration(hp, data, compiled=False), args.repeats)
    t_layers = timed(one_iteration(hp, data, gemm_trunk=False), args.repeats)
    # nn.Dropout's masks replace FastDropout's only in the layer-by-layer trunk (the GEMM
    # trunk draws FastDropout's masks itself), so its baseline is that trunk
    t_torch = timed(one_iteration(hp, data, nn.Dropout, gemm_trunk=False), args.repeats)
    t_off = timed(one_iteration(replace(hp, dropout=0.0), data), args.repeats)
    t_bf16 = timed(one_iteration(replace(hp, precision="bf16"), data), args.repeats)
    t_mini = timed(one_iteration(replace(hp, full_batch=False), data), args.repeats)

    frames = torch.as_tensor(data.transitions().frames)
    rewards = torch.as_tensor(data.transitions().rewards)
    nxt = torch.as_tensor(data.transitions().next_index)
    target = QNetwork().eval()

    @torch.no_grad()
    def targets_per_action() -> torch.Tensor:
        out = [
            target.q_all_recomputed(preprocess_frames(frames[nxt[i : i + 512]])).max(1).values
            for i in range(0, len(nxt), 512)
        ]
        return rewards + 0.99 * torch.cat(out)

    t_shared = timed(lambda: pattern_set(target, frames, rewards, nxt, 0.99), args.repeats)
    t_recomputed = timed(targets_per_action, args.repeats)

    print(
        f"torch {torch.__version__}, {args.threads} threads, N = 4500 + 500 tuples, "
        f"median of {args.repeats}"
    )
    print(f"fp32 GEMM {fp32 / 1e9:7.0f} GFLOP/s   bf16 GEMM {bf16 / 1e9:7.0f} GFLOP/s")
    print(f"one full-batch iteration: {flop / 1e9:.1f} GFLOP -> fp32 floor {floor * 1e3:.0f} ms")
    rows = [
        ("full batch, GEMM trunk (the kit)", t_fast),
        ("full batch, GEMM trunk, compiled loops", t_loops),
        ("full batch, GEMM trunk, torch elementwise", t_ops),
        ("full batch, nn.Conv2d trunk (before)", t_layers),
        ("full batch, nn.Conv2d trunk, torch.nn.Dropout", t_torch),
        ("full batch, dropout off", t_off),
        ("full batch, FastDropout, bf16 autocast", t_bf16),
        ("mini batch (128), FastDropout", t_mini),
    ]
    for label, seconds in rows:
        print(f"  {label:42s} {seconds * 1e3:7.0f} ms  {seconds / floor:5.2f} x the fp32 floor")
    print(
        f"speed-up of the GEMM trunk over nn.Conv2d: {t_layers / t_fast:.2f} x; "
        f"of its compiled loops over torch's elementwise operations: {t_ops / t_loops:.2f} x; "
        f"of FastDropout over nn.Dropout (nn.Conv2d trunk): {t_torch / t_layers:.2f} x; "
        f"bf16 over fp32: {t_fast / t_bf16:.2f} x"
    )
    print(
        f"pattern set: trunk once per state {t_shared * 1e3:.0f} ms, once per action (2016) "
        f"{t_recomputed * 1e3:.0f} ms ({t_recomputed / t_shared:.1f} x)"
    )

    # bf16's effect on what a fit finds: best validation losses of the same short fit on
    # a learnable problem (bright frames earn +1, dark ones -1)
    learnable = random_batch(1000, seed=1)
    episode = learnable.episodes[0]
    bright = episode.rewards > 0
    episode.frames[:-1] = np.where(bright[:, None, None], 190, 60).astype(np.uint8)
    episode.frames[:-1] += np.random.default_rng(2).integers(0, 40, (1000, 64, 64), np.uint8)
    short = replace(hp, iterations=60, target_update_every=20, learning_rate=2.5e-4)
    best = {}
    for precision in ("fp32", "bf16"):
        agent = FittedQ(replace(short, precision=precision))
        torch.manual_seed(0)
        best[precision] = agent.fit(learnable, progress=False).best_validation_loss
    print(
        f"best validation loss of a 60-iteration fit: fp32 {best['fp32']:.4f}, "
        f"bf16 {best['bf16']:.4f} ({best['bf16'] / best['fp32'] - 1:+.1%})"
    )

    one_thread_report(hp, data, flop, args)


def one_thread_report(hp: RCNFQHyperparameters, data: ExperienceSet, flop: float, args) -> None:
    """The fits' setting (1 thread each, 1 or 2 workers): iteration times against the floor
    measured now, each product of a chunk, and notebook 03's estimate at budget='thesis'."""
    torch.set_num_threads(1)
    floor_1 = flop / gemm_rate(torch.float32)
    full_1 = timed(one_iteration(hp, data), args.repeats)
    ops_1 = timed(one_iteration(hp, data, compiled=False), args.repeats)
    layers_1 = timed(one_iteration(hp, data, gemm_trunk=False), args.repeats)
    mini_1 = timed(one_iteration(replace(hp, full_batch=False), data), args.repeats)
    mini_ops_1 = timed(
        one_iteration(replace(hp, full_batch=False), data, compiled=False, indexing=True),
        args.repeats,
    )
    episodes = 4 * args.episode_seconds + rcnfq_settings("thesis")["random_episodes"] * 15
    for label, before, after in (
        (
            "full batch: torch's elementwise operations / the compiled loops",
            one_iteration(hp, data, compiled=False),
            one_iteration(hp, data),
        ),
        (
            "mini batch: rows by indexing and torch's operations / the kit",
            one_iteration(replace(hp, full_batch=False), data, compiled=False, indexing=True),
            one_iteration(replace(hp, full_batch=False), data),
        ),
    ):
        median, low, high = paired_ratio(before, after)
        print(f"1 thread, {label}, in pairs: {median:.3f} x (min {low:.3f}, max {high:.3f})")
    print(
        f"1 thread: fp32 floor {floor_1 * 1e3:.0f} ms; full-batch iteration {full_1 * 1e3:.0f} ms "
        f"({full_1 / floor_1:.2f} x the floor), with torch's elementwise operations "
        f"{ops_1 * 1e3:.0f} ms ({ops_1 / floor_1:.2f} x), with the nn.Conv2d trunk "
        f"{layers_1 * 1e3:.0f} ms ({layers_1 / floor_1:.2f} x); mini-batch {mini_1 * 1e3:.0f} ms "
        f"({mini_ops_1 * 1e3:.0f} ms before: torch's elementwise operations, rows by indexing)"
    )
    # where an iteration's GEMM time goes: each product of a 512-tuple chunk against the
    # square GEMM's rate, on 1 thread (the fits' setting), measured in this run
    shapes = gemm_shapes(512, args.repeats)
    total = sum(seconds for _, seconds, _ in shapes)
    chunks = 4500 / 512 + 500 / 512 / 3  # the training chunks, and validation's forward
    print(
        f"the products of one 512-tuple chunk, 1 thread ({total * 1e3:.0f} ms in all; "
        f"about {total * chunks / full_1:.0%} of the iteration):"
    )
    for name, seconds, product_flop in shapes:
        rate = product_flop / seconds
        print(
            f"  {name:48s} {seconds * 1e3:6.1f} ms  {rate / 1e9:5.1f} GFLOP/s "
            f"({rate * floor_1 / flop:.0%} of the square GEMM's)"
        )
    # The notebook runs the loop twice: Table 8.2's wiring, then the 2016 code's
    # (run_2016_wiring), each with the same plan of fits.
    for workers in (1, 2):
        plans = {
            "the kit": (full_1, mini_1),
            "the code before (torch's elementwise operations, indexing)": (ops_1, mini_ops_1),
            "every iteration at the fp32 floor": (floor_1, floor_1),
        }
        for label, (full_s, mini_s) in plans.items():
            fitting = 2 * notebook_schedule(full_s, mini_s, workers)
            print(
                f"notebook 03 at budget='thesis' (both wirings), {workers} worker(s), {label}: "
                f"about {(fitting + 2 * episodes) / 60:.0f} min ({fitting / 60:.0f} min of fitting)"
            )


if __name__ == "__main__":
    main()
