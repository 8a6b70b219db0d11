"""The text messages of TORCS's Simulated Car Racing (SCR) protocol, as the kit speaks it.

Both sides use this module: the kit's SCR server (:mod:`environment.race.scr.server`)
and the SCR client env (:mod:`environment.race.scr.client`). A message is a
concatenation of ``(name v1 v2 ...)`` groups of ASCII numbers; the client
identifies itself with ``ID(init a1 ... a19)``, the 19 rangefinder angles it
wants. Every field, its units and which values are measured or constant are
listed in ``environment/race/README.md`` (section "SCR protocol").

Parsing is defensive: :func:`parse_groups` never raises on any input. It
returns what it could read and a list of problems, each a short key (so a
caller can log each kind of problem once) and a description.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_ANGLES = (-90, -75, -60, -45, -30, -20, -15, -10, -5, 0, 5, 10, 15, 20, 30, 45, 60, 75, 90)
"""Track rangefinder angles (degrees, positive to the right) when a client names none."""

N_ANGLES = 19
"""Number of track rangefinders."""

IDENTIFIED = "***identified***"
RESTART = "***restart***"
SHUTDOWN = "***shutdown***"

MAX_DATAGRAM = 65536
"""Bytes read per datagram (a vision message is about 50 kB)."""

ACTION_RANGES: Mapping[str, tuple[float, float]] = {
    "accel": (0.0, 1.0),
    "brake": (0.0, 1.0),
    "clutch": (0.0, 1.0),
    "gear": (-1.0, 6.0),
    "steer": (-1.0, 1.0),
    "focus": (-90.0, 90.0),
    "meta": (0.0, 1.0),
}
"""Range of each action field; values outside are clipped."""

_GROUP = re.compile(r"\(([^()]*)\)")
_INIT = re.compile(r"^\s*([^()\s]*)\(init((?:\s+[^()\s]+)*)\s*\)\s*$")


def decode_datagram(data: bytes) -> tuple[str, list[tuple[str, str]]]:
    """A datagram as text: ASCII, one trailing NUL (real servers send one) stripped.

    Bytes that are not ASCII become U+FFFD and are reported as a problem."""
    problems = []
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        text = data.decode("ascii", errors="replace")
        problems.append(("non-ascii", "a datagram held bytes that are not ASCII"))
    return text.rstrip("\x00").strip(), problems


def parse_groups(text: str) -> tuple[dict[str, list[float]], list[tuple[str, str]]]:
    """``(name v1 v2 ...)`` groups -> ``{name: [v1, v2, ...]}`` and the problems met.

    A group whose values are not all finite numbers is dropped; so is text
    outside the groups. Never raises."""
    fields: dict[str, list[float]] = {}
    problems: list[tuple[str, str]] = []
    leftover = _GROUP.sub("", text).strip()
    if leftover:
        problems.append(("stray text", f"text outside (name value ...) groups: {leftover[:40]!r}"))
    for match in _GROUP.finditer(text):
        tokens = match.group(1).split()
        if not tokens:
            problems.append(("empty group", "an empty () group"))
            continue
        name, raw = tokens[0], tokens[1:]
        try:
            values = [float(v) for v in raw]
        except ValueError:
            problems.append(
                (f"bad value {name}", f"({name} ...) holds a value that is not a number")
            )
            continue
        if not all(math.isfinite(v) for v in values):
            problems.append((f"bad value {name}", f"({name} ...) holds a value that is not finite"))
            continue
        fields[name] = values
    return fields, problems


def parse_init(text: str) -> tuple[str, tuple[float, ...]] | None:
    """``ID(init a1 ... a19)`` -> ``(ID, angles)``, or ``None`` if ``text`` is no init message.

    Without angles the defaults are used. A wrong number of angles, or one
    that is not a finite number, also gives the defaults; angles are clipped to
    [-90, 90]. Use :func:`init_problems` to learn what was wrong."""
    match = _INIT.match(text)
    if match is None:
        return None
    client_id, raw = match.group(1), match.group(2).split()
    angles = _init_angles(raw)
    if angles is None:
        return client_id, tuple(float(a) for a in DEFAULT_ANGLES)
    return client_id, tuple(min(max(a, -90.0), 90.0) for a in angles)


def init_problems(text: str) -> list[tuple[str, str]]:
    """What :func:`parse_init` had to repair in an init message (empty when nothing)."""
    match = _INIT.match(text)
    if match is None:
        return []
    raw = match.group(2).split()
    if raw and _init_angles(raw) is None:
        return [("init angles", f"init with {len(raw)} values, not {N_ANGLES} numbers: defaults")]
    angles = _init_angles(raw) or ()
    if any(abs(a) > 90 for a in angles):
        return [("init angles", "init angles outside [-90, 90] degrees were clipped")]
    return []


def _init_angles(raw: Sequence[str]) -> list[float] | None:
    if len(raw) != N_ANGLES:
        return None
    try:
        angles = [float(a) for a in raw]
    except ValueError:
        return None
    return angles if all(math.isfinite(a) for a in angles) else None


def format_init(client_id: str = "SCR", angles: Iterable[float] = DEFAULT_ANGLES) -> str:
    """The identification message ``ID(init a1 ... a19)``."""
    values = [float(a) for a in angles]
    if len(values) != N_ANGLES:
        raise ValueError(f"an SCR client asks for {N_ANGLES} rangefinder angles, got {len(values)}")
    return f"{client_id}(init {' '.join(_number(a) for a in values)})"


def format_message(fields: Mapping[str, object]) -> str:
    """``{name: value or values}`` -> ``(name v1 v2 ...)(...)``; floats in round-trip form."""
    parts = []
    for name, value in fields.items():
        if isinstance(value, np.ndarray) and value.dtype.kind in "iu":
            text = " ".join(map(str, value.ravel().tolist()))  # img: 12288 integers, fast
        else:
            text = " ".join(_number(v) for v in np.atleast_1d(np.asarray(value)).ravel().tolist())
        parts.append(f"({name} {text})")
    return "".join(parts)


def _number(v: float) -> str:
    if isinstance(v, int):
        return str(v)
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v))


@dataclass(frozen=True)
class Action:
    """One SCR action message, every field within :data:`ACTION_RANGES`."""

    accel: float = 0.0
    brake: float = 0.0
    clutch: float = 0.0
    gear: int = 1
    steer: float = 0.0
    focus: float = 0.0
    meta: int = 0

    def message(self) -> str:
        """``(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)``."""
        return format_message(
            {
                "accel": self.accel,
                "brake": self.brake,
                "gear": self.gear,
                "steer": self.steer,
                "clutch": self.clutch,
                "focus": self.focus,
                "meta": self.meta,
            }
        )


def parse_action(text: str, previous: Action) -> tuple[Action, list[tuple[str, str]]]:
    """An action message applied over ``previous``: missing fields keep their values.

    Values outside :data:`ACTION_RANGES` are clipped, ``gear`` is rounded,
    ``meta`` is 1 from 0.5 up. Unknown fields and groups of the wrong size are
    ignored. Every such repair is reported in the problems. Never raises."""
    fields, problems = parse_groups(text)
    values = {
        name: getattr(previous, name) for name in ACTION_RANGES
    }  # start from the previous action
    for name, given in fields.items():
        if name not in ACTION_RANGES:
            problems.append((f"unknown field {name}", f"unknown action field ({name} ...) ignored"))
            continue
        if len(given) != 1:
            problems.append((f"size {name}", f"({name} ...) needs 1 value, got {len(given)}"))
            continue
        low, high = ACTION_RANGES[name]
        value = given[0]
        if not low <= value <= high:
            problems.append((f"range {name}", f"{name} outside [{low:g}, {high:g}] was clipped"))
            value = min(max(value, low), high)
        values[name] = value
    values["gear"] = round(values["gear"])
    values["meta"] = int(values["meta"] >= 0.5)
    return Action(**values), problems


class OnceLog:
    """Logs each kind of problem once (by its key), so a flood of bad datagrams stays quiet."""

    def __init__(self, logger: logging.Logger) -> None:
        self.logger = logger
        self.seen: set[str] = set()

    def report(self, problems: Iterable[tuple[str, str]]) -> None:
        for key, text in problems:
            if key not in self.seen:
                self.seen.add(key)
                self.logger.warning("%s (logged once)", text)
