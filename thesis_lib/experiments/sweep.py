"""One GA run per setting: the sweeps of Sections 7.6.1 and 7.6.2.

Notebook 01 runs NEUROEVOLUTION once per mutation probability
(:func:`thesis_lib.experiments.chapter7_cnn.run_mutation_sweep`); notebook 02 once per
(mutation probability, tournament size) (:func:`thesis_lib.experiments.chapter7_rnn.run_configuration_grid`).
Both are the same pattern, kept here, and :func:`run_sweep` is the one place that
chooses where the runs go (this process, worker processes, or a Dask cluster):

* :func:`plan_runs` -- one :class:`SweepRun` per setting: the hyperparameters with
  the setting applied, a seed derived from the sweep's seed and the run's index
  (``sub_seed(seed, index)``, so every run is reproducible on its own), and a
  checkpoint file name;
* :func:`run_sequentially` -- the runs one after another, each resuming from its
  checkpoint;
* :func:`run_in_workers` -- the runs side by side in spawned worker processes
  (:class:`WorkerPool`), each writing its checkpoint, with one progress bar read
  from those checkpoints in this process;
* :func:`run_on_client` -- the same worker function, one task per run, on a Dask
  cluster (:mod:`thesis_lib.common.dask`); each task returns its run's result.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import tempfile
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from thesis_lib.common.dask import (
    RUN_TIMEOUT_S,
    connect,
    dashboard_link,
    scatter_once,
    task_key,
    wait_for,
)
from thesis_lib.common.seeding import sub_seed
from thesis_lib.common.worker_pool import WorkerPool
from thesis_lib.neuroevolution.checkpoints import checkpoint_progress
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep."""

    key: Hashable
    """The setting, as the sweep's result is indexed (e.g. ``0.2`` or ``(0.2, 10)``)."""
    hyperparameters: NeuroevolutionHyperparameters
    """The sweep's hyperparameters with this setting and this run's seed."""
    checkpoint_name: str
    """File name of the run's checkpoint inside the sweep's checkpoint folder."""
    description: str
    """What the run's progress bar says (e.g. ``"mutpb 0.20"``)."""
    label: str
    """Its short name in a bar over all runs (e.g. ``"0.20/10"``)."""


def plan_runs(
    hyperparameters: NeuroevolutionHyperparameters,
    settings: Sequence[tuple[Hashable, Mapping[str, Any]]],
    seed: int,
    checkpoint_name: Callable[[Hashable], str],
    description: Callable[[Hashable], str],
    label: Callable[[Hashable], str] = str,
) -> list[SweepRun]:
    """One :class:`SweepRun` per ``(key, hyperparameter changes)``; run ``i`` gets seed
    ``sub_seed(seed, i)``."""
    return [
        SweepRun(
            key,
            hyperparameters.replace(**changes, seed=sub_seed(seed, index)),
            checkpoint_name(key),
            description(key),
            label(key),
        )
        for index, (key, changes) in enumerate(settings)
    ]


RunOne = Callable[["SweepRun", Path | None], Any]
"""``run_one(run, checkpoint path or None)`` -> the run's result, in this process."""


def run_sweep(
    runs: Sequence[SweepRun],
    worker: Callable[..., Any],
    worker_args: Sequence[Any],
    *,
    checkpoint_dir: str | Path | None,
    progress: bool,
    bar_description: str,
    workers: int = 1,
    scheduler: Any = None,
    run_here: RunOne | None = None,
    read_back: RunOne | None = None,
) -> dict[Hashable, Any]:
    """``{run.key: result}`` for every run: the one local / worker processes / Dask choice.

    ``worker(*worker_args, run.hyperparameters, checkpoint, run.description)`` runs one
    run, resuming from its checkpoint, and must be a picklable module-level function.

    * ``scheduler`` (:func:`thesis_lib.common.dask.connect`): every run one task on a
      Dask cluster (:func:`run_on_client`); ``workers`` is unused.
    * ``workers > 1`` (and more than one run): that many runs at once in spawned
      processes (:func:`run_in_workers`), each writing its checkpoint (into a temporary
      folder when ``checkpoint_dir`` is None); the finished runs are then read back here
      with ``read_back`` (default ``run_here``), which finds them complete.
    * otherwise one after another here, with ``run_here`` (default: ``worker``).

    A run is the same computation wherever it runs (its own seed, its own checkpoint), so
    the results do not depend on the choice.
    """
    if int(workers) < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")

    def in_process(run: SweepRun, checkpoint: Path | None) -> Any:
        return worker(*worker_args, run.hyperparameters, checkpoint, run.description)

    run_here = run_here or in_process
    if scheduler is not None:
        folder = None if checkpoint_dir is None else Path(checkpoint_dir).resolve()
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        with connect(scheduler) as client:
            return run_on_client(
                client, runs, worker, worker_args, folder, progress, bar_description
            )
    if int(workers) == 1 or len(runs) == 1:
        return run_sequentially(runs, run_here, checkpoint_dir)
    with contextlib.ExitStack() as stack:
        if checkpoint_dir is None:
            checkpoint_dir = stack.enter_context(tempfile.TemporaryDirectory())
        folder = Path(checkpoint_dir)
        folder.mkdir(parents=True, exist_ok=True)
        run_in_workers(runs, worker, worker_args, folder, workers, progress, bar_description)
        return run_sequentially(runs, read_back or run_here, folder)


