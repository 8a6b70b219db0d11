"""FastDropout (thesis_lib.dropout): exact keep rate, seeded, the same mask forward and back."""

import math

import pytest
import torch
from torch import nn

from thesis_lib.dropout import FastDropout, dyadic_bits, keep_mask, random_bytes


def test_the_keep_rate_is_three_quarters_over_a_million_draws():
    torch.manual_seed(0)
    mask = keep_mask((1_000_000,), 0.25)
    assert mask.dtype == torch.bool
    assert float(mask.float().mean()) == pytest.approx(0.75, abs=0.002)


def test_masks_are_reproducible_from_the_seed_and_differ_between_draws():
    torch.manual_seed(7)
    first, second = keep_mask((3, 1000), 0.25), keep_mask((3, 1000), 0.25)
    torch.manual_seed(7)
    assert torch.equal(keep_mask((3, 1000), 0.25), first)
    assert not torch.equal(first, second)


def test_random_bytes_are_uniform():
    torch.manual_seed(1)
    counts = torch.bincount(random_bytes(2_560_000).long(), minlength=256).float()
    # 10,000 expected per value; a chi-square with 255 degrees of freedom stays near 255
    chi2 = float(((counts - 10_000) ** 2 / 10_000).sum())
    assert chi2 < 255 + 6 * math.sqrt(2 * 255)


@pytest.mark.parametrize("p", [0.5, 0.25, 0.125, 3 / 16, 1 / 256])
def test_every_dyadic_probability_is_exact_in_expectation(p):
    torch.manual_seed(2)
    rate = float(keep_mask((2_000_000,), p).float().mean())
    assert rate == pytest.approx(1 - p, abs=4 * math.sqrt(p * (1 - p) / 2_000_000))


def test_other_probabilities_fall_back_to_torch_dropout():
    assert dyadic_bits(0.25) == 2 and dyadic_bits(0.3) is None
    with pytest.raises(ValueError, match="m / 2"):
        keep_mask((10,), 0.3)
    layer = FastDropout(0.3).train()
    out = layer(torch.ones(200_000))
    kept = out != 0
    assert float(kept.float().mean()) == pytest.approx(0.7, abs=0.005)
    assert torch.allclose(out[kept], torch.tensor(1 / 0.7))


def test_training_scales_survivors_and_backward_uses_the_same_mask():
    torch.manual_seed(3)
    layer = FastDropout(0.25).train()
    x = torch.randn(64, 16, 15, 15, requires_grad=True)
    y = layer(x)
    kept = y != 0
    assert torch.allclose(y[kept], x[kept] / 0.75)
    y.sum().backward()
    assert torch.equal(x.grad != 0, kept)
    assert torch.allclose(x.grad[kept], torch.full_like(x.grad[kept], 1 / 0.75))


def test_eval_mode_and_p_zero_are_the_identity_and_it_is_a_dropout():
    x = torch.randn(5, 7)
    assert torch.equal(FastDropout(0.25).eval()(x), x)
    assert torch.equal(FastDropout(0.0).train()(x), x)
    assert isinstance(FastDropout(0.25), nn.Dropout)
