"""Driver's-perspective camera for the pixel race simulator (Section 5.2, Figure 5.1).

The renderer is batched: one call draws the views of N cars, each on its own
track, headless, in one compiled loop over the cars (:mod:`environment.race.draw`).

How a frame is made
-------------------
* **Ground.** Each track is baked once into a top-down texture (asphalt, edge
  and centre lines, red/white kerbs on the inside of turns, gravel on the
  outside, grass, a chequered starting line) with a mip pyramid. For every
  pixel below the horizon the ground point it sees, in the car's frame, is
  precomputed (a pinhole camera over a flat ground plane), and so is the mip
  level that matches its footprint. A frame is then a rotation and translation
  of those offsets by the car's pose and one gather from the texture.
* **Walls.** Both track edges carry a wall. Each image column marches a ray
  over a raster of distance-to-wall (sphere tracing); the hit distance gives
  the rows the wall covers in that column and the arc length at the hit gives
  its panel pattern.
* **Sky.** Above the horizon a panorama (sky gradient, mountains, a few
  buildings and towers as landmarks) is indexed by the column's world azimuth,
  so it tells the heading.

:meth:`Renderer.render` returns 8-bit luminance frames (the observation of
Figure 5.1b) at ``size x size`` pixels, optionally supersampled; with
``channels="rgb"`` it returns the colour view at full resolution
(Figure 5.1a). The luminance of a texel is ``0.299 R + 0.587 G + 0.114 B``
(ITU-R BT.601), and the 64x64 observation of the full view is its luminance
averaged over 4x4 blocks -- :func:`downsample_luminance`.

Mirror tracks (``Track.mirror_of``) also mirror their scenery, so the frame on
track B at a mirrored pose is the left-right flip of the frame on track A.

Batch invariance
----------------
A car's frame is the same bits whatever other cars share the call, wherever
it sits in the batch, at every thread count and dispatch level: a race is
chaotic, and the GA's fitness memo and parallel evaluators assume a car's race
depends on that car alone. The drawing loop (:func:`environment.race.draw.draw_frames`)
runs over the cars one at a time and reads only the car's own row of the
per-car inputs; every float operation in it is one IEEE operation (a product,
a sum, a comparison, ``floor``: correctly rounded, and no fused multiply-add)
or a table lookup, so a frame does not depend on the batch (the tensor
renderer this replaced had to avoid BLAS kernels chosen by the batch size for
the same reason). The heading's cosine and sine come from numpy, element-wise.
``tests/test_row_invariance.py`` checks whole races alone and in batches, and
``tests/test_race_kernels.py`` that the frames are those of the tensor
renderer (the kit up to commit f1c319d), bit for bit.

Track textures and their caches are :mod:`environment.race.textures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from environment.race.draw import draw_frames
from environment.race.textures import (  # noqa: F401  (bake_track, TrackRaster: importable from here)
    FIELD,
    LUMA,
    MIP_LEVELS,
    PANORAMA_ROWS,
    PANORAMA_TOP_DEG,
    PANORAMA_WIDTH,
    TEXEL,
    TrackRaster,
    bake_track,
    luminance,
)
from environment.race.tracks import Track


@dataclass(frozen=True)
class CameraConfig:
    """Camera of the driver's view (Figure 5.1)."""

    fov_deg: float = 70.0
    """Horizontal (and vertical: square image) field of view in degrees."""
    height: float = 1.4
    """Eye height above the ground in metres."""
    horizon: float = 0.45
    """Row of the horizon as a fraction of the image height from the top."""
    wall_height: float = 2.0
    """Height of the walls in metres (above the eye, so walls hide what lies behind)."""
    max_distance: float = 200.0
    """Ray-march range in metres."""
    march_steps: int = 24
    """Sphere-tracing iterations per image column."""


# --------------------------------------------------------------------------- camera rays