def run_sequentially(
    runs: Sequence[SweepRun],
    run_one: Callable[[SweepRun, Path | None], Any],
    checkpoint_dir: str | Path | None,
) -> dict[Hashable, Any]:
    """``{run.key: run_one(run, checkpoint path or None)}``, one run after another."""
    return {
        run.key: run_one(
            run, None if checkpoint_dir is None else Path(checkpoint_dir) / run.checkpoint_name
        )
        for run in runs
    }


def run_in_workers(
    runs: Sequence[SweepRun],
    worker: Callable[..., None],
    worker_args: Sequence[Any],
    folder: Path,
    workers: int,
    progress: bool,
    bar_description: str,
) -> None:
    """Run ``worker(*worker_args, run.hyperparameters, checkpoint, run.description)`` for
    every run in ``workers`` spawned processes; returns when all have finished.

    Each worker writes its run's checkpoint into ``folder``; read the results back
    from there. A worker's error (or ``BrokenProcessPool``) is raised here, and an
    error or an interrupt stops the other runs at once (their checkpoints let a
    re-run resume)."""
    with WorkerPool(min(int(workers), len(runs))) as pool:
        futures = [
            pool.submit(
                worker,
                *worker_args,
                run.hyperparameters,
                str(folder / run.checkpoint_name),
                run.description,
            )
            for run in runs
        ]
        try:
            _watch(futures, folder, runs, progress, bar_description)
            for future in futures:
                future.result()  # re-raises a worker's error (or BrokenProcessPool)
        except BaseException:
            pool.terminate_workers()
            raise
        pool.shutdown()


def _watch(futures, folder: Path, runs, progress: bool, description: str, poll_s: float = 5.0):
    """Wait for the workers; with ``progress``, one bar over all their generations.

    The bar is read from the runs' checkpoints (``checkpoint_progress``), so it
    shows in this process (a notebook's output) what the workers are doing.
    """
    with tqdm(disable=not progress) as bar:
        show = _progress_bar(bar, folder, runs, description)
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(
                pending, timeout=poll_s, return_when=concurrent.futures.FIRST_EXCEPTION
            )
            if any(f.exception() is not None for f in done):
                return  # the caller's future.result() raises it
            show()


def _progress_bar(bar, folder: Path | None, runs, description: str, note: str = ""):
    """A function that redraws ``bar`` from the runs' checkpoints in ``folder`` (the
    generations done, each run's generation and best fitness; ``note`` first)."""
    generations = [run.hyperparameters.generations for run in runs]
    bar.total, bar.desc = sum(generations), description
    checkpoints = [None if folder is None else folder / run.checkpoint_name for run in runs]

    def show() -> None:
        seen = [None if c is None else checkpoint_progress(c) for c in checkpoints]
        bar.n = sum(min(s[0], g) for s, g in zip(seen, generations) if s)
        bar.set_postfix_str(
            "  ".join(
                [note]
                + [
                    f"{run.label}: gen {s[0]} max {s[1].get('max', float('nan')):.1f}"
                    for s, run in zip(seen, runs)
                    if s
                ]
            ).strip()
        )
        bar.refresh()

    return show


def run_on_client(
    client: Any,
    runs: Sequence[SweepRun],
    worker: Callable[..., Any],
    worker_args: Sequence[Any],
    folder: Path | None,
    progress: bool,
    bar_description: str,
) -> dict[Hashable, Any]:
    """``{run.key: worker(*worker_args, run.hyperparameters, checkpoint, run.description)}``
    with every run one task on the Dask ``client``.

    ``worker_args`` (e.g. the frozen CNN and the race config) are scattered to the
    workers once. With ``folder`` each run checkpoints to ``folder/<checkpoint_name>``
    on the worker that runs it (the same path on every host: a shared folder, or a
    single machine), so a run Dask reschedules after a worker died resumes there, and
    the bar shows each run's generation; without it, runs write no checkpoint. The
    results come back as the tasks' return values, so they need no shared folder.
    """

    shared = [scatter_once(client, arg) for arg in worker_args]
    futures = [
        client.submit(
            worker,
            *shared,
            run.hyperparameters,
            None if folder is None else str(folder / run.checkpoint_name),
            run.description,
            pure=False,
            key=task_key(f"run-{run.label}"),
        )
        for run in runs
    ]
    link = dashboard_link(client)
    with tqdm(disable=not progress) as bar:
        show = _progress_bar(
            bar, folder, runs, bar_description, f"dashboard {link}" if link else ""
        )
        try:
            results = wait_for(
                futures, client, timeout_s=RUN_TIMEOUT_S, what=bar_description, on_poll=show
            )
        except BaseException:
            client.cancel(futures)  # stop the other runs; their checkpoints let a re-run resume
            raise
        show()
    return {run.key: result for run, result in zip(runs, results)}
