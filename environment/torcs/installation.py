"""Where the kit's TORCS lives, and whether it is installed (``make torcs`` makes it).

Debian's ``torcs`` package puts the binaries in :data:`SYSTEM_LIB` and the game
data in :data:`SYSTEM_DATA`. ``environment/torcs/install.sh`` builds the kit's
robot and hook and lays out the user-level folders in the kit folder
(:func:`kit_home`); see ``environment/torcs/README.md``.
"""

from __future__ import annotations

import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

SYSTEM_LIB = Path("/usr/lib/x86_64-linux-gnu/torcs")
"""Where Debian's ``torcs`` package puts ``torcs-bin`` and its ``lib/``, ``drivers/``, ``modules/``."""

SYSTEM_DATA = Path("/usr/share/games/torcs")
"""Debian's game data (cars, tracks, the robots' xml and setups)."""

ROBOT = "kit_scr"
"""The kit's robot module: an SCR server."""

DEFAULT_TRACK = ("g-track-1", "road")
"""The track of Section 5.2 (its mirror is ``g-track-1-mirror``), and its category."""

MIRROR_TRACK = "g-track-1-mirror"


class TorcsNotInstalled(RuntimeError):
    """TORCS or the kit's robot is missing: run ``make torcs``."""


def kit_home() -> Path:
    """The kit's TORCS folder (``$THESIS_KIT_TORCS_HOME`` or ``~/.cache/thesis-kit/torcs``)."""
    env = os.environ.get("THESIS_KIT_TORCS_HOME")
    return Path(env) if env else Path.home() / ".cache" / "thesis-kit" / "torcs"


def check_installed(vision: bool = False) -> Path:
    """The kit folder, or :class:`TorcsNotInstalled` naming what is missing."""
    home = kit_home()
    needed = {
        "torcs-bin (apt-get install torcs)": SYSTEM_LIB / "torcs-bin",
        "the kit's robot": home / "lib" / "drivers" / ROBOT / f"{ROBOT}.so",
        "the robot's xml": home / "home" / "drivers" / ROBOT / f"{ROBOT}.xml",
        "the user-level data folder": home / "data" / "tracks" / "road",
    }
    if vision:
        needed["the pixel hook"] = home / "lib" / "kit_hook.so"
    missing = [what for what, path in needed.items() if not path.exists()]
    if vision and shutil.which("Xvfb") is None:
        missing.append("Xvfb (apt-get install xvfb)")
    if missing:
        raise TorcsNotInstalled(
            f"TORCS for the kit is not installed ({', '.join(missing)} missing in {home}): "
            "run `make torcs` (the apt step needs root)"
        )
    return home


def installed(vision: bool = False) -> bool:
    """Whether :func:`check_installed` passes (for skipping tests)."""
    try:
        check_installed(vision)
    except TorcsNotInstalled:
        return False
    return True


def track_folder(track: str, category: str = "road") -> Path:
    """The folder of a track in the kit's data folder (where TORCS finds it)."""
    return kit_home() / "data" / "tracks" / category / track


def robot_car(module: str, index: int) -> str:
    """The car a robot module drives at ``index`` (``car name`` in its xml), e.g. ``car1-trb1``.

    The kit's own robot is read from the kit folder, the others from the system data."""
    if module == ROBOT:
        path = kit_home() / "home" / "drivers" / ROBOT / f"{ROBOT}.xml"
    else:
        path = SYSTEM_DATA / "drivers" / module / f"{module}.xml"
    if not path.exists():
        raise TorcsNotInstalled(f"no robot {module!r}: {path} does not exist")
    text = path.read_text(errors="replace")
    root = ET.fromstring(text[text.index("<params") :])  # skip the DOCTYPE's entities
    for section in root.iter("section"):
        if section.get("name") != str(index):
            continue
        for att in section.iter("attstr"):
            if att.get("name") == "car name":
                return att.get("val", "")
    raise ValueError(f"robot {module!r} has no index {index} with a car name in {path}")
