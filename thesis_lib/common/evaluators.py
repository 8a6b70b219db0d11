"""EVALUATE-FITNESS-PARALLEL's interface (Algorithm 1): an evaluator scores a population.

An evaluator maps a ``(N, D)`` float population matrix to a ``(N,)`` fitness
vector (larger is better). :class:`BatchedEvaluator` wraps a function that
scores the whole matrix at once (the CNN compressor of Section 7.2, vectorised
race cars); :class:`ProcessPoolEvaluator` maps a per-individual function over a
process pool for objectives that cannot batch. A third, on a Dask cluster, is
:class:`thesis_lib.common.dask.DaskEvaluator`. An evaluator whose
``deterministic`` attribute is true promises that a row's fitness depends on that
row alone, which lets the GA score each distinct genome once.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from typing import Any, Protocol, Self

import numpy as np

from thesis_lib.common.worker_pool import WorkerPool


class Evaluator(Protocol):
    """EVALUATE-FITNESS-PARALLEL: ``(N, D)`` float population -> ``(N,)`` fitness.

    An evaluator may set ``deterministic = True`` when a row's fitness depends on
    that row alone; :func:`neuroevolution` then scores each distinct genome once
    (see the module docstring).
    """

    def __call__(self, population: np.ndarray) -> np.ndarray: ...


class BatchedEvaluator:
    """Scores a whole population in one call of ``fn(population) -> fitness``."""

    def __init__(self, fn: Callable[[np.ndarray], Sequence[float] | np.ndarray]) -> None:
        self.fn = fn
        self.deterministic = bool(getattr(fn, "deterministic", False))

    def __call__(self, population: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(population), dtype=np.float64)


class ProcessPoolEvaluator:
    """Maps a per-individual ``fn(vector) -> float`` over a process pool.

    For objectives that cannot be batched. ``fn`` must be picklable (a
    module-level function or a ``functools.partial`` of one), because the
    workers (a :class:`~thesis_lib.common.worker_pool.WorkerPool`) are spawned and
    import it. Each worker runs torch on one thread: the workers share the cores. The pool starts on first use and is shut down
    by :meth:`close`, by leaving a ``with`` block, or when the evaluator is
    garbage collected. A worker that dies raises ``BrokenProcessPool`` instead
    of hanging; ``timeout_s`` bounds one population's evaluation.
    """

    def __init__(
        self,
        fn: Callable[[np.ndarray], float],
        processes: int = 2,
        chunksize: int | None = None,
        timeout_s: float | None = 3600.0,
    ) -> None:
        if processes < 1:
            raise ValueError(f"ProcessPoolEvaluator needs processes >= 1, got {processes}")
        self.fn, self.processes = fn, processes
        self.chunksize, self.timeout_s = chunksize, timeout_s
        self._executor: WorkerPool | None = None

    def _pool(self) -> WorkerPool:
        if self._executor is None:
            self._executor = WorkerPool(self.processes, torch_threads=1)
        return self._executor

    def __call__(self, population: np.ndarray) -> np.ndarray:
        rows = [np.array(row, dtype=np.float64) for row in np.asarray(population)]
        chunk = self.chunksize or max(1, len(rows) // (4 * self.processes))
        results = self._pool().map(self.fn, rows, chunksize=chunk, timeout=self.timeout_s)
        return np.fromiter((float(r) for r in results), dtype=np.float64, count=len(rows))

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # At interpreter shutdown the executor machinery may already be gone.
        with contextlib.suppress(OSError, RuntimeError, AttributeError, TypeError):
            self.close()

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a ProcessPoolEvaluator owns a process pool and cannot be pickled")


def as_evaluator(objective: Evaluator | Callable[[np.ndarray], Any]) -> Evaluator:
    """An :class:`Evaluator` as is; any other callable is taken to be batched."""
    if isinstance(objective, (BatchedEvaluator, ProcessPoolEvaluator)):
        return objective
    if not callable(objective):
        raise TypeError(f"the objective must be callable, got {type(objective).__name__}")
    return BatchedEvaluator(objective)
