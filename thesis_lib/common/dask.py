"""EVALUATE-FITNESS-PARALLEL (Algorithm 1, Section 4.2) and independent runs on Dask.

The thesis spread one generation's fitness over 12 cores. This module spreads it
over the workers of a ``dask.distributed`` cluster, one machine or several:

* :func:`connect` -- the ``scheduler`` knob of the library's entry points and of
  notebooks 01-03: ``None`` (no Dask: today's local behaviour), ``"local"`` (a
  :class:`~distributed.LocalCluster` of one single-thread worker process per core,
  bound to 127.0.0.1), an address such as ``"tcp://host:8786"`` (a running
  cluster), or a :class:`~distributed.Client` the caller already holds.
* :class:`DaskEvaluator` -- Algorithm 1's :class:`~thesis_lib.common.evaluators.Evaluator`
  on a cluster. A population is cut into contiguous chunks (one or more per
  worker); each chunk is scored on a worker by the SAME batched objective the
  in-process path uses, which the caller passes in (for Algorithm 2
  :class:`~thesis_lib.policy_search.controller.BatchedPolicyEvaluator`, one ``RaceBatch`` of
  its share; for the compressor
  :class:`~thesis_lib.neuroevolution.compressor.CompressorObjective`, the stacked CNN), and
  the fitness is gathered back in row order. This module knows no objective. The objective (the
  frozen CNN and the race config, or the 40 training images) is scattered to every
  worker once, when the evaluator is made; each generation sends only the
  population's rows and receives only their fitness.
* :func:`wait_for` -- the one waiting loop everything here uses: bounded by a
  timeout, and failing with :class:`NoWorkersError` when the cluster has had no
  worker for ``no_workers_grace_s``.

Why chunked fitness is bit-identical to the in-process evaluator: a candidate's
race depends only on its own car (the physics is per car) and on its frames'
CNN features, which the policy forward computes batch-invariantly
(:mod:`thesis_lib.neuroevolution.policy_forward`); the compressor's fitness of one
individual is computed from its own stacked network only. So a row's fitness
does not depend on which rows share its chunk, nor on how many workers there
are. ``tests/test_dask_evaluation.py`` checks it bit for bit.

Faults. A worker that dies mid-generation loses its chunks; the scheduler
reschedules them on the workers that are left (or on the worker its nanny
restarts) and the generation completes with the same fitness, since a chunk's
fitness is a pure function of its rows. When no worker is left for
``no_workers_grace_s`` seconds, :class:`NoWorkersError` says so; the GA's
checkpoint (:func:`~thesis_lib.neuroevolution.ga.neuroevolution` writes one after every
generation) keeps the last full generation, and ``resume=True`` continues from it.

Decisions of this kit:

* ``dask`` and ``distributed`` are core dependencies pinned in ``pyproject.toml``
  (about 25 MB of pure Python beside torch's gigabytes), so ``make venv`` sets up
  every host of a cluster and ``make test`` runs these tests from a fresh clone.
  They are imported only when a scheduler is used.
* Workers unpickle what they are sent and run it: a cluster must be on a
  trusted network, or use Dask's TLS security options (README, "Several
  machines"). This module never unpickles anything itself; "local" binds the
  scheduler, the workers and the dashboard to 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, Self

import numpy as np

from thesis_lib.common.evaluators import BatchedEvaluator

if TYPE_CHECKING:
    from distributed import Client, Future

CONNECT_TIMEOUT_S = 30.0
"""Seconds to reach a scheduler (or to start a local cluster) before giving up."""
GENERATION_TIMEOUT_S = 6 * 3600.0
"""Upper bound on one generation's evaluation on the cluster."""
RUN_TIMEOUT_S = 7 * 24 * 3600.0
"""Upper bound on one independent run (a GA run, an RC-NFQ fit) on the cluster."""
NO_WORKERS_GRACE_S = 60.0
"""Seconds the cluster may have no worker at all (e.g. while nannies restart killed
workers) before the wait fails with :class:`NoWorkersError`."""
POLL_S = 0.5
"""How often a wait looks at the cluster's workers (and a progress bar is redrawn)."""


class NoWorkersError(RuntimeError):
    """The Dask cluster has had no worker for longer than the grace period."""


class LostDataError(RuntimeError):
    """A task was cancelled because data scattered to the workers was lost with them."""


def _distributed():
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - a core dependency
        raise ImportError(
            "scheduler= needs the packages dask and distributed (pinned in pyproject.toml); "
            "run `make venv` to install them"
        ) from exc
    return distributed


