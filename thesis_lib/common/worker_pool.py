"""Worker processes for independent runs: spawned, never orphaned, stoppable at once.

The kit's one process pool. Used where runs that do not depend on each other share
the cores: the GA sweeps of Sections 7.6.1 and 7.6.2 (``thesis_lib.experiments.sweep``),
the RC-NFQ fits of Chapter 8 (``thesis_lib.rcnfq.jobs``) and a per-individual
objective's evaluations (:class:`~thesis_lib.common.evaluators.ProcessPoolEvaluator`). Workers are *spawned* (not forked: torch's thread pools
do not survive a fork), die with their parent (``die_with_parent``), and are
terminated, not waited for, when the parent gives up on them.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing

import torch

from environment.plumbing.lifecycle import die_with_parent


def _start_worker(torch_threads: int | None) -> None:
    die_with_parent()  # a killed notebook takes its workers with it
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)


class WorkerPool(concurrent.futures.ProcessPoolExecutor):
    """A spawned process pool whose workers die with this process, and that can also
    stop its workers now (Python 3.14 adds this to the standard executor as
    ``terminate_workers``; 3.11's can only wait for them)."""

    def __init__(self, max_workers: int, torch_threads: int | None = None) -> None:
        """``torch_threads`` sets each worker's intra-op threads (None: torch's default)."""
        super().__init__(
            max_workers=int(max_workers),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(torch_threads,),
        )

    def terminate_workers(self) -> None:
        """Cancel what has not started and terminate the running workers."""
        processes = list((self._processes or {}).values())
        self.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=5)


__all__ = ["WorkerPool"]
