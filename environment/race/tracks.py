"""Race tracks as data: a closed centreline with a width (Section 5.2, Figure 5.2).

A :class:`Track` is a closed circuit given by waypoints that a periodic
Catmull-Rom spline joins into a smooth centreline, resampled at equal arc-length
spacing. The track surface spans ``width`` metres around the centreline, and a
wall stands on both sides at ``wall_offset`` metres from it.

The two training tracks of Section 5.2 are exact mirror images: track B is
track A reflected in the x axis (``y -> -y``), so with respect to the starting
line every left turn of A is a right turn of B. :func:`mirror_track` builds
such a twin for any track, and :func:`make_track` builds one from a user's
own waypoints, so a user can add a track.

Coordinates are metres. The car drives in the order of the centreline points;
``s`` is the arc length from the starting line (point 0) in that direction.
The lateral offset ``d`` is positive to the left of the driving direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np

# Waypoints of track A (metres). The car starts at the first point heading to
# the second. The layout mixes long straights, a hairpin, a sweeper, an S-bend
# and tight and wide turns of both directions, so that a controller has to read
# the image to know which way to steer (Section 5.2).
TRACK_A_WAYPOINTS = (
    (0.0, 0.0),
    (25.0, 0.0),
    (50.0, 0.0),
    (66.0, 6.0),
    (72.0, 22.0),
    (64.0, 36.0),
    (48.0, 40.0),
    (36.0, 48.0),
    (36.0, 64.0),
    (46.0, 76.0),
    (46.0, 92.0),
    (30.0, 102.0),
    (12.0, 98.0),
    (2.0, 84.0),
    (-6.0, 66.0),
    (-22.0, 58.0),
    (-38.0, 60.0),
    (-50.0, 48.0),
    (-48.0, 30.0),
    (-34.0, 14.0),
    (-22.0, 2.0),
)


@dataclass(frozen=True)
class Track:
    """A closed race track (Section 5.2).

    Built by :func:`make_track`; the arrays are read-only views of the
    resampled centreline.
    """

    name: str
    """Name used to pick the track, e.g. ``"track_a"``."""
    points: np.ndarray = field(repr=False)
    """(M, 2) centreline points in metres, equally spaced by ``spacing``, closed (M -> 0)."""
    width: float
    """Width of the asphalt in metres (edge line to edge line)."""
    wall_offset: float
    """Distance of both walls from the centreline in metres (> width / 2)."""
    spacing: float
    """Arc-length spacing of ``points`` in metres."""
    mirror_of: str | None = None
    """Name of the track this one mirrors (y -> -y), if any."""

    @property
    def length(self) -> float:
        """Lap length in metres along the centreline."""
        return float(len(self.points) * self.spacing)

    @property
    def tangents(self) -> np.ndarray:
        """(M, 2) unit tangent of segment i -> i+1."""
        seg = np.roll(self.points, -1, axis=0) - self.points
        return seg / np.linalg.norm(seg, axis=1, keepdims=True)

    @property
    def curvature(self) -> np.ndarray:
        """(M,) signed curvature (1/m) at each point, positive for a left turn."""
        t = self.tangents
        t_prev = np.roll(t, 1, axis=0)
        cross = t_prev[:, 0] * t[:, 1] - t_prev[:, 1] * t[:, 0]
        dot = (t_prev * t).sum(axis=1)
        return np.arctan2(cross, dot) / self.spacing

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """(x, y, heading) exactly on the starting line, facing the driving direction."""
        t = self.tangents[0]
        return float(self.points[0, 0]), float(self.points[0, 1]), float(np.arctan2(t[1], t[0]))

    def project(self, xy: np.ndarray, hint: np.ndarray | None = None, window: int = 8):
        """Project positions onto the centreline.

        ``xy`` is (N, 2). Returns ``(s, d, index, normal)``: arc length (m),
        signed lateral offset (m, left positive), index of the segment and the
        unit left normal there. ``hint`` (N,) are segment indices near the
        answer (e.g. from the previous step); without it a global search runs.
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        m = len(self.points)
        if hint is None:
            dist2 = ((xy[:, None, :] - self.points[None, :, :]) ** 2).sum(-1)
            hint = dist2.argmin(axis=1)
        cand = (np.asarray(hint)[:, None] + np.arange(-window, window + 1)[None, :]) % m
        a = self.points[cand]  # (N, C, 2)
        t = self.tangents[cand]
        rel = xy[:, None, :] - a
        along = np.clip((rel * t).sum(-1), 0.0, self.spacing)
        foot = a + along[..., None] * t
        dist2 = ((xy[:, None, :] - foot) ** 2).sum(-1)
        best = dist2.argmin(axis=1)
        rows = np.arange(len(xy))
        idx = cand[rows, best]
        along_b = along[rows, best]
        tb = t[rows, best]
        normal = np.stack([-tb[:, 1], tb[:, 0]], axis=1)
        d = (rel[rows, best] * normal).sum(-1)
        s = (idx * self.spacing + along_b) % self.length
        return s, d, idx, normal

    @cached_property
    def edges(self) -> np.ndarray:
        """(2, M, 2) the asphalt's left and right edge lines (closed polylines, metres).

        Each centreline point moved by half the width along its vertex normal
        (the mean of the normals of the two segments that meet there)."""
        t = self.tangents
        n = np.stack([-t[:, 1], t[:, 0]], axis=1)
        vertex = n + np.roll(n, 1, axis=0)
        vertex /= np.linalg.norm(vertex, axis=1, keepdims=True)
        half = self.width / 2
        return np.stack([self.points + half * vertex, self.points - half * vertex])

    @cached_property
    def _edge_segments(self) -> tuple[np.ndarray, np.ndarray]:
        start = self.edges.reshape(-1, 2)
        return start, np.roll(self.edges, -1, axis=1).reshape(-1, 2) - start

    def edge_distances(
        self, xy: np.ndarray, directions: np.ndarray, max_range: float = 200.0
    ) -> np.ndarray:
        """Distance from ``xy`` (2,) along each unit vector of ``directions`` (K, 2) to the
        first asphalt edge, in metres; ``max_range`` where no edge lies within it."""
        start, e = self._edge_segments
        w = start - np.asarray(xy, dtype=np.float64).reshape(1, 2)
        u = np.asarray(directions, dtype=np.float64).reshape(-1, 2)
        # p + t u = start + f e  ->  t = (w x e) / (u x e),  f = (w x u) / (u x e)
        ux, uy = u[:, :1], u[:, 1:]
        denom = ux * e[:, 1] - uy * e[:, 0]
        w_cross_e = w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]
        w_cross_u = uy * w[:, 0] - ux * w[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = w_cross_e / denom
            f = w_cross_u / denom
        hit = (t >= 0) & (f >= 0) & (f <= 1)  # NaN and inf from denom == 0 fail these
        return np.minimum(np.where(hit, t, np.inf).min(axis=1), max_range)

    def point_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centreline position (N, 2) and unit tangent (N, 2) at arc length ``s`` (m)."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        idx = np.floor(s / self.spacing).astype(np.int64) % len(self.points)
        frac = s - idx * self.spacing
        t = self.tangents[idx]
        return self.points[idx] + frac[..., None] * t, t


def _catmull_rom_closed(waypoints: np.ndarray, samples_per_segment: int = 200) -> np.ndarray:
    """Dense points on the closed centripetal-free (uniform) Catmull-Rom spline."""
    p = np.asarray(waypoints, dtype=np.float64)
    n = len(p)
    u = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(n):
        p0, p1, p2, p3 = p[(i - 1) % n], p[i], p[(i + 1) % n], p[(i + 2) % n]
        out.append(
            0.5
            * (
                2 * p1
                + (-p0 + p2) * u
                + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2
                + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3
            )
        )
    return np.concatenate(out)


def _smooth_closed(points: np.ndarray, sigma_points: float) -> np.ndarray:
    if sigma_points <= 0:
        return points
    half = int(np.ceil(3 * sigma_points))
    offsets = np.arange(-half, half + 1)
    weights = np.exp(-0.5 * (offsets / sigma_points) ** 2)
    weights /= weights.sum()
    return sum(w * np.roll(points, -o, axis=0) for o, w in zip(offsets, weights))


def _resample_closed(dense: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    closed = np.vstack([dense, dense[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = cum[-1]
    m = round(total / spacing)
    actual = total / m
    s = np.arange(m) * actual
    x = np.interp(s, cum, closed[:, 0])
    y = np.interp(s, cum, closed[:, 1])
    return np.stack([x, y], axis=1), actual


def make_track(
    name: str,
    waypoints,
    width: float = 8.0,
    wall_offset: float = 6.0,
    spacing: float = 0.5,
    smoothing: float = 4.0,
    min_clearance: float | None = None,
) -> Track:
    """Build a closed :class:`Track` from waypoints (metres), checking it is drivable.

    The spline through the waypoints is smoothed with a circular Gaussian of
    ``smoothing`` metres (standard deviation) so curvature has no kinks.
    Raises ``ValueError`` if the walls of two parts of the track would overlap
    (centreline parts closer than ``min_clearance``, default
    ``2 * wall_offset + 2``) or a turn is tighter than the wall offset.
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 4:
        raise ValueError(
            f"track {name!r}: waypoints must be (K>=4, 2) metres, got shape {wp.shape}"
        )
    if not wall_offset > width / 2:
        raise ValueError(
            f"track {name!r}: wall_offset {wall_offset} must exceed width/2 = {width / 2}"
        )
    dense, _ = _resample_closed(_catmull_rom_closed(wp), spacing)
    points, actual = _resample_closed(_smooth_closed(dense, smoothing / spacing), spacing)
    track = Track(name=name, points=points, width=width, wall_offset=wall_offset, spacing=actual)
    _check_clearance(track, 2 * wall_offset + 2 if min_clearance is None else min_clearance)
    return track


def _check_clearance(track: Track, min_clearance: float) -> None:
    p = track.points
    m = len(p)
    dist = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    along = np.minimum(np.abs(i - j), m - np.abs(i - j)) * track.spacing
    # Points far apart along the track must be far apart in space.
    bad = (along > np.pi * min_clearance) & (dist < min_clearance)
    if bad.any():
        a, b = np.argwhere(bad)[0]
        raise ValueError(
            f"track {track.name!r}: centreline at s={a * track.spacing:.1f} m and "
            f"s={b * track.spacing:.1f} m are only {dist[a, b]:.1f} m apart; walls need "
            f"{min_clearance:.1f} m. Move the waypoints apart."
        )
    kappa = np.abs(track.curvature).max()
    if kappa * track.wall_offset >= 1.0:
        raise ValueError(
            f"track {track.name!r}: tightest turn radius {1 / kappa:.1f} m is below the wall "
            f"offset {track.wall_offset} m; widen the turn."
        )


def mirror_track(track: Track, name: str) -> Track:
    """The mirror image of ``track`` in the x axis (Section 5.2): left and right turns swap."""
    pts = track.points * np.array([1.0, -1.0])
    return Track(
        name=name,
        points=pts,
        width=track.width,
        wall_offset=track.wall_offset,
        spacing=track.spacing,
        mirror_of=track.name,
    )


@cache
def builtin_tracks() -> dict[str, Track]:
    """The two mirror-image training tracks of Section 5.2: ``track_a`` and ``track_b``."""
    a = make_track("track_a", TRACK_A_WAYPOINTS)
    return {"track_a": a, "track_b": mirror_track(a, "track_b")}


_USER_TRACKS: dict[str, Track] = {}


def register_track(track: Track) -> None:
    """Make a user's track available by name to the environments."""
    if track.name in builtin_tracks():
        raise ValueError(f"{track.name!r} is a built-in track name; pick another")
    _USER_TRACKS[track.name] = track


def registered_tracks() -> dict[str, Track]:
    """The user's tracks registered with :func:`register_track`, by name (a copy)."""
    return dict(_USER_TRACKS)


def register_mirror_pair(track: Track, mirror_name: str) -> tuple[str, str]:
    """Register ``track`` and its mirror image (:func:`mirror_track`) as ``mirror_name``,
    the pair of Section 5.2 that a race fitness takes the minimum over; returns the two names."""
    register_track(track)
    register_track(mirror_track(track, mirror_name))
    return track.name, mirror_name


def get_track(name_or_track: str | Track) -> Track:
    """Look up a track by name (built-in or registered), or pass a :class:`Track` through."""
    if isinstance(name_or_track, Track):
        return name_or_track
    tracks = {**builtin_tracks(), **_USER_TRACKS}
    if name_or_track not in tracks:
        raise KeyError(f"unknown track {name_or_track!r}; known tracks: {sorted(tracks)}")
    return tracks[name_or_track]
