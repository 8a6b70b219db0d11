"""The policy's per-frame compressor forward (thesis_lib.neuroevolution.policy_forward): the plain
CNNCompressor's features, bit-identical per frame whatever the batch, and the plain IEEE float32
operations of a fixed order, so the same on any CPU."""

import numpy as np
import pytest
import torch

from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution import policy_forward
from thesis_lib.neuroevolution.compressor_forward import BLOCKS
from thesis_lib.neuroevolution.policy_forward import FrozenCompressor, network_features


def test_network_features_equal_the_plain_module(biased_cnn, textured_frames):
    with torch.no_grad():
        expected = biased_cnn(textured_frames)
    assert (expected > 0).float().mean() > 0.2
    got = network_features(biased_cnn, textured_frames)
    assert got.dtype == torch.float32 and got.shape == (192, 3)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.invariance
@pytest.mark.parametrize("batch", [1, 7, 64, 192])
def test_network_features_are_bit_identical_whatever_the_batch(biased_cnn, textured_frames, batch):
    frozen = FrozenCompressor.of(biased_cnn)
    reference = network_features(frozen, textured_frames)
    rng = np.random.default_rng(batch)
    for _ in range(3):
        rows = torch.as_tensor(rng.permutation(len(textured_frames))[:batch])
        got = network_features(frozen, textured_frames[rows])
        assert torch.equal(got, reference[rows]), f"batch of {batch}: features changed"


def _numpy_features(model: CNNCompressor, images: np.ndarray) -> np.ndarray:
    """The kernel's documented order of float32 operations, written with numpy arrays."""
    weights = FrozenCompressor.of(model).weights
    h = images.astype(np.float32)  # (N, 1, H, W)
    for block, (w, b) in zip(BLOCKS, zip(weights[0::2], weights[1::2])):
        n, c_in, side, _ = h.shape
        p = block.pool
        m = (side - 1) // p * p
        conv = np.zeros((n, w.shape[0], m, m), np.float32)
        for c in range(c_in):
            top, bottom = h[:, c, :m, :], h[:, c, 1 : m + 1, :]
            for o in range(w.shape[0]):
                taps = w[o, c, 0, 0] * top[:, :, :m] + w[o, c, 0, 1] * top[:, :, 1 : m + 1]
                taps = taps + w[o, c, 1, 0] * bottom[:, :, :m]
                conv[:, o] += taps + w[o, c, 1, 1] * bottom[:, :, 1 : m + 1]
        pooled = conv.reshape(n, w.shape[0], m // p, p, m // p, p).max(axis=(3, 5))
        h = np.maximum(pooled + b[None, :, None, None], np.float32(0))
    return h.reshape(len(images), -1)


def test_network_features_are_plain_float32_operations_in_a_fixed_order(
    biased_cnn, textured_frames
):
    """numpy rounds each float32 operation exactly, as the compiled kernel must (no fused
    multiply-add, no reordering): then every CPU gives the same bits."""
    expected = _numpy_features(biased_cnn, textured_frames[:24].numpy())
    assert np.array_equal(network_features(biased_cnn, textured_frames[:24]).numpy(), expected)


def test_network_features_refuse_another_module_and_bad_images(biased_cnn, textured_frames):
    with pytest.raises(TypeError, match="expected a CNNCompressor"):
        network_features(torch.nn.Linear(3, 3), textured_frames[:2])
    with pytest.raises(ValueError, match=r"\(n_images, 1, H, H\)"):
        network_features(biased_cnn, textured_frames[:2, 0])
    with pytest.raises(ValueError, match="one feature map pixel"):
        network_features(biased_cnn, torch.zeros(2, 1, 40, 40))


def test_warm_up_compiles_once_and_leaves_torch_s_generator_alone(monkeypatch):
    monkeypatch.setattr(policy_forward, "_WARM", False)
    torch.manual_seed(0)
    expected = torch.rand(())
    torch.manual_seed(0)
    policy_forward.warm_up()
    assert torch.rand(()) == expected and policy_forward._WARM
