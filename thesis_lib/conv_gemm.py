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
  unit was kept). The keep masks are :func:`thesis_lib.dropout.keep_mask`'s, drawn
  in the same (channels-first) shapes and order as :class:`~thesis_lib.dropout.
  FastDropout` draws them in ``QNetwork.trunk``, so a seeded fit drops the same
  units as the layer-by-layer trunk.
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

import torch

from thesis_lib.dropout import keep_mask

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


def _relu_dropout_(z: torch.Tensor, keep: torch.Tensor | None, scale: float) -> torch.Tensor:
    z.relu_()
    if keep is not None:
        z.mul_(keep).mul_(scale)
    return z


def _channels_last_keep(shape: tuple[int, ...], p: float, device) -> torch.Tensor:
    """FastDropout's mask for a channels-first activation ``shape``, as channels last rows."""
    keep = keep_mask(shape, p, device)  # (B, C, H, W): the same draws as FastDropout
    return keep.permute(0, 2, 3, 1).reshape(-1, shape[1])


class _ConvTrunk(torch.autograd.Function):
    """conv 1, ReLU, dropout, conv 2, ReLU, dropout, flatten; backward as GEMMs."""

    @staticmethod
    def forward(ctx, p1, w1, b1, w2, b2, keep1, keep2, scale):
        b = p1.shape[0] // (H1 * H1)
        w2f = w2.permute(0, 2, 3, 1).reshape(C2, K2 * K2 * C1)  # (32, 256): [u, v, c]
        a1 = _relu_dropout_(torch.addmm(b1, p1, w1.reshape(C1, K1 * K1).t()), keep1, scale)
        p2 = _conv2_patches(a1, b)
        a2 = _relu_dropout_(torch.addmm(b2, p2, w2f.t()), keep2, scale)
        ctx.save_for_backward(p1, a1, p2, a2, w2f.t().contiguous())
        ctx.scale, ctx.b = scale, b
        return a2.view(b, H2 * H2, C2).transpose(1, 2).reshape(b, FEATURES)

    @staticmethod
    def backward(ctx, grad):
        p1, a1, p2, a2, w2f_t = ctx.saved_tensors
        b, scale = ctx.b, ctx.scale
        dz2 = grad.view(b, C2, H2 * H2).transpose(1, 2).reshape(b * H2 * H2, C2)
        dz2 = dz2 * (a2 > 0)
        if scale != 1.0:
            dz2.mul_(scale)
        dw2 = (dz2.t() @ p2).view(C2, K2, K2, C1).permute(0, 3, 1, 2)
        dz1 = torch.mul(_col2im_conv2(dz2 @ w2f_t.t(), b), (a1 > 0).view(b, H1, H1, C1))
        dz1 = dz1.view(b * H1 * H1, C1)
        if scale != 1.0:
            dz1.mul_(scale)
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
    keep1 = keep2 = None
    scale = 1.0
    if training and dropout > 0:
        keep1 = _channels_last_keep((b, C1, H1, H1), dropout, patches.device)
        keep2 = _channels_last_keep((b, C2, H2, H2), dropout, patches.device)
        scale = 1.0 / (1.0 - dropout)
    weights = (conv1.weight, conv1.bias, conv2.weight, conv2.bias)
    return _ConvTrunk.apply(p1, *weights, keep1, keep2, scale)


__all__ = ["FEATURES", "conv1_patches", "conv_trunk"]
