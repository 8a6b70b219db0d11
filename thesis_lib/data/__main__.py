"""``python -m thesis_lib.data make-experience``: the kit's stand-in for the thesis's
released experience tuples (Chapter 8).

The thesis's data (``experience_tuples.zip``, REFERENCE_NOTES.md) is no longer
available. This command runs the thesis's protocol on the simulated robot of
Chapter 6 instead: 4 episodes of 5000 time steps with ε = (1.0, 0.5, 0.5, 0.2),
RC-NFQ fitted on all data between episodes with Chapter 8's settings
(:mod:`thesis_lib.rcnfq_online`), and writes the four episodes in the kit format
(``data/experience_format.md``) with a manifest. The same ``--seed`` and budget
give the same files (same sha256s; only the manifest's ``created_utc`` differs).

Budgets:

* ``thesis`` -- 4 x 5000 steps, 1000 + 1650 + 1650 fitted-Q iterations on
  4500, 9000 and 13500 training tuples (hours on a 2-core CPU: at 2.6 s per
  full-batch iteration on 4500 tuples, ``benchmarks/rcnfq.py``, about 6-7 h;
  minutes on a GPU);
* ``quick`` -- 4 x 250 steps and 2 % of the iterations (20 + 33 + 33), for tests
  and a first look (well under a minute).

``--iteration-scale`` runs the budget's episodes with a fraction of its
iterations (e.g. ``--budget thesis --iteration-scale 0.05``). The run
checkpoints into ``<out>.checkpoint`` and resumes from it when called again
with the same settings; the checkpoint is removed when the dataset is written.

    python -m thesis_lib.data make-experience --budget quick --seed 0 --out data/experience_tuples
"""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import replace
from pathlib import Path

from thesis_lib.data.experience import write_experience

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO_ROOT / "data" / "experience_tuples"
BUDGETS = {
    "thesis": {"episode_length": 5000, "iteration_scale": 1.0},
    "quick": {"episode_length": 250, "iteration_scale": 0.02},
}
"""Episode length and iteration scale of each budget (4 episodes, ε schedule fixed)."""


def experience_config(
    budget: str = "quick",
    seed: int = 0,
    iteration_scale: float | None = None,
    episode_length: int | None = None,
    transport: str = "inprocess",
    device: str | None = None,
    torch_threads: int | None = None,
):
    """The :class:`~thesis_lib.rcnfq_online.OnlineConfig` of ``make-experience`` for a budget."""
    from thesis_lib.rcnfq_online import OnlineConfig

    if budget not in BUDGETS:
        raise ValueError(f"unknown budget {budget!r}; use one of {sorted(BUDGETS)}")
    settings = dict(BUDGETS[budget])
    if iteration_scale is not None:
        settings["iteration_scale"] = iteration_scale
    if episode_length is not None:
        settings["episode_length"] = episode_length
    return replace(
        OnlineConfig(seed=seed, transport=transport, device=device, torch_threads=torch_threads),
        **settings,
    )


def make_experience(
    out: Path = DEFAULT_OUT,
    budget: str = "quick",
    seed: int = 0,
    *,
    iteration_scale: float | None = None,
    episode_length: int | None = None,
    transport: str = "inprocess",
    torch_threads: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
):
    """Run the online loop for ``budget`` and write its experience to ``out``; returns the run."""
    from thesis_lib.rcnfq_online import run_online

    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    config = experience_config(
        budget, seed, iteration_scale, episode_length, transport, torch_threads=torch_threads
    )
    checkpoint = out.with_name(out.name + ".checkpoint")
    run = run_online(config, checkpoint, progress=progress)
    write_experience(
        run.experience,
        out,
        generator=(
            "thesis_lib.rcnfq_online on the simulated robot (RobotTrack-v0): Chapter 8's "
            f"protocol, budget {budget!r}"
        ),
        seed=seed,
        overwrite=True,
        extra_manifest={
            "budget": budget,
            "online_config": config.to_dict(),
            "episode_summaries": run.episode_info,
            "fits": [
                {
                    "after_episode": k + 1,
                    "iterations": h.iterations_done,
                    "best_iteration": h.best_iteration,
                    "best_validation_loss": h.best_validation_loss,
                    "learning_rate": h.hyperparameters["learning_rate"],
                    "full_batch": h.hyperparameters["full_batch"],
                    "target_update_every": h.hyperparameters["target_update_every"],
                }
                for k, h in enumerate(run.histories)
            ],
            "command": "python -m thesis_lib.data make-experience "
            f"--budget {budget} --seed {seed}"
            + (f" --iteration-scale {iteration_scale}" if iteration_scale is not None else "")
            + (f" --episode-length {episode_length}" if episode_length is not None else ""),
        },
    )
    shutil.rmtree(checkpoint, ignore_errors=True)
    return run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m thesis_lib.data",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make-experience", help="generate the stand-in experience tuples")
    make.add_argument("--budget", choices=sorted(BUDGETS), default="quick")
    make.add_argument("--seed", type=int, default=0)
    make.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"default {DEFAULT_OUT}")
    make.add_argument("--iteration-scale", type=float, default=None)
    make.add_argument("--episode-length", type=int, default=None)
    make.add_argument("--transport", choices=("inprocess", "zmq"), default="inprocess")
    make.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads for the fits (default 1; results depend on it)",
    )
    make.add_argument("--overwrite", action="store_true")
    make.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    run = make_experience(
        args.out,
        args.budget,
        args.seed,
        iteration_scale=args.iteration_scale,
        episode_length=args.episode_length,
        transport=args.transport,
        torch_threads=args.threads,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    for info in run.episode_info:
        print(
            f"episode {info['episode']}: ε = {info['epsilon']:g}, {info['steps']} steps, "
            f"average reward {info['average_reward']:+.3f}, total {info['total_reward']:+.1f}"
        )
    print(f"wrote {args.out} ({len(run.experience)} tuples) in {run.wall_time:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
