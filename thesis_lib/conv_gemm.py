"""The Q-network's convolution trunk (Table 8.1) as explicit GEMMs, forward and backward.

Why: on the kit's CPUs ``torch.nn.Conv2d``'s backward (oneDNN) was about 70 % of an
RC-NFQ iteration, 5-7x the time its multiply-adds take at the machine's GEMM rate
(``benchmarks/rcnfq.py``). The two convolutions are small (16@8x8 stride 4 on one
channel, 32@4x4 stride 2 on 16), so written as matrix products they run at GEMM
speed:

* **conv 1** reads each 64 x 64 frame as 15 x 15 patches of 8 x 8 pixels
  (:func:`conv1_patches`, "im2col"). The frames of a fit never change, so a fit
  builds these patches once (:class:`thesis_lib.rcnfq.fit.FitBatch`) and every
  iteration reuses them. The layer is one ``(B·225, 64) @ (64, 16)`` product; its
  backward needs only the weight gradient ``dZ1ᵀ @ patches`` (the frames need no
  gradient).
* **conv 2** works on conv 1's output in channels-last order ``(B, 15, 15, 16)``,
  whose 6 x 6 patches of 4 x 4 x 16 values are one strided view copied into a
  ``(B·36, 256)`` matrix; the layer is a product with the ``(256, 32)`` kernel. The
  backward's input gradient is the product the other way round, added back into
  ``(B, 15, 15, 16)`` ("col2im") by 4 block additions (:func:`_col2im_conv2`).
* **ReLU and dropout** are fused into each layer's output in place: the output is
  ``relu(z) · keep · 1/(1-p)``, and its gradient is the incoming gradient times
  ``1/(1-p)`` where the output is positive (positive exactly when ``z > 0`` and the
  unit was kept). The keep masks are :func:`thesis_lib.dropout.keep_fields`' draws,
  in the same (channels-first) shapes and order as :class:`~thesis_lib.dropout.
  FastDropout` draws them in ``QNetwork.trunk``, so a seeded fit drops the same
  units as the layer-by-layer trunk.
* **Compiled loops for what is not a product** (numba, on CPU tensors): the ReLU and
  dropout of each layer, with the masks decoded from the random bytes where they are
  used (:func:`_activate`), conv 2's output written straight in the features' order,
  and the two backward steps between the products: conv 2's output gradient
  (:func:`_conv2_output_grad`) and the col2im with conv 1's mask
  (:func:`_conv1_output_grad`). As torch operations these were about a third of a
  1-thread iteration (some 15 elementwise passes over each chunk's 1.8 million conv 1
  outputs, ``benchmarks/rcnfq.py``). Each loop does **the same float32 operations
  in the same order** as the torch operations it replaces (``relu_`` keeps ``-0``
  and NaN; a bool mask multiplies as 1.0 or 0.0, then the scale; col2im sums from 0
  block by block), and elementwise operations round the same on every CPU, so the
  results are the same bits as before, signs of zero included
  (``tests/test_conv_gemm.py`` compares them with the torch path, which other
  devices and ``COMPILED = False`` still take). Compiled on first use and cached
  next to this file (``__pycache__``), like the race's loops. The loops are serial,
  so they are taken only when torch runs on one thread (:data:`COMPILED`), as the
  fits of notebook 03's workers do: there they make an iteration about 1.1x faster.
  On two threads torch's two-threaded operations were as fast or faster (0.99x and
  0.87x in two runs), and running each loop's tuples in two halves on two threads
  right after a product gained nothing (a 512-tuple chunk's conv 1 product and
  col2im: 10.3 ms either way).
* The output is the trunk's 1152 features in ``nn.Flatten``'s channel-first order,
  so the head is unchanged.

What changes in rounding: each output sums the same products as oneDNN's
convolution, in another order, so activations and gradients differ from
``QNetwork.trunk``'s in the last bits (relative differences around 1e-7, checked in
``tests/test_networks.py``); the dropout masks and everything random are the same.
Nothing is approximated. ``QNetwork.trunk`` stays as the layer-by-layer reference
(Table 8.1 is traced from it) and is used for what this path does not cover:
bfloat16 autocast, and a dropout probability that is not a multiple of 1/256.
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from thesis_lib.dropout import decode_fields, keep_fields

FRAME = 64
"""Side of an input frame (pixels)."""
K1, S1, C1 = 8, 4, 16
"""conv 1: kernel side, stride, filters."""
K2, S2, C2 = 4, 2, 32
"""conv 2: kernel side, stride, filters."""
H1 = (FRAME - K1) // S1 + 1  # 15
H2 = (H1 - K2) // S2 + 1  # 6
FEATURES = C2 * H2 * H2
"""1152 trunk outputs per frame."""
if (C1 * H1 * H1) % 8 or FEATURES % 8:
    # _activate decodes a tuple's mask from whole bytes: up to 8 entries a byte
    raise ImportError("conv_gemm's loops need each layer's units per tuple to be a multiple of 8")


def conv1_patches(states: torch.Tensor) -> torch.Tensor:
    """Frames ``(B, 1, 64, 64)`` -> conv 1's input patches ``(B, 225, 64)`` (a copy).

    Row ``i·15 + j`` of a frame's patches is the 8 x 8 block at ``(4i, 4j)``, read row
    by row: the order of ``conv1.weight.reshape(16, 64)``'s columns."""
    if states.dim() != 4 or tuple(states.shape[1:]) != (1, FRAME, FRAME):
        raise ValueError(f"expected frames (B, 1, 64, 64), got {tuple(states.shape)}")
    x = states.contiguous()
    b = x.shape[0]
    view = x.as_strided(
        (b, H1, H1, K1, K1), (FRAME * FRAME, S1 * FRAME, S1, FRAME, 1), x.storage_offset()
    )
    return view.reshape(b, H1 * H1, K1 * K1)


