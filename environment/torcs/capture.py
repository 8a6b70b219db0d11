"""The CNN's training images of Section 7.2 from the real TORCS: 20 driver's views per track.

As in the thesis, a built-in controller (the kit's :class:`~environment.torcs.driver.SimpleDriver`,
60 km/h) drives around each of the two mirror-image tracks, ``g-track-1`` and
``g-track-1-mirror`` (Section 5.2), in pixel mode, and frames are taken where
the car passes 20 evenly spaced points of the lap: ``2 m + k * lap / 20`` past
the start line (k = 0 ... 19), the spacing of the kit's own race camera
(:mod:`environment.race.capture`). Each frame is the SCR ``img`` field (the 64 x 64
bonnet view, RGB) of the first message at or past the point, and its 8-bit
BT.601 luminance (:func:`environment.race.textures.luminance`, rounded), which is
exactly the observation ``ScrRaceEnv(vision=True)`` gives for that message.

Written into ``DIR``:

- ``track_a_00.png`` ... ``track_a_19.png`` (g-track-1) and ``track_b_00.png`` ...
  ``track_b_19.png`` (its mirror): 64 x 64 8-bit grayscale, the names and format
  :func:`thesis_lib.data.images.training_images` loads (``track_labels`` reads the track
  from the prefix);
- ``rgb/<same names>``: the RGB frames before the luminance step (Figure 5.1a beside
  Figure 5.1b's grayscale);
- ``capture.json``: for each frame its track, the target and TORCS's ``distRaced``,
  ``distFromStart``, ``trackPos``, ``angle``, ``speedX`` and ``time``.

The frame shows the state one robot period (0.02 s) before the message's other
fields. A capture is deterministic: the same call writes the same bytes.

    python -m environment.torcs.capture --out DIR [--per-track 20]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from environment.race.scr.protocol import RESTART, SHUTDOWN
from environment.race.textures import luminance
from environment.torcs.driver import SimpleDriver
from environment.torcs.installation import DEFAULT_TRACK, MIRROR_TRACK
from environment.torcs.instance import TorcsInstance
from environment.torcs.runs import TorcsSettings
from environment.torcs.scr_client import ScrClient, parse_message
from environment.torcs.tracks import track_centreline

TRACK_NAMES = {DEFAULT_TRACK[0]: "track_a", MIRROR_TRACK: "track_b"}
"""File-name prefix of each track's images (the kit's names for Section 5.2's two tracks)."""
IMAGES_PER_TRACK = 20
FIRST_POINT = 2.0
"""Metres past the start line of the first frame."""
TARGET_KMH = 60.0
BASE_PORT = 3960
_KEPT = ("distRaced", "distFromStart", "trackPos", "angle", "speedX", "time")


def capture_track(
    track: str,
    per_track: int = IMAGES_PER_TRACK,
    span: float | None = None,
    port: int = BASE_PORT,
    target_kmh: float = TARGET_KMH,
) -> list[dict]:
    """Drive ``track`` in pixel mode; ``per_track`` frames at ``2 m + k * span / per_track``.

    ``span`` defaults to the lap length (from :func:`~environment.torcs.tracks.track_centreline`).
    Returns one dict per frame: ``k``, ``target`` (m past the start line), ``rgb``
    ((64, 64, 3) uint8), ``gray`` ((64, 64) uint8) and the message's fields of
    :data:`_KEPT` (floats)."""
    if per_track < 1:
        raise ValueError(f"per_track must be >= 1, got {per_track}")
    span = track_centreline(track)["length"] if span is None else float(span)
    targets = FIRST_POINT + np.arange(per_track) * (span / per_track)
    budget = int(3 * (targets[-1] + 50.0) / (target_kmh / 3.6) / 0.02)  # three times the need
    frames: list[dict] = []
    driver = SimpleDriver(target_kmh=target_kmh)
    settings = TorcsSettings(track=track, vision=True)
    with TorcsInstance(port, settings), ScrClient(port, timeout=20) as client:
        fields = parse_message(client.identify(timeout=20))
        for _ in range(budget):
            while len(frames) < per_track and fields["distRaced"][0] >= targets[len(frames)]:
                frames.append(_frame(len(frames), float(targets[len(frames)]), fields))
            if len(frames) == per_track:
                break
            steer, accel, gear = driver.act(fields)
            reply = client.step(accel=accel, gear=gear, steer=steer)
            if reply in (RESTART, SHUTDOWN):
                break
            fields = parse_message(reply)
        client.step(meta=1)
    if len(frames) < per_track:
        raise RuntimeError(
            f"the simple driver reached {len(frames)} of {per_track} capture points on {track} "
            f"(last distRaced {fields['distRaced'][0]:.1f} m, target {targets[len(frames)]:.1f} m)"
        )
    return frames


def _frame(k: int, target: float, fields: dict) -> dict:
    if "img" not in fields:
        raise RuntimeError("TORCS sent no img field: is the instance in pixel mode?")
    rgb = np.ascontiguousarray(fields["img"])
    frame = {"k": k, "target": target, "rgb": rgb, "gray": luminance(rgb)}
    frame.update({name: float(fields[name][0]) for name in _KEPT})
    return frame


def _save_png(image: np.ndarray, path: Path) -> None:
    mode = "L" if image.ndim == 2 else "RGB"
    Image.fromarray(image, mode=mode).save(path, optimize=False)


def save_training_images(
    out_dir: Path | str,
    per_track: int = IMAGES_PER_TRACK,
    tracks: Sequence[str] = tuple(TRACK_NAMES),
    span: float | None = None,
    port: int = BASE_PORT,
) -> list[Path]:
    """Capture every track of ``tracks`` and write the PNGs and ``capture.json`` into ``out_dir``.

    Returns the grayscale images' paths (``track_a_00.png`` ...), in name order."""
    out_dir = Path(out_dir)
    (out_dir / "rgb").mkdir(parents=True, exist_ok=True)
    paths, manifest = [], []
    for track in tracks:
        prefix = TRACK_NAMES.get(track, track)
        for frame in capture_track(track, per_track, span, port):
            name = f"{prefix}_{frame['k']:02d}.png"
            _save_png(frame["gray"], out_dir / name)
            _save_png(frame["rgb"], out_dir / "rgb" / name)
            paths.append(out_dir / name)
            kept = {key: frame[key] for key in ("k", "target", *_KEPT)}
            manifest.append({"file": name, "track": track, **kept})
    (out_dir / "capture.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return sorted(paths)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Section 7.2's training images from TORCS.")
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    p.add_argument("--per-track", type=int, default=IMAGES_PER_TRACK)
    p.add_argument("--port", type=int, default=BASE_PORT)
    args = p.parse_args(argv)
    written = save_training_images(args.out, args.per_track, port=args.port)
    print(f"wrote {len(written)} images (and rgb/, capture.json) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
