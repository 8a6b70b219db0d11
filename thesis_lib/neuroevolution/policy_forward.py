"""The frozen compressor as the policy's eyes: one frame at a time, compiled (Section 7.3).

Algorithm 2 runs one frozen :class:`~thesis_lib.networks.CNNCompressor` on the
frames of every car at every control step: a lone frame for a served race (SCR,
TORCS, the single env), 20-70 cars for the new genomes of a generation, up to a few
hundred for a whole population. :func:`network_features` computes each frame on its
own in a loop compiled by numba (:func:`_frames_features`), so:

* **It is batch-invariant by construction.** A frame's features are the same bits
  whatever the other frames of the call, their number or order: the memo and every
  parallel evaluator rely on this (``tests/test_row_invariance.py``).
* **It is the same on every CPU.** Every output is the same sequence of float32
  multiplications and additions (no fused multiply-add, no reassociation: numba
  compiles without fast-math), and IEEE rounds each exactly, so an AVX2 and an
  AVX-512 machine give the same bits. (The vector width only decides how many
  outputs are computed side by side.)
* **A small batch costs little.** The cost is per frame (about 70 µs on a 2-core
  AMD EPYC, ``benchmarks/race.py``), with no fixed cost per call: the GEMM path it
  replaced multiplied padded chunks of 32 frames (4 ms even for one frame).

How a block is computed: conv 2x2 row by row, the four taps of each input channel
added to a float32 row accumulator in the order (0, 0), (0, 1), (1, 0), (1, 1),
channels in order; then max pooling (stride = size), the bias and the ReLU (adding
the bias after the max is exact: rounding is monotone). The summation order
differs from the GA's matrix products (:mod:`~thesis_lib.neuroevolution.
compressor_forward`), so the two paths agree to float rounding, not bit for bit;
nothing in the kit compares them bit for bit.

The first call compiles the kernel (about 4 s) and caches it next to this file
(``__pycache__``); later processes load it in well under a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import nn

from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.compressor_forward import BLOCKS

if any(b.kernel != 2 for b in BLOCKS) or BLOCKS[-1].c_out != 3:
    raise ImportError("policy_forward's kernel is written for Table 7.1's 2x2 convolutions")

_POOLS = tuple(b.pool for b in BLOCKS)


@dataclass(frozen=True)
class FrozenCompressor:
    """A compressor's weights and biases, block by block, as contiguous float32 arrays."""

    weights: tuple[np.ndarray, ...]
    """``(w1, b1, w2, b2, w3, b3, w4, b4)`` in ``CNNCompressor``'s shapes."""

    @classmethod
    def of(cls, cnn: CNNCompressor) -> FrozenCompressor:
        if not isinstance(cnn, CNNCompressor):
            raise TypeError(
                "expected a CNNCompressor (load one with "
                "thesis_lib.neuroevolution.compressor.load_compressor), "
                f"got {type(cnn).__name__}"
            )
        convs = [m for m in cnn.layers if isinstance(m, nn.Conv2d)]
        arrays = [
            np.ascontiguousarray(p.detach().cpu().numpy(), dtype=np.float32)
            for conv in convs
            for p in (conv.weight, conv.bias)
        ]
        return cls(tuple(arrays))


@numba.njit(cache=True)
def _block(x, w, b, pool, conv, out):  # pragma: no cover - compiled
    """One block on one frame: ``x (c_in, H, W)`` -> ``out (c_out, ph, pw)``; ``conv`` is scratch."""
    c_in = x.shape[0]
    ph, pw = (x.shape[1] - 1) // pool, (x.shape[2] - 1) // pool
    width = pw * pool
    zero = np.float32(0.0)
    for o in range(w.shape[0]):
        for y in range(ph * pool):
            row = conv[y]
            for i in range(width):
                row[i] = zero
            for c in range(c_in):
                w00, w01, w10, w11 = w[o, c, 0, 0], w[o, c, 0, 1], w[o, c, 1, 0], w[o, c, 1, 1]
                top, bottom = x[c, y], x[c, y + 1]
                for i in range(width):
                    row[i] += (
                        w00 * top[i] + w01 * top[i + 1] + w10 * bottom[i] + w11 * bottom[i + 1]
                    )
        for py in range(ph):
            for px in range(pw):
                best = conv[py * pool, px * pool]
                for dy in range(pool):
                    for dx in range(pool):
                        best = max(best, conv[py * pool + dy, px * pool + dx])
                out[o, py, px] = max(best + b[o], zero)


@numba.njit(cache=True)
def _frames_features(frames, w1, b1, w2, b2, w3, b3, w4, b4, pools):  # pragma: no cover
    """``(N, 1, H, W)`` float32 frames -> ``(N, 3)`` features, frame by frame."""
    n, side = frames.shape[0], frames.shape[2]
    conv = np.empty((side - 1, side - 1), np.float32)
    sides = [side]
    for p in pools:
        sides.append((sides[-1] - 1) // p)
    h1 = np.empty((w1.shape[0], sides[1], sides[1]), np.float32)
    h2 = np.empty((w2.shape[0], sides[2], sides[2]), np.float32)
    h3 = np.empty((w3.shape[0], sides[3], sides[3]), np.float32)
    h4 = np.empty((w4.shape[0], sides[4], sides[4]), np.float32)
    out = np.empty((n, w4.shape[0]), np.float32)
    for k in range(n):
        _block(frames[k], w1, b1, pools[0], conv, h1)
        _block(h1, w2, b2, pools[1], conv, h2)
        _block(h2, w3, b3, pools[2], conv, h3)
        _block(h3, w4, b4, pools[3], conv, h4)
        for j in range(w4.shape[0]):
            out[k, j] = h4[j, 0, 0]
    return out


def network_features(cnn: CNNCompressor | FrozenCompressor, images: torch.Tensor) -> torch.Tensor:
    """``cnn(images)`` for ``(N, 1, 64, 64)`` float images: ``(N, 3)`` float32.

    Bit-identical for a frame whatever the other frames of the call, and on any CPU
    (see the module docstring). ``cnn`` may be a module or its
    :class:`FrozenCompressor` (faster when called every control step)."""
    frozen = cnn if isinstance(cnn, FrozenCompressor) else FrozenCompressor.of(cnn)
    x = np.ascontiguousarray(torch.as_tensor(images).detach().cpu().numpy(), dtype=np.float32)
    if x.ndim != 4 or x.shape[1] != 1 or x.shape[2] != x.shape[3]:
        raise ValueError(f"images must be (n_images, 1, H, H) floats, got {tuple(x.shape)}")
    side = x.shape[2]
    for p in _POOLS:
        side = (side - 1) // p
    if side != 1:
        raise ValueError(f"{x.shape[2]} x {x.shape[2]} images do not end in one feature map pixel")
    return torch.from_numpy(_frames_features(x, *frozen.weights, _POOLS))


_WARM = False


def warm_up() -> None:
    """Compile the forward, or load it from the cache, once per process (up to seconds).

    Call it before a served race: a TORCS robot that waits longer than its action
    timeout for the client repeats the last action, and the race would then depend
    on the machine's load."""
    global _WARM
    if not _WARM:
        zeros = FrozenCompressor(  # no module: building one would draw from torch's generator
            tuple(
                np.zeros(shape, np.float32)
                for blk in BLOCKS
                for shape in ((blk.c_out, blk.c_in, blk.kernel, blk.kernel), (blk.c_out,))
            )
        )
        network_features(zeros, torch.zeros(1, 1, 64, 64))
        _WARM = True


__all__ = ["FrozenCompressor", "network_features", "warm_up"]
