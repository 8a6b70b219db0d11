"""Process lifetime shared by the worlds' server and robot processes.

A simulator process started from Python must never outlive the process that
started it (Section 5.3.1: servers are started and stopped from Python). On
Linux :func:`die_with_parent` asks the kernel to send SIGTERM when the parent
exits (``PR_SET_PDEATHSIG``); callers also poll ``os.getppid()`` so the
guarantee holds where ``prctl`` is unavailable.
"""

from __future__ import annotations

import ctypes
import signal
import sys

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
