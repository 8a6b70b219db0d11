"""RC-NFQ fits as jobs: inputs and outputs are files, so any process can run them.

Chapter 8 runs many fits that do not depend on each other (the Figure 8.2 sweep, the
other batch mode of Figures 8.3 and 8.4, Figure 8.7). A :class:`FitJob` names one:
the agent file it starts from, the episode folders it fits, its hyperparameters
and seed, and the folder it writes ``history.json`` and ``agent.pt`` to.
:class:`FitRunner` runs jobs in this process, side by side in spawned worker
processes (``thesis_lib.common.worker_pool``), or as tasks on a Dask cluster
(``client``, :mod:`thesis_lib.common.dask`), and shows one progress bar over
all of them, read from the progress files the workers write. On a cluster of
several machines a job's folders must be visible at the same path on every
host (a shared folder): its inputs and outputs are files. Because a job reads its
inputs from files and seeds torch from its own seed, its numbers do not depend on
which process runs it or what ran before; a finished job is read back, not rerun.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import shutil
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import torch
from tqdm import tqdm

from thesis_lib.common.dask import RUN_TIMEOUT_S, task_key, wait_for
from thesis_lib.common.files import atomic_write_json
from thesis_lib.common.worker_pool import WorkerPool
from thesis_lib.data.episodes import Episode, ExperienceSet
from thesis_lib.data.kit_format import load_experience
from thesis_lib.rcnfq.fit import FittedQ
from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters


@dataclass(frozen=True)
class FitJob:
    """One fit: start from ``start_agent``, fit the episodes in ``episode_dirs``
    (each cut to ``max_steps``), write ``folder/history.json`` and ``folder/agent.pt``."""

    name: str
    start_agent: str
    episode_dirs: tuple[str, ...]
    hyperparameters: RCNFQHyperparameters
    seed: int
    folder: str
    torch_threads: int | None = 1
    max_steps: int | None = None

    @property
    def history_path(self) -> Path:
        return Path(self.folder) / "history.json"

    @property
    def agent_path(self) -> Path:
        return Path(self.folder) / "agent.pt"

    def done(self) -> bool:
        return self.history_path.exists()


def run_fit_job(job: FitJob, progress: bool = False) -> FitHistory:
    """Run ``job`` (in this process or a worker); a finished job is read back, not rerun."""
    if job.done():
        history = FitHistory.from_dict(json.loads(job.history_path.read_text()))
        if history.hyperparameters != job.hyperparameters.to_dict():
            raise ValueError(
                f"{job.history_path} was made with other hyperparameters:\n  "
                f"{history.hyperparameters}\n  not {job.hyperparameters.to_dict()}\n"
                "delete that folder to fit again"
            )
        return history
    agent = FittedQ.load(job.start_agent, job.hyperparameters.device)
    data = ExperienceSet()
    for directory in job.episode_dirs:
        data.append(load_experience(directory))
    if job.max_steps is not None:
        data = first_steps(data, job.max_steps)
    threads = torch.get_num_threads()
    torch.set_num_threads(job.torch_threads or threads)
    torch.manual_seed(job.seed)
    folder = Path(job.folder)
    try:
        history = agent.fit(
            data,
            hyperparameters=job.hyperparameters,
            checkpoint_dir=folder / "checkpoint",
            progress=progress,
            on_iteration=_ProgressFile(_progress_path(job)),
        )
    finally:
        torch.set_num_threads(threads)
    agent.save(job.agent_path)
    atomic_write_json(job.history_path, history.to_dict())  # last: its existence means "done"
    shutil.rmtree(folder / "checkpoint", ignore_errors=True)
    return history


class _ProgressFile:
    """Writes a fit's iteration count, last validation loss and process id for the parent's
    progress bar (and for a user who wants to know which worker runs which fit)."""

    def __init__(self, path: Path, every: int = 10) -> None:
        self.path, self.every = path, every

    def __call__(self, iteration: int, history: FitHistory) -> None:
        if iteration % self.every == 0:
            atomic_write_json(
                self.path,
                {
                    "iterations": history.iterations_done,
                    "val": history.validation_loss[-1],
                    "pid": os.getpid(),  # which process runs the fit
                },
            )


class FitRunner:
    """Runs :class:`FitJob` s: in this process (``workers=1``), side by side in
    ``workers`` spawned processes, or, given a Dask ``client``, as tasks on its
    cluster (``workers`` unused). A process-pool worker that dies raises
    ``BrokenProcessPool`` from :meth:`result` instead of hanging; leaving the
    ``with`` block on an error terminates the other workers (cancels the other tasks).
    A Dask worker that dies has its fit rescheduled by Dask, which resumes from the
    fit's checkpoint; a cluster left without workers raises
    :class:`~thesis_lib.common.dask.NoWorkersError`."""

    def __init__(self, workers: int = 1, progress: bool = True, client: Any = None) -> None:
        if int(workers) < 1:
            raise ValueError(f"workers = {workers}: must be >= 1")
        self.workers = int(workers)
        self.progress = progress
        self.client = client
        self._pool: WorkerPool | None = None
        self._jobs: dict[Any, FitJob] = {}
        self._bar: Any = None

    def __enter__(self) -> Self:
        if self.workers > 1:
            self._pool = WorkerPool(self.workers)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._bar is not None:
            self._bar.close()
        if self.client is not None and exc_type is not None:
            self.client.cancel([f for f in self._jobs if not f.done()])
        if self._pool is None:
            return
        if exc_type is not None:
            self._pool.terminate_workers()  # stop the other fits now; a rerun resumes them
        else:
            self._pool.shutdown()

    def submit(self, job: FitJob) -> Any:
        if self.client is not None and not job.done():
            _progress_path(job).unlink(missing_ok=True)
            future = self.client.submit(
                run_fit_job, job, pure=False, key=task_key(f"fit-{job.name}")
            )
        elif self._pool is None or job.done():
            future: concurrent.futures.Future = concurrent.futures.Future()
            future.set_result(run_fit_job(job, self.progress and not job.done()))
        else:
            _progress_path(job).unlink(missing_ok=True)  # a crashed run's file names a dead pid
            future = self._pool.submit(run_fit_job, job)
        self._jobs[future] = job
        return future

    def result(self, future: Any, poll_s: float = 2.0) -> FitHistory:
        """Wait for ``future``, showing every running job's progress meanwhile."""
        if self.client is not None and not isinstance(future, concurrent.futures.Future):
            job = self._jobs[future]
            (history,) = wait_for(
                [future],
                self.client,
                timeout_s=RUN_TIMEOUT_S,
                what=f"fit {job.name!r}",
                on_poll=self._show,
            )
            self._show()
            return history
        while not future.done():
            concurrent.futures.wait([future], timeout=poll_s)
            self._check_workers()
            self._show()
        self._show()
        return future.result()

    def _check_workers(self) -> None:
        """Raise if the process running a job has died.

        The executor notices a dead worker by itself most of the time, but not always:
        a worker killed at the wrong moment was seen to leave the pool waiting for it
        forever. Each job's progress file names its process, so this looks directly.
        """
        for future, job in self._jobs.items():
            if future.done():
                continue
            with contextlib.suppress(OSError, ValueError, KeyError):
                pid = int(json.loads(_progress_path(job).read_text())["pid"])
                if not _alive(pid):
                    raise BrokenProcessPool(
                        f"the worker process {pid} running fit {job.name!r} died; its last "
                        f"checkpoint is in {job.folder} and a rerun resumes from it"
                    )

    def _show(self) -> None:
        if not self.progress or (self._pool is None and self.client is None):
            return
        total = sum(job.hyperparameters.iterations for job in self._jobs.values())
        done, running = 0, []
        for future, job in self._jobs.items():
            if future.done():
                done += job.hyperparameters.iterations
                continue
            with contextlib.suppress(OSError, ValueError):
                state = json.loads(_progress_path(job).read_text())
                done += state["iterations"]
                running.append(f"{job.name} {state['iterations']} val {state['val']:.3f}")
        if self._bar is None:
            self._bar = tqdm(total=total, desc="RC-NFQ fits (iterations)")
        self._bar.total = total
        self._bar.n = done
        self._bar.set_postfix_str("; ".join(running))
        self._bar.refresh()


def first_steps(experience: ExperienceSet, max_steps: int) -> ExperienceSet:
    """Each episode of ``experience`` cut to its first ``max_steps`` steps (a small
    subset for quick sweeps; the validation split stays the last 10% of the result)."""
    episodes = [
        Episode(
            frames=e.frames[: max_steps + 1],
            actions=e.actions[:max_steps],
            rewards=e.rewards[:max_steps],
            epsilon=None if e.epsilon is None else e.epsilon[:max_steps],
            q_predicted=None if e.q_predicted is None else e.q_predicted[:max_steps],
            q_taken=None if e.q_taken is None else e.q_taken[:max_steps],
            source=e.source,
        )
        for e in experience.episodes
    ]
    return ExperienceSet(episodes, pixel_scaling=experience.pixel_scaling)


def _progress_path(job: FitJob) -> Path:
    return Path(job.folder) / "progress.json"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    stat = Path(f"/proc/{pid}/stat")
    if stat.exists():  # Linux: the state letter follows the command name in parentheses
        with contextlib.suppress(OSError, IndexError):
            return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"
    return True


__all__ = ["FitJob", "FitRunner", "first_steps", "run_fit_job"]
