"""Per-row invariance, the property the fitness memo and every parallel evaluator rely on.

A candidate's fitness must depend on its own genes alone: not on how many other
candidates share its race batch, where in the batch it sits, how the population
is chunked, or which worker scores it (thesis_lib.common.cpu says why this is kept
apart from agreement across CPUs). A car's race is chaotic, so one flipped bit
in one pixel is a different fitness hundreds of steps later: every comparison
here is bit for bit.

The tests marked ``invariance`` (here and in other files: the memo, worker
processes, Dask) run once at this machine's own dispatch level and again, by
:func:`test_every_invariance_holds_at_an_older_dispatch_level`, in a fresh
process dispatching as an older CPU would (``default``, ``avx2``), because
which BLAS kernel runs, and so how it rounds, depends on the CPU.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from thesis_lib.common.cpu import DISPATCH_LEVELS, dispatch_environment, runnable_levels
from thesis_lib.data.images import training_images
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.compressor import CompressorObjective
from thesis_lib.policy_search.controller import (
    N_PARAMETERS,
    PolicyEvaluationConfig,
    evaluate_population,
)

pytestmark = pytest.mark.invariance

RACE = PolicyEvaluationConfig(episode_steps=40)
"""Long enough for a 1-pixel difference of one frame to show in the fitness (it did on
an AVX2 CPU: row 4 of a 7-car test population after 13 steps)."""


@pytest.fixture(scope="module")
def cnn() -> CNNCompressor:
    torch.manual_seed(0)
    return CNNCompressor()


@pytest.fixture(scope="module")
def controllers() -> np.ndarray:
    """64 controllers: 48 random, 8 exact copies and 8 near-copies, as a GA population has."""
    rng = np.random.default_rng(1)
    pop = rng.uniform(-1.5, 1.5, (64, N_PARAMETERS))
    pop[48:56] = pop[:8]
    pop[56:] = pop[8:16] + rng.normal(0, 1e-3, (8, N_PARAMETERS))
    return pop


@pytest.fixture(scope="module")
def raced_together(cnn, controllers):
    return evaluate_population(controllers, cnn, RACE)


def _same_races(part, whole, rows) -> None:
    np.testing.assert_array_equal(part.track_fitness, whole.track_fitness[rows])
    for term, values in part.signals.items():
        np.testing.assert_array_equal(values, whole.signals[term][rows], err_msg=term)


def test_the_races_of_the_test_population_differ(raced_together):
    # otherwise equal fitness would prove nothing
    assert np.unique(raced_together.fitness[:48]).size > 30


@pytest.mark.parametrize("rows", [[4], [0], [63], [17], [50]], ids=lambda r: f"alone-{r[0]}")
def test_a_car_races_alone_as_it_races_in_a_batch_of_64(cnn, controllers, raced_together, rows):
    _same_races(evaluate_population(controllers[rows], cnn, RACE), raced_together, rows)


@pytest.mark.parametrize(
    "rows",
    [[3, 4], [62, 63], list(range(5, 12)), [40, 2, 33, 17, 8, 61, 25]],
    ids=["pair", "last-pair", "seven", "seven-shuffled"],
)
def test_batches_of_2_and_7_race_as_the_batch_of_64(cnn, controllers, raced_together, rows):
    _same_races(evaluate_population(controllers[rows], cnn, RACE), raced_together, rows)


def test_two_threads_race_as_one(cnn, controllers, raced_together):
    rows = list(range(20, 36))
    two = evaluate_population(controllers[rows], cnn, RACE.replace(threads=2))
    _same_races(two, raced_together, rows)


@pytest.fixture(scope="module")
def compressors() -> np.ndarray:
    """40 CNN vectors: 28 random, 6 copies and 6 with one gene changed (as after mutation)."""
    rng = np.random.default_rng(2)
    pop = rng.uniform(-1.5, 1.5, (40, 993)).astype(np.float32)
    pop[28:34] = pop[:6]
    pop[34:] = pop[6:12]
    pop[np.arange(34, 40), rng.integers(0, 993, 6)] += 0.05
    return pop


def test_a_compressor_scores_alone_as_in_any_population_and_chunking(compressors):
    objective = CompressorObjective(training_images())
    whole = objective(compressors)
    assert np.unique(whole).size > 25  # some random networks are dead (all features 0)
    for rows in ([0], [39], [12], [3, 31], list(range(9, 16)), [30, 1, 22, 7, 38]):
        np.testing.assert_array_equal(objective(compressors[rows]), whole[rows], err_msg=rows)
    small_chunks = CompressorObjective(training_images(), chunk_elements=150_000)
    np.testing.assert_array_equal(small_chunks(compressors), whole)
    with torch.inference_mode():
        previous = torch.get_num_threads()
        torch.set_num_threads(1 if previous > 1 else 2)
        try:
            np.testing.assert_array_equal(objective(compressors[::-1]), whole[::-1])
        finally:
            torch.set_num_threads(previous)


def test_the_dispatch_level_is_the_one_asked_for():
    asked = os.environ.get("ATEN_CPU_CAPABILITY")
    if asked is None:
        pytest.skip("no ATEN_CPU_CAPABILITY set: running at this CPU's own level")
    assert torch.backends.cpu.get_cpu_capability().lower() == asked.lower()


TESTS = Path(__file__).resolve().parent
CHILD = "THESIS_KIT_INVARIANCE_CHILD"


@pytest.mark.long_running(seconds=92)
@pytest.mark.parametrize("level", ["default", "avx2"])
@pytest.mark.skipif(CHILD in os.environ, reason="already in a dispatch-level subprocess")
def test_every_invariance_holds_at_an_older_dispatch_level(level):
    """The ``invariance`` tests of the whole suite in a process dispatching as ``level``."""
    if level not in runnable_levels():
        pytest.skip(f"this CPU cannot run the {level!r} level")
    if os.environ.get("ATEN_CPU_CAPABILITY") == DISPATCH_LEVELS[level]["ATEN_CPU_CAPABILITY"]:
        pytest.skip(f"the whole suite already runs at {level!r}")
    env = {**dispatch_environment(level), CHILD: "1"}
    command = [sys.executable, "-m", "pytest", str(TESTS), "-m", "invariance", "-q"]
    command += ["-p", "no:cacheprovider", "-o", "addopts="]
    done = subprocess.run(
        command,
        check=False,
        env=env,
        cwd=TESTS.parent,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    tail = done.stdout[-4000:] + done.stderr[-2000:]
    assert done.returncode == 0, f"at dispatch level {level!r}:\n{tail}"
    assert " passed" in done.stdout and " failed" not in done.stdout, tail


def test_dispatch_levels_refuse_what_this_cpu_cannot_run_and_say_why():
    levels = runnable_levels()
    if not levels:
        pytest.skip("not an x86 CPU")
    assert levels[0] == "default"
    env = dispatch_environment(levels[-1], base={"KEPT": "1"})
    assert env["KEPT"] == "1" and env["ATEN_CPU_CAPABILITY"] == levels[-1]
    with pytest.raises(ValueError, match="unknown dispatch level 'sse9'"):
        dispatch_environment("sse9")
    for level in set(DISPATCH_LEVELS) - set(levels):
        with pytest.raises(ValueError, match=f"cannot run the '{level}' dispatch level"):
            dispatch_environment(level)
    done = subprocess.run(
        [sys.executable, "-m", "thesis_lib.common.cpu", "sse9", "true"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1 and "unknown dispatch level" in done.stderr
