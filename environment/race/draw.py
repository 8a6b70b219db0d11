"""The compiled loops that draw the driver's view (Section 5.2, Figure 5.1), with numba.

:meth:`environment.race.render.Renderer.render` prepares each car's pose terms
and a view size's per-pixel constants, then calls :func:`draw_frames` once for
the whole batch. A car's frame is one pass over its pixels (sky and ground)
and one over its columns (the wall's ray march, then the wall drawn over
them). As tensor operations the same arithmetic cost about 1.8 ms per call,
whatever the batch, spent launching a few hundred small operations, plus
20 us per car; here a call costs about 30 us plus 13 us per 64x64 frame
(2-core AMD EPYC, ``benchmarks/race.py``).

**The same bits as the tensor renderer it replaces** (the kit up to commit
f1c319d): every value is computed with the same IEEE operations, in the same
precision (float32 where the tensors were float32, float64 where numpy
computed) and in the same order -- a float32 product, then a float32 sum;
numba without ``fastmath`` never contracts ``a * b + c`` into a fused
multiply-add -- and the texel indices, exact integers held in floats there,
are integers here. ``tests/test_race.py`` pins frames of both tracks to the
tensor renderer's.

**Batch invariance**: a car's frame reads only its own row of the per-car
inputs, and the loop over cars is serial, so the frame is the same bits
whatever other cars share the call, wherever the car sits in it, and whatever
the thread count (:mod:`environment.race.render`).

Compiled on first use and cached next to this file (``__pycache__``; numba's
user cache when that is read-only): in a fresh checkout the first frame costs
about 3 s of compilation, and each further variant (colour instead of
luminance, float64 texel coordinates for 6 or more tracks) about 1.5 s; a
later process loads the machine code in a fraction of a second.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _wall_cell(t, origin, dx, dy, field_shape, base):
    """Index into the wall rasters of the cell a ray reaches at distance ``t``.

    The ray starts at ``origin`` = (x0, y0) and runs ``dx, dy`` per metre, in
    raster cells (float32): a float32 product, then a float32 sum, clamped to
    the raster and floored, as the tensor march did.
    """
    fny, fnx = field_shape
    cx = min(max(t * dx + origin[0], np.float32(0.0)), np.float32(fnx - 1))
    cy = min(max(t * dy + origin[1], np.float32(0.0)), np.float32(fny - 1))
    return base + int(np.floor(cy)) * fnx + int(np.floor(cx))


@njit(cache=True)
def march_columns(pose, base, view, field, rays, hits):
    """Distance along each column's ground ray to the first wall, and the arc length there.

    Cone-limited sphere tracing on the distance-to-wall raster: the step is
    the distance to the nearest wall, but at least 1% of the distance marched
    plus 2 cm, so grazing rays end within about a pixel's footprint. ``pose``
    = (cos, sin, x, y) of the heading and of the position relative to the
    track's raster origin (float64); ``base`` is the track's first raster
    cell. Writes each column's ray (dx, dy per metre in raster cells,
    float32) to ``rays`` (2, size) and its hit distance (at least 5 cm) and arc
    length to ``hits`` (2, size). The columns march side by side, one step of
    all at a time: their raster reads are independent, so the CPU overlaps
    their cache misses.
    """
    c, sn, rx, ry = pose
    ray_dirs = view[0]
    field_shape, wall, arc, steps, max_distance, inv_cell = field
    size = ray_dirs.shape[0]
    origin = (np.float32(rx * inv_cell), np.float32(ry * inv_cell))
    dx, dy, t = rays[0], rays[1], hits[0]
    for j in range(size):
        dx[j] = (c * ray_dirs[j, 0] - sn * ray_dirs[j, 1]) * inv_cell
        dy[j] = (sn * ray_dirs[j, 0] + c * ray_dirs[j, 1]) * inv_cell
        t[j] = 0.0
    for _ in range(steps):
        for j in range(size):
            nearest = wall[_wall_cell(t[j], origin, dx[j], dy[j], field_shape, base)]
            step = max(nearest, t[j] * np.float32(0.01) + np.float32(0.02))
            t[j] = min(t[j] + step, max_distance)
    for j in range(size):
        hits[1, j] = arc[_wall_cell(t[j], origin, dx[j], dy[j], field_shape, base)]
        t[j] = max(t[j], np.float32(0.05))


@njit(cache=True)
def _first_row(v, size):
    """First pixel row whose centre lies at or below image height ``v`` (float32), 0..size."""
    return int(min(max(np.ceil(v - np.float32(0.5)), np.float32(0.0)), np.float32(size)))


@njit(cache=True)
def wall_columns(hits, view, colours, channels, rows, paint):
    """Each column's wall for one car: its rows into ``rows`` (size, 3), colours into ``paint``.

    From the columns' marched ``hits`` (:func:`march_columns`): the first
    wall row, the first row below the red band and the first row below the
    wall; ``paint`` (size, 2, C) receives the wall body's and the red band's
    colour, shaded by distance, and alternating in 3 m panels.
    """
    cos_alpha, wall_k = view[1], view[2]
    size = cos_alpha.shape[0]
    cy, top_k, band_k, bottom_k = wall_k[0], wall_k[1], wall_k[2], wall_k[3]
    for j in range(size):
        depth = hits[0, j] * cos_alpha[j]
        inv = np.float32(1.0) / depth
        rows[j, 0] = _first_row(cy - top_k * inv, size)
        rows[j, 1] = _first_row(cy - band_k * inv, size)
        rows[j, 2] = _first_row(cy + bottom_k * inv, size)
        shade = np.float32(1.0) - depth / np.float32(250.0)
        shade = min(max(shade, np.float32(0.55)), np.float32(1.0))
        panel = np.fmod(np.floor(hits[1, j] / np.float32(3.0)), np.float32(2.0)) > 0.5
        body = 0 if panel else 1
        for ch in channels:
            paint[j, 0, ch] = np.uint8(np.rint(colours[body, ch] * shade))
            paint[j, 1, ch] = np.uint8(np.rint(colours[2, ch] * shade))


@njit(cache=True)
def sky_columns(heading, alpha, panorama, base, columns):
    """Panorama column of each view column, from the world azimuth ``heading + alpha``.

    float32, as the tensor code: the azimuth modulo 2 pi (a remainder with the
    divisor's sign), scaled to columns and truncated; ``base`` is the car's
    panorama's first texel.
    """
    two_pi, per_radian, width = panorama
    for j in range(alpha.shape[0]):
        phi = np.float32(np.fmod(heading + alpha[j], two_pi))
        if phi != 0 and (phi < 0) != (two_pi < 0):
            phi = phi + two_pi
        columns[j] = base + min(max(int(phi * per_radian), 0), width - 1)


@njit(cache=True)
def draw_ground(terms, ground, texture, frame, first_row, index):
    """The ground below the horizon of one car's frame (rows ``first_row`` on).

    Texel coordinates ``x * b0 + cos * b1 - sin * b2`` and ``y * b0 + sin * b1
    + cos * b2`` of each pixel's basis ``b``, in the texel dtype, each product
    and each sum one rounding, added in that order; clamped to the pixel's mip
    level, floored, and offset into the padded texture of the car's track
    (``base``). ``terms`` = (x, y, cos, sin, -sin); ``texture`` = (texels, channels,
    the car's track's level limits, its first texel); ``index`` (size,) int32 is
    scratch for one row's texel indices.
    """
    basis, level, level_offset, row_width = ground
    texels, channels, level_max, base = texture
    b0, b1, b2 = basis[0], basis[1], basis[2]
    x, y, c, sn, minus_sn = terms[0], terms[1], terms[2], terms[3], terms[4]
    size = frame.shape[1]
    zero = level_max[0, 0] - level_max[0, 0]  # 0 in the texel dtype
    for i in range(first_row, frame.shape[0]):
        row = (i - first_row) * size
        lv = level[row]  # one mip level per image row
        x_max, y_max, width = level_max[lv, 0], level_max[lv, 1], np.int32(row_width[lv])
        # int32 texel offsets within the level (Renderer checks they fit): the loop vectorises
        for j in range(size):
            tx = x * b0[row + j] + c * b1[row + j] + minus_sn * b2[row + j]
            ty = y * b0[row + j] + sn * b1[row + j] + c * b2[row + j]
            ix = np.int32(np.floor(min(max(tx, zero), x_max)))
            iy = np.int32(np.floor(min(max(ty, zero), y_max)))
            index[j] = iy * width + ix
        row_base = base + level_offset[lv]
        for j in range(size):
            for ch in channels:
                frame[i, j, ch] = texels[row_base + index[j], ch]


@njit(cache=True)
def draw_frames(cars, terms, headings, tix, view, ground, sky, field, textures, out):
    """Draw every car's frame into ``out`` (N, size, size, C) uint8.

    Per car ``n``: ``cars[n]`` = (cos, sin, x, y) float64 with the position
    relative to its track's raster, ``terms[n]`` = (x, y, cos, sin, -sin) in
    the texel dtype, ``headings[n]`` float32 and ``tix[n]`` its track. ``view``,
    ``ground``, ``sky`` and ``field`` are a view size's constants
    (:meth:`environment.race.render.Renderer.render` builds them). ``textures``
    = (the channels ``tuple(range(C))``, a tuple so that their count is a
    compile-time constant; ground texels (T*stride, C); panorama (T*rows*width,
    C); wall colours (3, C) float32; texels per track; level limits (T, L, 2);
    panorama texels per track; raster cells per track). Sky and ground are
    drawn first, the wall over them.
    """
    size = out.shape[1]
    sky_rows = sky[0]
    channels, texels, panorama, colours, stride, level_max, pano_stride, cells = textures
    rows = np.empty((size, 3), dtype=np.int64)
    paint = np.empty((size, 2, len(channels)), dtype=np.uint8)
    pano_cols = np.empty(size, dtype=np.int64)
    rays = np.empty((2, size), dtype=np.float32)
    hits = np.empty((2, size), dtype=np.float32)
    index = np.empty(size, dtype=np.int32)
    for n in range(cars.shape[0]):
        t = tix[n]
        frame = out[n]
        sky_columns(headings[n], view[3], sky[1], t * pano_stride, pano_cols)
        for i in range(sky_rows.shape[0]):
            for j in range(size):
                for ch in channels:
                    frame[i, j, ch] = panorama[pano_cols[j] + sky_rows[i], ch]
        texture = (texels, channels, level_max[t], t * stride)
        draw_ground(terms[n], ground, texture, frame, sky_rows.shape[0], index)
        march_columns(cars[n], t * cells, view, field, rays, hits)
        wall_columns(hits, view, colours, channels, rows, paint)
        for j in range(size):
            for i in range(rows[j, 0], rows[j, 2]):
                band = 1 if i < rows[j, 1] else 0
                for ch in channels:
                    frame[i, j, ch] = paint[j, band, ch]
