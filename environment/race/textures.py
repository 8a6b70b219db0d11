"""Baked track textures of the pixel race simulator's camera (Section 5.2, Figure 5.1).

Each track is baked once into a top-down texture (asphalt, edge and centre
lines, red/white kerbs on the inside of turns, gravel on the outside, grass, a
chequered starting line) with a mip pyramid, plus rasters of the distance to
the walls and of the arc length at FIELD resolution, and a sky panorama (sky
gradient, mountains, a few buildings and towers as landmarks). A mirror track
(``Track.mirror_of``) gets the mirrored raster of its original. Baked rasters
are cached in memory and on disk (:func:`bake_track`), so parallel race
servers bake a track once. :mod:`environment.race.render` draws the views
from them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from environment.race.tracks import Track, builtin_tracks, registered_tracks

LUMA = np.array([0.299, 0.587, 0.114])
"""ITU-R BT.601 weights of R, G and B in a texel's luminance."""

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


def _original_of(mirror: Track) -> Track:
    """The track that ``mirror`` mirrors (y -> -y), whether or not it was registered.

    A mirror carries its original's whole geometry, so the original is rebuilt
    from it when no track of that name (or only one with other points) is known:
    a mirror of an unregistered track races like any other.
    """

    flip = np.array([1.0, -1.0])
    known = {**builtin_tracks(), **registered_tracks()}.get(mirror.mirror_of)
    if known is not None and np.array_equal(known.points * flip, mirror.points):
        return known
    return replace(mirror, name=mirror.mirror_of, points=mirror.points * flip, mirror_of=None)


def _bake_cached(name: str, track: Track) -> TrackRaster:
    hit = _BAKED.get(name)
    if hit is not None and hit[0] is track:
        return hit[1]
    if track.mirror_of is not None:
        raster = _mirror_raster(bake_track(_original_of(track)))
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
