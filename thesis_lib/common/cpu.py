"""The CPU a run is made on, and how to make torch and numpy dispatch as an older one would.

Why it matters
--------------
torch, MKL, oneDNN and numpy pick their kernels by the instructions the CPU
offers (AVX-512 and AMX on recent Intel Xeons, AVX2 on the AMD EPYCs and older
Intels, SSE4 below that). Two kernels may round the same sum differently, so a
float computed on one machine is not always the same bits on another. The kit
claims two different things and keeps them apart:

* **Per-row invariance, on every CPU**: a candidate's fitness depends only on
  its own genes, never on which other candidates share its batch, chunk,
  worker or Dask task. The fitness memo of Algorithm 1 and every parallel
  evaluator rely on it. ``tests/test_row_invariance.py`` checks it at this
  machine's own dispatch and again, in subprocesses, at every older level the
  CPU can run (:func:`runnable_levels`).
* **Agreement across CPUs, within a tolerance**: a rerun on another machine is
  compared with the reference by each item's measured tolerance
  (:mod:`thesis_lib.kit.report`); it is called "bit-identical" only when it is.

:func:`cpu_description` is what ``run_metadata.json`` records, so a reader sees
why two runs differ. ``make test DISPATCH=avx2`` runs the whole suite as an
AVX2 machine would (:func:`dispatch_environment`).
"""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

DISPATCH_LEVELS: dict[str, dict[str, str]] = {
    "default": {
        "ATEN_CPU_CAPABILITY": "default",
        "ONEDNN_MAX_CPU_ISA": "SSE41",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
        "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
    },
    "avx2": {
        "ATEN_CPU_CAPABILITY": "avx2",
        "ONEDNN_MAX_CPU_ISA": "AVX2",
        "MKL_ENABLE_INSTRUCTIONS": "AVX2",
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    },
    "avx512": {
        "ATEN_CPU_CAPABILITY": "avx512",
        "ONEDNN_MAX_CPU_ISA": "AVX512_CORE",
        "MKL_ENABLE_INSTRUCTIONS": "AVX512",
        "NPY_DISABLE_CPU_FEATURES": "AVX512_SPR",
    },
}
"""Environment variables that make torch (ATen), oneDNN, MKL and numpy dispatch at a level.

They are read when the libraries load, so they must be set before the process
starts (a subprocess, or ``make test DISPATCH=...``). A level above what the
CPU has is not emulated: the process would stop on an illegal instruction.
"""

_REQUIRED_FLAGS = {"default": (), "avx2": ("avx2", "fma"), "avx512": ("avx512f", "avx512bw")}


def _cpuinfo(prefixes: tuple[str, ...]) -> str | None:
    """The value of the first ``/proc/cpuinfo`` line starting with one of ``prefixes``."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    return next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith(prefixes)), None)


def cpu_flags() -> set[str]:
    """The instruction-set flags of this CPU (``/proc/cpuinfo``; empty where there is none)."""
    return set((_cpuinfo(("flags", "Features")) or "").split())


def cpu_model() -> str:
    """The CPU's model name, e.g. ``"AMD EPYC"`` (``platform.processor()`` where unknown)."""
    return _cpuinfo(("model name",)) or platform.processor() or platform.machine()


def runnable_levels() -> list[str]:
    """The :data:`DISPATCH_LEVELS` this CPU can run, lowest first (x86 only)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return []
    flags = cpu_flags()
    return [level for level, need in _REQUIRED_FLAGS.items() if all(f in flags for f in need)]


def dispatch_environment(level: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: ``os.environ``) with the variables of ``level`` set.

    Raises ``ValueError`` for an unknown level or one this CPU cannot run.
    """
    if level not in DISPATCH_LEVELS:
        raise ValueError(f"unknown dispatch level {level!r}; choose from {sorted(DISPATCH_LEVELS)}")
    runnable = runnable_levels()
    if level not in runnable:
        raise ValueError(
            f"this CPU ({cpu_model()}) cannot run the {level!r} dispatch level; "
            f"it can run {runnable or 'none of them (not x86)'}"
        )
    return {**(os.environ if base is None else base), **DISPATCH_LEVELS[level]}


def cpu_description() -> dict[str, object]:
    """What a run records of its CPU beside its model (``run_metadata.json``'s ``cpu_model``):
    the ISA flags that matter and the dispatch in use."""
    import numpy as np
    import torch

    flags = cpu_flags()
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as numpy_features
    except ImportError:  # numpy < 2
        numpy_features = {}
    return {
        "machine": platform.machine(),
        "isa_flags": sorted(f for f in flags if f in ("avx2", "fma", "avx512f", "amx_tile")),
        "torch_dispatch": torch.backends.cpu.get_cpu_capability(),
        "dispatch_variables": {
            k: os.environ[k] for k in DISPATCH_LEVELS["avx2"] if k in os.environ
        },
        "numpy_simd": sorted(k for k, on in numpy_features.items() if on and k.startswith("X86_V")),
        "torch": torch.__version__,
        "numpy": np.__version__,
    }


def main(argv: list[str] | None = None) -> None:
    """``python -m thesis_lib.common.cpu`` prints :func:`cpu_description`;
    ``python -m thesis_lib.common.cpu LEVEL COMMAND...`` runs COMMAND dispatching at LEVEL."""
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(json.dumps({"cpu_model": cpu_model(), **cpu_description()}, indent=2))
        return
    level, command = args[0], args[2:] if args[1:2] == ["--"] else args[1:]
    if not command:
        raise SystemExit("usage: python -m thesis_lib.common.cpu [LEVEL COMMAND...]")
    try:
        env = dispatch_environment(level)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    os.execvpe(command[0], command, env)


if __name__ == "__main__":
    main()
