"""One TORCS process: its settings, its run folder, its command line and environment.

A run folder is ``$KIT/run/NAME``: its own local folder (``-l``: a copy of the kit's
config, the results, a clean ``drivers/``), ``race.xml`` and ``torcs.log``. TORCS
runs from the kit's data folder with the kit's lib folder. :class:`TorcsSettings`
says how (track, pixel mode, timeouts, a TORCS robot that drives); the kit's
robot reads them as ``KIT_SCR_*`` variables. :func:`run_text_race` runs one
text-mode TORCS to its end with no client; :mod:`environment.torcs.instance`
keeps processes up for SCR clients.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from environment.plumbing.lifecycle import die_with_parent, end_process
from environment.torcs.installation import (
    DEFAULT_TRACK,
    ROBOT,
    SYSTEM_LIB,
    check_installed,
    robot_car,
)
from environment.torcs.race_file import GRID_DISTANCE, race_xml

READY_TIMEOUT = 20.0
"""Seconds a new TORCS process gets to bind its port (pixel mode loads textures first)."""
STOP_TIMEOUT = 3.0
"""Seconds a process gets for each of SIGTERM and SIGKILL."""


class TorcsError(RuntimeError):
    """A TORCS process failed to start or to stay up."""


@dataclass
class TorcsSettings:
    """How the instances run (the robot reads them as ``KIT_SCR_*`` variables)."""

    track: str = DEFAULT_TRACK[0]
    category: str = DEFAULT_TRACK[1]
    laps: int = 1000
    """Laps of the race; the client normally ends an episode long before."""
    vision: bool = False
    """Pixel mode: the graphical TORCS under Xvfb, the 64 x 64 ``img`` field in every message."""
    action_timeout: float = 1.0
    """Seconds the robot waits for each action before keeping the previous one."""
    client_timeout: float = 30.0
    """Seconds of client silence after which the robot ends the race."""
    identify_timeout: float = 300.0
    """Seconds a fresh process waits for a client's ``ID(init ...)`` before it exits (and is restarted)."""
    ready_timeout: float = READY_TIMEOUT
    grid_distance: float = GRID_DISTANCE
    """Metres from the car's grid position to the start line (0: on the line)."""
    driver: str | None = None
    """``"MODULE:INDEX"`` (e.g. ``"inferno:3"``): that TORCS robot drives the kit's car and the
    client only observes (and may cap the throttle); ``None``: the client drives."""
    extra_env: dict[str, str] = field(default_factory=dict)


def child_setup() -> None:
    """In the child, before exec: end with the launcher, in a process group of its own."""
    die_with_parent()
    os.setsid()


def end_child(process: subprocess.Popen | None) -> None:
    if process is not None and process.poll() is None:
        end_process(process, STOP_TIMEOUT, wait_first=False)


def driver_env(driver: str, home: Path) -> dict[str, str]:
    """The robot's ``KIT_SCR_DRIVER*`` variables for a delegate ``"MODULE:INDEX"``.

    The delegate must drive the kit's car (``car1-trb1``: e.g. inferno 3, bt 2,
    berniw 3, tita 3, lliaw 3, olethros 2), so that it races exactly as it does alone."""
    module, _, index = driver.partition(":")
    if not module or not index.isdigit():
        raise ValueError(f"driver must be 'MODULE:INDEX' such as 'inferno:3', got {driver!r}")
    library = home / "lib" / "drivers" / module / f"{module}.so"
    if not library.exists():
        raise TorcsError(f"no TORCS robot {module!r}: {library} does not exist")
    own, theirs = robot_car(ROBOT, 0), robot_car(module, int(index))
    if own != theirs:
        raise TorcsError(
            f"robot {module} {index} drives {theirs}, the kit's car is {own}: pick an index "
            f"of {module} with {own} (see {module}.xml) so that it races as it does alone"
        )
    return {
        "KIT_SCR_DRIVER": module,
        "KIT_SCR_DRIVER_INDEX": index,
        "KIT_SCR_DRIVER_SO": str(library),
    }


