"""The race manager file of one kit race: one ``kit_scr`` car on one track.

TORCS reads a race from a params XML file: the ``Header``, the ``Tracks``, the
``Races``, the race section (type, laps, display mode, the starting grid) and
the ``Drivers``. Text mode passes it with ``-r``; pixel mode's hook loads it.
"""

from __future__ import annotations

from environment.torcs.installation import ROBOT

GRID_DISTANCE = 25.0
"""Metres from the pole position to the start line (``distance to start``): distRaced starts at -25 m."""


def race_xml(
    track: str,
    category: str = "road",
    laps: int = 1000,
    display: str = "results only",
    grid_distance: float = GRID_DISTANCE,
    module: str = ROBOT,
    idx: int = 0,
) -> str:
    """A one-car race of ``kit_scr`` (or robot ``module`` at ``idx``) on ``track``.

    ``display`` is ``results only`` (text mode) or ``normal`` (pixel mode);
    ``grid_distance`` places the car that many metres before the start line
    (0 starts it on the line, as the thesis's modified TORCS did, Section 5.3.1).
    Another ``module`` (a TORCS robot such as ``inferno``) makes a race without
    the kit's robot, for comparisons in text mode."""
    if grid_distance < 0:
        raise ValueError(f"grid_distance must be >= 0 m, got {grid_distance}")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<params name="kit_scr race" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="kit_scr race"/>
    <attstr name="description" val="one kit_scr car, an SCR server"/>
    <attnum name="priority" val="10"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="{track}"/>
      <attstr name="category" val="{category}"/>
    </section>
  </section>
  <section name="Races">
    <section name="1">
      <attstr name="name" val="Race"/>
    </section>
  </section>
  <section name="Race">
    <attnum name="laps" val="{int(laps)}"/>
    <attstr name="type" val="race"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="yes"/>
    <attstr name="display mode" val="{display}"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="{float(grid_distance):g}"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" val="0"/>
      <attnum name="initial height" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attstr name="focused module" val="{module}"/>
    <attnum name="focused idx" val="{int(idx)}"/>
    <section name="1">
      <attnum name="idx" val="{int(idx)}"/>
      <attstr name="module" val="{module}"/>
    </section>
  </section>
</params>
"""
