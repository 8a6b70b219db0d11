"""The Q-network's GEMM trunk (thesis_lib.conv_gemm) against the layer-by-layer trunk.

The GEMM path sums the same products in another order, so values agree to float
rounding, not bit for bit; the dropout masks are the same draws, so the units
dropped are identical."""

from __future__ import annotations

import pytest
import torch

from thesis_lib import conv_gemm
from thesis_lib.networks import QNetwork


@pytest.fixture()
def net_and_batch():
    torch.manual_seed(0)
    net = QNetwork()
    states = torch.rand(37, 1, 64, 64) * 2 - 1
    actions = torch.randint(0, 4, (37,))
    targets = torch.randn(37)
    return net, states, actions, targets


def test_conv1_patches_are_the_frames_unfolded():
    states = torch.randn(5, 1, 64, 64)
    expected = torch.nn.functional.unfold(states, kernel_size=8, stride=4).transpose(1, 2)
    assert torch.equal(conv_gemm.conv1_patches(states), expected)
    with pytest.raises(ValueError, match=r"\(B, 1, 64, 64\)"):
        conv_gemm.conv1_patches(torch.zeros(5, 64, 64))


def test_col2im_is_the_adjoint_of_the_conv2_patches():
    """<patches(x), y> = <x, col2im(y)> for random x and y, in float64."""
    torch.manual_seed(1)
    b = 3
    x = torch.randn(b * 225, 16, dtype=torch.float64)
    y = torch.randn(b * 36, 256, dtype=torch.float64)
    left = (conv_gemm._conv2_patches(x, b) * y).sum()
    right = (x.view(b, 15, 15, 16) * conv_gemm._col2im_conv2(y, b)).sum()
    assert float(left) == pytest.approx(float(right), rel=1e-12)


@pytest.mark.parametrize("training", [True, False])
def test_gemm_trunk_gives_the_layer_trunk_features_and_drops_the_same_units(
    net_and_batch, training
):
    net, states, _, _ = net_and_batch
    net.train(training)
    torch.manual_seed(5)
    reference, after_reference = net.trunk(states), torch.rand(())
    torch.manual_seed(5)
    features, after = net.features(states), torch.rand(())
    assert net.uses_gemm_trunk()
    assert torch.equal(features == 0, reference == 0)
    assert torch.allclose(features, reference, rtol=1e-5, atol=1e-5)
    assert after == after_reference  # both drew as many random numbers


def test_gemm_trunk_gradients_match_the_layer_trunk(net_and_batch):
    net, states, actions, targets = net_and_batch
    net.train()
    grads = []
    for features in (net.trunk, net.features):
        net.zero_grad()
        torch.manual_seed(7)
        q = net._q(features(states), actions)
        ((q - targets) ** 2).sum().backward()
        grads.append({name: p.grad.clone() for name, p in net.named_parameters()})
    for name, reference in grads[0].items():
        error = (grads[1][name] - reference).abs().max() / reference.abs().max()
        assert error < 1e-5, name


def test_from_patches_is_forward(net_and_batch):
    net, states, actions, _ = net_and_batch
    net.eval()
    patches = conv_gemm.conv1_patches(states)
    assert torch.equal(net.from_patches(patches, actions), net(states, actions))


def test_the_layer_trunk_serves_autocast_and_non_dyadic_dropout(net_and_batch):
    net, states, _, _ = net_and_batch
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not net.uses_gemm_trunk()
        assert net.features(states).dtype == torch.bfloat16
    assert not QNetwork(dropout=0.3).uses_gemm_trunk()
    assert QNetwork(dropout=0.0).uses_gemm_trunk() and QNetwork(dropout=0.25).uses_gemm_trunk()


def _trunk_outputs(net, patches, training, dropout):
    """The trunk's features, its four parameter gradients and the generator's next draw."""
    net.zero_grad()
    torch.manual_seed(3)
    features = conv_gemm.conv_trunk(patches, net.trunk[0], net.trunk[3], dropout, training)
    upstream = torch.randn(features.shape, generator=torch.Generator().manual_seed(9))
    upstream[:, ::7] = 0  # some features get no gradient
    (features * upstream).sum().backward()
    layers = (net.trunk[0].weight, net.trunk[0].bias, net.trunk[3].weight, net.trunk[3].bias)
    return [features.detach()] + [p.grad.clone() for p in layers] + [torch.rand(())]


@pytest.mark.parametrize("batch", [1, 7, 64, 513])
@pytest.mark.parametrize(
    ("training", "dropout"),
    [(True, 0.25), (False, 0.25), (True, 0.0), (True, 0.5), (True, 3 / 256)],
)
def test_compiled_loops_give_the_torch_operations_bits(monkeypatch, batch, training, dropout):
    """The compiled ReLU-dropout and gradient loops are the torch operations they replace,
    bit for bit (signs of zero included): features, every gradient, the random draws."""
    monkeypatch.setattr(conv_gemm, "COMPILED", True)  # whatever torch's thread count
    torch.manual_seed(0)
    net = QNetwork()
    states = torch.rand(batch, 1, 64, 64) * 2 - 1
    states[0, 0, :8] = 0.0  # a patch row of zeros: conv 1 outputs its bias exactly
    patches = conv_gemm.conv1_patches(states)
    compiled = _trunk_outputs(net, patches, training, dropout)
    monkeypatch.setattr(conv_gemm, "COMPILED", False)
    reference = _trunk_outputs(net, patches, training, dropout)
    for got, expected in zip(compiled, reference, strict=True):
        assert got.shape == expected.shape and got.stride() == expected.stride()
        assert torch.equal(got.view(-1).view(torch.int32), expected.view(-1).view(torch.int32))


def test_the_compiled_loops_serve_one_thread_by_default(monkeypatch):
    x = torch.zeros(3)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        assert conv_gemm.COMPILED is None and conv_gemm._compiled(x)
        torch.set_num_threads(2)
        assert not conv_gemm._compiled(x)
        monkeypatch.setattr(conv_gemm, "COMPILED", True)
        assert conv_gemm._compiled(x)
        monkeypatch.setattr(conv_gemm, "COMPILED", False)
        torch.set_num_threads(1)
        assert not conv_gemm._compiled(x)
    finally:
        torch.set_num_threads(threads)
