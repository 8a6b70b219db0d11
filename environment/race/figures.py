"""Figures of Chapter 5 drawn from the simulator.

* :func:`figure_5_1` -- a driver's-view frame at full resolution next to the
  64x64 luminance observation made from it (Figure 5.1a/b).
* :func:`figure_5_2` -- the layouts of the two mirror-image tracks
  (Figure 5.2), optionally with the path of a car overlaid.

Both take optional matplotlib axes and return the figure. :func:`mirror_views`
gives the frames that show the mirror symmetry of Section 5.2 (notebook 00,
Exercise 1).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from environment.race.driver import PurePursuitDriver
from environment.race.render import Renderer, downsample_luminance
from environment.race.simulator import RaceBatch
from environment.race.tracks import Track, builtin_tracks, get_track


def default_pose(track: Track | str, arc_length: float = 40.0) -> np.ndarray:
    """A pose on the centreline of ``track`` (a :class:`Track` or a track's name)
    ``arc_length`` metres past the start, facing forward."""
    p, t = get_track(track).point_at(np.array([arc_length]))
    return np.array([p[0, 0], p[0, 1], np.arctan2(t[0, 1], t[0, 0])])


def figure_5_1(track="track_a", pose=None, axes=None, full_size: int = 256):
    """Figure 5.1: (a) the full-resolution colour view, (b) the 64x64 grayscale observation.

    ``pose`` is ``(x, y, heading)``; by default 40 m past the starting line,
    where a left turn begins. Panel (b) is the luminance of panel (a)
    averaged over blocks, as the thesis's preprocessing does.
    """
    track = get_track(track)
    pose = default_pose(track) if pose is None else np.asarray(pose, dtype=float)
    renderer = Renderer([track])
    full = renderer.render(pose[None], [0], size=full_size, channels="rgb")[0]
    small = downsample_luminance(full[None])[0]
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(8, 4))
    else:
        fig = axes[0].figure
    axes[0].imshow(full)
    axes[0].set_title(f"(a) driver's view, {full_size}x{full_size} colour")
    axes[1].imshow(small, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    axes[1].set_title("(b) luminance, 64x64")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    return fig


def _edges(track: Track, offset: float) -> tuple[np.ndarray, np.ndarray]:
    t = track.tangents
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    left = np.vstack([track.points + offset * n, track.points[:1] + offset * n[:1]])
    right = np.vstack([track.points - offset * n, track.points[:1] - offset * n[:1]])
    return left, right


def draw_track(ax, track: Track, path: np.ndarray | None = None) -> None:
    """Draw one track layout (asphalt, walls, start line, direction) on ``ax``."""
    left, right = _edges(track, track.width / 2)
    ax.fill(
        np.concatenate([left[:, 0], right[::-1, 0]]),
        np.concatenate([left[:, 1], right[::-1, 1]]),
        color="0.55",
        lw=0,
    )
    for edge in _edges(track, track.wall_offset):
        ax.plot(edge[:, 0], edge[:, 1], color="firebrick", lw=1.2)
    x, y, h = track.start_pose
    n = np.array([-np.sin(h), np.cos(h)]) * track.width / 2
    ax.plot([x - n[0], x + n[0]], [y - n[1], y + n[1]], color="k", lw=3)
    ax.annotate(
        "",
        xy=(x + 12 * np.cos(h), y + 12 * np.sin(h)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "->", "color": "k", "lw": 1.5},
    )
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color="royalblue", lw=1.2, label="car path")
    ax.set_aspect("equal")
    ax.set_title(f"{track.name} ({track.length:.0f} m lap)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def figure_5_2(tracks=("track_a", "track_b"), paths=None, axes=None):
    """Figure 5.2: the two mirror-image track layouts, start line and driving direction.

    ``paths`` optionally gives one (T, 2) array of car positions per track
    (e.g. from :func:`driver_paths`) to overlay.
    """
    tracks = [get_track(t) for t in tracks]
    if axes is None:
        fig, axes = plt.subplots(1, len(tracks), figsize=(5 * len(tracks), 5))
        axes = np.atleast_1d(axes)
    else:
        fig = axes[0].figure
    for i, (ax, track) in enumerate(zip(axes, tracks)):
        draw_track(ax, track, None if paths is None else paths[i])
    return fig


def mirror_views(pose_a, pose_b) -> tuple[dict[str, np.ndarray], float]:
    """The 64x64 views that test a mirrored pose (Section 5.2; notebook 00, Exercise 1).

    Renders ``track_a`` at ``pose_a`` and ``track_b`` at ``pose_b`` (each ``(x, y, heading)``)
    and returns the frames ``{"track_a", "track_a flipped", "track_b, your pose"}`` with the
    mean absolute difference, in grey levels, between the flipped ``track_a`` view and the
    ``track_b`` one: 0 when ``pose_b`` is the mirror image of ``pose_a``.
    """
    tracks = builtin_tracks()
    view_a = Renderer([tracks["track_a"]]).render(np.asarray(pose_a)[None], [0])[0]
    view_b = Renderer([tracks["track_b"]]).render(np.asarray(pose_b)[None], [0])[0]
    gap = float(np.abs(view_a[:, ::-1].astype(float) - view_b).mean())
    views = {"track_a": view_a, "track_a flipped": view_a[:, ::-1], "track_b, your pose": view_b}
    return views, gap


def driver_paths(tracks=("track_a", "track_b"), control_steps: int = 500) -> list[np.ndarray]:
    """Positions of the built-in driver over ``control_steps`` on each track."""

    batch = RaceBatch(list(tracks))
    driver = PurePursuitDriver()
    positions = [batch.pose[:, :2].copy()]
    for _ in range(control_steps):
        batch.step(driver.act(batch), observe=False)
        positions.append(batch.pose[:, :2].copy())
    stacked = np.stack(positions)
    return [stacked[:, i] for i in range(len(tracks))]


__all__ = [
    "builtin_tracks",
    "default_pose",
    "draw_track",
    "driver_paths",
    "figure_5_1",
    "figure_5_2",
    "mirror_views",
]