@dataclass(frozen=True, eq=False)
class CameraGeometry:
    """What a ``size x size`` view of a :class:`CameraConfig` sees, per pixel and column."""

    f: float
    """Focal length in pixels."""
    cy: float
    """Row of the horizon (pixels from the top)."""
    ground_rows: np.ndarray
    """Indices of the rows below the horizon (they see the ground)."""
    fwd: np.ndarray
    """(ground rows, size) forward offset in metres of the ground point a pixel sees."""
    left: np.ndarray
    """(ground rows, size) leftward offset in metres of that ground point."""
    level: np.ndarray
    """(ground rows, size) mip level matching each ground pixel's footprint."""
    sky_rows: np.ndarray
    """Indices of the rows at or above the horizon."""
    pano_row: np.ndarray
    """Panorama row of each sky row."""
    alpha: np.ndarray
    """(size,) azimuth of each column relative to the heading (left positive)."""
    ray: np.ndarray
    """(size, 2) unit ray of each column in the car's frame (forward, left)."""
    cos_alpha: np.ndarray
    """(size,) cosine of ``alpha`` (ray length to forward depth)."""


@dataclass(frozen=True, eq=False)
class ViewGeometry(CameraGeometry):
    """A :class:`CameraGeometry` with the per-renderer constants :func:`draw_frames` reads."""

    basis: np.ndarray
    """(3, K) texel-space basis of the ground pixels' offsets, in the texel dtype."""
    level_flat: np.ndarray
    """(K,) mip level of each ground pixel, flattened."""
    view: tuple
    """Per column: unit rays (size, 2) float64, cosines and azimuths (size,) float32, and the
    wall's row constants (4,) float32: the horizon ``cy`` and ``top_k``, ``band_k``,
    ``bottom_k`` (the wall's top, band and foot lie at ``cy -+ k / depth``)."""
    ground: tuple
    """The basis, each ground pixel's mip level, and each level's texel offset and row width."""
    sky: tuple
    """Each sky row's first panorama texel, and the panorama's 2 pi, columns per radian
    (float32) and width."""


@cache
def _camera_geometry(size: int, camera: CameraConfig) -> CameraGeometry:
    """Per-pixel ground offsets, mip levels and per-column ray directions of a size x size view."""
    f = (size / 2) / math.tan(math.radians(camera.fov_deg) / 2)
    cy = camera.horizon * size
    cols = (np.arange(size) + 0.5 - size / 2) / f  # image x / focal (right positive)
    rows = np.arange(size) + 0.5
    ground_rows = np.nonzero(rows > cy + 0.5)[0]
    dv = rows[ground_rows] - cy
    z = camera.height * f / dv  # forward depth of each ground row
    fwd = np.repeat(z[:, None], size, axis=1)
    left = -cols[None, :] * z[:, None]
    lateral = z / f
    longitudinal = z * z / (camera.height * f)
    footprint = np.sqrt(lateral * np.maximum(longitudinal, lateral))
    level = np.clip(np.floor(np.log2(np.maximum(footprint / TEXEL, 1.0))), 0, MIP_LEVELS - 1)
    sky_rows = np.nonzero(rows <= cy + 0.5)[0]
    elev = np.degrees(np.arctan((cy - rows[sky_rows]) / f))
    pano_row = np.clip(np.floor(elev / PANORAMA_TOP_DEG * PANORAMA_ROWS), 0, PANORAMA_ROWS - 1)
    alpha = -np.arctan(cols)  # azimuth of a column relative to heading (left positive)
    ray = np.stack([np.ones_like(cols), -cols], axis=1) / np.sqrt(1 + cols**2)[:, None]
    return CameraGeometry(
        f=f,
        cy=cy,
        ground_rows=ground_rows,
        fwd=fwd,
        left=left,
        level=np.repeat(level[:, None], size, axis=1).astype(np.int64),
        sky_rows=sky_rows,
        pano_row=pano_row.astype(np.int64),
        alpha=alpha,
        ray=ray,
        cos_alpha=1 / np.sqrt(1 + cols**2),
    )


# --------------------------------------------------------------------------- renderer