def _conv2_patches(a1: torch.Tensor, b: int) -> torch.Tensor:
    """conv 1's output ``(B·225, 16)`` (channels last) -> conv 2's patches ``(B·36, 256)``."""
    row = H1 * C1  # a patch row is K2 pixels x C1 channels, contiguous
    view = a1.as_strided(
        (b, H2, H2, K2, K2 * C1), (H1 * row, S2 * row, S2 * C1, row, 1), a1.storage_offset()
    )
    return view.reshape(b * H2 * H2, K2 * K2 * C1)


def _col2im_conv2(dp2: torch.Tensor, b: int) -> torch.Tensor:
    """The adjoint of :func:`_conv2_patches`: ``(B·36, 256)`` -> ``(B, 15, 15, 16)`` (a view).

    Kernel offset ``u = 2a + r`` of output row ``i`` reads input row ``2(i + a) + r``,
    so on a 16 x 16 grid viewed as ``(8, 2, 8, 2)`` (row ``2m + r``) the offsets with
    the same ``(a, b)`` land on one block ``[a : a + 6, :, b : b + 6, :]``: 4 block
    additions instead of 16 strided ones, summing each position's terms in the same
    order. The result is the first 15 x 15 of the grid."""
    half = H1 // S2 + 1  # 8
    grid = dp2.new_zeros(b, half, S2, half, S2, C1)
    blocks = dp2.view(b, H2, H2, K2 // S2, S2, K2 // S2, S2, C1)  # i, j, a, r, b, s, c
    for a in range(K2 // S2):
        for c in range(K2 // S2):
            grid[:, a : a + H2, :, c : c + H2, :, :] += blocks[:, :, :, a, :, c, :, :].permute(
                0, 1, 3, 2, 4, 5
            )
    return grid.view(b, half * S2, half * S2, C1)[:, :H1, :H1, :]


Fields = tuple[torch.Tensor, int, int]
"""A layer's dropout draws, :func:`thesis_lib.dropout.keep_fields`' ``(raw, bits, threshold)``."""

COMPILED: bool | None = None
"""Whether CPU tensors take the compiled loops: None (the default) when torch runs on one
thread, where they are faster; True always, False never (the torch operations). Either
way the results are the same bits (tests and the benchmark set it)."""


def _compiled(*tensors: torch.Tensor) -> bool:
    on_cpu = all(t.device.type == "cpu" for t in tensors)
    if COMPILED is None:
        return on_cpu and torch.get_num_threads() == 1
    return COMPILED and on_cpu


def _numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


def _numpy_fields(fields: Fields | None) -> tuple[np.ndarray, int, int]:
    """A layer's draws for the compiled loops; no draws (``bits`` 0) without dropout."""
    if fields is None:
        return np.zeros(0, np.uint8), 0, 0
    raw, bits, threshold = fields
    return _numpy(raw), bits, threshold


@numba.njit(cache=True)
def _activate(z, raw, bits, threshold, scale, hw, out, channels_first):  # pragma: no cover
    """``relu(z) · keep · scale`` of conv output rows ``z (B·hw, C)`` into ``out``: ``z``
    itself, or ``(B, C·hw)`` in channels-first order when ``channels_first``. ``bits`` 0:
    no dropout (relu only). The operations are torch's, one by one: ``relu_`` keeps
    ``-0`` and NaN (``0 > v`` is false), the bool mask multiplies as 1.0 or 0.0.

    A tuple's ``C·hw`` mask entries, in channels-first order, are the fields of
    ``C·hw / (8 // bits)`` whole bytes (:func:`thesis_lib.dropout.keep_fields`), decoded
    byte by byte into a small buffer first."""
    zero = np.float32(0.0)
    channels = z.shape[1]
    per = 8 // bits if bits > 0 else 1
    field_mask = (1 << bits) - 1
    size = channels * hw
    keep = np.empty(size, np.float32)
    for b in range(z.shape[0] // hw):
        if bits > 0:
            first = b * size // per
            for q in range(size // per):
                byte = raw[first + q]
                for j in range(per):
                    keep[q * per + j] = np.float32(((byte >> (bits * j)) & field_mask) >= threshold)
        for p in range(hw):
            r = b * hw + p
            for c in range(channels):
                v = z[r, c]
                v = zero if zero > v else v  # noqa: FURB136 - max() would not keep -0, NaN
                if bits > 0:
                    v = v * keep[c * hw + p] * scale
                if channels_first:
                    out[b, c * hw + p] = v
                else:
                    out[r, c] = v


@numba.njit(cache=True)
def _conv2_output_grad(grad, features, scale, dz):  # pragma: no cover - compiled
    """``dz (B·36, 32)`` = the features' gradient ``grad (B, 1152)``, channels last, where
    the feature is positive, times ``scale``."""
    zero = np.float32(0.0)
    for b in range(grad.shape[0]):
        for p in range(H2 * H2):
            for c in range(C2):
                i = c * H2 * H2 + p
                dz[b * H2 * H2 + p, c] = grad[b, i] * np.float32(features[b, i] > zero) * scale


@numba.njit(cache=True)
def _conv1_output_grad(dp2, a1, scale, dz):  # pragma: no cover - compiled
    """:func:`_col2im_conv2` of ``dp2 (B·36, 256)``, times ``a1 > 0`` and ``scale``, into
    ``dz (B·225, 16)``. A tuple's terms are added into a 16 x 16 x 16 grid from 0, block
    ``(a, e)`` = (0, 0), (0, 1), (1, 0), (1, 1) after block, as the 4 block additions do,
    so each position sums the same terms in the same order."""
    zero = np.float32(0.0)
    grid = np.empty((H1 + 1, H1 + 1, C1), np.float32)  # 16 x 16: rows 0-13 get terms
    for b in range(dp2.shape[0] // (H2 * H2)):
        grid[:] = zero
        for a in range(K2 // S2):
            for e in range(K2 // S2):
                for i in range(H2):
                    for j in range(H2):
                        row = (b * H2 + i) * H2 + j
                        for r in range(S2):
                            for s in range(S2):
                                column = ((S2 * a + r) * K2 + S2 * e + s) * C1
                                cell = grid[S2 * (i + a) + r, S2 * (j + e) + s]
                                for c in range(C1):
                                    cell[c] += dp2[row, column + c]
        for y in range(H1):
            for x in range(H1):
                row = (b * H1 + y) * H1 + x
                for c in range(C1):
                    dz[row, c] = grid[y, x, c] * np.float32(a1[row, c] > zero) * scale


def _activate_rows(z: torch.Tensor, fields: Fields | None, scale: float, b: int) -> torch.Tensor:
    """conv 1's output rows ``z (B·225, 16)``, activated in place (see :func:`_activate`)."""
    if _compiled(z):
        zn = z.numpy()
        _activate(zn, *_numpy_fields(fields), np.float32(scale), H1 * H1, zn, False)
        return z
    return _activate_torch(z, fields, scale, (b, C1, H1, H1))


def _activate_features(z: torch.Tensor, fields: Fields | None, scale: float, b: int):
    """conv 2's output rows ``z (B·36, 32)`` activated, as the features ``(B, 1152)``."""
    if _compiled(z):
        out = torch.empty(b, FEATURES)
        _activate(z.numpy(), *_numpy_fields(fields), np.float32(scale), H2 * H2, out.numpy(), True)
        return out
    a2 = _activate_torch(z, fields, scale, (b, C2, H2, H2))
    return a2.view(b, H2 * H2, C2).transpose(1, 2).reshape(b, FEATURES)


def _activate_torch(z, fields: Fields | None, scale: float, shape) -> torch.Tensor:
    """:func:`_activate` in torch operations (the reference, and any device)."""
    z.relu_()
    if fields is not None:
        keep = decode_fields(fields, shape)  # (B, C, H, W): FastDropout's shape and order
        z.mul_(keep.permute(0, 2, 3, 1).reshape(-1, shape[1])).mul_(scale)
    return z


def _features_grad(grad: torch.Tensor, features: torch.Tensor, scale: float, b: int):
    """The gradient at conv 2's output rows ``(B·36, 32)`` from the features' gradient."""
    if _compiled(grad):
        # For one tuple the torch code's reshape is a column-major view, and its layout sets
        # the order in which the bias gradient sums: keep it, to give the same bits.
        dz2 = torch.empty(C2, H2 * H2).t() if b == 1 else torch.empty(b * H2 * H2, C2)
        _conv2_output_grad(_numpy(grad), _numpy(features), np.float32(scale), dz2.numpy())
        return dz2
    dz2 = grad.view(b, C2, H2 * H2).transpose(1, 2).reshape(b * H2 * H2, C2)
    mask = features.view(b, C2, H2 * H2).transpose(1, 2).reshape(b * H2 * H2, C2) > 0
    dz2 = dz2 * mask
    return dz2.mul_(scale) if scale != 1.0 else dz2


def _rows_grad(dp2: torch.Tensor, a1: torch.Tensor, scale: float, b: int) -> torch.Tensor:
    """The gradient at conv 1's output rows ``(B·225, 16)`` from conv 2's patches' gradient."""
    if _compiled(dp2):
        dz1 = torch.empty(b * H1 * H1, C1)
        _conv1_output_grad(_numpy(dp2), _numpy(a1), np.float32(scale), dz1.numpy())
        return dz1
    dz1 = torch.mul(_col2im_conv2(dp2, b), (a1 > 0).view(b, H1, H1, C1))
    dz1 = dz1.view(b * H1 * H1, C1)
    return dz1.mul_(scale) if scale != 1.0 else dz1


class _ConvTrunk(torch.autograd.Function):
    """conv 1, ReLU, dropout, conv 2, ReLU, dropout, flatten; backward as GEMMs."""

    @staticmethod
    def forward(ctx, p1, w1, b1, w2, b2, fields1, fields2, scale):
        b = p1.shape[0] // (H1 * H1)
        w2f = w2.permute(0, 2, 3, 1).reshape(C2, K2 * K2 * C1)  # (32, 256): [u, v, c]
        a1 = _activate_rows(torch.addmm(b1, p1, w1.reshape(C1, K1 * K1).t()), fields1, scale, b)
        p2 = _conv2_patches(a1, b)
        features = _activate_features(torch.addmm(b2, p2, w2f.t()), fields2, scale, b)
        ctx.save_for_backward(p1, a1, p2, features, w2f.t().contiguous())
        ctx.scale, ctx.b = scale, b
        return features

    @staticmethod
    def backward(ctx, grad):
        p1, a1, p2, features, w2f_t = ctx.saved_tensors
        b, scale = ctx.b, ctx.scale
        dz2 = _features_grad(grad, features, scale, b)
        dw2 = (dz2.t() @ p2).view(C2, K2, K2, C1).permute(0, 3, 1, 2)
        dz1 = _rows_grad(dz2 @ w2f_t.t(), a1, scale, b)
        dw1 = (dz1.t() @ p1).view(C1, 1, K1, K1)
        return None, dw1, dz1.sum(0), dw2.contiguous(), dz2.sum(0), None, None, None


def conv_trunk(
    patches: torch.Tensor,
    conv1: torch.nn.Conv2d,
    conv2: torch.nn.Conv2d,
    dropout: float = 0.0,
    training: bool = False,
) -> torch.Tensor:
    """Table 8.1's trunk on conv 1 patches ``(B, 225, 64)`` -> features ``(B, 1152)``.

    ``dropout`` must be 0 or a multiple of 1/256 (:func:`thesis_lib.dropout.
    dyadic_bits`); it drops units only when ``training``. Gradients flow to the
    layers' weights and biases when autograd is on."""
    b = patches.shape[0]
    p1 = patches.reshape(b * H1 * H1, K1 * K1)
    fields1 = fields2 = None
    scale = 1.0
    if training and dropout > 0:  # FastDropout's draws: conv 1's mask, then conv 2's
        fields1 = keep_fields(b * C1 * H1 * H1, dropout, patches.device)
        fields2 = keep_fields(b * C2 * H2 * H2, dropout, patches.device)
        scale = 1.0 / (1.0 - dropout)
    weights = (conv1.weight, conv1.bias, conv2.weight, conv2.bias)
    return _ConvTrunk.apply(p1, *weights, fields1, fields2, scale)


__all__ = ["FEATURES", "conv1_patches", "conv_trunk"]
