"""The robot's forward camera and the server's grayscale conversion (Section 6.7).

Section 6.7: "Video is captured on the robot at 30 frames per second with
64x64 pixel resolution. When it is received by the server, it is converted to
grayscale and sampled once per time step."

The simulated Raspberry Pi camera is a pinhole camera mounted on the front of
the robot, tilted down, rendering by ray casting:

* each pixel's ray has a fixed direction in the robot's frame; it either
  meets the floor (sampled from the arena's floor raster: stripes, angled
  markers, yellow and red lines), or a wall face first (wood colour, shaded
  by the face's orientation and darker towards the floor), or passes over the
  walls and meets the room beyond (dark gray; with the default geometry the
  lens is below the wall tops, so this does not happen);
* the field of view is the Pi camera v1's 54 x 41 degrees squeezed into a
  square 64 x 64 image, as a plain resize of its 4:3 picture would do;
* rays are cast at ``supersample`` x ``supersample`` per pixel and averaged,
  as a real sensor integrates light over a pixel, so thin stripes do not
  alias into flicker.

:func:`to_grayscale` is the server's conversion: ITU-R BT.601 luma,
``L = (299 R + 587 G + 114 B) / 1000``, computed by Pillow's
``Image.convert("L")`` so that the in-process environment and a server decoding
the robot's JPEG frames produce the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from PIL import Image

from environment.robot.arena import OUTSIDE, PALETTE, SKY_RGB, WALL_RGB, Arena


@dataclass(frozen=True)
class CameraConfig:
    """The forward camera (Section 6.7); SI units and degrees."""

    size: int = 64
    """Image width and height in pixels (the thesis's 64 x 64)."""
    fps: float = 30.0
    """Frames per second (the thesis's 30); one physics step per frame."""
    horizontal_fov_deg: float = 54.0
    """Horizontal field of view (Raspberry Pi camera v1)."""
    vertical_fov_deg: float = 41.0
    """Vertical field of view (Raspberry Pi camera v1)."""
    height: float = 0.12
    """Height of the lens above the floor (below the wall tops)."""
    forward_offset: float = 0.08
    """Distance of the lens ahead of the body centre."""
    pitch_deg: float = 25.0
    """Downward tilt of the optical axis."""
    supersample: int = 2
    """Rays per pixel along each axis (averaged)."""
    max_distance: float = 6.0
    """Rays meeting nothing closer are drawn as the room."""


class Camera:
    """Ray-casting renderer of the robot's view (Section 6.7, Figure 6.2)."""

    def __init__(self, arena: Arena, config: CameraConfig | None = None) -> None:
        self.arena = arena
        self.config = c = config or CameraConfig()
        n = c.size * c.supersample
        u = (np.arange(n) + 0.5) / n * 2 - 1  # -1 (left) .. 1 (right)
        v = 1 - (np.arange(n) + 0.5) / n * 2  # 1 (top) .. -1 (bottom)
        uu, vv = np.meshgrid(u, v)
        x = uu * math.tan(math.radians(c.horizontal_fov_deg) / 2)
        y = vv * math.tan(math.radians(c.vertical_fov_deg) / 2)
        p = math.radians(c.pitch_deg)
        # Ray = forward_h * (cos p + y sin p) - right * x + up * (y cos p - sin p), robot frame
        # with x_r forward and y_r to the left.
        self._fwd = (math.cos(p) + y * math.sin(p)).ravel()
        self._left = (-x).ravel()
        self._up = (y * math.cos(p) - math.sin(p)).ravel()
        down = self._up < 0
        t_floor = np.full(self._up.shape, np.inf)
        t_floor[down] = c.height / -self._up[down]
        horiz = np.hypot(self._fwd, self._left)
        t_floor = np.minimum(t_floor, c.max_distance / horiz)
        self._floor_ok = down & (t_floor * horiz < c.max_distance * 0.999)
        # float32 halves the memory traffic of the per-frame ray casting.
        self._fwd, self._left, self._up = (
            a.astype(np.float32) for a in (self._fwd, self._left, self._up)
        )
        self._t_floor = t_floor.astype(np.float32)
        self._walls = arena.wall_segments()
        normals = np.stack(
            [self._walls[:, 3] - self._walls[:, 1], self._walls[:, 0] - self._walls[:, 2]], 1
        )
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        light = np.array([0.6, 0.8])
        self._wall_shade = (0.8 + 0.2 * np.abs(normals @ light)).astype(np.float32)
        self._texture = arena.texture.astype(np.float32)

    def camera_pose(self, x: float, y: float, heading: float) -> tuple[float, float]:
        """World position of the lens for a robot pose."""
        o = self.config.forward_offset
        return x + o * math.cos(heading), y + o * math.sin(heading)

    def render_rgb(self, x: float, y: float, heading: float) -> np.ndarray:
        """The camera image at a robot pose, ``(size, size, 3)`` uint8 RGB."""
        c = self.config
        cx, cy = self.camera_pose(x, y, heading)
        ch, sh = math.cos(heading), math.sin(heading)
        dx = self._fwd * ch - self._left * sh
        dy = self._fwd * sh + self._left * ch
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_dx, inv_dy = 1.0 / dx, 1.0 / dy
        t_best = self._t_floor.copy()
        wall_id = np.full(t_best.shape, -1, dtype=np.int64)
        z_lo, z_hi = -c.height, self.arena.config.wall_height - c.height
        for k, (x0, y0, x1, y1) in enumerate(self._walls):
            with np.errstate(invalid="ignore"):
                if x0 == x1:  # vertical face x = x0
                    t = (x0 - cx) * inv_dx
                    along = cy + t * dy
                    lo, hi = min(y0, y1), max(y0, y1)
                else:  # horizontal face y = y0
                    t = (y0 - cy) * inv_dy
                    along = cx + t * dx
                    lo, hi = min(x0, x1), max(x0, x1)
                z = t * self._up  # height of the hit relative to the lens
                hit = (
                    (t > 1e-9)
                    & (t < t_best)
                    & (along >= lo)
                    & (along <= hi)
                    & (z >= z_lo)
                    & (z <= z_hi)
                )
            np.copyto(t_best, t, where=hit)
            wall_id[hit] = k
        rgb = np.empty((t_best.size, 3), dtype=np.float32)
        floor = (wall_id < 0) & self._floor_ok
        fx = cx + t_best[floor] * dx[floor]
        fy = cy + t_best[floor] * dy[floor]
        texel = self.arena.config.texel
        h, w = self.arena.labels.shape
        i = np.floor(fy / texel).astype(np.int64)
        j = np.floor(fx / texel).astype(np.int64)
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        colours = np.empty((fx.size, 3), dtype=np.float32)
        colours[inside] = self._texture[i[inside], j[inside]]
        colours[~inside] = PALETTE[OUTSIDE]
        rgb[floor] = colours
        walls = wall_id >= 0
        # Faces shaded by orientation, and darker towards the floor (a cue to distance).
        z = (c.height + t_best[walls] * self._up[walls]) / self.arena.config.wall_height
        shade = self._wall_shade[wall_id[walls]] * (0.8 + 0.2 * np.clip(z, 0, 1))
        rgb[walls] = WALL_RGB[None, :] * shade[:, None]
        rgb[~(floor | walls)] = SKY_RGB
        s = c.supersample
        blocks = rgb.reshape(c.size, s, c.size, s, 3)
        img = sum(blocks[:, i, :, j] for i in range(s) for j in range(s)) * (1.0 / (s * s))
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def to_grayscale(rgb: np.ndarray) -> np.ndarray:
    """Section 6.7: the server's grayscale conversion (BT.601 luma via Pillow), uint8."""
    return np.asarray(Image.fromarray(np.ascontiguousarray(rgb), mode="RGB").convert("L"))
