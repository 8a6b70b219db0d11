"""The compiled race kernels give the bits of the array code they replaced (issue 26).

:mod:`environment.race.draw` (the frame) and :mod:`environment.race.physics`
(the substeps) replaced a torch renderer and numpy physics; the GA's races,
the committed training images and every recorded fitness rest on their bits.
The digests below are of frames and race states made by that array code (the
kit at commit f1c319d): poses on both mirror tracks, on the run-off, beyond
the walls and outside the rasters, headings beyond pi; luminance and colour;
the sizes the kit draws (64, and 256 for the full view and 4x supersampling)
and odd ones; float32 and float64 texel coordinates (2 and 6 tracks); and
races with the governor on and off, wall hits, backwards cars and a user's
track. A failure here means a frame or a race changed.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from environment.race.render import Renderer
from environment.race.simulator import RaceBatch, RaceConfig
from environment.race.tracks import Track, builtin_tracks, make_track, mirror_track

SQUARE = [(0, 0), (60, 0), (80, 20), (80, 60), (60, 80), (0, 80), (-20, 60), (-20, 20)]


def digest(array: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()[:16]


def poses_on(track: Track, n: int) -> np.ndarray:
    """``n`` poses spread over a lap: offsets from the centreline to beyond the wall, headings
    along and across the track, some beyond pi; plus the start and two off-raster poses."""
    s = (np.arange(n) + 0.37) * (track.length / n)
    p, t = track.point_at(s)
    offset = np.array([0.0, 2.5, -3.9, 4.6, -5.8, 7.5, -0.4])[np.arange(n) % 7]
    p = p + offset[:, None] * np.stack([-t[:, 1], t[:, 0]], axis=1)
    turn = np.array([0.0, 0.3, -0.7, 1.6, -2.9, 3.1, 7.0, -6.5, 0.05])[np.arange(n) % 9]
    heading = np.arctan2(t[:, 1], t[:, 0]) + turn
    extra = [track.start_pose, (500.0, 500.0, 1.0), (-300.0, 20.0, -2.0)]
    return np.concatenate([np.column_stack([p, heading]), np.array(extra)])


@pytest.fixture(scope="module")
def square() -> tuple[Track, Track]:
    original = make_track("kernel_square", SQUARE)
    return original, mirror_track(original, "kernel_square_mirror")


def frames(square) -> dict[str, np.ndarray]:
    a, b = builtin_tracks()["track_a"], builtin_tracks()["track_b"]
    two = Renderer([a, b])
    pose = np.concatenate([poses_on(a, 40), poses_on(b, 40)])
    tix = np.repeat([0, 1], 43)
    order = np.argsort(np.sin(np.arange(len(pose)) * 7.1))  # both tracks interleaved
    pose, tix = pose[order], tix[order]
    six = Renderer([a, b, *square, b, a])  # 6 padded rasters: float64 texel coordinates
    pose6 = np.concatenate([poses_on(t, 6) for t in six.tracks])
    return {
        "luma64": two.render(pose, tix),
        "rgb64": two.render(pose, tix, channels="rgb"),
        "luma64x4": two.render(pose[:12], tix[:12], supersample=4),
        "luma64x3": two.render(pose[:6], tix[:6], supersample=3),
        "rgb256": two.render(pose[:4], tix[:4], size=256, channels="rgb"),
        "luma40": two.render(pose[:20], tix[:20], size=40),
        "rgb48": two.render(pose[:10], tix[:10], size=48, channels="rgb"),
        "six_tracks": six.render(pose6, np.repeat(np.arange(6), 9)),
    }


FRAME_DIGESTS = {
    "luma64": "0f4ea05e77d464fe",
    "rgb64": "d1ead3a64a78e538",
    "luma64x4": "ce7e26f224ed057d",
    "luma64x3": "b2a9f9b229f6dc6a",
    "rgb256": "a88d4420ef3a40d8",
    "luma40": "a9517742c002c6ca",
    "rgb48": "53e6c4e1bc994490",
    "six_tracks": "3a56966096302173",
}
"""Digests of :func:`frames` drawn by the tensor renderer (commit f1c319d)."""


def test_frames_are_the_bits_of_the_tensor_renderer(square):
    drawn = frames(square)
    assert drawn["six_tracks"].shape == (54, 64, 64)
    changed = {k: digest(v) for k, v in drawn.items() if digest(v) != FRAME_DIGESTS[k]}
    assert not changed, f"frames changed from the tensor renderer's (digest now): {changed}"


def race_states(square) -> dict[str, np.ndarray]:
    """Per control step, every car's state and signals, for two races of random actions."""
    a, b = builtin_tracks()["track_a"], builtin_tracks()["track_b"]
    out = {}
    for label, config, tracks in [
        ("governed", RaceConfig(), [a, b] * 12),
        ("free", RaceConfig(speed_limit_kmh=None), [b, a, *square] * 6),
    ]:
        batch = RaceBatch(tracks, config)
        start = np.stack([poses_on(t, 8)[i % 8] for i, t in enumerate(tracks)])
        start[::5] = [t.start_pose for t in tracks[::5]]
        batch.reset(poses=start, backwards=np.arange(len(tracks)) % 4 == 1)
        rng = np.random.default_rng(7)
        states = []
        for step in range(120):
            actions = np.column_stack(
                [rng.uniform(-1.5, 1.5, len(tracks)), rng.uniform(-0.3, 1.3, len(tracks))]
            )
            if step % 40 < 12:
                actions[:, 1] = 1.0
            _, signals = batch.step(actions, observe=False)
            states.append(np.column_stack([batch.pose, batch.speed, *signals.values()]))
        out[label] = np.stack(states)
    return out


RACE_DIGESTS = {"governed": "c5ab235d8df71ff6", "free": "f353b121d034768d"}
"""Digests of :func:`race_states` stepped by the numpy physics (commit f1c319d)."""


def test_races_are_the_bits_of_the_numpy_physics(square):
    states = race_states(square)
    governed = states["governed"]
    assert governed.shape == (120, 24, 14)
    assert (governed[-1, :, 13] > 0).sum() >= 4  # cars hit walls (collisions column)
    assert (states["free"][:, :, 6] > 10.0).any()  # max velocity above the governor
    changed = {k: digest(v) for k, v in states.items() if digest(v) != RACE_DIGESTS[k]}
    assert not changed, f"races changed from the numpy physics' (digest now): {changed}"
