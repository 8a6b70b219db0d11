"""A mirror-image TORCS road track (Section 5.2: two mirror-image training tracks).

Reads ``tracks/<category>/NAME/NAME.xml`` from the system data, writes the
mirrored track ``NAME-mirror`` into the kit's user-level data folder
(``$KIT/data/tracks/<category>/NAME-mirror/``) and runs TORCS's ``trackgen``
under Xvfb to build its 3D model ``NAME-mirror.ac`` (road, sides, barriers;
no scenery). When the original has a ``NAME.acc`` (its whole world: road and
scenery), that model is reflected into ``NAME-mirror.acc`` (:func:`mirror_scenery`),
placed on trackgen's road (:func:`scenery_offset`), and the mirror uses it, so
the pixel-mode views of the two tracks are mirror images. Text mode needs only
the XML.

The mirror reflects the world across the track's start axis:

- every segment ``type`` ``lft`` <-> ``rgt`` (radius, arc, length unchanged);
- every left/right section swapped together with its contents (``Left Side`` <->
  ``Right Side``, borders, barriers): sides differ (g-track-1's left shoulder
  has its own surface);
- attributes named ``... left`` / ``... right`` (z, tangents) swapped;
- banking negated; the pits' ``side`` swapped;
- camera ``to right`` v -> track width - v; the light's y negated;
- the 3D description becomes ``NAME-mirror.acc`` (the reflected world), or trackgen's
  ``NAME-mirror.ac`` for a track without an ``.acc``.

The starting grid is unchanged. The check: ``trackgen -z`` reports the same
length and segment count for both tracks (printed; ``--check`` fails otherwise).

    python environment/torcs/mirror_track.py [--kit DIR] [--category road] g-track-1
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

SYSTEM_DATA = Path("/usr/share/games/torcs")
SYSTEM_LIB = Path("/usr/lib/x86_64-linux-gnu/torcs")
ENTITY = re.compile(r"&([A-Za-z][\w.-]*);")
TRACKGEN_TIMEOUT = 120.0


def _swap_words(text: str) -> str:
    """``left`` <-> ``right`` (any case) in a name."""
    table = {"left": "right", "right": "left", "Left": "Right", "Right": "Left"}
    return re.sub(r"\b(left|right|Left|Right)\b", lambda m: table[m.group(1)], text)


def _number(value: float) -> str:
    return repr(round(value, 6)).rstrip("0").rstrip(".") if value != int(value) else str(int(value))


def mirror_tree(root: ET.Element, name: str) -> None:
    """Mirror a parsed track (``<params>``) in place."""
    width = 15.0
    main = next((s for s in root.iter("section") if s.get("name") == "Main Track"), None)
    if main is not None:
        for att in main.findall("attnum"):
            if att.get("name") == "width":
                width = float(att.get("val"))

    def walk(node: ET.Element, in_cameras: bool) -> None:
        for child in node:
            cname = child.get("name", "")
            if child.tag == "section":
                if not in_cameras and re.search(r"\b(Left|Right)\b", cname):
                    child.set("name", _swap_words(cname))
                walk(child, in_cameras or cname == "Cameras")
                continue
            if child.tag not in ("attnum", "attstr"):
                continue
            val = child.get("val", "")
            if in_cameras:
                if cname == "to right" and child.tag == "attnum":
                    child.set("val", _number(width - float(val)))
                continue
            if cname == "type" and val in ("lft", "rgt"):
                child.set("val", "rgt" if val == "lft" else "lft")
            elif cname == "side" and val in ("left", "right"):
                child.set("val", "right" if val == "left" else "left")
            elif (
                cname.startswith("banking")
                and child.tag == "attnum"
                or cname == "light position y"
                and child.tag == "attnum"
            ):
                child.set("val", _number(-float(val)))
            elif re.search(r"\b(left|right)\b", cname):
                child.set("name", _swap_words(cname))

    walk(root, False)
    for section in root.iter("section"):
        if section.get("name") == "Graphic":
            for att in section.findall("attstr"):
                if att.get("name") == "3d description":
                    att.set("val", f"{name}.ac")
        if section.get("name") == "Header":
            for att in section.findall("attstr"):
                if att.get("name") == "name":
                    att.set("val", att.get("val") + " (mirror)")
    root.set("name", root.get("name", "") + " mirror")


def mirror_xml(text: str, name: str) -> str:
    """The mirrored track file: same prolog (DOCTYPE and entities), mirrored body."""
    start = text.index("<params")
    prolog, body = text[:start], text[start:]
    body = ENTITY.sub(lambda m: f'<kit-entity ref="{m.group(1)}"/>', body)
    root = ET.fromstring(body)
    mirror_tree(root, name)
    out = ET.tostring(root, encoding="unicode")
    out = re.sub(r'<kit-entity ref="([^"]+)"\s*/>', r"&\1;", out)
    return prolog + out + "\n"


# --------------------------------------------------------------------------- the scenery


def _road_vertices(text: str) -> np.ndarray:
    """(x, third coordinate) of the main road's vertices (objects named ``TKMN...``) of an AC file."""
    lines = text.split("\n")
    points, name, i = [], "", 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("name "):
            name = line[5:].strip().strip('"').lower()
        elif line.startswith("numvert "):
            n = int(line.split()[1])
            if name.startswith("tkmn"):
                rows = (lines[i + 1 + k].split() for k in range(n))
                points += [(float(r[0]), float(r[2])) for r in rows]
            i += n
        i += 1
    return np.array(points).reshape(-1, 2)


