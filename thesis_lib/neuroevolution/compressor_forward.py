"""The compressor's forward pass for a GA population, fast (Table 7.1, Figure 7.1).

EVALUATE-FITNESS-PARALLEL of Algorithm 1: :func:`population_features` runs a
whole GA population of flat vectors on the 40 training images as one stacked
network. (The policy of Algorithm 2, one frozen network on the frames of the
cars, is :mod:`thesis_lib.neuroevolution.policy_forward`.) The plain module
stays the reference the tests compare with. The block layout (:data:`BLOCKS`)
and the parameter count (:data:`N_PARAMETERS`) are read from
``CNNCompressor``, never restated.

How a block is computed
-----------------------
Each block of Table 7.1 is a 2x2 convolution, a ReLU and a max pooling whose
stride equals its size. Pooling and ReLU commute (ReLU is monotone), and a
pooling window of size ``p`` reads only the ``(p + 1) x (p + 1)`` input pixels
under it. So a block is one matrix product per window: the window's input
patch (``c_in * (p + 1)^2`` values) times a *window weight matrix* that holds
the kernel at each of the ``p^2`` positions (zeros elsewhere), giving the
``p^2 * c_out`` convolution outputs of the window side by side; the max over
the ``p^2`` slabs is the pooling, then the bias and the ReLU. The activations
are laid out ``(individuals, channels, images, rows, cols)``, so the patches of
all windows of all images are the columns of one matrix and the pooling is an
element-wise maximum of contiguous slabs. On this 2-core CPU this is 2-3x
faster than ``conv2d`` + ``max_pool2d`` for the first block, which is nearly
all the work. Multiplying by the zeros is exact, so the products are sums of
the same non-zero terms a convolution adds.

The population's features are computed once per generation on the same 40
images, so there is no batch to be invariant to: the computation is chunked by
memory (``chunk_elements``), which changes speed, never the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from thesis_lib.common.flat_params import check_population, parameter_count
from thesis_lib.networks import CNNCompressor


@dataclass(frozen=True)
class ConvBlock:
    """One block of Table 7.1: ``kernel x kernel`` convolution, ReLU, max pooling."""

    c_in: int
    c_out: int
    kernel: int
    pool: int

    @property
    def window(self) -> int:
        """Side of the input patch one pooling window reads."""
        return self.pool + self.kernel - 1

    @property
    def n_parameters(self) -> int:
        return self.c_out * self.c_in * self.kernel**2 + self.c_out


def conv_blocks(model: nn.Module) -> tuple[ConvBlock, ...]:
    """The blocks of a ``Conv2d, ReLU, MaxPool2d, ...`` stack like ``CNNCompressor.layers``."""
    layers = list(model.layers if hasattr(model, "layers") else model)
    blocks = []
    for conv, relu, pool in zip(layers[0::3], layers[1::3], layers[2::3]):
        if not (
            isinstance(conv, nn.Conv2d)
            and isinstance(relu, nn.ReLU)
            and isinstance(pool, nn.MaxPool2d)
        ):
            raise TypeError("expected blocks of Conv2d, ReLU, MaxPool2d (Table 7.1)")
        size = pool.kernel_size if isinstance(pool.kernel_size, int) else pool.kernel_size[0]
        stride = pool.stride if isinstance(pool.stride, int) else pool.stride[0]
        if conv.stride != (1, 1) or conv.padding != (0, 0) or stride != size:
            raise ValueError(
                "the fast forward needs stride-1 unpadded convolutions and pool stride = size"
            )
        blocks.append(ConvBlock(conv.in_channels, conv.out_channels, conv.kernel_size[0], size))
    return tuple(blocks)


BLOCKS = conv_blocks(CNNCompressor())
"""The four blocks of :class:`CNNCompressor`, in order."""

N_PARAMETERS = parameter_count(CNNCompressor())
"""Length of one flat CNN parameter vector (993, Table 7.1)."""

DEFAULT_CHUNK_ELEMENTS = 4_000_000
"""Upper bound on the floats of one block's un-pooled window products held at once (~16 MB)."""


def check_cnn_population(population: np.ndarray | torch.Tensor) -> torch.Tensor:
    """A ``(N, 993)`` float32 tensor of flat CNN vectors (one row per individual), checked."""
    return torch.as_tensor(check_population(population, N_PARAMETERS, "CNN"), dtype=torch.float32)


