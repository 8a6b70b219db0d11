"""The compressor's fast population forward (thesis_lib.neuroevolution.compressor_forward): the
same features as the plain CNNCompressor for every individual. (The policy's per-frame forward is
tested in tests/test_policy_forward.py.)"""

import numpy as np
import pytest
import torch

from thesis_lib.common.flat_params import model_to_vector, vector_to_model
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.compressor_forward import (
    BLOCKS,
    N_PARAMETERS,
    check_cnn_population,
    population_features,
)
from thesis_lib.neuroevolution.policy_forward import network_features


def test_blocks_and_parameter_count_are_read_from_the_network():
    assert [(b.c_in, b.c_out, b.kernel, b.pool) for b in BLOCKS] == [
        (1, 10, 2, 3),
        (10, 10, 2, 2),
        (10, 10, 2, 3),
        (10, 3, 2, 2),
    ]
    assert N_PARAMETERS == 993 == sum(b.n_parameters for b in BLOCKS)


@pytest.mark.invariance
def test_population_features_equal_each_network_and_nearly_the_policy_path(
    biased_cnn, textured_frames
):
    rng = np.random.default_rng(0)
    pop = rng.normal(0, 0.4, (12, N_PARAMETERS)).astype(np.float32)
    pop[0] = model_to_vector(biased_cnn)
    pop[6:9] = pop[0:3]  # identical individuals
    pop[9:, :20] = pop[1, :20]  # shared first-layer filters
    images = textured_frames[:40]
    features = population_features(pop, images)
    assert features.shape == (12, 40, 3)
    for k in range(len(pop)):
        model = vector_to_model(pop[k], CNNCompressor())
        with torch.no_grad():
            torch.testing.assert_close(features[k], model(images), rtol=1e-4, atol=1e-5)
        # the GA's path and the policy's path sum in other orders: equal to rounding
        torch.testing.assert_close(
            features[k], network_features(model, images), rtol=1e-4, atol=1e-5
        )
    # the memory bound changes speed, never the result
    assert torch.equal(population_features(pop, images, chunk_elements=50_000), features)


def test_population_features_without_the_final_relu_can_be_negative(textured_frames):
    pop = np.random.default_rng(1).normal(0, 0.5, (4, N_PARAMETERS))
    raw = population_features(pop, textured_frames[:10], final_relu=False)
    assert (raw < 0).any()
    torch.testing.assert_close(raw.clamp_min(0), population_features(pop, textured_frames[:10]))


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((2, 992)), r"\(N, 993\) matrix"),
        (np.zeros((2, 3, 993)), r"\(N, 993\) matrix"),
        (np.full((2, 993), np.nan), "non-finite value at row 0, gene 0"),
    ],
)
def test_a_malformed_population_is_refused_with_a_clear_error(bad, message):
    with pytest.raises(ValueError, match=message):
        check_cnn_population(bad)