def scenery_offset(original_model: str, mirror_model: str) -> float:
    """c of the reflection ``-y -> y - c`` that takes the original's world onto the mirror's.

    AC files store a vertex as ``x z -y``. The mirror's road (built by ``trackgen``)
    is the original's reflected across the start axis and placed by TORCS's track
    builder: both road meshes' extremes give c (they agree to 1 mm on g-track-1:
    641.5884 m)."""
    a, b = _road_vertices(original_model), _road_vertices(mirror_model)
    if not len(a) or not len(b):
        raise SystemExit(
            "no main-road objects (TKMN...) in the track models: cannot place the scenery"
        )
    low, high = -a[:, 1].min() - b[:, 1].max(), -a[:, 1].max() - b[:, 1].min()
    same_x = abs(a[:, 0].min() - b[:, 0].min()) < 0.01 and abs(a[:, 0].max() - b[:, 0].max()) < 0.01
    if abs(low - high) > 0.01 or not same_x:
        raise SystemExit(f"the mirror's road is not the original's reflection ({low} vs {high})")
    return (low + high) / 2


def _reflected_vertex(line: str, offset: float) -> str:
    values = line.split()
    values[2] = f"{-float(values[2]) - offset:.6f}"
    if len(values) >= 6:  # a vertex normal follows
        values[5] = f"{-float(values[5]):.6f}"
    return " ".join(values)


def mirror_scenery(text: str, offset: float) -> str:
    """A TORCS ``.acc``/``.ac`` model reflected like the mirror track (``-y -> y - offset``).

    Every vertex (and normal) is reflected. A reflection turns every face over,
    so each surface's winding is reversed to keep its front side (culling): a
    triangle fan (SURF type 0) by reversing its references, a triangle strip
    (type 4, most of TORCS's tracks) by repeating its first reference, which
    shifts every triangle of the strip by one and so flips its orientation."""
    lines, out, kind, i = text.split("\n"), [], 0, 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("numvert "):
            n = int(line.split()[1])
            out.append(line)
            out += [_reflected_vertex(lines[i + 1 + k], offset) for k in range(n)]
            i += n + 1
            continue
        if line.startswith("SURF "):
            kind = int(line.split()[1], 0) & 0x0F
        if line.startswith("refs ") and kind in (0, 4):
            n = int(line.split()[1])
            refs = lines[i + 1 : i + 1 + n]
            refs = refs[::-1] if kind == 0 else refs[:1] + refs
            out += [f"refs {len(refs)}", *refs]
            i += n + 1
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


