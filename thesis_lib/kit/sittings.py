"""The sittings of a run: when, at which commit and on which CPU each stretch of it ran.

A thesis-budget run is longer than one sitting at a machine (notebook 03 alone takes
hours on 2 cores). It stops when the sitting ends (the machine is switched off, the
command is killed, the laptop lid closes) and the next ``make reproduce`` resumes it
from its checkpoints. ``sittings.json`` in the run folder records every sitting:

* ``commit``: the kit's commit (:func:`thesis_lib.kit.notebooks.kit_commit`); a run whose
  sittings name different commits was not made by one version of the code;
* ``started``, ``last_seen`` and ``ended`` (UTC, ISO 8601): ``last_seen`` is refreshed
  every :data:`HEARTBEAT_S` seconds, so a sitting that was killed (and never wrote
  ``ended``) still tells how long it ran, to within a heartbeat;
* ``seconds``: ``ended`` (or ``last_seen``) minus ``started``;
* ``outcome``: ``"finished"``, ``"failed"``, or ``"interrupted"`` (``ended`` missing);
* ``cpu_model`` and ``cpu`` (:func:`thesis_lib.common.cpu.cpu_description`, with the
  dispatch level the sitting ran at);
* ``notebooks``: each notebook the sitting started, with its own start, its seconds and
  outcome when it got that far.

:func:`run_notebooks` opens a :class:`Sitting` around its loop, and ``run_metadata.json``
carries the list (:func:`read_sittings`), so the reference says how it was made.
"""

from __future__ import annotations

import json
import threading
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Self

from thesis_lib.common.cpu import cpu_description, cpu_model
from thesis_lib.common.files import atomic_write_json

SITTINGS_NAME = "sittings.json"
HEARTBEAT_S = 60.0
"""How often a running sitting refreshes its ``last_seen``."""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _seconds_between(start: str, end: str) -> float:
    return (datetime.fromisoformat(end) - datetime.fromisoformat(start)).total_seconds()


def read_sittings(results_dir: str | Path) -> list[dict[str, Any]]:
    """The sittings recorded in ``results_dir`` (oldest first), each with its
    ``seconds`` and ``outcome`` filled in; ``[]`` when none was recorded."""
    path = Path(results_dir) / SITTINGS_NAME
    if not path.exists():
        return []
    try:
        sittings = json.loads(path.read_text())
    except ValueError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); it lists a run's sittings") from None
    for entry in sittings:
        end = entry.get("ended") or entry.get("last_seen") or entry["started"]
        entry["seconds"] = round(_seconds_between(entry["started"], end), 1)
        entry.setdefault("outcome", "interrupted")
    return sittings


class Sitting:
    """One sitting of a run, recorded in ``<results_dir>/sittings.json`` while it lasts.

    Use it as a context manager around the run; call :meth:`notebook_started` and
    :meth:`notebook_ended` per notebook. Leaving the block normally marks the sitting
    ``"finished"``, by an exception ``"failed"``; a killed process leaves it
    ``"interrupted"`` with its last heartbeat."""

    def __init__(self, results_dir: str | Path, commit: str, heartbeat_s: float = HEARTBEAT_S):
        self.path = Path(results_dir) / SITTINGS_NAME
        self.heartbeat_s = heartbeat_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        started = _now()
        self.entry: dict[str, Any] = {
            "commit": commit,
            "started": started,
            "last_seen": started,
            "ended": None,
            "cpu_model": cpu_model(),
            "cpu": cpu_description(),
            "notebooks": [],
        }
        self._earlier = [
            {k: v for k, v in s.items() if k != "seconds"} for s in read_sittings(results_dir)
        ]

    def _write(self) -> None:
        with self._lock:
            self.entry["last_seen"] = _now()
            atomic_write_json(self.path, [*self._earlier, self.entry])

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            self._write()

    def __enter__(self) -> Self:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._write()
        self._thread = threading.Thread(target=self._beat, name="sitting-heartbeat", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.entry["ended"] = _now()
        self.entry["outcome"] = "finished" if exc_type is None else "failed"
        self._write()

    def notebook_started(self, name: str) -> None:
        self.entry["notebooks"].append({"name": name, "started": _now(), "outcome": None})
        self._write()

    def notebook_ended(self, name: str, seconds: float, outcome: str = "finished") -> None:
        for record in reversed(self.entry["notebooks"]):
            if record["name"] == name:
                record.update(seconds=round(seconds, 1), outcome=outcome)
                break
        self._write()


def wall_time_per_notebook(sittings: list[dict[str, Any]]) -> dict[str, float]:
    """Each notebook's wall time summed over the sittings that ran it: a finished or
    failed notebook counts its own seconds, an interrupted one the time from its start
    to the sitting's last heartbeat."""
    totals: dict[str, float] = {}
    for sitting in sittings:
        end = sitting.get("ended") or sitting.get("last_seen") or sitting["started"]
        for record in sitting.get("notebooks", []):
            seconds = record.get("seconds")
            if seconds is None:
                seconds = _seconds_between(record["started"], end)
            totals[record["name"]] = round(totals.get(record["name"], 0.0) + seconds, 1)
    return totals
