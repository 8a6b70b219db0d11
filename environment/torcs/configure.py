"""The kit's TORCS settings, written into the user-level config folder (``install.sh`` runs this).

TORCS reads its settings from params XML files in its local folder (``-l``):
``config/sound.xml`` (sound off: no OpenAL/ALSA under Xvfb), ``config/graph.xml``
(the driver's view camera and no HUD overlays, section ``Display Mode/0`` and
the car's own section ``Display Mode/kit_scr``) and ``config/screen.xml`` (a
64 x 64 window, so ``glReadPixels`` reads the frame at the size sent). Only the
attributes named here are changed; everything else stays as Debian ships it.

    python environment/torcs/configure.py KIT_FOLDER
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

CAMERA = 2
"""``camera`` in the head list 0: 2 is the bonnet (driver's) view, 4 the road without the car."""

NO_HUD = {
    "driver board": 0,
    "driver counter": 0,
    "leader board": 0,
    "debug info": 0,
    "G graph": 0,
    "enable mirror": 0,
    "map mode": 0,
    "arcade": 0,
}
WINDOW = 64
"""Window side in pixel mode, pixels (the SCR ``img`` is 64 x 64)."""


def _section(root: ET.Element, path: str) -> ET.Element:
    node = root
    for name in path.split("/"):
        child = next((s for s in node.findall("section") if s.get("name") == name), None)
        if child is None:
            child = ET.SubElement(node, "section", name=name)
        node = child
    return node


def set_attr(root: ET.Element, path: str, name: str, value: object) -> None:
    """Set attribute ``name`` of section ``path`` (``a/b``): ``attnum`` for numbers."""
    section = _section(root, path)
    kind = "attnum" if isinstance(value, (int, float)) else "attstr"
    for old in [a for a in section if a.get("name") == name]:
        section.remove(old)
    ET.SubElement(section, kind, name=name, val=str(value))


def edit(path: Path, changes: list[tuple[str, str, object]]) -> None:
    tree = ET.parse(path)
    for section, name, value in changes:
        set_attr(tree.getroot(), section, name, value)
    ET.indent(tree)
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def configure(kit: Path, window: int = WINDOW) -> None:
    config = kit / "home" / "config"
    edit(
        config / "sound.xml",
        [("Sound Settings", "state", "disabled"), ("Menu Music", "enable", "disabled")],
    )
    graph = []
    for section in ("Display Mode/0", "Display Mode/kit_scr"):
        graph += [(section, "camera head list", 0), (section, "camera", CAMERA)]
        graph += [(section, key, value) for key, value in NO_HUD.items()]
    edit(config / "graph.xml", graph)
    edit(
        config / "screen.xml",
        [
            ("Screen Properties", "x", window),
            ("Screen Properties", "y", window),
            ("Screen Properties", "window width", window),
            ("Screen Properties", "window height", window),
            ("Screen Properties", "fullscreen", "no"),
        ],
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: configure.py KIT_FOLDER")
    configure(Path(sys.argv[1]))