@contextlib.contextmanager
def connect(
    scheduler: str | Client | None,
    *,
    n_workers: int | None = None,
    timeout_s: float = CONNECT_TIMEOUT_S,
) -> Iterator[Client | None]:
    """A Dask client for ``scheduler`` for the length of a ``with`` block.

    ``None`` yields None (run locally, without Dask). ``"local"`` starts a
    ``LocalCluster`` of ``n_workers`` (default: one per core) single-thread worker
    processes, scheduler, workers and dashboard bound to 127.0.0.1, and closes it
    (workers included) at the end. An address (``"tcp://host:8786"``, ``"tls://..."``)
    connects to a running cluster and closes only the connection. A ``Client`` is
    used as it is and left open (its owner closes it).
    """
    if scheduler is None:
        yield None
        return
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    if not isinstance(scheduler, str):
        raise TypeError(
            f"scheduler must be None, 'local', an address like 'tcp://host:8786' or a "
            f"distributed.Client; got {type(scheduler).__name__}"
        )
    if scheduler == "local":
        workers = int(n_workers or os.cpu_count() or 1)
        with (
            distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                scheduler_port=0,
                dashboard_address="127.0.0.1:0",
                timeout=timeout_s,
            ) as cluster,
            distributed.Client(cluster, timeout=timeout_s) as client,
        ):
            client.wait_for_workers(workers, timeout=timeout_s)
            yield client
        return
    if "://" not in scheduler:
        raise ValueError(
            f"scheduler = {scheduler!r}: give None, 'local' or a scheduler address with its "
            "protocol, e.g. 'tcp://host:8786' (the address `dask scheduler` prints)"
        )
    try:
        client = distributed.Client(scheduler, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise ConnectionError(
            f"no Dask scheduler answered at {scheduler} within {timeout_s:g} s; start one with "
            "`dask scheduler` on that host (README, 'Several machines')"
        ) from exc
    with client:
        yield client


def dashboard_link(client: Client | None) -> str | None:
    """The Dask dashboard's address, or None when there is no client or no dashboard
    (the dashboard needs ``bokeh``, which the kit does not install)."""
    if client is None:
        return None
    with contextlib.suppress(Exception):
        if "dashboard" in client.scheduler_info(n_workers=0).get("services", {}):
            return client.dashboard_link
    return None


def n_workers(client: Client) -> int:
    """Workers the scheduler knows now (one round trip to the scheduler)."""
    return len(client.nthreads())


def wait_for(
    futures: Sequence[Future],
    client: Client,
    *,
    timeout_s: float,
    no_workers_grace_s: float = NO_WORKERS_GRACE_S,
    what: str = "the tasks",
    on_poll: Callable[[], None] | None = None,
) -> list[Any]:
    """The results of ``futures``, in order, waiting at most ``timeout_s`` in all.

    While waiting it checks that the cluster has workers: a task on a worker that
    dies is rescheduled by Dask, but with no worker at all nothing runs, and after
    ``no_workers_grace_s`` this raises :class:`NoWorkersError`. A task that killed
    its workers several times (``distributed.scheduler.allowed-failures``) raises
    ``RuntimeError`` naming it. ``on_poll`` is called every :data:`POLL_S` (a
    progress bar).
    """
    distributed = _distributed()
    from distributed.scheduler import KilledWorker

    started = time.monotonic()
    workerless_since: float | None = None
    results = []
    for future in futures:
        while True:
            try:
                results.append(future.result(timeout=POLL_S))
                break
            except distributed.TimeoutError:
                pass
            except KilledWorker as exc:
                raise RuntimeError(
                    f"{what}: a task was running on workers that died repeatedly ({exc}); it is "
                    "likely to crash every worker (out of memory?). Look at the workers' logs"
                ) from exc
            except distributed.CancelledError as exc:
                # Data scattered to the workers is lost when every worker holding it is gone.
                await_workers(client, no_workers_grace_s, what)
                raise LostDataError(
                    f"{what}: a task was cancelled ({exc}); the data it needed was lost with the "
                    "workers that held it"
                ) from exc
            now = time.monotonic()
            if now - started > timeout_s:
                raise TimeoutError(
                    f"{what} did not finish within {timeout_s:g} s on the Dask cluster "
                    f"{client.scheduler.address}"
                )
            if n_workers(client):
                workerless_since = None
            else:
                workerless_since = workerless_since or now
                if now - workerless_since > no_workers_grace_s:
                    raise _no_workers(client, no_workers_grace_s, what)
            if on_poll is not None:
                on_poll()
    return results


def await_workers(client: Client, grace_s: float, what: str) -> None:
    """Return once the cluster has a worker; :class:`NoWorkersError` after ``grace_s``."""
    deadline = time.monotonic() + grace_s
    while not n_workers(client):
        if time.monotonic() > deadline:
            raise _no_workers(client, grace_s, what)
        time.sleep(min(POLL_S, grace_s))


def _no_workers(client: Client, grace_s: float, what: str) -> NoWorkersError:
    return NoWorkersError(
        f"the Dask cluster {client.scheduler.address} has had no worker for {grace_s:g} s, so "
        f"{what} cannot finish; start workers (`dask worker ADDRESS --nthreads 1`) and run "
        "again. A GA run's checkpoint keeps its last full generation (resume=True continues "
        "from it)"
    )


def busy_worker(client: Client, futures: Sequence[Future], timeout_s: float = 120.0) -> str:
    """The address of a worker running one of ``futures`` (to kill it in a test or a
    benchmark of fault handling); ``TimeoutError`` if none starts within ``timeout_s``."""
    keys = {f.key for f in futures}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for address, running in client.processing().items():
            if keys & set(running):
                return address
        time.sleep(0.05)
    raise TimeoutError(f"no worker started any of {len(keys)} tasks within {timeout_s:g} s")


def scatter_once(client: Client, value: Any) -> Future:
    """``value`` copied to every worker now; tasks given the returned future read it
    there instead of receiving it with every task."""
    return client.scatter([value], broadcast=True, hash=False)[0]


def task_key(prefix: str) -> str:
    """A key that names the task on the dashboard and is unique to this submission."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def _score(objective: Callable[[np.ndarray], Any], rows: np.ndarray) -> np.ndarray:
    """One chunk's fitness on a worker: the batched objective itself, as in-process."""
    return np.asarray(objective(rows), dtype=np.float64)


class DaskEvaluator(BatchedEvaluator):
    """EVALUATE-FITNESS-PARALLEL of Algorithm 1 on a Dask cluster: ``(N, D) -> (N,)``.

    ``objective`` is a picklable batched objective whose fitness of a row depends
    on that row only (Algorithm 2's
    :class:`~thesis_lib.policy_search.controller.BatchedPolicyEvaluator`, the compressor's
    :class:`~thesis_lib.neuroevolution.compressor.CompressorObjective`). It is
    scattered to every worker once, here. A call cuts the population into
    ``chunks_per_worker`` contiguous chunks per worker (as the workers are when
    the generation starts, at most one row per chunk), scores them on the
    workers and returns the fitness in row order, bit-identical to
    ``objective(population)`` in this process. :meth:`submit` and :meth:`gather`
    are the two halves of a call.
    """

    def __init__(
        self,
        client: Client,
        objective: Callable[[np.ndarray], Any],
        *,
        chunks_per_worker: int = 1,
        timeout_s: float = GENERATION_TIMEOUT_S,
        no_workers_grace_s: float = NO_WORKERS_GRACE_S,
    ) -> None:
        if int(chunks_per_worker) < 1:
            raise ValueError(f"chunks_per_worker = {chunks_per_worker}: must be >= 1")
        super().__init__(self._evaluate)
        self.client = client
        self.objective = objective
        self.deterministic = bool(getattr(objective, "deterministic", False))
        """As the objective's: lets :func:`~thesis_lib.neuroevolution.ga.neuroevolution` score
        each distinct genome once."""
        self.chunks_per_worker = int(chunks_per_worker)
        self.timeout_s, self.no_workers_grace_s = timeout_s, no_workers_grace_s
        self._shared = scatter_once(client, objective)
        self.dashboard_link = dashboard_link(client)
        """Shown in the GA's progress bar while a run is in progress."""
        self.generations_submitted = 0

    def chunks(self, n_rows: int) -> list[slice]:
        """The row ranges of one generation of ``n_rows``, one task each."""
        count = max(1, min(n_rows, max(1, n_workers(self.client)) * self.chunks_per_worker))
        bounds = np.linspace(0, n_rows, count + 1).round().astype(int)
        return [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]

    def submit(self, population: np.ndarray) -> list[Future]:
        """Send the chunks of ``population`` to the workers; returns their futures."""
        rows = np.ascontiguousarray(population, dtype=np.float64)
        if rows.ndim != 2:
            raise ValueError(f"a population is a (N, D) matrix, got shape {rows.shape}")
        if self._shared.status != "finished":  # lost with every worker that held a copy
            await_workers(self.client, self.no_workers_grace_s, "the next generation")
            self._shared = scatter_once(self.client, self.objective)
        self.generations_submitted += 1
        prefix = f"fitness-generation{self.generations_submitted}"
        return [
            self.client.submit(_score, self._shared, rows[part], pure=False, key=task_key(prefix))
            for part in self.chunks(rows.shape[0])
        ]

    def gather(self, futures: Sequence[Future]) -> np.ndarray:
        """The fitness of :meth:`submit`'s chunks, concatenated in row order."""
        parts = wait_for(
            futures,
            self.client,
            timeout_s=self.timeout_s,
            no_workers_grace_s=self.no_workers_grace_s,
            what=f"generation {self.generations_submitted}'s fitness",
        )
        return np.concatenate(parts) if parts else np.zeros(0)

    def _evaluate(self, population: np.ndarray) -> np.ndarray:
        try:
            return self.gather(self.submit(population))
        except LostDataError:  # every worker was replaced mid-generation: scatter again, once
            return self.gather(self.submit(population))

    def close(self) -> None:
        """Let the workers drop the scattered objective."""
        with contextlib.suppress(Exception):
            self._shared.release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a DaskEvaluator holds a Dask client and cannot be pickled")


__all__ = [
    "DaskEvaluator",
    "LostDataError",
    "NoWorkersError",
    "await_workers",
    "busy_worker",
    "connect",
    "dashboard_link",
    "scatter_once",
    "task_key",
    "wait_for",
]
