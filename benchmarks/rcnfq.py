"""Benchmark: the cost of one RC-NFQ iteration (Algorithm 3) at the thesis's batch size.

Measured side by side in one run, on random 64x64 frames (the cost does not
depend on the pixel values):

1. the pattern set y = r + γ max_a' Q̂(s', a') over N tuples, with the conv trunk
   computed once per state (``QNetwork.q_all``, the kit) and once per action
   (``QNetwork.q_all_recomputed``, as the 2016 code did);
2. one full-batch iteration: forward + backward on all N tuples (in chunks,
   accumulated into one RMSprop step), with dropout on;
3. one iteration including its targets: Algorithm 3 read literally with the
   2016 per-action trunk (targets recomputed every iteration; whether the 2016
   code cached them is not recorded) against the kit (targets from q_all,
   computed once per target period of α_freq iterations and cached).

From (2) it estimates the wall time of the thesis's fitting budget (about 15,000
iterations over Chapter 8) on this machine.

    PYTHONPATH=. python benchmarks/rcnfq.py [--samples 4500] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from thesis_lib.networks import QNetwork, preprocess_frames
from thesis_lib.rcnfq import RCNFQHyperparameters, make_optimizer, pattern_set
from thesis_lib.seeding import seed_everything


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (allocations, lazy init)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--samples", type=int, default=4500, help="tuples (90%% of 5000 = 4500)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=512)
    parser.add_argument("--budget-iterations", type=int, default=15000)
    parser.add_argument(
        "--threads",
        default="1,2",
        help="torch CPU thread counts to compare for the full-batch iteration (comma-separated)",
    )
    args = parser.parse_args()

    device = seed_everything(0)
    rng = np.random.default_rng(0)
    n = args.samples
    frames = torch.as_tensor(rng.integers(0, 256, (n + 1, 64, 64), dtype=np.uint8), device=device)
    rewards = torch.as_tensor(rng.normal(size=n).astype(np.float32), device=device)
    actions = torch.as_tensor(rng.integers(0, 4, n), device=device)
    next_index = torch.arange(1, n + 1, device=device)
    state_index = torch.arange(n, device=device)

    q = QNetwork(dropout=0.25).to(device)
    target = QNetwork(dropout=0.25).to(device).eval()
    target.load_state_dict(q.state_dict())
    hp = RCNFQHyperparameters(chunk_size=args.chunk)
    optimizer = make_optimizer(q, hp)

    def targets_shared() -> torch.Tensor:
        return pattern_set(target, frames, rewards, next_index, 0.99, args.chunk)

    @torch.no_grad()
    def targets_recomputed() -> torch.Tensor:
        out = []
        for i in range(0, n, args.chunk):
            rows = next_index[i : i + args.chunk]
            x = preprocess_frames(frames[rows])
            out.append(target.q_all_recomputed(x).max(dim=1).values)
        return rewards + 0.99 * torch.cat(out)

    y = targets_shared()
    torch.testing.assert_close(y, targets_recomputed(), rtol=1e-5, atol=1e-5)

    def full_batch_step() -> None:
        q.train()
        optimizer.zero_grad(set_to_none=True)
        for i in range(0, n, args.chunk):
            rows = state_index[i : i + args.chunk]
            x = preprocess_frames(frames[rows])
            loss = (q(x, actions[rows]) - y[rows]).pow(2).sum() / n
            loss.backward()
        optimizer.step()

    t_shared = timed(targets_shared, args.repeats)
    t_recomputed = timed(targets_recomputed, args.repeats)
    t_step = timed(full_batch_step, args.repeats)

    print(
        f"device {device}, torch threads {torch.get_num_threads()}, N = {n} tuples, "
        f"median of {args.repeats}"
    )
    print(f"pattern set, trunk once per state (q_all):      {t_shared:8.3f} s")
    print(f"pattern set, trunk once per action (2016 way):  {t_recomputed:8.3f} s")
    print(f"  ratio recomputed / shared:                    {t_recomputed / t_shared:8.2f} x")
    print(f"full-batch iteration (forward + backward + step): {t_step:6.3f} s")
    epoch_2016 = t_step + t_recomputed
    epoch_kit_uncached = t_step + t_shared
    for freq in (200, 400):
        epoch_kit = t_step + t_shared / freq
        print(
            f"one epoch incl. targets, α_freq = {freq}: per-action + every iteration {epoch_2016:.3f} s, "
            f"kit uncached {epoch_kit_uncached:.3f} s, kit cached {epoch_kit:.3f} s "
            f"(ratio {epoch_2016 / epoch_kit:.2f} x)"
        )
    budget = args.budget_iterations
    estimate = budget * (t_step + t_shared / 200)
    print(
        f"estimated wall time for {budget} full-batch iterations at N = {n}: "
        f"{estimate / 3600:.1f} h on this machine ({estimate / budget:.3f} s per iteration)"
    )

    # Thread counts side by side (on a busy 2-core machine one thread can win by far), and the
    # whole thesis-budget notebook 03_rcnfq: the loop's 3 fits, the 8-way sweep of Figure 8.2,
    # the alternative fits of Figures 8.3/8.4 and Figure 8.7, each on its own number of
    # training tuples (cost taken as proportional to tuples x iterations).
    thesis_notebook = {
        "loop fit 1 (1000 x 4500)": 1000 * 4500,
        "loop fits 2, 3 (1650 x 9000, 1650 x 13500)": 1650 * (9000 + 13500),
        "Figure 8.2 sweep (8 x 1000 x 9000)": 8 * 1000 * 9000,
        "Figures 8.3/8.4 alternatives (1650 x 9000, 1650 x 13500)": 1650 * (9000 + 13500),
        "Figure 8.7 (1000 x 9000)": 1000 * 9000,
    }
    tuple_iterations = sum(thesis_notebook.values())
    original = torch.get_num_threads()
    per_thread = {}
    for threads in (int(t) for t in args.threads.split(",") if t.strip()):
        torch.set_num_threads(threads)
        per_thread[threads] = timed(full_batch_step, args.repeats)
    torch.set_num_threads(original)
    fastest = min(per_thread.values())
    for threads, seconds in per_thread.items():
        hours = tuple_iterations * seconds / n / 3600
        print(
            f"threads {threads}: full-batch iteration {seconds:.3f} s "
            f"({seconds / fastest:.2f} x the fastest); notebook 03 at budget='thesis' "
            f"({tuple_iterations / 1e6:.0f}M tuple-iterations): about {hours:.1f} h of fitting"
        )


if __name__ == "__main__":
    main()
