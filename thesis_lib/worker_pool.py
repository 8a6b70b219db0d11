"""Worker processes for independent runs: spawned, single-purpose, never orphaned.

Used where runs that do not depend on each other share the cores: the RNN
configuration grid of Section 7.6.2 and the RC-NFQ fits of Chapter 8. Workers
are *spawned* (not forked: torch's thread pools do not survive a fork), die
with their parent (``die_with_parent``), and are terminated, not waited for,
when the parent gives up on them.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from collections.abc import Callable
from typing import Any


def _init_worker(initializer: Callable[[], Any] | None) -> None:
    from environment.lifecycle import die_with_parent

    die_with_parent()  # a killed notebook takes its workers with it
    if initializer is not None:
        initializer()


def spawn_pool(
    workers: int, initializer: Callable[[], Any] | None = None
) -> concurrent.futures.ProcessPoolExecutor:
    """A process pool of ``workers`` spawned processes that die with this one."""
    return concurrent.futures.ProcessPoolExecutor(
        max_workers=int(workers),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
        initargs=(initializer,),
    )


def stop_pool(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Terminate a pool's workers now (the executor itself can only wait for them)."""
    # ProcessPoolExecutor has no public way to reach its processes before Python 3.14.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(timeout=5)


__all__ = ["spawn_pool", "stop_pool"]
