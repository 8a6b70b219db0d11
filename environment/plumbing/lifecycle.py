"""Process lifetime shared by the worlds' server and robot processes.

A simulator process started from Python must never outlive the process that
started it (Section 5.3.1: servers are started and stopped from Python). On
Linux :func:`die_with_parent` asks the kernel to send SIGTERM when the parent
exits (``PR_SET_PDEATHSIG``); callers also poll ``os.getppid()`` so the
guarantee holds where ``prctl`` is unavailable.

On the parent's side, the race server (:mod:`environment.race.zeromq.server`) and the
simulated robot (:mod:`environment.robot.link`) start their children with
:func:`spawn_module`, keep their owners in a :class:`ChildRegistry` (stopped at
interpreter exit) and end them with :func:`end_process` (terminate, then kill).
"""

from __future__ import annotations

import atexit
import ctypes
import os
import select
import signal
import subprocess
import sys
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask Linux to SIGTERM this process when its parent exits (a no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass  # the callers' getppid() polling still catches an orphan


# --------------------------------------------------------------------------- parent side

PACKAGE_ROOT = Path(__file__).resolve().parents[2]
"""The folder holding the ``environment`` package, put first on a child's ``PYTHONPATH``."""


def spawn_module(
    module: str,
    args: Sequence[str] = (),
    env_defaults: Mapping[str, str] | None = None,
    **popen_kwargs: Any,
) -> subprocess.Popen:
    """Start ``python -m module *args`` with the kit's root first on ``PYTHONPATH``.

    ``env_defaults`` are environment variables set only where the caller's
    environment lacks them; ``popen_kwargs`` go to :class:`subprocess.Popen`."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    for name, value in (env_defaults or {}).items():
        env.setdefault(name, value)
    return subprocess.Popen([sys.executable, "-m", module, *args], env=env, **popen_kwargs)


def read_ready_line(
    process: subprocess.Popen,
    timeout: float,
    what: str,
    stderr_text: Callable[[], str],
    error: type[Exception] = RuntimeError,
) -> str:
    """Wait at most ``timeout`` s for a child's ``READY <address>`` line; returns the address.

    Raises ``error`` naming ``what`` with the end of ``stderr_text()`` if the
    child exits first or prints something else."""
    deadline = time.monotonic() + timeout
    line = b""
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise error(
                f"{what} exited with code {process.returncode} on start:\n{stderr_text()[-2000:]}"
            )
        ready, _, _ = select.select([process.stdout], [], [], 0.2)
        if ready:
            line = process.stdout.readline()
            break
    if not line.startswith(b"READY "):
        raise error(f"{what} did not report READY within {timeout} s (got {line!r})")
    return line.split()[1].decode()


def end_process(process: subprocess.Popen, timeout: float, wait_first: bool = True) -> None:
    """Make sure ``process`` has exited: terminate it, and kill it if it ignores that.

    With ``wait_first`` it first gets ``timeout`` seconds to exit by itself (after
    being asked to close); each signal then gets ``timeout`` seconds to work."""
    pending = [signal.SIGTERM, signal.SIGKILL]
    if not wait_first:
        process.send_signal(pending.pop(0))
    for sig in pending:
        try:
            process.wait(timeout=timeout)
            return
        except subprocess.TimeoutExpired:
            process.send_signal(sig)
    process.wait(timeout=timeout)


class ChildRegistry:
    """The live owners of child processes, each stopped at interpreter exit.

    Weak: an owner that is garbage-collected leaves the registry by itself.
    ``stop(owner)`` is called for every owner still registered when Python exits."""

    def __init__(self, stop: Callable[[Any], None]) -> None:
        self._live: weakref.WeakSet = weakref.WeakSet()
        self._stop = stop
        atexit.register(self.stop_all)

    def add(self, owner: Any) -> None:
        self._live.add(owner)

    def discard(self, owner: Any) -> None:
        self._live.discard(owner)

    def __len__(self) -> int:
        return len(self._live)

    def __iter__(self):
        return iter(list(self._live))

    def stop_all(self) -> None:
        for owner in list(self._live):
            self._stop(owner)
