"""Chapter 8's experiment: its budgets, its runs, and the rules its verdicts use.

* the quick and thesis budgets of notebook 03 and of
  ``python -m thesis_lib.experiments.chapter8 make-experience`` are
  :data:`thesis_lib.experiments.budgets.RCNFQ` (:func:`~thesis_lib.experiments.budgets.rcnfq_settings`).
* :func:`experiment_config` -- the online loop of Algorithm 3 for a budget
  (:class:`thesis_lib.rcnfq.online.OnlineConfig`).
* :func:`side_fits` -- the comparison fits of Section 8.3.2 and 8.4 that run
  beside the loop: the Figure 8.2 / Table 8.3 sweep, the other batch mode of
  Figures 8.3 and 8.4, and Figure 8.7 without dropout beside the same fit with
  dropout.
* :func:`beats_random` and :func:`overfitting_pattern` -- what "reproduced"
  means for Table 8.4 / Figure 8.5 and for Figure 8.7; :func:`table_8_5_claims` and
  :func:`figure_8_6_claims` -- Section 8.3.3's claims about Table 8.5 and Figure 8.6,
  tested on a run's Q summary (and on the thesis's own numbers by the same rule).
* :func:`wiring_summary` -- the loop with Table 8.2's wiring beside the 2016 code's.
* :func:`variant_config`, :func:`run_variant` and :func:`variant_summary` -- the
  loop with one setting changed, in its own folder, for the exercises: e.g.
  ``run_variant(config, results, softmax_temperature=0.1)``.
* :func:`make_experience` -- the kit's stand-in for the thesis's released
  experience tuples (the 2016 ``experience_tuples.zip`` is no longer
  available): the loop's four episodes, written in the kit format
  (``data/experience_format.md``). The same seed and budget give the same files.

    python -m thesis_lib.experiments.chapter8 make-experience --budget quick --seed 0 --out data/experience_tuples
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from environment.robot.robot import ACTION_NAMES
from thesis_lib.data.episodes import ExperienceSet
from thesis_lib.data.kit_format import load_experience, write_experience
from thesis_lib.data.layout_2016 import load_2016_layout
from thesis_lib.experiments.budgets import RCNFQ, rcnfq_settings
from thesis_lib.experiments.claims import Claim
from thesis_lib.experiments.variants import settings_label, split_settings
from thesis_lib.paths import EXPERIENCE_DIR
from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters, preset
from thesis_lib.rcnfq.online import OnlineConfig, OnlineRun, SideFit, run_online
from thesis_lib.rcnfq.summaries import episode_mean_q, experience_q_summary

SWEEP_LEARNING_RATES = (1e-3, 2.5e-4, 1e-4, 2.5e-5)
"""Table 8.3's learning rates."""


def experiment_config(
    budget: str = "quick", seed: int = 0, iteration_scale: float | None = None, **overrides: Any
) -> OnlineConfig:
    """The :class:`OnlineConfig` of Chapter 8 at ``budget`` (any field overridable)."""
    settings = rcnfq_settings(budget, iteration_scale)
    fields = {
        "episode_length": settings["episode_length"],
        "iteration_scale": settings["iteration_scale"],
        **overrides,
    }
    return replace(OnlineConfig(seed=seed), **fields)


def sweep_name(learning_rate: float, full_batch: bool) -> str:
    return f"sweep_lr{learning_rate:g}_{'full' if full_batch else 'mini'}"


def batch_mode_name(after_fit: int, full_batch: bool, seed_offset: int) -> str:
    """The side fit repeating fit ``after_fit``'s batch in one batch mode with fit seed
    ``seed + seed_offset`` (Figures 8.3 and 8.4 over several seeds)."""
    return f"batch_mode_{after_fit + 1}_{'full' if full_batch else 'mini'}_seed{seed_offset}"