def prepare_run_folder(home: Path, run_dir: Path, settings: TorcsSettings, race: str) -> None:
    """A local folder (``-l``) of a run's own (its config, results) and its ``race.xml``."""
    s = settings
    track = home / "data" / "tracks" / s.category / s.track
    if not (track / f"{s.track}.xml").exists():
        raise TorcsError(f"no track {s.category}/{s.track} in {track.parent}")
    local = run_dir / "local"
    (local / "config").mkdir(parents=True, exist_ok=True)
    (local / "results").mkdir(exist_ok=True)
    for f in (home / "home" / "config").iterdir():
        shutil.copy2(f, local / "config" / f.name)
    fresh_drivers_folder(home, run_dir)
    (run_dir / "race.xml").write_text(race)


def fresh_drivers_folder(home: Path, run_dir: Path) -> None:
    """The run's ``local/drivers/``: only the kit robot's xml, nothing a robot wrote before.

    TORCS robots keep what they learn there (bt writes ``bt/N/race/TRACK.karma``
    at the end of a race and reads it at the next start), so each launch starts
    from this clean folder: every episode is the same, whoever drives."""
    drivers = run_dir / "local" / "drivers"
    if drivers.is_symlink() or drivers.is_file():
        drivers.unlink()
    drivers.mkdir(exist_ok=True)
    for entry in drivers.iterdir():
        if entry.name == ROBOT:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    if not (drivers / ROBOT).is_symlink():
        (drivers / ROBOT).symlink_to(home / "home" / "drivers" / ROBOT)


def torcs_command(home: Path, run_dir: Path, text_mode: bool = True) -> list[str]:
    """``torcs-bin`` with the run's local folder, the kit's lib and data folders (and ``-r``)."""
    cmd = [str(SYSTEM_LIB / "torcs-bin"), "-l", str(run_dir / "local")]
    cmd += ["-L", str(home / "lib"), "-D", str(home / "data")]
    if text_mode:
        cmd += ["-r", str(run_dir / "race.xml")]
    return cmd


def torcs_env() -> dict[str, str]:
    """This process's environment with TORCS's ``lib/`` on ``LD_LIBRARY_PATH``."""
    env = dict(os.environ)
    lib = str(SYSTEM_LIB / "lib")
    env["LD_LIBRARY_PATH"] = ":".join(filter(None, [lib, env.get("LD_LIBRARY_PATH")]))
    return env


def run_text_race(
    settings: TorcsSettings,
    name: str,
    race: str | None = None,
    env: dict[str, str] | None = None,
    timeout: float = 120.0,
) -> Path:
    """Run one text-mode TORCS to its end in the foreground, with no client; its run folder.

    For what needs no SCR client: a race of TORCS's own robots (``race`` from
    :func:`race_xml` with ``module=``), or the robot's track dump. The folder is
    ``$KIT/run/NAME``; its ``torcs.log`` holds TORCS's output and
    ``local/results/race/`` the results. Raises :class:`TorcsError` with the log's
    end if TORCS fails or runs longer than ``timeout`` s."""
    home = check_installed()
    run_dir = home / "run" / name
    s = settings
    prepare_run_folder(home, run_dir, s, race or race_xml(s.track, s.category, s.laps))
    shutil.rmtree(run_dir / "local" / "results")  # only this run's results
    (run_dir / "local" / "results").mkdir()
    log_path = run_dir / "torcs.log"
    with open(log_path, "wb") as log:
        try:
            done = subprocess.run(
                torcs_command(home, run_dir),
                cwd=str(home / "data"),
                env={**torcs_env(), **(env or {})},
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                timeout=timeout,
                preexec_fn=child_setup,  # prctl + setsid only
                check=False,
            )
        except subprocess.TimeoutExpired:
            raise TorcsError(f"TORCS ran longer than {timeout} s; log: {log_path}") from None
    if done.returncode != 0:
        tail = log_path.read_text(errors="replace")[-1500:]
        raise TorcsError(f"TORCS exited with code {done.returncode}; log: {log_path}\n{tail}")
    return run_dir