def unpack(pop: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per block, the stacked ``(N, c_out, c_in, k, k)`` weights and ``(N, c_out)`` biases."""
    n, layers, offset = pop.shape[0], [], 0
    for b in BLOCKS:
        w_size = b.c_out * b.c_in * b.kernel**2
        weight = pop[:, offset : offset + w_size].reshape(n, b.c_out, b.c_in, b.kernel, b.kernel)
        bias = pop[:, offset + w_size : offset + w_size + b.c_out]
        offset += w_size + b.c_out
        layers.append((weight, bias))
    return layers


def window_weights(weight: torch.Tensor, pool: int) -> torch.Tensor:
    """``(N, c_out, c_in, k, k)`` kernels -> ``(N, pool^2 * c_out, c_in * s^2)`` window weights.

    ``s = pool + k - 1``. Row ``(dy * pool + dx) * c_out + o`` holds kernel ``o``
    placed at offset ``(dy, dx)`` of the window; columns are ``(c_in, row, col)``
    of the window's input patch.
    """
    n, c_out, c_in, k, _ = weight.shape
    s = pool + k - 1
    w = weight.new_zeros(n, pool, pool, c_out, c_in, s, s)
    for dy in range(pool):
        for dx in range(pool):
            w[:, dy, dx, :, :, dy : dy + k, dx : dx + k] = weight
    return w.reshape(n, pool * pool * c_out, c_in * s * s)


WindowLayers = list[tuple[torch.Tensor, torch.Tensor]]
"""Per block, the ``(N, pool^2 * c_out, c_in * s^2)`` window weights and ``(N, c_out)`` biases."""


def window_layers(layers: list[tuple[torch.Tensor, torch.Tensor]]) -> WindowLayers:
    """:func:`unpack`'s kernels turned into window weights, once per network stack."""
    return [(window_weights(w, b.pool), bias) for (w, bias), b in zip(layers, BLOCKS)]


def window_patches(x: torch.Tensor, block: ConvBlock) -> torch.Tensor:
    """``(G, c_in, B, H, W)`` activations -> ``(G, c_in * s^2, B * ph * pw)`` window patches.

    Column ``(image, wy, wx)`` is the ``s x s`` input patch under pooling window
    ``(wy, wx)``; positions past the last full window are dropped, as
    ``max_pool2d`` (floor mode) drops them.
    """
    g, c_in, b = x.shape[:3]
    s, p = block.window, block.pool
    windows = x.unfold(3, s, p).unfold(4, s, p)  # (G, c_in, B, ph, pw, s, s), a view
    ph, pw = windows.shape[3:5]
    return windows.permute(0, 1, 5, 6, 2, 3, 4).reshape(g, c_in * s * s, b * ph * pw)


def conv_relu_pool(
    x: torch.Tensor,
    window_weight: torch.Tensor,
    bias: torch.Tensor,
    block: ConvBlock,
    relu: bool = True,
) -> torch.Tensor:
    """One block for N stacked networks: ``(G, c_in, B, H, W)`` -> ``(N, c_out, B, ph, pw)``.

    ``G`` is N (each network reads its own channels) or 1 (all read the same
    input, as the first block reads the image).
    """
    n, c_out = bias.shape
    b, h, w = x.shape[2:]
    ph, pw = (h - block.kernel + 1) // block.pool, (w - block.kernel + 1) // block.pool
    products = torch.matmul(window_weight, window_patches(x, block))  # (N, p*p*c_out, M)
    pooled = products.view(n, block.pool**2, c_out, -1).amax(dim=1).add_(bias[:, :, None])
    if relu:
        pooled = pooled.relu_()
    return pooled.view(n, c_out, b, ph, pw)


def forward_blocks(
    h: torch.Tensor, layers: WindowLayers, first: int = 0, final_relu: bool = True
) -> torch.Tensor:
    """Blocks ``first..4`` of N stacked networks on ``(G, c, B, H, W)`` -> features ``(N, B, 3)``."""
    last = len(BLOCKS) - 1
    for index in range(first, len(BLOCKS)):
        weight, bias = layers[index]
        h = conv_relu_pool(h, weight, bias, BLOCKS[index], relu=index < last or final_relu)
    return h.reshape(h.shape[0], h.shape[1], h.shape[2]).transpose(1, 2)


def _first_block_shared_filters(
    images: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, chunk_elements: int
) -> torch.Tensor:
    """Block 1 of N networks on shared ``(1, 1, B, H, W)`` images, each distinct filter once.

    In an evolved population most first-layer filters are copies (two-point
    crossover moves whole blocks of genes and mutation touches 5 % of them; the
    last generation of the thesis-budget 0.20 run holds 60 distinct filters of
    1000). Identical filters give identical outputs, so each distinct one is
    computed once -- as the filters of ONE network -- and copied to its owners.
    ``chunk_elements`` splits the images so the window products stay small.
    """
    n, c_out = weight.shape[:2]
    block = BLOCKS[0]
    flat = torch.cat([weight.reshape(n * c_out, -1), bias.reshape(n * c_out, 1)], dim=1)
    distinct, owner = torch.unique(flat, dim=0, return_inverse=True)
    if distinct.shape[0] == flat.shape[0]:  # all different: keep their order, no copying back
        distinct, owner = flat, None
    filters = distinct[:, :-1].reshape(1, -1, *weight.shape[2:])
    window_weight, filter_bias = window_weights(filters, block.pool), distinct[None, :, -1]
    windows = ((images.shape[3] - block.kernel + 1) // block.pool) * (
        (images.shape[4] - block.kernel + 1) // block.pool
    )
    step = max(1, int(chunk_elements) // (window_weight.shape[1] * windows))
    out = torch.cat(
        [
            conv_relu_pool(images[:, :, i : i + step], window_weight, filter_bias, block)
            for i in range(0, images.shape[2], step)
        ],
        dim=2,
    )  # (1, distinct filters, B, ph, pw)
    if owner is not None:
        out = out[:, owner]
    return out.reshape(n, c_out, *out.shape[2:])


def _check_images(images: torch.Tensor) -> torch.Tensor:
    x = torch.as_tensor(images, dtype=torch.float32)
    if x.dim() != 4 or x.shape[1] != 1:
        raise ValueError(f"images must be (n_images, 1, H, W) floats, got {tuple(x.shape)}")
    return x


@torch.no_grad()
def population_features(
    population: np.ndarray | torch.Tensor,
    images: torch.Tensor,
    chunk_elements: int = DEFAULT_CHUNK_ELEMENTS,
    final_relu: bool = True,
) -> torch.Tensor:
    """Raw CNN features of every individual on every image: ``(N, n_images, 3)``.

    ``population`` is ``(N, 993)`` flat vectors in ``CNNCompressor`` parameter
    order; ``images`` is the float tensor of
    :func:`~thesis_lib.networks.images_to_tensor`. Identical individuals
    (common once a population converges) are computed once. ``chunk_elements``
    bounds the floats held at once (it changes memory use and speed, not the
    result). ``final_relu=False`` drops ReLU 4 of Table 7.1 (an experiment).
    """
    pop = check_cnn_population(population)
    x = _check_images(images)
    distinct, owner = torch.unique(pop, dim=0, return_inverse=True)
    if distinct.shape[0] == pop.shape[0]:  # all different: keep their order, no copying back
        distinct, owner = pop, None
    # Individuals per pass: block 2's patches (c_in * 3 * 3 per window) bound the memory.
    b2 = BLOCKS[1]
    side = (x.shape[2] - BLOCKS[0].kernel + 1) // BLOCKS[0].pool
    per_individual = b2.c_in * b2.window**2 * x.shape[0] * ((side - 1) // b2.pool) ** 2
    chunk = max(1, int(chunk_elements) // max(1, per_individual))
    x5 = x.transpose(0, 1)[None]  # (1, 1, B, H, W)
    parts = []
    for i in range(0, distinct.shape[0], chunk):
        raw = unpack(distinct[i : i + chunk])
        h = _first_block_shared_filters(x5, *raw[0], chunk_elements)
        parts.append(forward_blocks(h, window_layers(raw), first=1, final_relu=final_relu))
    features = torch.cat(parts, dim=0)
    return features if owner is None else features[owner]  # population order (unique sorts)
