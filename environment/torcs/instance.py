"""TORCS processes, one per episode, kept up by a watcher thread (one instance per UDP port).

One :class:`TorcsInstance` is one ``torcs-bin`` racing one ``kit_scr`` car on
UDP ``127.0.0.1:port``. A TORCS process is one episode: when the race ends
(``(meta 1)`` from the client, the client's silence, or the last lap) the
robot ends the race and TORCS exits; the instance's watcher thread starts a
fresh process on the same port (text mode: about 0.05 s until it is bound),
and restarts one that died. :class:`TorcsPool` runs N instances on
consecutive ports, for example N evaluations in parallel::

    with TorcsPool(4, base_port=3001, settings=TorcsSettings(vision=True)) as pool:
        envs = [ScrRaceEnv(port=p, vision=True) for p in pool.ports]

Pixel mode (``vision=True``) runs the graphical TORCS under its own Xvfb
display per instance with the kit's hook preloaded (``kit_hook.so``: it starts
the race from the race file and renders in lockstep, once per 0.02 s of
simulated time, and restarts a ``(meta 1)`` race in place); the robot then adds
the 64 x 64 ``img`` field.

Children die with the launcher (``PR_SET_PDEATHSIG``, from
:mod:`environment.plumbing.lifecycle`), every wait is bounded, and a missing
install says to run ``make torcs``.
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
from pathlib import Path
from typing import IO, Self

from environment.plumbing.lifecycle import ChildRegistry, read_ready_line
from environment.torcs.installation import check_installed
from environment.torcs.race_file import race_xml
from environment.torcs.runs import (
    READY_TIMEOUT,
    STOP_TIMEOUT,
    TorcsError,
    TorcsSettings,
    child_setup,
    driver_env,
    end_child,
    fresh_drivers_folder,
    prepare_run_folder,
    torcs_command,
    torcs_env,
)
from environment.torcs.xvfb import display_for_port, start_xvfb


class _ReadyPipe:
    """The robot's READY pipe in the shape :func:`read_ready_line` reads (poll + stdout)."""

    def __init__(self, process: subprocess.Popen, fd: int) -> None:
        self.process = process
        self.stdout = os.fdopen(fd, "rb", buffering=0)

    def poll(self) -> int | None:
        return self.process.poll()

    @property
    def returncode(self) -> int | None:
        return self.process.returncode


