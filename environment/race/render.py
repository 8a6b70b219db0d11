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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import torch

from environment.race.tracks import Track

LUMA = np.array([0.299, 0.587, 0.114])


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


TEXEL = 0.1  # metres per texel at mip level 0
FIELD = 0.2  # metres per cell of the distance-to-wall and arc-length rasters
MIP_LEVELS = 8
PANORAMA_WIDTH = 2048
PANORAMA_ROWS = 256
PANORAMA_TOP_DEG = 50.0
MARGIN = 12.0  # metres of ground beyond the outermost wall


# --------------------------------------------------------------------------- textures


def _hash_noise(a: np.ndarray, b: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1] from lattice hashes (deterministic, no RNG state)."""
    ga, gb = a / scale, b / scale
    ia, ib = np.floor(ga), np.floor(gb)
    fa, fb = ga - ia, gb - ib
    fa, fb = fa * fa * (3 - 2 * fa), fb * fb * (3 - 2 * fb)

    def h(i, j):
        v = np.sin(i * 127.1 + j * 311.7 + seed * 74.7) * 43758.5453
        return v - np.floor(v)

    return (
        h(ia, ib) * (1 - fa) * (1 - fb)
        + h(ia + 1, ib) * fa * (1 - fb)
        + h(ia, ib + 1) * (1 - fa) * fb
        + h(ia + 1, ib + 1) * fa * fb
    )


@dataclass
class TrackRaster:
    """Baked rasters of one track: ground texture pyramid, wall distance, arc length."""

    x0: float
    y0: float
    nx: int
    ny: int
    rgb_levels: list  # level l: (ny_l, nx_l, 3) uint8
    luma_levels: list  # level l: (ny_l, nx_l) uint8
    wall_distance: np.ndarray  # (fny, fnx) float32, metres to the nearest wall (0 outside)
    arc_length: np.ndarray  # (fny, fnx) float32, s of the nearest centreline point
    panorama_rgb: np.ndarray  # (PANORAMA_ROWS, PANORAMA_WIDTH, 3) uint8


def _nearest_coarse(track: Track, xs: np.ndarray, ys: np.ndarray):
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    idx = np.empty(len(pts), dtype=np.int64)
    dist = np.empty(len(pts))
    for start in range(0, len(pts), 4096):
        chunk = pts[start : start + 4096]
        d2 = ((chunk[:, None, :] - track.points[None, :, :]) ** 2).sum(-1)
        idx[start : start + 4096] = d2.argmin(1)
        dist[start : start + 4096] = np.sqrt(d2.min(1))
    return idx.reshape(gy.shape), dist.reshape(gy.shape)


def _fields(track: Track, x0: float, y0: float, nx: int, ny: int, cell: float):
    """Signed lateral offset d, arc length s and point index on a raster.

    Exact (projection on the centreline) within a few metres of the walls;
    further out only ``|d|`` matters and it is left at a large value.
    """
    coarse_cell = 1.0
    cnx, cny = int(np.ceil(nx * cell / coarse_cell)), int(np.ceil(ny * cell / coarse_cell))
    cxs = x0 + (np.arange(cnx) + 0.5) * coarse_cell
    cys = y0 + (np.arange(cny) + 0.5) * coarse_cell
    cidx, cdist = _nearest_coarse(track, cxs, cys)
    ci = np.minimum((np.arange(nx) * cell / coarse_cell).astype(int), cnx - 1)
    cj = np.minimum((np.arange(ny) * cell / coarse_cell).astype(int), cny - 1)
    idx = cidx[np.ix_(cj, ci)]
    near = cdist[np.ix_(cj, ci)] < track.wall_offset + 3.0
    d = np.full((ny, nx), 1e3)
    s = np.zeros((ny, nx))
    jj, ii = np.nonzero(near)
    pts = np.stack([x0 + (ii + 0.5) * cell, y0 + (jj + 0.5) * cell], axis=1)
    hint = idx[jj, ii]
    for start in range(0, len(pts), 65536):
        sl = slice(start, start + 65536)
        s_c, d_c, i_c, _ = track.project(pts[sl], hint=hint[sl], window=4)
        d[jj[sl], ii[sl]] = d_c
        s[jj[sl], ii[sl]] = s_c
        idx[jj[sl], ii[sl]] = i_c
    gx, gy = np.meshgrid(x0 + (np.arange(nx) + 0.5) * cell, y0 + (np.arange(ny) + 0.5) * cell)
    return d, s, idx, gx, gy


def _ground_rgb(track: Track, d, s, idx, gx, gy) -> np.ndarray:
    half = track.width / 2
    ad = np.abs(d)
    # Curvature smoothed over +-8 m tells a texel whether it lies in a turn.
    kappa = track.curvature
    k = int(8 / track.spacing)
    kern = np.ones(2 * k + 1) / (2 * k + 1)
    kappa = np.convolve(np.concatenate([kappa[-k:], kappa, kappa[:k]]), kern, mode="valid")
    turn = kappa[idx]
    in_turn = np.abs(turn) > 1 / 45
    inside = np.sign(d) == np.sign(turn)
    grass_noise = (
        _hash_noise(gx, np.abs(gy), 3.0, 1) * 0.6 + _hash_noise(gx, np.abs(gy), 0.7, 2) * 0.4
    )
    rgb = np.empty(d.shape + (3,))
    rgb[:] = np.array([70.0, 128.0, 48.0])
    rgb *= (0.8 + 0.35 * grass_noise)[..., None]
    # Gravel trap on the outside of turns, between kerb and wall.
    gravel = in_turn & ~inside & (ad > half) & (ad < track.wall_offset)
    gravel_noise = _hash_noise(s, ad, 0.4, 3)
    rgb[gravel] = np.array([196.0, 178.0, 128.0]) * (0.85 + 0.3 * gravel_noise[gravel])[:, None]
    # Asphalt with faint wear noise in track coordinates (mirror symmetric).
    road = ad <= half
    asphalt_noise = _hash_noise(s, ad, 1.5, 4)
    rgb[road] = np.array([92.0, 92.0, 98.0]) * (0.9 + 0.2 * asphalt_noise[road])[:, None]
    # Edge lines and a dashed centre line.
    edge = (ad > half - 0.45) & (ad <= half - 0.15)
    rgb[edge] = 235.0
    centre = (ad < 0.12) & (np.mod(s, 6.0) < 3.0)
    rgb[centre] = np.array([230.0, 220.0, 150.0])
    # Red/white kerbs on the inside of turns.
    kerb = in_turn & inside & (ad > half) & (ad < half + 1.2)
    red = np.mod(np.floor(s / 1.5), 2) == 0
    rgb[kerb & red] = np.array([205.0, 35.0, 35.0])
    rgb[kerb & ~red] = 240.0
    # Chequered starting line across the road.
    start = (np.minimum(s, track.length - s) < 0.9) & road
    cheq = (np.floor((s + 0.9) / 0.6) + np.floor(ad / 0.6)) % 2 == 0
    rgb[start & cheq] = 245.0
    rgb[start & ~cheq] = 25.0
    # Beyond the walls: darker grass.
    rgb[ad > track.wall_offset] *= 0.7
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _panorama() -> np.ndarray:
    """Sky, mountains and landmarks as a function of world azimuth (rows from horizon up).

    Column k covers azimuths [k, k+1) * 2 pi / width, so the mirrored panorama
    (azimuth -> -azimuth) is the column-reversed array.
    """
    phi = (np.arange(PANORAMA_WIDTH) + 0.5) / PANORAMA_WIDTH * 2 * np.pi
    elev = (np.arange(PANORAMA_ROWS) + 0.5) / PANORAMA_ROWS * PANORAMA_TOP_DEG  # degrees
    sky_h = np.array([205.0, 218.0, 235.0])
    sky_z = np.array([95.0, 145.0, 215.0])
    t = np.clip(elev / 35.0, 0, 1)[:, None, None]
    img = (1 - t) * sky_h + t * sky_z
    img = np.broadcast_to(img, (PANORAMA_ROWS, PANORAMA_WIDTH, 3)).copy()
    # Distant mountains: a sum of sinusoids of azimuth.
    ridge = 3.0 + 1.6 * np.sin(3 * phi + 0.4) + 1.0 * np.sin(7 * phi + 1.3) + 0.6 * np.sin(13 * phi)
    ridge = np.maximum(ridge, 0.5)
    img[elev[:, None] < ridge[None, :]] = np.array([88.0, 100.0, 122.0])
    # Landmarks: (centre azimuth deg, half width deg, height deg, colour).
    landmarks = [
        (20.0, 1.2, 22.0, (40.0, 40.0, 48.0)),  # a dark tower
        (75.0, 9.0, 9.0, (225.0, 225.0, 215.0)),  # a white grandstand
        (150.0, 4.0, 14.0, (150.0, 60.0, 45.0)),  # a red brick building
        (215.0, 0.6, 30.0, (30.0, 30.0, 30.0)),  # a thin mast
        (265.0, 12.0, 6.0, (60.0, 90.0, 50.0)),  # a wooded hill
        (320.0, 3.0, 17.0, (245.0, 245.0, 245.0)),  # a white block
    ]
    deg = np.degrees(np.mod(phi, 2 * np.pi))
    for centre, half, height, colour in landmarks:
        delta = np.abs((deg - centre + 180.0) % 360.0 - 180.0)
        cols = delta < half
        img[np.ix_(elev < height, cols)] = np.array(colour)
    # Stripes of windows on the white block make it distinct from the grandstand.
    delta = np.abs((deg - 320.0 + 180.0) % 360.0 - 180.0)
    win = (delta < 2.6) & (np.mod(delta, 1.0) < 0.5)
    rows = (elev < 16) & (np.mod(elev, 3.0) < 1.2)
    img[np.ix_(rows, win)] = np.array([70.0, 80.0, 110.0])
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _box2(a: np.ndarray) -> np.ndarray:
    ny, nx = a.shape[:2]
    a = a[: ny - ny % 2, : nx - nx % 2].astype(np.float32)
    return (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]) / 4


def luminance(rgb: np.ndarray) -> np.ndarray:
    """8-bit luminance (BT.601) of an RGB uint8 array (..., 3)."""
    return np.clip(np.rint(rgb.astype(np.float64) @ LUMA), 0, 255).astype(np.uint8)


def _extent(track: Track) -> tuple[float, float, int, int]:
    """Grid origin and size in texels (a multiple of the coarsest mip level)."""
    reach = track.wall_offset + MARGIN
    lo = track.points.min(axis=0) - reach
    hi = track.points.max(axis=0) + reach
    block = TEXEL * 2 ** (MIP_LEVELS - 1)
    nx, ny = (np.ceil((hi - lo) / block).astype(int) * 2 ** (MIP_LEVELS - 1)).tolist()
    return float(lo[0]), float(lo[1]), nx, ny


def _mirror_raster(r: TrackRaster) -> TrackRaster:
    """The raster of the mirror-image track (y -> -y): every array flipped along y."""
    return TrackRaster(
        x0=r.x0,
        y0=-(r.y0 + r.ny * TEXEL),
        nx=r.nx,
        ny=r.ny,
        rgb_levels=[np.ascontiguousarray(a[::-1]) for a in r.rgb_levels],
        luma_levels=[np.ascontiguousarray(a[::-1]) for a in r.luma_levels],
        wall_distance=np.ascontiguousarray(r.wall_distance[::-1]),
        arc_length=np.ascontiguousarray(r.arc_length[::-1]),
        panorama_rgb=np.ascontiguousarray(r.panorama_rgb[:, ::-1]),
    )


def bake_track(track: Track) -> TrackRaster:
    """Bake the rasters of one track.

    Baking takes a few seconds, so results are cached in memory and on disk
    (``$THESIS_KIT_CACHE/race`` or ``~/.cache/thesis_kit/race``, one ``.npz``
    per track keyed by a hash of its geometry and the texture code version).
    Delete the directory to force a rebake.
    """
    return _bake_cached(track.name, track)


TEXTURE_VERSION = 1  # bump when the texture or raster code changes


def _cache_path(track: Track):
    import hashlib
    import os
    from pathlib import Path

    h = hashlib.sha1()
    h.update(np.ascontiguousarray(track.points).tobytes())
    h.update(
        repr((track.width, track.wall_offset, track.spacing, TEXEL, FIELD, MIP_LEVELS)).encode()
    )
    h.update(repr((MARGIN, PANORAMA_WIDTH, PANORAMA_ROWS, TEXTURE_VERSION)).encode())
    root = os.environ.get("THESIS_KIT_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "thesis_kit"
    return base / "race" / f"{h.hexdigest()[:20]}.npz"


def _load_cached(track: Track) -> TrackRaster | None:
    path = _cache_path(track)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = z["meta"]
            return TrackRaster(
                x0=float(meta[0]),
                y0=float(meta[1]),
                nx=int(meta[2]),
                ny=int(meta[3]),
                rgb_levels=[z[f"rgb{i}"] for i in range(MIP_LEVELS)],
                luma_levels=[z[f"luma{i}"] for i in range(MIP_LEVELS)],
                wall_distance=z["wall"],
                arc_length=z["arc"],
                panorama_rgb=z["pano"],
            )
    except (OSError, KeyError, ValueError):
        return None


def _store_cached(track: Track, r: TrackRaster) -> None:
    import os

    path = _cache_path(track)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"rgb{i}": a for i, a in enumerate(r.rgb_levels)}
        arrays.update({f"luma{i}": a for i, a in enumerate(r.luma_levels)})
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(
            tmp,
            meta=np.array([r.x0, r.y0, r.nx, r.ny]),
            wall=r.wall_distance,
            arc=r.arc_length,
            pano=r.panorama_rgb,
            **arrays,
        )
        os.replace(tmp, path)  # atomic: parallel servers never read a half-written file
    except OSError:
        pass  # a read-only home only costs the rebake next time


_BAKED: dict[str, tuple[Track, TrackRaster]] = {}


def _bake_cached(name: str, track: Track) -> TrackRaster:
    hit = _BAKED.get(name)
    if hit is not None and hit[0] is track:
        return hit[1]
    if track.mirror_of is not None:
        from environment.race.tracks import get_track

        original = get_track(track.mirror_of)
        if np.array_equal(original.points * np.array([1.0, -1.0]), track.points):
            raster = _mirror_raster(bake_track(original))
            _BAKED[name] = (track, raster)
            return raster
    cached = _load_cached(track)
    if cached is not None:
        _BAKED[name] = (track, cached)
        return cached
    x0, y0, nx, ny = _extent(track)
    d, s, idx, gx, gy = _fields(track, x0, y0, nx, ny, TEXEL)
    rgb = _ground_rgb(track, d, s, idx, gx, gy)
    rgb_levels, luma_levels = [rgb], [luminance(rgb)]
    for _ in range(1, MIP_LEVELS):
        rgb_levels.append(np.rint(_box2(rgb_levels[-1])).astype(np.uint8))
        luma_levels.append(np.rint(_box2(luma_levels[-1])).astype(np.uint8))
    # Wall-distance and arc-length rasters at FIELD resolution, from the texel fields.
    step = round(FIELD / TEXEL)
    fd = d[step // 2 :: step, step // 2 :: step]
    fs = s[step // 2 :: step, step // 2 :: step]
    wall = np.clip(track.wall_offset - np.abs(fd), 0.0, None).astype(np.float32)
    raster = TrackRaster(
        x0=x0,
        y0=y0,
        nx=nx,
        ny=ny,
        rgb_levels=rgb_levels,
        luma_levels=luma_levels,
        wall_distance=wall,
        arc_length=fs.astype(np.float32),
        panorama_rgb=_panorama(),
    )
    _store_cached(track, raster)
    _BAKED[name] = (track, raster)
    return raster


# --------------------------------------------------------------------------- camera rays


@cache
def _camera_geometry(size: int, camera: CameraConfig):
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
    return {
        "f": f,
        "cy": cy,
        "ground_rows": ground_rows,
        "fwd": fwd,
        "left": left,
        "level": np.repeat(level[:, None], size, axis=1).astype(np.int64),
        "sky_rows": sky_rows,
        "pano_row": pano_row.astype(np.int64),
        "alpha": alpha,
        "ray": ray,
        "cos_alpha": 1 / np.sqrt(1 + cols**2),
    }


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

    def _geometry(self, size: int):
        if size not in self._geometry_cache:
            g = _camera_geometry(size, self.camera)
            level = g["level"].ravel()
            scale = 1.0 / (TEXEL * 2.0**level)
            hw = np.array(self.level_shapes)[level]  # (K, 2) = (h, w)
            basis = np.stack([scale, g["fwd"].ravel() * scale, g["left"].ravel() * scale])
            cam = self.camera
            f, cy = g["f"], g["cy"]
            self._geometry_cache[size] = dict(
                g,
                basis=torch.from_numpy(basis).to(self._index_dtype),  # (3, K)
                scale=scale,
                level_flat=level,
                row_width=torch.from_numpy(hw[:, 1].astype(np.float64)).to(self._index_dtype),
                pano_row_t=torch.from_numpy(g["pano_row"]),
                alpha_t=torch.from_numpy(g["alpha"]).float(),
                ray_t=torch.from_numpy(g["ray"]).float(),
                cos_t=torch.from_numpy(g["cos_alpha"]).float(),
                rows_i16=torch.arange(size, dtype=torch.int16)[None, :, None],
                bottom_k=float(cam.height * f),
                top_k=float((cam.wall_height - cam.height) * f),
                band_k=float((cam.wall_height - 0.3 - cam.height) * f),
                cy=float(cy),
            )
        return self._geometry_cache[size]

    def _pixel_limits(self, tix: np.ndarray, g) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, K) highest texel x and y and texel offset per pixel (cached per track assignment)."""
        key = ("limits", tix.tobytes(), len(g["ground_rows"]), g["fwd"].shape[1])
        hit = self._geometry_cache.get(key)
        if hit is None:
            lim = self._level_max[tix][:, g["level_flat"]]  # (N, K, 2)
            offset = (tix * self._track_stride)[:, None] + self._level_offset[g["level_flat"]][
                None, :
            ]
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

        # Ground: texel coordinates of every pixel are a (N, 3) @ (3, K) product.
        ax = torch.from_numpy(np.stack([rel[:, 0], c, -sn], axis=1)).to(self._index_dtype)
        ay = torch.from_numpy(np.stack([rel[:, 1], sn, c], axis=1)).to(self._index_dtype)
        tx = ax @ g["basis"]
        ty = ay @ g["basis"]
        xmax, ymax, offset = self._pixel_limits(tix, g)
        tx = torch.clamp(tx, self._zero, xmax).floor_()
        ty = torch.clamp(ty, self._zero, ymax).floor_()
        index = ty.mul_(g["row_width"]).add_(tx).add_(offset).long()
        ground = texels[index]  # (N, K[, 3])

        # Sky: panorama column from world azimuth, row from elevation.
        heading = torch.from_numpy(pose[:, 2]).float()[:, None]
        phi = torch.remainder(heading + g["alpha_t"][None, :], 2 * math.pi)
        pcol = torch.clamp((phi * (PANORAMA_WIDTH / (2 * math.pi))).long(), 0, PANORAMA_WIDTH - 1)
        pano_index = (
            torch.from_numpy(tix)[:, None, None] * (PANORAMA_ROWS * PANORAMA_WIDTH)
            + g["pano_row_t"][None, :, None] * PANORAMA_WIDTH
            + pcol[:, None, :]
        )
        sky = (self._pano_rgb if rgb else self._pano_luma)[pano_index]  # (N, R_sky, s[, 3])
        n_ground = len(g["ground_rows"])
        frame = torch.cat([sky, ground.reshape((n, n_ground, s) + ch)], dim=1)

        # Walls: the rows each column's wall covers, from the marched hit distance.
        t_hit, arc = self._march(rel, c, sn, tix, g)
        depth = t_hit * g["cos_t"][None, :]  # forward depth (N, s)
        inv = 1.0 / depth
        cy = g["cy"]

        def first_row(v):  # first pixel row whose centre lies at or below image height v
            return torch.clamp(torch.ceil(v - 0.5), 0, s).to(torch.int16)[:, None, :]

        r_top = first_row(cy - g["top_k"] * inv)
        r_band = first_row(cy - g["band_k"] * inv)
        r_bottom = first_row(cy + g["bottom_k"] * inv)
        rows = g["rows_i16"]
        is_wall = (rows >= r_top) & (rows < r_bottom)
        in_band = rows < r_band
        shade = torch.clamp(1.0 - depth / 250.0, 0.55, 1.0)
        panel = torch.remainder(torch.floor(arc / 3.0), 2.0) > 0.5  # alternating 3 m panels
        body_rgb = torch.where(
            panel[..., None], torch.tensor([205.0] * 3), torch.tensor([150.0] * 3)
        )
        band_rgb = torch.tensor([175.0, 40.0, 40.0]).expand_as(body_rgb)
        if rgb:
            body_c = (body_rgb * shade[..., None]).round().to(torch.uint8)  # (N, s, 3)
            band_c = (band_rgb * shade[..., None]).round().to(torch.uint8)
            wall = torch.where(in_band[..., None], band_c[:, None], body_c[:, None])
            return torch.where(is_wall[..., None], wall, frame)
        luma = torch.tensor(LUMA, dtype=torch.float32)
        body_l = ((body_rgb @ luma) * shade).round().to(torch.uint8)
        band_l = ((band_rgb @ luma) * shade).round().to(torch.uint8)
        wall = torch.where(in_band, band_l[:, None, :], body_l[:, None, :])
        return torch.where(is_wall, wall, frame)

    def _march(self, rel, c, sn, tix, g):
        """Distance along each column's ground ray to the first wall, and the arc length there.

        Cone-limited sphere tracing: the step is the distance to the nearest
        wall, but at least 1% of the distance marched, so grazing rays end
        within about a pixel's footprint.
        """
        cam = self.camera
        ray = g["ray"]  # (s, 2) car frame (forward, left)
        fny, fnx = self.field_shape
        inv = 1.0 / FIELD
        dx = torch.from_numpy(
            (c[:, None] * ray[None, :, 0] - sn[:, None] * ray[None, :, 1]) * inv
        ).float()
        dy = torch.from_numpy(
            (sn[:, None] * ray[None, :, 0] + c[:, None] * ray[None, :, 1]) * inv
        ).float()
        px0 = torch.from_numpy(rel[:, 0] * inv).float()[:, None]
        py0 = torch.from_numpy(rel[:, 1] * inv).float()[:, None]
        off = torch.from_numpy((tix * fny * fnx).astype(np.float32))[:, None]
        t = torch.zeros_like(dx)

        def lookup(table):
            px = torch.addcmul(px0, t, dx).clamp_(0.0, fnx - 1.0).floor_()
            py = torch.addcmul(py0, t, dy).clamp_(0.0, fny - 1.0).floor_()
            return table[py.mul_(fnx).add_(px).add_(off).long()]

        for _ in range(cam.march_steps):
            dist = lookup(self._wall)
            t = torch.minimum(
                t + torch.maximum(dist, 0.01 * t + 0.02), torch.tensor(cam.max_distance)
            )
        return t.clamp(min=0.05), lookup(self._arc)


def downsample_luminance(rgb: np.ndarray, size: int = 64) -> np.ndarray:
    """Luminance channel averaged to ``size x size`` (Figure 5.1a -> 5.1b)."""
    lum = np.asarray(rgb, dtype=np.float64) @ LUMA
    lead = lum.shape[:-2]
    h, w = lum.shape[-2:]
    if h % size or w % size:
        raise ValueError(f"view of {h}x{w} pixels does not divide into {size}x{size} blocks")
    blocks = lum.reshape(lead + (size, h // size, size, w // size)).mean(axis=(-3, -1))
    return np.clip(np.rint(blocks), 0, 255).astype(np.uint8)