def _trackgen_env() -> dict[str, str]:
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = ":".join(
        filter(None, [str(SYSTEM_LIB / "lib"), env.get("LD_LIBRARY_PATH")])
    )
    return env


def trackgen(data: Path, category: str, name: str, *args: str) -> str:
    """Run ``trackgen-bin`` from the data folder under Xvfb; its output."""
    if shutil.which("xvfb-run") is None:
        raise SystemExit("xvfb-run is missing: run `make torcs` (apt-get install xvfb)")
    cmd = [
        "xvfb-run",
        "-a",
        "-s",
        "-screen 0 640x480x24",
        str(SYSTEM_LIB / "trackgen-bin"),
        "-L",
        str(SYSTEM_LIB),
        "-c",
        category,
        "-n",
        name,
        *args,
    ]
    proc = subprocess.run(
        cmd,
        cwd=data,
        env=_trackgen_env(),
        capture_output=True,
        text=True,
        timeout=TRACKGEN_TIMEOUT,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(
            f"trackgen failed ({proc.returncode}):\n{proc.stdout[-1500:]}\n{proc.stderr[-1500:]}"
        )
    return proc.stdout + proc.stderr


def _length_and_segments(report: str) -> tuple[str, str]:
    """``length`` and ``nseg`` from a ``trackgen -z`` report."""
    length = re.search(r"^length\s*=\s*([\d.]+)", report, re.MULTILINE)
    nseg = re.search(r"^nseg\s*=\s*(\d+)", report, re.MULTILINE)
    return (length.group(1) if length else "?"), (nseg.group(1) if nseg else "?")


def make_mirror(kit: Path, track: str, category: str = "road", check: bool = False) -> Path:
    source = SYSTEM_DATA / "tracks" / category / track
    name = f"{track}-mirror"
    data = kit / "data"
    out = data / "tracks" / category / name
    if not (source / f"{track}.xml").exists():
        raise SystemExit(f"no TORCS track {source}/{track}.xml")
    if out.is_symlink():
        out.unlink()
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.xml").write_text(mirror_xml((source / f"{track}.xml").read_text(), name))
    for f in source.iterdir():  # the textures and images the model and the menus use
        if f.suffix in (".xml", ".ac", ".acc") or f.name == "readme.txt":
            continue
        link = out / f.name
        if not link.exists():
            link.symlink_to(f)
    trackgen(data, category, name)
    if not (out / f"{name}.ac").exists():
        raise SystemExit(f"trackgen made no {out}/{name}.ac")
    scenery = source / f"{track}.acc"
    if scenery.exists():  # the whole original world, mirrored, replaces trackgen's bare road
        model = scenery.read_text(errors="replace")
        offset = scenery_offset(model, (out / f"{name}.ac").read_text(errors="replace"))
        (out / f"{name}.acc").write_text(mirror_scenery(model, offset))
        xml = out / f"{name}.xml"
        xml.write_text(xml.read_text().replace(f'val="{name}.ac"', f'val="{name}.acc"'))
        print(f"scenery: {scenery.name} reflected (-y -> y - {offset:.4f}) into {name}.acc")
    original = _length_and_segments(trackgen(data, category, track, "-z")) if check else None
    mirrored = _length_and_segments(trackgen(data, category, name, "-z")) if check else None
    if check:
        print(
            f"{track}: length {original[0]} m, {original[1]} segments; "
            f"{name}: length {mirrored[0]} m, {mirrored[1]} segments"
        )
        if original != mirrored:
            raise SystemExit("the mirror's length or segment count differs from the original's")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Mirror a TORCS road track (Section 5.2).")
    p.add_argument("track", nargs="?", default="g-track-1")
    p.add_argument("--category", default="road")
    p.add_argument(
        "--kit",
        type=Path,
        default=Path(
            os.environ.get("THESIS_KIT_TORCS_HOME", Path.home() / ".cache" / "thesis-kit" / "torcs")
        ),
    )
    p.add_argument(
        "--check", action="store_true", help="compare lengths and segment counts (trackgen -z)"
    )
    args = p.parse_args(argv)
    out = make_mirror(args.kit, args.track, args.category, args.check)
    print(f"mirror track in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
