"""Driver's-perspective camera for the pixel race simulator (Section 5.2, Figure 5.1).

The renderer is batched: one call draws the view of N cars, each on its own
track, with array operations only (torch on the CPU, headless).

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
A car's frame is the same bits whatever other cars share the call, at every
dispatch level: a race is chaotic, and the GA's fitness memo and parallel evaluators
assume a car's race depends on that car alone. So every float operation whose
result reaches a pixel is either one IEEE operation per element (a product, a
sum, a comparison, ``floor``: correctly rounded, the same bits in a SIMD lane
as in a scalar tail) or a table lookup; there is no matrix product, whose BLAS
kernel and rounding depend on the batch size, and no fused multiply-add
(``addcmul``), which rounds once in a vector lane but may round twice in the
scalar code that handles a batch's last few elements. The ground's ``(N, 3) @
(3, K)`` texel product was such a case: on an AVX2 CPU, MKL's kernel for 2 cars
rounded one texel coordinate differently from its kernel for 4, and a lone
car's frame differed by one pixel. The one exception is the heading's cosine
and sine, from numpy: element-wise too, and numpy's SIMD loops compute a
batch's last elements with the same code as the others (measured alone against
in arrays of 1000, at numpy's AVX2 and baseline levels).
``tests/test_row_invariance.py`` checks whole races alone and in batches.

Track textures and their caches are :mod:`environment.race.textures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import torch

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
    """A :class:`CameraGeometry` with the per-renderer constants a frame uses (torch side)."""

    basis: torch.Tensor
    """(3, K) texel-space basis of the ground pixels' offsets."""
    scale: np.ndarray
    """(K,) texels per metre at each ground pixel's mip level."""
    level_flat: np.ndarray
    """(K,) mip level of each ground pixel, flattened."""
    row_width: torch.Tensor
    """(K,) texel row width of each ground pixel's mip level."""
    pano_row_t: torch.Tensor
    alpha_t: torch.Tensor
    ray_t: torch.Tensor
    cos_t: torch.Tensor
    rows: torch.Tensor
    """(1, size, size) row index of every pixel, in :attr:`row_dtype` (uint8 when it fits:
    comparisons of contiguous uint8 run about 5x faster than int16 on this CPU)."""
    row_dtype: torch.dtype
    bottom_k: float
    """Wall foot: its row is ``cy + bottom_k / depth``."""
    top_k: float
    """Wall top: its row is ``cy - top_k / depth``."""
    band_k: float
    """Top of the wall's lower band: its row is ``cy - band_k / depth``."""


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

    def __init__(
        self, tracks: list[Track], camera: CameraConfig | None = None, threads: int | None = 1
    ) -> None:
        self.camera = camera or CameraConfig()
        # Torch threads while drawing. One by default: the per-frame tensors are
        # small, and on a shared machine multi-threaded small ops wait on busy cores.
        self.threads = threads
        self.tracks = list(tracks)
        self.rasters = [bake_track(t) for t in self.tracks]
        self._build_buffers()
        self._geometry_cache: dict = {}
        self._zero = torch.zeros((), dtype=self._index_dtype)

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
        self._level_offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._track_stride = int(sum(sizes))
        # Texel indices are computed in float32 while they are exact there (< 2**24).
        exact32 = len(rs) * self._track_stride < 2**24
        self._index_dtype = torch.float32 if exact32 else torch.float64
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
        self._luma = torch.from_numpy(luma.ravel())
        self._rgb = torch.from_numpy(rgb.reshape(-1, 3))
        # Highest valid texel index per level and track (tracks may be smaller than the pad).
        self._level_max = np.array(
            [[(lv.shape[1] - 1, lv.shape[0] - 1) for lv in r.luma_levels] for r in rs],
            dtype=np.float32,
        )  # (T, L, 2) = (x, y)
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
        self._wall = torch.from_numpy(wall.ravel())
        self._arc = torch.from_numpy(arc.ravel())
        pano = np.stack([r.panorama_rgb for r in rs])
        self._pano_rgb = torch.from_numpy(pano.reshape(-1, 3))
        self._pano_luma = torch.from_numpy(luminance(pano).ravel())

    def _geometry(self, size: int) -> ViewGeometry:
        if size not in self._geometry_cache:
            g = _camera_geometry(size, self.camera)
            level = g.level.ravel()
            scale = 1.0 / (TEXEL * 2.0**level)
            hw = np.array(self.level_shapes)[level]  # (K, 2) = (h, w)
            basis = np.stack([scale, g.fwd.ravel() * scale, g.left.ravel() * scale])
            cam = self.camera
            f, cy = g.f, g.cy
            row_dtype = torch.uint8 if size < 256 else torch.int16  # rows 0..size must fit
            self._geometry_cache[size] = ViewGeometry(
                **{**vars(g), "cy": float(cy)},
                basis=torch.from_numpy(basis).to(self._index_dtype),  # (3, K)
                scale=scale,
                level_flat=level,
                row_width=torch.from_numpy(hw[:, 1].astype(np.float64)).to(self._index_dtype),
                pano_row_t=torch.from_numpy(g.pano_row.astype(np.int32)),
                alpha_t=torch.from_numpy(g.alpha).float(),
                ray_t=torch.from_numpy(g.ray).float(),
                cos_t=torch.from_numpy(g.cos_alpha).float(),
                rows=torch.arange(size, dtype=row_dtype)[:, None]
                .expand(size, size)
                .contiguous()[None],
                row_dtype=row_dtype,
                bottom_k=float(cam.height * f),
                top_k=float((cam.wall_height - cam.height) * f),
                band_k=float((cam.wall_height - 0.3 - cam.height) * f),
            )
        return self._geometry_cache[size]

    def _pixel_limits(self, tix: np.ndarray, g) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, K) highest texel x and y and texel offset per pixel (cached per track assignment)."""
        key = ("limits", tix.tobytes(), len(g.ground_rows), g.fwd.shape[1])
        hit = self._geometry_cache.get(key)
        if hit is None:
            lim = self._level_max[tix][:, g.level_flat]  # (N, K, 2)
            offset = (tix * self._track_stride)[:, None] + self._level_offset[g.level_flat][None, :]
            hit = (
                torch.from_numpy(lim[..., 0].copy()).to(self._index_dtype),
                torch.from_numpy(lim[..., 1].copy()).to(self._index_dtype),
                torch.from_numpy(offset.astype(np.float64)).to(self._index_dtype),
            )
            if len(self._geometry_cache) > 64:
                self._geometry_cache = {
                    k: v for k, v in self._geometry_cache.items() if isinstance(k, int)
                }
            self._geometry_cache[key] = hit
        return hit

    @torch.no_grad()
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
        n = len(pose)
        s = size * supersample
        previous = torch.get_num_threads()
        if self.threads is not None and self.threads != previous:
            torch.set_num_threads(self.threads)
        try:
            img = self._draw(pose, tix, s, channels == "rgb")
        finally:
            if torch.get_num_threads() != previous:
                torch.set_num_threads(previous)
        if supersample > 1:
            ch = img.shape[3:]
            img = img.float().reshape((n, size, supersample, size, supersample) + ch).mean((2, 4))
            img = img.round().clamp(0, 255).to(torch.uint8)
        return img.numpy()

    def _draw(self, pose: np.ndarray, tix: np.ndarray, s: int, rgb: bool) -> torch.Tensor:
        g = self._geometry(s)
        n = len(pose)
        rel = pose[:, :2] - self._origin[tix]  # float64, relative to each track's grid
        c, sn = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        texels = self._rgb if rgb else self._luma
        ch = (3,) if rgb else ()

        # Ground: texel coordinates of every pixel, (2N, 1) x (1, K) terms added in one order
        # (x of every car, then y of every car, in one pass).
        terms = np.stack(
            [np.concatenate(pair) for pair in ((rel[:, 0], rel[:, 1]), (c, sn), (-sn, c))]
        )
        tx, ty = _per_car_sum(terms, g.basis, self._index_dtype).split(n)
        xmax, ymax, offset = self._pixel_limits(tix, g)
        tx = torch.clamp(tx, self._zero, xmax).floor_()
        ty = torch.clamp(ty, self._zero, ymax).floor_()
        index = self._as_index(ty.mul_(g.row_width).add_(tx).add_(offset))
        ground = texels.index_select(0, index.view(-1)).view((n, -1) + ch)  # (N, K[, 3])

        # Sky: panorama column from world azimuth, row from elevation.
        heading = torch.from_numpy(pose[:, 2]).float()[:, None]
        phi = torch.remainder(heading + g.alpha_t[None, :], 2 * math.pi)
        pcol = torch.clamp((phi * (PANORAMA_WIDTH / (2 * math.pi))).long(), 0, PANORAMA_WIDTH - 1)
        pcol = (
            pcol.int()
            + torch.from_numpy((tix * (PANORAMA_ROWS * PANORAMA_WIDTH)).astype(np.int32))[:, None]
        )
        pano_index = g.pano_row_t[None, :, None] * PANORAMA_WIDTH + pcol[:, None, :]
        sky = (self._pano_rgb if rgb else self._pano_luma).index_select(0, pano_index.view(-1))
        sky = sky.view((n, len(g.sky_rows), s) + ch)  # (N, R_sky, s[, 3])
        n_ground = len(g.ground_rows)
        frame = torch.cat([sky, ground.reshape((n, n_ground, s) + ch)], dim=1)

        # Walls: the rows each column's wall covers, from the marched hit distance.
        t_hit, arc = self._march(rel, c, sn, tix, g)
        depth = t_hit * g.cos_t[None, :]  # forward depth (N, s)
        inv = 1.0 / depth
        cy = g.cy

        def first_row(v):  # first pixel row whose centre lies at or below image height v
            return torch.clamp(torch.ceil(v - 0.5), 0, s).to(g.row_dtype)[:, None, :]

        r_top = first_row(cy - g.top_k * inv)
        r_band = first_row(cy - g.band_k * inv)
        r_bottom = first_row(cy + g.bottom_k * inv)
        rows = g.rows
        is_wall = (rows >= r_top) & (rows < r_bottom)
        in_band = rows < r_band
        shade = torch.clamp(1.0 - depth / 250.0, 0.55, 1.0)
        panel = torch.remainder(torch.floor(arc / 3.0), 2.0) > 0.5  # alternating 3 m panels
        if rgb:
            body_rgb = torch.where(panel[..., None], *_WALL_RGB[:2])
            band_rgb = _WALL_RGB[2].expand_as(body_rgb)
            body_c = (body_rgb * shade[..., None]).round().to(torch.uint8)  # (N, s, 3)
            band_c = (band_rgb * shade[..., None]).round().to(torch.uint8)
            wall = _select(in_band[..., None], band_c[:, None], body_c[:, None])
            return _select(is_wall[..., None], wall, frame)
        body_l = (torch.where(panel, *_WALL_LUMA[:2]) * shade).round().to(torch.uint8)
        band_l = (_WALL_LUMA[2] * shade).round().to(torch.uint8)
        wall = _select(in_band, band_l[:, None, :], body_l[:, None, :])
        return _select(is_wall, wall, frame)

    def _as_index(self, exact: torch.Tensor) -> torch.Tensor:
        """Integer-valued float texel indices as the cheapest exact integer type."""
        return exact.int() if self._index_dtype == torch.float32 else exact.long()

    def _march(self, rel, c, sn, tix, g):
        """Distance along each column's ground ray to the first wall, and the arc length there.

        Cone-limited sphere tracing: the step is the distance to the nearest
        wall, but at least 1% of the distance marched, so grazing rays end
        within about a pixel's footprint.
        """
        cam = self.camera
        ray = g.ray  # (s, 2) car frame (forward, left)
        fny, fnx = self.field_shape
        inv = 1.0 / FIELD
        dx = torch.from_numpy(
            (c[:, None] * ray[None, :, 0] - sn[:, None] * ray[None, :, 1]) * inv
        ).float()
        dy = torch.from_numpy(
            (sn[:, None] * ray[None, :, 0] + c[:, None] * ray[None, :, 1]) * inv
        ).float()
        p0 = torch.from_numpy(rel[:, :2].T * inv).float()[:, :, None]  # (2, N, 1) = (x, y)
        d = torch.stack([dx, dy])  # (2, N, s)
        upper = torch.tensor([fnx - 1.0, fny - 1.0])[:, None, None]
        off = torch.from_numpy((tix * fny * fnx).astype(np.float32))[:, None]
        t = torch.zeros_like(dx)

        # Few, fused tensor operations per step: at 192 cars x 64 columns the march is
        # bound by the per-operation overhead, not by arithmetic.
        def lookup(table):
            cell = (t * d).add_(p0).clamp_(min=0.0)  # a product, then a sum: no fused multiply-add
            cell = torch.minimum(cell, upper, out=cell).floor_()
            index = cell[1].mul_(fnx).add_(cell[0]).add_(off)  # exact: float32 integers < 2**24
            return table.index_select(0, index.int().view(-1)).view(index.shape)

        for _ in range(cam.march_steps):
            step = torch.maximum(lookup(self._wall), (t * 0.01).add_(0.02))
            t = t.add_(step).clamp_(max=cam.max_distance)
        return t.clamp(min=0.05), lookup(self._arc)


_WALL_RGB = tuple(
    torch.tensor(colour) for colour in ([205.0] * 3, [150.0] * 3, [175.0, 40.0, 40.0])
)
"""Colours of the wall's light panel, dark panel and red band."""