def side_fits(config: OnlineConfig, settings: dict[str, Any]) -> dict[str, SideFit]:
    """The comparison fits of Chapter 8, by name, beside the loop of ``config``.

    * ``sweep_lr<η>_<full|mini>`` -- Figure 8.2 / Table 8.3: from the agent after
      batch 1, on batch 2, Q̂ every ``sweep_every``, η in :data:`SWEEP_LEARNING_RATES`.
    * ``other_batch_mode_2`` / ``_3`` -- the batch mode the thesis did not keep, after
      episodes 2 (mini batch, Figure 8.3) and 3 (full batch, Figure 8.4).
    * ``batch_mode_<2|3>_<full|mini>_seed<j>`` -- both batch modes again with fit seed
      ``seed + j``, j = 1 .. ``batch_mode_seeds`` - 1 (:func:`batch_mode_name`).
    * ``no_dropout`` -- Figure 8.7 (mini batch, η = 2.5e-4, no dropout) and
      ``with_dropout``, the same fit with dropout, drawn beside it. When the sweep's
      (2.5e-4, mini) fit has the same settings, it is that fit and not run twice.
    """
    common = {"seed": config.seed, "device": config.device, **config.fit_overrides}
    subset = settings["subset_steps"]
    fits: dict[str, SideFit] = {}
    for lr in SWEEP_LEARNING_RATES:
        for full in (True, False):
            hp = preset(
                "comparison",
                learning_rate=lr,
                full_batch=full,
                iterations=settings["sweep_iterations"],
                target_update_every=settings["sweep_every"],
                **common,
            )
            fits[sweep_name(lr, full)] = SideFit(sweep_name(lr, full), 1, hp, subset)
    for k in (1, 2):
        kept = config.fit_hyperparameters(k)
        name = f"other_batch_mode_{k + 1}"
        fits[name] = SideFit(name, k, replace(kept, full_batch=not kept.full_batch))
        for j in range(1, settings.get("batch_mode_seeds", 1)):
            for full in (True, False):
                again = replace(kept, full_batch=full, seed=kept.seed + j)
                fits[batch_mode_name(k, full, j)] = SideFit(batch_mode_name(k, full, j), k, again)
    no_dropout = preset(
        "no_dropout",
        iterations=settings["no_dropout_iterations"],
        target_update_every=settings["no_dropout_every"],
        **common,
    )
    fits["no_dropout"] = SideFit("no_dropout", 1, no_dropout, subset)
    twin = replace(no_dropout, dropout=preset("comparison").dropout)
    same_as_sweep = fits[sweep_name(no_dropout.learning_rate, False)]
    if same_as_sweep.hyperparameters != twin:
        fits["with_dropout"] = SideFit("with_dropout", 1, twin, subset)
    return fits


def with_dropout_name(fits: dict[str, SideFit]) -> str:
    """The side fit drawn beside Figure 8.7: ``with_dropout`` or the sweep's twin."""
    return "with_dropout" if "with_dropout" in fits else sweep_name(2.5e-4, False)


def fit_plan(fits: dict[str, SideFit]) -> pd.DataFrame:
    """One row per side fit: its batch, iterations, Q̂ period, η, batch mode, dropout."""
    return pd.DataFrame(
        [
            {
                "fit": name,
                "batch (episode)": fit.after_episode + 1,
                "iterations": fit.hyperparameters.iterations,
                "Q̂ every": fit.hyperparameters.target_update_every,
                "η": fit.hyperparameters.learning_rate,
                "batch mode": "full" if fit.hyperparameters.full_batch else "mini",
                "dropout": fit.hyperparameters.dropout,
            }
            for name, fit in fits.items()
        ]
    )


