"""The TORCS training tracks as centrelines, for a Figure 5.2-like plot (Section 5.2).

The points come from TORCS itself: the kit's robot, started with
``KIT_SCR_TRACK_DUMP``, walks the track's segments as TORCS has built them
(``tTrackSeg``: straights between the middles of their start and end lines,
arcs about their centres) and writes a point every ``step`` metres from the
start line, then TORCS exits (about 0.1 s, no display). So the points are the
exact centreline that the race and the sensors use, spirals and all, with no
second reading of the track XML. The first point is on the start line; the
cars run in the order of the points.

    from environment.torcs.tracks import track_centreline, training_track_centrelines
    lines = training_track_centrelines()  # {"g-track-1": {...}, "g-track-1-mirror": {...}}
    plt.plot(lines["g-track-1"]["x"], lines["g-track-1"]["y"])
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from environment.torcs.installation import DEFAULT_TRACK, MIRROR_TRACK, kit_home
from environment.torcs.runs import TorcsError, TorcsSettings, run_text_race


def _read_dump(path: Path) -> dict:
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith("# track "):
        raise TorcsError(f"{path} is not a track dump of the kit's robot")
    words = lines[0].split()
    header = dict(zip(words[1::2], words[2::2]))
    data = np.loadtxt(lines[1:], ndmin=2)
    return {
        "name": header["track"],
        "length": float(header["length"]),
        "segments": int(header["segments"]),
        "width": float(header["width"]),
        "x": data[:, 0],
        "y": data[:, 1],
        "z": data[:, 2],
        "distance": data[:, 3],
        "segment_width": data[:, 4],
    }


def track_centreline(track: str, category: str = "road", step: float = 1.0) -> dict:
    """The centreline of a TORCS track, from TORCS's own segments (Figure 5.2).

    Returns a dict: ``x``, ``y``, ``z`` (m, TORCS's world frame; arrays), ``distance``
    (m from the start line along the centreline, 0 at the first point),
    ``segment_width`` (m, at each point), and ``name``, ``length`` (m), ``segments``
    (count) and ``width`` (m) of the track. The polyline closes on its first point.
    """
    if not step > 0:
        raise ValueError(f"step must be > 0 m, got {step}")
    name = f"centreline-{category}-{track}-{os.getpid()}"
    run_dir = kit_home() / "run" / name
    path = run_dir / "centreline.txt"
    dump_env = {
        "KIT_SCR_TRACK_DUMP": str(path),
        "KIT_SCR_TRACK_STEP": str(float(step)),
        "KIT_SCR_TRACK_DUMP_ONLY": "1",  # the robot exits once it is written
    }
    try:
        run_text_race(TorcsSettings(track=track, category=category), name, env=dump_env)
        return _read_dump(path)
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def training_track_centrelines(step: float = 1.0) -> dict[str, dict]:
    """:func:`track_centreline` of g-track-1 and of its mirror (Section 5.2's two tracks)."""
    return {
        name: track_centreline(name, DEFAULT_TRACK[1], step)
        for name in (DEFAULT_TRACK[0], MIRROR_TRACK)
    }


def polyline_length(line: dict) -> float:
    """Length (m) of the closed polyline through a centreline's points."""
    x = np.append(line["x"], line["x"][0])
    y = np.append(line["y"], line["y"][0])
    return float(np.hypot(np.diff(x), np.diff(y)).sum())