class TorcsInstance:
    """One TORCS process per episode on ``127.0.0.1:port``, restarted by a watcher thread."""

    def __init__(
        self, port: int, settings: TorcsSettings | None = None, display: int | None = None
    ):
        self.settings = settings or TorcsSettings()
        self.home = check_installed(self.settings.vision)
        self.port = int(port)
        self.display = display if display is not None else display_for_port(self.port)
        self.run_dir = self.home / "run" / str(self.port)
        self.process: subprocess.Popen | None = None
        self.xvfb: subprocess.Popen | None = None
        self.launches = 0
        self.last_start_seconds = float("nan")
        self.error: str | None = None
        self._driver_env = (
            driver_env(self.settings.driver, self.home) if self.settings.driver else {}
        )
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._log: IO[bytes] | None = None

    # ---------------------------------------------------------------- set-up

    def _prepare(self) -> None:
        s = self.settings
        display = "normal" if s.vision else "results only"
        race = race_xml(s.track, s.category, s.laps, display, s.grid_distance)
        prepare_run_folder(self.home, self.run_dir, s, race)

    def _command(self) -> list[str]:
        return torcs_command(self.home, self.run_dir, text_mode=not self.settings.vision)

    def _env(self, ready_fd: int) -> dict[str, str]:
        env = torcs_env()
        s = self.settings
        env.update(
            KIT_SCR_PORT=str(self.port),
            KIT_SCR_READY_FD=str(ready_fd),
            KIT_SCR_ACTION_TIMEOUT=str(s.action_timeout),
            KIT_SCR_CLIENT_TIMEOUT=str(s.client_timeout),
            KIT_SCR_IDENTIFY_TIMEOUT=str(s.identify_timeout),
            KIT_SCR_VISION="1" if s.vision else "0",
        )
        env.update(self._driver_env)
        if s.vision:
            env["DISPLAY"] = f":{self.display}"
            env["LD_PRELOAD"] = str(self.home / "lib" / "kit_hook.so")
            env["KIT_HOOK_RACE"] = str(self.run_dir / "race.xml")
            env["LIBGL_ALWAYS_SOFTWARE"] = "1"
        env.update(s.extra_env)
        return env

    def _start_xvfb(self) -> None:
        if self.xvfb is not None and self.xvfb.poll() is None:
            return
        try:
            self.xvfb = start_xvfb(
                self.display, self.settings.ready_timeout, self._log, child_setup, TorcsError
            )
        except TorcsError as exc:
            raise TorcsError(f"{exc}; log: {self.log_path}\n{self.log_tail()}") from None

    def _launch(self) -> None:
        """Start one TORCS process and wait (bounded) for the robot's READY line."""
        if self.settings.vision:
            self._start_xvfb()
        fresh_drivers_folder(self.home, self.run_dir)
        r, w = os.pipe()
        t0 = time.monotonic()
        try:
            self.process = subprocess.Popen(
                self._command(),
                cwd=str(self.home / "data"),
                env=self._env(w),
                pass_fds=(w,),
                stdin=subprocess.DEVNULL,
                stdout=self._log,
                stderr=self._log,
                preexec_fn=child_setup,  # noqa: PLW1509 (prctl + setsid only)
            )
        finally:
            os.close(w)
        pipe = _ReadyPipe(self.process, r)
        try:
            what = f"TORCS on port {self.port} (log: {self.log_path})"
            read_ready_line(pipe, self.settings.ready_timeout, what, self.log_tail, TorcsError)
        finally:
            pipe.stdout.close()
        self.launches += 1
        self.last_start_seconds = time.monotonic() - t0

    @property
    def log_path(self) -> Path:
        return self.run_dir / "torcs.log"

    def log_tail(self, n: int = 1500) -> str:
        """The last ``n`` characters of this instance's TORCS log."""
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    # ---------------------------------------------------------------- life cycle

    def start(self) -> TorcsInstance:
        """Start the watcher; returns once the first process is ready (or raises)."""
        if self._thread is not None:
            return self
        self._prepare()
        self._log = open(self.log_path, "ab", buffering=0)  # noqa: SIM115 (closed in stop)
        self._stop.clear()
        self._ready.clear()
        self.error = None
        self._thread = threading.Thread(target=self._watch, name=f"torcs:{self.port}", daemon=True)
        self._thread.start()
        if not self._ready.wait(self.settings.ready_timeout + 5):
            self.stop()
            raise TorcsError(
                f"TORCS on port {self.port} was not ready in time; log: {self.log_path}"
            )
        if self.error:
            error = self.error
            self.stop()
            raise TorcsError(error)
        _LIVE.add(self)
        return self

    def _watch(self) -> None:
        """Keep one TORCS process up: relaunch after every episode and after a crash."""
        failures = 0
        while not self._stop.is_set():
            try:
                with self._lock:
                    if self._stop.is_set():
                        break
                    self._launch()
                failures = 0
                self._ready.set()
            except (TorcsError, OSError) as exc:
                failures += 1
                self.error = str(exc)
                end_child(self.process)
                if not self._ready.is_set() or failures >= 5:
                    self._ready.set()  # start() reports the error
                    return
                time.sleep(0.2 * failures)
                continue
            while not self._stop.is_set():
                try:
                    self.process.wait(timeout=0.5)
                    break
                except subprocess.TimeoutExpired:
                    pass
        end_child(self.process)
        end_child(self.xvfb)

    def kill(self) -> None:
        """Kill the current TORCS process (the watcher starts another): for tests."""
        if self.process is not None and self.process.poll() is None:
            self.process.kill()

    def wait_restarted(self, launches_before: int, timeout: float = READY_TIMEOUT) -> bool:
        """Whether a process newer than ``launches_before`` is ready within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.launches > launches_before:
                return True
            time.sleep(0.005)
        return False

    def stop(self) -> None:
        """Stop the watcher and end TORCS (and its Xvfb); safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=STOP_TIMEOUT * 3)
            self._thread = None
        end_child(self.process)
        end_child(self.xvfb)
        self.xvfb = None
        if self._log is not None:
            self._log.close()
            self._log = None
        _LIVE.discard(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


_LIVE = ChildRegistry(TorcsInstance.stop)
"""Instances still running when Python exits are stopped then."""


class TorcsPool:
    """N instances on consecutive ports from ``base_port`` (each its own Xvfb in pixel mode)."""

    def __init__(self, n: int, base_port: int = 3001, settings: TorcsSettings | None = None):
        if int(n) < 1:
            raise ValueError(f"a pool needs at least one instance, got n={n}")
        self.instances = [TorcsInstance(base_port + i, settings) for i in range(int(n))]

    @property
    def ports(self) -> list[int]:
        return [i.port for i in self.instances]

    def start(self) -> TorcsPool:
        """Start every instance (one after the other); on a failure stop them all and raise."""
        try:
            for instance in self.instances:
                instance.start()
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        for instance in self.instances:
            instance.stop()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