def load_recorded(path: str | Path) -> ExperienceSet:
    """Recorded episodes to replay the fits on: a folder in the kit's format (it has a
    ``manifest.json``), or the thesis's 2016 layout (a folder or its zip)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no experience data at {path}")
    return load_experience(path) if (path / "manifest.json").exists() else load_2016_layout(path)


# ---------------------------------------------------------------------------
# Verdict rules
# ---------------------------------------------------------------------------


def beats_random(last_average: float, random_averages: list[float]) -> bool:
    """Table 8.4 / Figure 8.5: the last episode's average reward per step beats every
    measured ε = 1 episode of the same length on the same world. Beating episode 1 is
    not enough: episode 1 is itself random."""
    if not random_averages:
        raise ValueError("beats_random needs at least one random-policy episode")
    return bool(last_average > max(random_averages))


def overfitting_pattern(history: FitHistory, early: float = 0.2) -> tuple[bool, str]:
    """Figure 8.7's pattern: the training loss falls towards 0 (its last value at most
    10 % of its first) while the validation loss rises from early on (its lowest value
    within the first ``early`` of the iterations, its last value 10 % above it).
    Returns the decision and the numbers it rests on."""
    train = np.asarray(history.train_loss, dtype=float)
    val = np.asarray(history.validation_loss, dtype=float)
    if len(train) < 2:
        return False, "fewer than 2 iterations"
    falls = train[-1] <= 0.1 * train[0]
    best = int(np.argmin(val))
    rises = best < early * len(val) and val[-1] >= 1.1 * val[best]
    text = (
        f"training loss {train[0]:.3f} -> {train[-1]:.3f} ({train[-1] / train[0]:.0%} of its "
        f"start); validation loss lowest {val[best]:.3f} at iteration {best} of {len(val)}, "
        f"last {val[-1]:.3f}"
    )
    return bool(falls and rises), text


SINGLE_FAVOURITE_SHARE = 0.95
"""Section 8.3.3's "preferred the single action of turning left": one action on at least
this share of the last episode's greedy steps. The thesis's counts imply 98.5-99.5 % for
"left" in episodes 2-4 (:func:`thesis_lib.results.registry.thesis_q_frame`)."""


def table_8_5_claims(summary: pd.DataFrame) -> list[Claim]:
    """Section 8.3.3's claims about Table 8.5, tested on a
    :func:`~thesis_lib.rcnfq.summaries.q_prediction_summary` (or the thesis's own frame):

    * ``single_favourite`` -- "the robot usually preferred the single action of turning
      left" (and Section 9.3, "prefer one particular action"): in the last episode one
      action took at least :data:`SINGLE_FAVOURITE_SHARE` of the greedy steps;
    * ``forward_higher`` -- "although the 'turn left' action was chosen most frequently,
      when the 'forward' action was chosen, it had a higher mean and maximum predicted
      Q-value": in the last episode forward's mean and maximum Q of the action taken
      (all steps) exceed those of the action chosen most often apart from forward.
    """
    last = summary[summary["episode"] == summary["episode"].max()].set_index("action")
    shares = last["greedy_share"].astype(float)
    statement = (
        f"a single favourite action on at least {SINGLE_FAVOURITE_SHARE:.0%} of the last "
        "episode's greedy steps"
    )
    if shares.notna().any():
        favourite, share = shares.idxmax(), float(shares.max())
        listed = ", ".join(f"{a} {v:.1%}" for a, v in shares.items())
        single = Claim(
            "single_favourite",
            statement,
            share >= SINGLE_FAVOURITE_SHARE,
            f"'{favourite}' on {share:.1%} of the greedy steps; {listed}",
        )
    else:
        single = Claim("single_favourite", statement, None, "no greedy step in the last episode")
    rival = last.drop(index="forward")["action_count"].astype(float).idxmax()
    f, r = last.loc["forward"], last.loc[rival]
    statement = (
        "in the last episode forward had a higher mean and maximum Q than the action chosen "
        "most often apart from it"
    )
    numbers = (
        f"forward mean {f['mean']:.3f}, max {f['max']:.3f}; '{rival}' ({int(r['action_count'])}"
        f" steps) mean {r['mean']:.3f}, max {r['max']:.3f}"
    )
    if np.isnan([f["mean"], f["max"], r["mean"], r["max"]]).any():
        forward = Claim("forward_higher", statement, None, "no Q of the action taken recorded")
    else:
        holds = bool(f["mean"] > r["mean"] and f["max"] > r["max"])
        forward = Claim("forward_higher", statement, holds, numbers)
    return [single, forward]


def figure_8_6_claims(summary: pd.DataFrame) -> list[Claim]:
    """Section 8.3.3's claims about Figure 8.6, tested like :func:`table_8_5_claims`:

    * ``means_fall`` -- the mean predicted Q over all steps
      (:func:`~thesis_lib.rcnfq.summaries.episode_mean_q`) falls from each episode with
      predictions to the next (the thesis's Table 8.5 gives -0.46, -1.03, -1.18);
    * ``range_stays_wide`` -- the predictions "did not converge on a single narrow
      prediction range": the last episode's spread (max - min of Q over all its steps)
      is at least half of the first predicted episode's. A wide range shows that Q
      varies with the state; it does not show that the greedy action does (with the
      2016 wiring Q(s, a) = h(s) + c_a varies while its argmax never changes).
    """
    means = episode_mean_q(summary).dropna()
    statement = "the mean predicted Q falls from each episode to the next"
    if len(means) < 2:
        fall = Claim("means_fall", statement, None, "fewer than 2 episodes with predictions")
    else:
        path = " -> ".join(f"{m:.3f} (episode {e})" for e, m in means.items())
        fall = Claim("means_fall", statement, bool(np.all(np.diff(means) < 0)), path)
    by_episode = summary.groupby("episode")
    spread = (by_episode["max"].max() - by_episode["min"].min()).dropna()
    statement = "the range of predictions stays wide (last spread at least half the first)"
    if len(spread) < 2:
        wide = Claim("range_stays_wide", statement, None, "fewer than 2 episodes with predictions")
    else:
        first, last = float(spread.iloc[0]), float(spread.iloc[-1])
        wide = Claim(
            "range_stays_wide",
            statement,
            last >= 0.5 * first,
            f"spread {first:.3f} in episode {spread.index[0]}, {last:.3f} in episode "
            f"{spread.index[-1]}",
        )
    return [fall, wide]


# ---------------------------------------------------------------------------
# Variants: the loop with settings changed (the exercises)
# ---------------------------------------------------------------------------

_LOOP_FIELDS = {f.name for f in fields(OnlineConfig)}
_FIT_FIELDS = {f.name for f in fields(RCNFQHyperparameters)} - _LOOP_FIELDS


def variant_config(config: OnlineConfig, **changes: Any) -> OnlineConfig:
    """``config`` with ``changes``: a field of :class:`OnlineConfig` is set as given
    (``replay="accumulate"``, ``softmax_temperature=0.1``, ``rewards="client2016"``),
    a fit hyperparameter is set in every loop fit (``wiring="published"``,
    ``sampling="bootstrap"``, ``dropout=0``). Raises ``ValueError`` for any other name
    or an invalid value, before anything runs."""
    split = split_settings(
        changes,
        {
            "Loop settings (OnlineConfig)": _LOOP_FIELDS,
            "fit settings (RCNFQHyperparameters)": _FIT_FIELDS,
        },
    )
    loop, fit = split.values()
    if fit:
        loop["fit_overrides"] = {**config.fit_overrides, **loop.get("fit_overrides", {}), **fit}
    changed = replace(config, **loop)
    for k in range(changed.n_fits()):
        changed.fit_hyperparameters(k)  # raises now for an invalid fit setting
    return changed


def variant_name(**changes: Any) -> str:
    """A folder name for ``changes``: ``"baseline"``, or e.g. ``"softmax_temperature=0.1"``."""
    return re.sub(r"[^A-Za-z0-9_.,=+-]", "_", settings_label(changes).replace(", ", ","))


def run_variant(
    config: OnlineConfig,
    results_dir: str | Path,
    *,
    workers: int = 1,
    progress: bool = False,
    **changes: Any,
) -> OnlineRun:
    """Run the loop of ``config`` (no side fits) with ``changes`` (:func:`variant_config`)
    in ``results_dir/variants/<variant_name>``. Calling it again with the same changes
    reads the finished run back (or resumes a stopped one) instead of running it again."""
    changed = variant_config(config, **changes)
    folder = Path(results_dir) / "variants" / variant_name(**changes)
    return run_online(changed, folder, workers=workers, progress=progress)


def variant_summary(runs: dict[str, OnlineRun]) -> pd.DataFrame:
    """One row per named run: each episode's average reward per step, each loop fit's
    lowest validation loss, and the share of each action in the last episode."""
    rows = []
    for name, run in runs.items():
        row: dict[str, Any] = {"run": name}
        for i, rewards in enumerate(run.rewards_per_episode()):
            row[f"reward ep {i + 1}"] = round(float(np.mean(rewards)), 3)
        for k, history in enumerate(run.histories):
            row[f"best val fit {k + 1}"] = round(history.best_validation_loss, 4)
        last = run.actions_per_episode()[-1]
        for a, action in enumerate(ACTION_NAMES):
            row[f"% {action} (last ep)"] = round(100 * float(np.mean(last == a)), 1)
        rows.append(row)
    return pd.DataFrame(rows).set_index("run")


def wiring_summary(runs: dict[str, OnlineRun]) -> pd.DataFrame:
    """:func:`variant_summary` of ``runs`` (e.g. Table 8.2's wiring and the 2016 code's)
    with, per episode, the favourite greedy action and its share of the greedy steps and
    the mean predicted Q over all steps (Table 8.5's statistic)."""
    table = variant_summary(runs)
    for name, run in runs.items():
        summary = experience_q_summary(run.experience)
        for episode, rows in summary.groupby("episode"):
            shares = rows.set_index("action")["greedy_share"].astype(float)
            if shares.notna().any():
                table.loc[name, f"greedy favourite ep {episode}"] = (
                    f"{shares.idxmax()} {shares.max():.0%}"
                )
        for episode, mean in episode_mean_q(summary).dropna().items():
            table.loc[name, f"mean Q ep {episode}"] = round(float(mean), 3)
    return table


# ---------------------------------------------------------------------------
# The stand-in dataset
# ---------------------------------------------------------------------------


def make_experience(
    out: Path = EXPERIENCE_DIR,
    budget: str = "quick",
    seed: int = 0,
    *,
    iteration_scale: float | None = None,
    episode_length: int | None = None,
    transport: str = "inprocess",
    torch_threads: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> OnlineRun:
    """Run the loop of Chapter 8 at ``budget`` and write its four episodes to ``out``.

    The run checkpoints into ``<out>.checkpoint`` and resumes from it when called
    again with the same settings; the checkpoint is removed when the data is written.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists; pass --overwrite to replace it")
    overrides = {} if episode_length is None else {"episode_length": episode_length}
    config = experiment_config(
        budget, seed, iteration_scale, transport=transport, torch_threads=torch_threads, **overrides
    )
    checkpoint = out.with_name(out.name + ".checkpoint")
    run = run_online(config, checkpoint, progress=progress)
    command = (
        f"python -m thesis_lib.experiments.chapter8 make-experience --budget {budget} --seed {seed}"
    )
    if iteration_scale is not None:
        command += f" --iteration-scale {iteration_scale}"
    if episode_length is not None:
        command += f" --episode-length {episode_length}"
    write_experience(
        run.experience,
        out,
        generator=(
            "thesis_lib.rcnfq.online on the simulated robot (RobotTrack-v0): Chapter 8's "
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
                    "training_tuples": h.n_train,
                    "best_iteration": h.best_iteration,
                    "best_validation_loss": h.best_validation_loss,
                    "learning_rate": h.hyperparameters["learning_rate"],
                    "full_batch": h.hyperparameters["full_batch"],
                    "target_update_every": h.hyperparameters["target_update_every"],
                }
                for k, h in enumerate(run.histories)
            ],
            "command": command,
        },
    )
    shutil.rmtree(checkpoint, ignore_errors=True)
    return run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m thesis_lib.experiments.chapter8",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    make = sub.add_parser("make-experience", help="generate the stand-in experience tuples")
    make.add_argument("--budget", choices=sorted(RCNFQ), default="quick")
    make.add_argument("--seed", type=int, default=0)
    make.add_argument("--out", type=Path, default=EXPERIENCE_DIR, help=f"default {EXPERIENCE_DIR}")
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
