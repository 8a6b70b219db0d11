"""A private X display per pixel-mode instance: one ``Xvfb :N`` (640 x 480 x 24, Mesa llvmpipe).

The display number of an instance is ``50 + port % 1000``. A lock file left by a
dead Xvfb (or a socket without a lock) is removed before the start; a live
one held by someone else makes Xvfb fail, and the error names the display.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

DISPLAY_BASE = 50
SCREEN = "640x480x24"


def display_for_port(port: int) -> int:
    """The X display number of the instance on ``port``."""
    return DISPLAY_BASE + int(port) % 1000


def _clear_stale(display: int) -> None:
    lock = Path(f"/tmp/.X{display}-lock")
    socket_path = Path(f"/tmp/.X11-unix/X{display}")
    if not lock.exists():  # a socket without a lock is left over from a killed Xvfb
        socket_path.unlink(missing_ok=True)
        return
    try:
        os.kill(int(lock.read_text().strip()), 0)
    except (ValueError, ProcessLookupError):  # its Xvfb is gone
        lock.unlink(missing_ok=True)
        socket_path.unlink(missing_ok=True)
    except PermissionError:
        pass  # someone else's live display: Xvfb will say so


def start_xvfb(
    display: int,
    timeout: float,
    log: IO[bytes] | None,
    preexec: Callable[[], None],
    error: type[Exception] = RuntimeError,
) -> subprocess.Popen:
    """Start ``Xvfb :display`` and wait (at most ``timeout`` s) until its socket is there."""
    _clear_stale(display)
    socket_path = Path(f"/tmp/.X11-unix/X{display}")
    process = subprocess.Popen(
        ["Xvfb", f":{display}", "-screen", "0", SCREEN, "-nolisten", "tcp", "-noreset"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=log,
        preexec_fn=preexec,  # noqa: PLW1509 (prctl + setsid only)
    )
    deadline = time.monotonic() + timeout
    while not socket_path.exists():  # Xvfb listens once its socket is there
        if process.poll() is not None:
            raise error(f"Xvfb :{display} exited with code {process.returncode} on start")
        if time.monotonic() > deadline:
            process.kill()
            process.wait(timeout=5)
            raise error(f"Xvfb :{display} did not start within {timeout} s")
        time.sleep(0.01)
    return process
