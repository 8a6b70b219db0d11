"""The racetrack arena of the robot-car testbed (Section 6.4, Figure 6.1b).

Section 6.4: "a 48-inch by 72-inch white surface, with surrounding walls and
inner walls, which defines a racetrack shape. The racetrack surface has a thick
middle stripe, and on the inner side has a thin stripe and a series of angled
markers. A series of yellow and red marker lines are placed at regular
intervals along the racetrack."

The kit's model (units: metres, x to the right, y up, origin at the lower-left
corner of the surface):

* Outer walls run along the edge of the 48 x 72 inch surface; the inner walls
  enclose a rectangular island in the middle. The lane between them has the
  same width on all four sides, so the drivable region is a rectangular ring.
  Walls are solid regions (everything outside the surface, everything inside
  the island), so a body can never tunnel through them.
* The track's centreline runs at half the lane width from the island: straight
  along the island's sides, quarter circles around its corners. The arc length
  ``s`` along it (counter-clockwise, starting at the lower straight's left end)
  and the distance ``d`` from the island give every floor point track
  coordinates (:meth:`Arena.track_coordinates`).
* The correct driving direction is counter-clockwise, island on the robot's
  left, so an optimal lap uses "forward" and "left" (Section 8.3.3). Marker
  pairs cross the lane on the straights: a yellow line, then a red line a few
  centimetres further on, so a robot driving the correct way meets yellow
  first.
* Markings are painted into a floor raster of class labels (:data:`LABELS`) at
  ``ArenaConfig.texel`` metres per texel; the camera samples its colours
  (:data:`PALETTE`) and the colour sensor reads its labels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

INCH = 0.0254

# Floor classes read by the colour sensor (Section 6.2) and drawn by the camera.
WHITE, BLACK, YELLOW, RED, OUTSIDE = 0, 1, 2, 3, 4
LABELS = {WHITE: "white", BLACK: "black", YELLOW: "yellow", RED: "red", OUTSIDE: "outside"}

# RGB of each floor class, and of walls and the room beyond them. Chosen so that
# every class stays distinct after the server's grayscale conversion
# (BT.601 luma: white 234, black 30, yellow 191, red 81, walls 80-125 as shaded, room 70).
PALETTE = np.array(
    [
        (235, 235, 228),  # white surface
        (30, 30, 30),  # black stripes and angled markers
        (240, 200, 20),  # yellow marker line
        (200, 30, 35),  # red marker line
        (70, 70, 75),  # room floor beyond the outer walls
    ],
    dtype=np.uint8,
)
WALL_RGB = np.array((150, 120, 85), dtype=np.float32)
SKY_RGB = np.array((70, 70, 75), dtype=np.uint8)


@dataclass(frozen=True)
class ArenaConfig:
    """Geometry of the racetrack (Section 6.4); lengths in metres."""

    width: float = 48 * INCH
    """Extent of the white surface along x (the thesis's 48 inches)."""
    length: float = 72 * INCH
    """Extent of the white surface along y (the thesis's 72 inches)."""
    lane_width: float = 0.36
    """Distance between the inner and outer walls (not in the thesis; a lane a
    little wider than the robot's diagonal so that it can spin in place)."""
    wall_height: float = 0.15
    """Height of the walls (not in the thesis; higher than the camera, so the
    robot never sees over them)."""
    middle_stripe_width: float = 0.05
    """Width of the thick black middle stripe along the centreline."""
    thin_stripe_width: float = 0.012
    """Width of the thin black stripe on the inner side."""
    thin_stripe_offset: float = 0.045
    """Distance of the thin stripe's centre from the inner wall."""
    angled_marker_length: float = 0.07
    """Length of each angled marker dash."""
    angled_marker_width: float = 0.012
    """Width of each angled marker dash."""
    angled_marker_spacing: float = 0.15
    """Arc-length spacing of the angled markers along the centreline."""
    angled_marker_angle_deg: float = 45.0
    """Angle of each dash to the driving direction (pointing forward-outward)."""
    marker_line_width: float = 0.02
    """Width of the yellow and red marker lines (3/4-inch tape)."""
    marker_pair_gap: float = 0.05
    """Centre-to-centre distance from a pair's yellow line to its red line."""
    markers_per_long_side: int = 2
    """Marker pairs on each long straight; the short straights get one each."""
    texel: float = 0.0025
    """Resolution of the floor raster, metres per texel."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle ``[x0, x1] x [y0, y1]``."""

    x0: float
    y0: float
    x1: float
    y1: float


@dataclass
class Arena:
    """The racetrack: walls, floor markings and track coordinates (Section 6.4)."""

    config: ArenaConfig = field(default_factory=ArenaConfig)

    def __post_init__(self) -> None:
        c = self.config
        if 2 * c.lane_width >= min(c.width, c.length):
            raise ValueError(
                f"ArenaConfig.lane_width={c.lane_width} leaves no island in a "
                f"{c.width:.3f} x {c.length:.3f} m surface; use less than half the width"
            )
        self.outer = Box(0.0, 0.0, c.width, c.length)
        self.island = Box(
            c.lane_width, c.lane_width, c.width - c.lane_width, c.length - c.lane_width
        )
        self.radius = c.lane_width / 2
        self._straights = (self.island.x1 - self.island.x0, self.island.y1 - self.island.y0)
        self.lap_length = 2 * sum(self._straights) + 2 * math.pi * self.radius
        self.marker_positions = self._marker_positions()
        self.labels = self._paint_labels()
        self.texture = PALETTE[self.labels]

    # ----- walls -------------------------------------------------------------
    def wall_segments(self) -> np.ndarray:
        """The 8 wall faces as ``(8, 4)`` rows ``x0, y0, x1, y1`` (outer, then island)."""
        rows = []
        for b in (self.outer, self.island):
            corners = [(b.x0, b.y0), (b.x1, b.y0), (b.x1, b.y1), (b.x0, b.y1)]
            for i in range(4):
                (ax, ay), (bx, by) = corners[i], corners[(i + 1) % 4]
                rows.append((ax, ay, bx, by))
        return np.array(rows, dtype=np.float64)

    def polygon_hits_wall(self, corners: list[tuple[float, float]]) -> bool:
        """True if a convex polygon leaves the surface or overlaps the island."""
        o, isl = self.outer, self.island
        xs = [p[0] for p in corners]
        ys = [p[1] for p in corners]
        if min(xs) < o.x0 or max(xs) > o.x1 or min(ys) < o.y0 or max(ys) > o.y1:
            return True
        return _convex_overlaps_box(corners, isl)

    # ----- track coordinates -------------------------------------------------
    def track_coordinates(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` along the centreline and distance ``d`` from the island.

        ``s`` grows counter-clockwise (the correct direction) from 0 at the lower
        straight's left end to :attr:`lap_length`; ``d`` is the Euclidean
        distance to the island (negative inside it).
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        b, r = self.island, self.radius
        lx, ly = self._straights
        q = 0.5 * math.pi * r
        dx = np.where(x < b.x0, x - b.x0, np.where(x > b.x1, x - b.x1, 0.0))
        dy = np.where(y < b.y0, y - b.y0, np.where(y > b.y1, y - b.y1, 0.0))
        d = np.hypot(dx, dy)
        inside = (dx == 0) & (dy == 0)
        d = np.where(inside, -np.minimum.reduce([x - b.x0, b.x1 - x, y - b.y0, b.y1 - y]), d)
        s = np.zeros(np.broadcast(x, y).shape)
        bottom, right = (dy < 0) & (dx == 0), (dx > 0) & (dy == 0)
        top, left = (dy > 0) & (dx == 0), (dx < 0) & (dy == 0)
        s = np.where(bottom, x - b.x0, s)
        s = np.where(right, lx + q + (y - b.y0), s)
        s = np.where(top, 2 * lx - (x - b.x0) + ly + 2 * q, s)  # x runs backwards
        s = np.where(left, 2 * lx + ly + 3 * q + (b.y1 - y), s)
        ang = np.arctan2(dy, dx)
        s = np.where((dx > 0) & (dy < 0), lx + (ang + 0.5 * math.pi) * r, s)
        s = np.where((dx > 0) & (dy > 0), lx + q + ly + ang * r, s)
        s = np.where((dx < 0) & (dy > 0), 2 * lx + ly + 2 * q + (ang - 0.5 * math.pi) * r, s)
        s = np.where((dx < 0) & (dy < 0), 2 * lx + 2 * ly + 3 * q + (ang + math.pi) * r, s)
        return s, d

    def centreline_pose(self, s: float) -> tuple[float, float, float]:
        """Pose ``(x, y, heading)`` on the centreline at arc length ``s``, facing the
        correct (counter-clockwise) direction."""
        b, r = self.island, self.radius
        lx, ly = self._straights
        q = 0.5 * math.pi * r
        s = s % self.lap_length
        pieces = [
            (lx, lambda u: (b.x0 + u, b.y0 - r, 0.0)),
            (q, lambda u: _arc(b.x1, b.y0, r, -0.5 * math.pi + u / r)),
            (ly, lambda u: (b.x1 + r, b.y0 + u, 0.5 * math.pi)),
            (q, lambda u: _arc(b.x1, b.y1, r, u / r)),
            (lx, lambda u: (b.x1 - u, b.y1 + r, math.pi)),
            (q, lambda u: _arc(b.x0, b.y1, r, 0.5 * math.pi + u / r)),
            (ly, lambda u: (b.x0 - r, b.y1 - u, -0.5 * math.pi)),
            (q, lambda u: _arc(b.x0, b.y0, r, math.pi + u / r)),
        ]
        for length, pose in pieces:
            if s <= length:
                return pose(s)
            s -= length
        return pieces[-1][1](pieces[-1][0])

    # ----- floor -------------------------------------------------------------
    def floor_label(self, x: float, y: float) -> int:
        """Class label of the floor raster at a point (:data:`LABELS`)."""
        t = self.config.texel
        i, j = int(y / t), int(x / t)
        h, w = self.labels.shape
        if 0 <= i < h and 0 <= j < w:
            return int(self.labels[i, j])
        return OUTSIDE

    def _marker_positions(self) -> np.ndarray:
        """Arc lengths of the yellow lines, regular along each straight."""
        lx, ly = self._straights
        q = 0.5 * math.pi * self.radius
        n_long = self.config.markers_per_long_side
        starts = [0.0, lx + q, lx + ly + 2 * q, 2 * lx + ly + 3 * q]
        lengths = [lx, ly, lx, ly]
        counts = [1 if length == min(lengths) else n_long for length in lengths]
        if lx == ly:
            counts = [n_long] * 4
        out = []
        for s0, length, n in zip(starts, lengths, counts):
            for k in range(n):
                out.append(s0 + length * (k + 0.5) / n - self.config.marker_pair_gap / 2)
        return np.array(out)

    def _paint_labels(self) -> np.ndarray:
        """Rasterise the floor markings into class labels (Section 6.4)."""
        c = self.config
        t = c.texel
        h, w = round(c.length / t), round(c.width / t)
        ys, xs = np.mgrid[0:h, 0:w]
        x, y = (xs + 0.5) * t, (ys + 0.5) * t
        s, d = self.track_coordinates(x, y)
        labels = np.full((h, w), WHITE, dtype=np.uint8)
        on_lane = (d >= 0) & (d <= c.lane_width)
        labels[on_lane & (np.abs(d - self.radius) <= c.middle_stripe_width / 2)] = BLACK
        labels[on_lane & (np.abs(d - c.thin_stripe_offset) <= c.thin_stripe_width / 2)] = BLACK
        # Angled dashes between the thin stripe and the middle stripe.
        d_c = 0.5 * (c.thin_stripe_offset + self.radius - c.middle_stripe_width / 2)
        ds = (s % c.angled_marker_spacing) - c.angled_marker_spacing / 2
        a = math.radians(c.angled_marker_angle_deg)
        along = ds * math.cos(a) - (d - d_c) * math.sin(a)
        across = ds * math.sin(a) + (d - d_c) * math.cos(a)
        dash = (np.abs(along) <= c.angled_marker_length / 2) & (
            np.abs(across) <= c.angled_marker_width / 2
        )
        labels[on_lane & dash] = BLACK
        # Marker lines across the lane, on the straights only (where "across" is clear).
        straight = on_lane & self._straight_mask(x, y)
        for s_y in self.marker_positions:
            labels[straight & (np.abs(s - s_y) <= c.marker_line_width / 2)] = YELLOW
            s_r = s_y + c.marker_pair_gap
            labels[straight & (np.abs(s - s_r) <= c.marker_line_width / 2)] = RED
        return labels

    def _straight_mask(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        b = self.island
        return ((x >= b.x0) & (x <= b.x1)) | ((y >= b.y0) & (y <= b.y1))


def _arc(cx: float, cy: float, r: float, ang: float) -> tuple[float, float, float]:
    return cx + r * math.cos(ang), cy + r * math.sin(ang), ang + 0.5 * math.pi


def _convex_overlaps_box(corners: list[tuple[float, float]], box: Box) -> bool:
    """Separating-axis test between a convex polygon and an axis-aligned box."""
    xs = [p[0] for p in corners]
    ys = [p[1] for p in corners]
    if max(xs) <= box.x0 or min(xs) >= box.x1 or max(ys) <= box.y0 or min(ys) >= box.y1:
        return False
    box_pts = [(box.x0, box.y0), (box.x1, box.y0), (box.x1, box.y1), (box.x0, box.y1)]
    n = len(corners)
    for i in range(n):
        ax, ay = corners[i]
        bx, by = corners[(i + 1) % n]
        nx, ny = by - ay, ax - bx
        poly = [nx * px + ny * py for px, py in corners]
        other = [nx * px + ny * py for px, py in box_pts]
        if max(poly) <= min(other) or max(other) <= min(poly):
            return False
    return True