class Renderer:
    """Batched driver's-view renderer over a set of tracks (Section 5.2, Figure 5.1).

    ``tracks`` is the list of tracks the cars may drive on; ``render`` takes
    each car's track index into that list. All tracks' rasters are padded to
    one common shape so that a frame needs per-pixel constants only.
    """

    def __init__(self, tracks: list[Track], camera: CameraConfig | None = None) -> None:
        self.camera = camera or CameraConfig()
        self.tracks = list(tracks)
        self.rasters = [bake_track(t) for t in self.tracks]
        self._build_buffers()
        self._geometry_cache: dict[int, ViewGeometry] = {}

    def _build_buffers(self) -> None:
        rs = self.rasters
        self.level_shapes = [
            (
                max(r.luma_levels[lv].shape[0] for r in rs),
                max(r.luma_levels[lv].shape[1] for r in rs),
            )
            for lv in range(MIP_LEVELS)
        ]
        sizes = [h * w for h, w in self.level_shapes]
        if sizes[0] >= 2**31:
            raise ValueError(
                f"a track's texture of {self.level_shapes[0]} texels is too large to draw "
                "(at most 2**31 texels per mip level); use a smaller track or a coarser TEXEL"
            )
        self._level_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._track_stride = int(sum(sizes))
        # Texel coordinates are computed in float32 while the texel indices are exact there
        # (< 2**24), as the tensor renderer did, so that a frame keeps its bits.
        exact32 = len(rs) * self._track_stride < 2**24
        self._index_dtype = np.float32 if exact32 else np.float64
        luma = np.zeros((len(rs), self._track_stride), dtype=np.uint8)
        rgb = np.zeros((len(rs), self._track_stride, 3), dtype=np.uint8)
        for t, r in enumerate(rs):
            for lv, (h, w) in enumerate(self.level_shapes):
                pad_l = np.zeros((h, w), dtype=np.uint8)
                pad_c = np.zeros((h, w, 3), dtype=np.uint8)
                src_l, src_c = r.luma_levels[lv], r.rgb_levels[lv]
                pad_l[: src_l.shape[0], : src_l.shape[1]] = src_l
                pad_c[: src_c.shape[0], : src_c.shape[1]] = src_c
                o = self._level_offset[lv]
                luma[t, o : o + h * w] = pad_l.ravel()
                rgb[t, o : o + h * w] = pad_c.reshape(-1, 3)
        self._luma = luma.reshape(-1, 1)
        self._rgb = rgb.reshape(-1, 3)
        # Highest valid texel index per level and track (tracks may be smaller than the pad).
        self._level_max = np.array(
            [[(lv.shape[1] - 1, lv.shape[0] - 1) for lv in r.luma_levels] for r in rs],
            dtype=self._index_dtype,
        )  # (T, L, 2) = (x, y)
        self._row_width = np.array([w for _, w in self.level_shapes], dtype=np.int64)
        self._origin = np.array([[r.x0, r.y0] for r in rs], dtype=np.float64)
        self.field_shape = (
            max(r.wall_distance.shape[0] for r in rs),
            max(r.wall_distance.shape[1] for r in rs),
        )
        fny, fnx = self.field_shape
        wall = np.zeros((len(rs), fny, fnx), dtype=np.float32)
        arc = np.zeros((len(rs), fny, fnx), dtype=np.float32)
        for t, r in enumerate(rs):
            h, w = r.wall_distance.shape
            wall[t, :h, :w] = r.wall_distance
            arc[t, :h, :w] = r.arc_length
        cam = self.camera
        self._field = (
            (fny, fnx),
            wall.ravel(),
            arc.ravel(),
            int(cam.march_steps),
            np.float32(cam.max_distance),
            1.0 / FIELD,
        )
        pano = np.stack([r.panorama_rgb for r in rs])
        self._pano_rgb = pano.reshape(-1, 3)
        self._pano_luma = luminance(pano).reshape(-1, 1)

    def _geometry(self, size: int) -> ViewGeometry:
        if size not in self._geometry_cache:
            g = _camera_geometry(size, self.camera)
            level = g.level.ravel()
            scale = 1.0 / (TEXEL * 2.0**level)
            basis = np.stack([scale, g.fwd.ravel() * scale, g.left.ravel() * scale])
            basis = basis.astype(self._index_dtype)  # (3, K)
            cam, f = self.camera, g.f
            wall_k = np.array(
                [
                    g.cy,
                    (cam.wall_height - cam.height) * f,
                    (cam.wall_height - 0.3 - cam.height) * f,
                    cam.height * f,
                ],
                dtype=np.float32,
            )  # cy, top_k, band_k, bottom_k
            panorama = (
                np.float32(2 * math.pi),
                np.float32(PANORAMA_WIDTH / (2 * math.pi)),
                PANORAMA_WIDTH,
            )
            self._geometry_cache[size] = ViewGeometry(
                **vars(g),
                basis=basis,
                level_flat=level,
                view=(g.ray, g.cos_alpha.astype(np.float32), wall_k, g.alpha.astype(np.float32)),
                ground=(basis, level, self._level_offset, self._row_width),
                sky=(g.pano_row * PANORAMA_WIDTH, panorama),
            )
        return self._geometry_cache[size]

    def render(
        self,
        pose: np.ndarray,
        track_index: np.ndarray,
        size: int = 64,
        supersample: int = 1,
        channels: str = "luma",
    ) -> np.ndarray:
        """Draw the views of N cars.

        ``pose`` is (N, 3) ``(x, y, heading)`` in metres and radians;
        ``track_index`` (N,) indexes ``self.tracks``. Returns (N, size, size)
        uint8 luminance (``channels="luma"``) or (N, size, size, 3) uint8 RGB
        (``channels="rgb"``). With ``supersample=k`` the view is drawn at
        ``k*size`` and averaged over k x k blocks.
        """
        if channels not in ("luma", "rgb"):
            raise ValueError(f"channels must be 'luma' or 'rgb', got {channels!r}")
        pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
        tix = np.asarray(track_index, dtype=np.int64).reshape(-1)
        if len(tix) != len(pose):
            raise ValueError(f"{len(pose)} poses but {len(tix)} track indices")
        if len(tix) and (tix.min() < 0 or tix.max() >= len(self.tracks)):
            raise ValueError(f"track index out of range 0..{len(self.tracks) - 1}: {tix.tolist()}")
        n, s = len(pose), size * supersample
        img = self._draw(pose, tix, s, channels == "rgb")
        if supersample > 1:
            blocks = img.reshape((n, size, supersample, size, supersample) + img.shape[3:])
            img = np.rint(blocks.astype(np.float32).mean(axis=(2, 4), dtype=np.float32))
            img = np.clip(img, 0, 255).astype(np.uint8)
        return img

    def _draw(self, pose: np.ndarray, tix: np.ndarray, s: int, rgb: bool) -> np.ndarray:
        g = self._geometry(s)
        rel = pose[:, :2] - self._origin[tix]  # float64, relative to each track's grid
        c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        cars = np.column_stack([c, sn, rel])
        terms = np.column_stack([rel, c, sn, -sn]).astype(self._index_dtype)
        headings = pose[:, 2].astype(np.float32)
        textures = (
            (0, 1, 2) if rgb else (0,),
            self._rgb if rgb else self._luma,
            self._pano_rgb if rgb else self._pano_luma,
            _WALL_RGB if rgb else _WALL_LUMA,
            self._track_stride,
            self._level_max,
            PANORAMA_ROWS * PANORAMA_WIDTH,
            self.field_shape[0] * self.field_shape[1],
        )
        out = np.empty((len(pose), s, s, 3 if rgb else 1), dtype=np.uint8)
        draw_frames(cars, terms, headings, tix, g.view, g.ground, g.sky, self._field, textures, out)
        return out if rgb else out[..., 0]


_WALL_RGB = np.array([[205.0] * 3, [150.0] * 3, [175.0, 40.0, 40.0]], dtype=np.float32)
"""Colours of the wall's light panel, dark panel and red band."""

_WALL_LUMA = np.array(
    [[np.float32(np.dot(colour.astype(np.float64), LUMA))] for colour in _WALL_RGB]
)
"""Their BT.601 luminances (3, 1) float32, computed once (a per-car product with the
colours would take its rounding from a BLAS kernel chosen by the batch size)."""


def downsample_luminance(rgb: np.ndarray, size: int = 64) -> np.ndarray:
    """Luminance channel averaged to ``size x size`` (Figure 5.1a -> 5.1b)."""
    lum = np.asarray(rgb, dtype=np.float64) @ LUMA
    lead = lum.shape[:-2]
    h, w = lum.shape[-2:]
    if h % size or w % size:
        raise ValueError(f"view of {h}x{w} pixels does not divide into {size}x{size} blocks")
    blocks = lum.reshape(lead + (size, h // size, size, w // size)).mean(axis=(-3, -1))
    return np.clip(np.rint(blocks), 0, 255).astype(np.uint8)
