"""Dropout whose masks cost little: the α_drop layers of the Q-network (Section 8.2).

``torch.nn.Dropout`` draws one float per activation through ``bernoulli_``. On
this kit's CPU that was the largest single cost of an RC-NFQ iteration (about
40 % of it, ``benchmarks/rcnfq.py``): the Q-network has about 5,000 dropped
activations per tuple, 22 million per full-batch iteration on 4,500 tuples.

:class:`FastDropout` needs only k random *bits* per activation when the drop
probability is a multiple of 1/2^k (k = 1, 2, 4 or 8). For the thesis's
p = 0.25 = 1/4, k = 2: an activation is dropped when its 2-bit field is 0, which
happens with probability exactly 1/4. The bits come from the global torch
generator (``Tensor.random_`` on int64 words, whose low 56 bits are uniform), so
masks are seeded and checkpointed like any other torch randomness, and the
keep rate is exactly 1 - p in distribution, not approximately.

Any other p (e.g. 0.3) falls back to ``torch.nn.functional.dropout``: exact too,
just slower. The survivors are scaled by 1 / (1 - p) ("inverted" dropout, as
Keras and torch do), so evaluation mode is the identity.

The masks differ draw for draw from ``nn.Dropout``'s (another way of using the
generator), so a fit gives other, equally valid numbers than it would with
``nn.Dropout``; they are reproducible from the seed.
"""

from __future__ import annotations

import math

import torch
from torch import nn

_USABLE_BYTES_PER_WORD = 7
"""``random_()`` on int64 fills [0, 2^63): the low 7 bytes of each word are uniform."""


def dyadic_bits(p: float) -> int | None:
    """The k in p = m / 2^k for k in (1, 2, 4, 8), or None if p is not such a fraction."""
    for bits in (1, 2, 4, 8):
        m = p * (1 << bits)
        if m == round(m):
            return bits
    return None


def random_bytes(n: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """``n`` uniform random bytes (uint8) from the global torch generator."""
    words = torch.empty(-(-n // _USABLE_BYTES_PER_WORD), dtype=torch.int64, device=device)
    words.random_()
    return words.view(torch.uint8).view(-1, 8)[:, :_USABLE_BYTES_PER_WORD].reshape(-1)[:n]


def keep_fields(n: int, p: float, device="cpu") -> tuple[torch.Tensor, int, int]:
    """The random draws of a keep mask of ``n`` entries: ``(raw, bits, threshold)``.

    Entry ``i`` is the ``bits``-bit field ``i % (8 // bits)`` (counted from the low
    bits) of byte ``raw[i // (8 // bits)]``, and it is kept when that field is at
    least ``threshold``: probability exactly 1 - ``p``. :func:`keep_mask` decodes
    the fields into a bool mask; :mod:`thesis_lib.conv_gemm`'s compiled loops read
    them where they use them. ``p`` must be a multiple of 1/256 (:func:`dyadic_bits`).
    """
    bits = dyadic_bits(p)
    if bits is None:
        raise ValueError(f"a keep mask needs p = m / 2^k with k <= 8; got p = {p}")
    raw = random_bytes(-(-n // (8 // bits)), device)
    return raw, bits, round(p * (1 << bits))


def decode_fields(
    fields: tuple[torch.Tensor, int, int], shape: torch.Size | tuple[int, ...]
) -> torch.Tensor:
    """:func:`keep_fields`' draws as the bool keep mask of ``shape`` (True = kept)."""
    raw, bits, threshold = fields
    n = math.prod(int(size) for size in shape)
    fields_per_byte = 8 // bits
    field_mask = (1 << bits) - 1
    keep = torch.empty(raw.numel(), fields_per_byte, dtype=torch.bool, device=raw.device)
    for j in range(fields_per_byte):
        # field j of each byte is >= threshold, compared in place (no shift: 3x faster)
        shift = bits * j
        torch.ge(raw & (field_mask << shift), threshold << shift, out=keep[:, j])
    return keep.view(-1)[:n].view(tuple(shape))


def keep_mask(shape: torch.Size | tuple[int, ...], p: float, device="cpu") -> torch.Tensor:
    """A bool mask of ``shape``, each entry True with probability exactly 1 - ``p``.

    ``p`` must be a multiple of 1/256 (see :func:`dyadic_bits`); the draws are
    :func:`keep_fields`'.
    """
    n = math.prod(int(size) for size in shape)
    return decode_fields(keep_fields(n, p, device), shape)


class _ScaledMask(torch.autograd.Function):
    """y = x * mask * scale, with the same (bool) mask in the backward pass.

    ``x * mask`` promotes the bool mask on the fly, so no float copy of it is made or
    kept; the products are the same bits as with a float 0/1 mask.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, mask: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.save_for_backward(mask)
        ctx.scale = scale
        return (x * mask).mul_(scale)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (mask,) = ctx.saved_tensors
        return (grad * mask).mul_(ctx.scale), None, None


class FastDropout(nn.Dropout):
    """``nn.Dropout`` with masks from k random bits per activation (see the module doc).

    A drop-in replacement: the same ``p``, the same training/eval behaviour, the
    same expected output; ``in_place`` is not supported.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if dyadic_bits(self.p) is None:
            return nn.functional.dropout(x, self.p, training=True)
        return _ScaledMask.apply(x, keep_mask(x.shape, self.p, x.device), 1.0 / (1.0 - self.p))


__all__ = [
    "FastDropout",
    "decode_fields",
    "dyadic_bits",
    "keep_fields",
    "keep_mask",
    "random_bytes",
]