_WALL_LUMA = tuple(
    torch.tensor(float(np.dot(colour.double().numpy(), LUMA))) for colour in _WALL_RGB
)
"""Their BT.601 luminances, computed once (a per-car ``(N, s, 3) @ (3,)`` product would
take its rounding from a BLAS kernel chosen by the batch size)."""


def _per_car_sum(terms: np.ndarray, basis: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``sum_j terms[j][:, None] * basis[j][None, :]`` as (M, K), the same bits for a row in
    any batch: each product and each sum is one IEEE operation per element, added in the
    order of ``terms`` (J, M). A matrix product ``(M, J) @ (J, K)`` would be shorter, but BLAS
    picks its kernel (and so its rounding) by M, which made a lone car's frame differ by a
    pixel from the same car's frame in a batch (seen with MKL on an AVX2 CPU)."""
    rows = torch.from_numpy(np.ascontiguousarray(terms)).to(dtype)
    out = rows[0][:, None] * basis[0]
    for j in range(1, len(rows)):
        out.add_(rows[j][:, None] * basis[j])
    return out


def _select(mask: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.where(mask, a, b)`` for uint8 images, about 10x faster on this CPU.

    ``b + mask * (a - b)`` in uint8 wraps modulo 256, so it is ``a`` where the
    mask is set and ``b`` elsewhere, exactly.
    """
    return b + mask * (a - b)


def downsample_luminance(rgb: np.ndarray, size: int = 64) -> np.ndarray:
    """Luminance channel averaged to ``size x size`` (Figure 5.1a -> 5.1b)."""
    lum = np.asarray(rgb, dtype=np.float64) @ LUMA
    lead = lum.shape[:-2]
    h, w = lum.shape[-2:]
    if h % size or w % size:
        raise ValueError(f"view of {h}x{w} pixels does not divide into {size}x{size} blocks")
    blocks = lum.reshape(lead + (size, h // size, size, w // size)).mean(axis=(-3, -1))
    return np.clip(np.rint(blocks), 0, 255).astype(np.uint8)
