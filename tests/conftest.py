"""Suite-wide settings for `make test`, which runs pytest on one xdist worker per core.

* One torch/OpenMP/MKL thread per worker (unless the caller set a count): two workers of
  two threads each on two cores wait on each other's spinning threads. Every result the
  kit claims is the same for any thread count (``tests/test_row_invariance.py``).
* The tests marked ``long_running`` (minutes each: the quick notebook run, the exercise
  solutions, the dispatch-level subprocesses) are collected first, so that xdist starts
  them first and the workers finish together instead of one waiting on the last of them.
"""

from __future__ import annotations

import os

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    for variable in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")


def pytest_configure(config) -> None:
    if os.environ.get("PYTEST_XDIST_WORKER") and os.environ["OMP_NUM_THREADS"] == "1":
        import torch

        torch.set_num_threads(1)


def _seconds(item) -> float:
    """The ``long_running(seconds=...)`` a test declares (measured under `make test`), or 0."""
    mark = item.get_closest_marker("long_running")
    if mark is None:
        return 0.0
    seconds = mark.kwargs.get("seconds")
    if seconds is None and hasattr(item, "callspec") and "path" in item.callspec.params:
        seconds = SOLUTION_SECONDS.get(item.callspec.params["path"].name)
    return float(seconds or 60)


SOLUTION_SECONDS = {
    "00_environments_solutions.ipynb": 27,
    "01_cnn_compressor_evolution_solutions.ipynb": 54,
    "02_rnn_controller_evolution_solutions.ipynb": 35,
    "03_rcnfq_solutions.ipynb": 114,
}
"""Seconds each exercise-solution notebook took under `make test` on 2 cores (2026-12-17, fresh clone of 846df27)."""


def pytest_collection_modifyitems(items) -> None:
    """Longest first; but the shortest long test second, because xdist (``--maxschedchunk
    1``) queues each worker's second test behind its first: the first worker then runs the
    longest test and a short one while the other takes the next two."""
    long = sorted((i for i in items if _seconds(i) > 0), key=_seconds, reverse=True)
    if len(long) > 2:
        long.insert(1, long.pop())
    rest = [i for i in items if _seconds(i) == 0]
    items[:] = long + rest


@pytest.fixture(scope="module")
def textured_frames():
    """192 frames with structure (smooth gradients plus noise), 64x64 as the CNN's floats
    (``x / 255``): input for the compressor forwards' tests."""
    import numpy as np  # here, not at the top: torch must not load before the thread count is set

    from thesis_lib.networks import images_to_tensor

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:64, 0:64]
    base = np.stack([(np.sin(xx / (3 + k % 7) + yy / (5 + k % 5)) + 1) * 100 for k in range(192)])
    raw = np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)
    return images_to_tensor(raw)


@pytest.fixture(scope="module")
def biased_cnn():
    """A seeded CNNCompressor whose biases are off zero, so that every path of a forward (the
    final ReLU's zeros among them) is exercised."""
    import torch

    from thesis_lib.networks import CNNCompressor

    torch.manual_seed(11)
    model = CNNCompressor()
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() == 1:
                p.uniform_(-0.1, 0.1)
    return model
