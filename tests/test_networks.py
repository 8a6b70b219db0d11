"""The three networks match the thesis's tables (7.1, Section 7.3, 8.1, 8.2)."""

import numpy as np
import pytest
import torch

from thesis_lib.common.flat_params import model_to_vector, parameter_count, vector_to_model
from thesis_lib.networks import (
    CNNCompressor,
    ElmanController,
    QNetwork,
    preprocess_frames,
)
from thesis_lib.results.tables import architecture, q_network_summary

TABLE_7_1 = [  # Layer, Input, Output, Parameters
    ("Convolutional 1", "(1, 64, 64)", "(10, 63, 63)", 50),
    ("ReLU 1", "(10, 63, 63)", "(10, 63, 63)", "-"),
    ("Max Pooling 1", "(10, 63, 63)", "(10, 21, 21)", "-"),
    ("Convolutional 2", "(10, 21, 21)", "(10, 20, 20)", 410),
    ("ReLU 2", "(10, 20, 20)", "(10, 20, 20)", "-"),
    ("Max Pooling 2", "(10, 20, 20)", "(10, 10, 10)", "-"),
    ("Convolutional 3", "(10, 10, 10)", "(10, 9, 9)", 410),
    ("ReLU 3", "(10, 9, 9)", "(10, 9, 9)", "-"),
    ("Max Pooling 3", "(10, 9, 9)", "(10, 3, 3)", "-"),
    ("Convolutional 4", "(10, 3, 3)", "(3, 2, 2)", 123),
    ("ReLU 4", "(3, 2, 2)", "(3, 2, 2)", "-"),
    ("Max Pooling 4", "(3, 2, 2)", "(3, 1, 1)", "-"),
]

TABLE_8_1 = [
    ("Convolutional 1", "(1, 64, 64)", "(16, 15, 15)", 1040),
    ("Activation 1", "(16, 15, 15)", "(16, 15, 15)", "-"),
    ("Dropout 1", "(16, 15, 15)", "(16, 15, 15)", "-"),
    ("Convolutional 2", "(16, 15, 15)", "(32, 6, 6)", 8224),
    ("Activation 2", "(32, 6, 6)", "(32, 6, 6)", "-"),
    ("Dropout 2", "(32, 6, 6)", "(32, 6, 6)", "-"),
    ("Flatten", "(32, 6, 6)", "(1152)", "-"),
]


def rows(frame):
    return [
        tuple(r) for r in frame[["Layer", "Input", "Output", "Parameters"]].itertuples(index=False)
    ]


def test_parameter_counts_match_the_thesis():
    assert parameter_count(CNNCompressor()) == 993
    assert parameter_count(ElmanController()) == 33
    assert ElmanController.parameters_per_controller() == 33
    assert parameter_count(QNetwork()) == 305_713


def test_table_7_1_traced_from_the_model():
    table = architecture(CNNCompressor())
    assert rows(table) == TABLE_7_1
    conv = table[table.Layer.str.startswith("Convolutional")]
    assert list(conv["Filter Width"]) == [2, 2, 2, 2]
    assert list(conv["Filters"]) == [10, 10, 10, 3]
    assert set(conv["Stride"]) == {"(1, 1)"}
    pools = table[table.Layer.str.startswith("Max Pooling")]
    assert list(pools["Filter Width"]) == [3, 2, 3, 2]


def test_table_8_1_and_8_2_traced_from_the_model():
    net = QNetwork()
    table = architecture(net)
    assert rows(table) == TABLE_8_1
    assert list(table["Stride"][table.Layer.str.startswith("Conv")]) == ["(4, 4)", "(2, 2)"]
    summary = q_network_summary(net)
    assert list(summary.Layer) == [
        "ConvNet",
        "Action Input",
        "Merge",
        "Dense 1",
        "Activation",
        "Dropout",
        "Dense 2",
    ]
    assert list(summary.Output) == ["(1152)", "(4)", "(1156)", "(256)", "(256)", "(256)", "(1)"]
    assert [p for p in summary.Parameters if p != "-"] == [9264, 296192, 257]


def test_cnn_outputs_three_nonnegative_features():
    features = CNNCompressor()(torch.randn(5, 1, 64, 64))
    assert features.shape == (5, 3)
    assert (features >= 0).all()


def test_elman_keeps_state_resets_and_batches_independent_controllers():
    torch.manual_seed(0)
    singles = [ElmanController() for _ in range(4)]
    batch = ElmanController(n_controllers=4)
    batch.load_population(torch.as_tensor(np.stack([model_to_vector(s) for s in singles])))
    inputs = torch.randn(6, 4, 3)
    batched = torch.stack([batch(x) for x in inputs])
    for k, single in enumerate(singles):
        alone = torch.stack([single(x[k]) for x in inputs])
        torch.testing.assert_close(batched[:, k], alone)
    # The hidden state carries over between steps ...
    assert not torch.allclose(batch.hidden, torch.zeros(4, 3))
    first_again = batch(inputs[0])
    batch.reset()
    assert torch.equal(batch.hidden, torch.zeros(4, 3))
    # ... so after a reset the first step reproduces the very first output.
    torch.testing.assert_close(batch(inputs[0]), batched[0])
    assert not torch.allclose(first_again, batched[0])


def test_elman_rejects_wrong_population_shape():
    with pytest.raises(ValueError, match=r"\(3, 33\)"):
        ElmanController(n_controllers=3).load_population(torch.zeros(3, 32))


def test_q_all_matches_per_action_forward_and_dropout_switch():
    torch.manual_seed(1)
    states = torch.randn(7, 1, 64, 64)
    for wiring in ("thesis", "published"):
        net = QNetwork(wiring=wiring).eval()
        torch.testing.assert_close(net.q_all(states), net.q_all_recomputed(states))
    off = QNetwork(dropout=0.0).train()
    assert torch.equal(
        off.q_all(states), off.q_all(states)
    )  # no dropout: deterministic in train mode
    on = QNetwork(dropout=0.25).train()
    assert not torch.equal(on.q_all(states), on.q_all(states))
    with pytest.raises(ValueError, match="wiring"):
        QNetwork(wiring="keras")


def _q_with_dense_values(net, states, actions):
    """Q, Dense 256's output and what enters Dense 1, seen through forward hooks."""
    seen = {}
    net.dense1.register_forward_hook(lambda m, i, o: seen.__setitem__("dense256", o))
    net.dense2.register_forward_pre_hook(lambda m, i: seen.__setitem__("hidden", i[0]))
    with torch.no_grad():
        q = net(states, actions)
    return q, seen["dense256"], seen["hidden"]


@pytest.mark.parametrize("dropout_off", ["eval", "zero"])
def test_published_wiring_feeds_dense_256_raw_output_to_the_last_layer(dropout_off):
    """What the wiring does: with dropout off, the values entering Dense 1 are Dense 256's
    raw output, negative entries included (published); the thesis wiring clips them at 0."""
    torch.manual_seed(3)
    states = torch.randn(5, 1, 64, 64)
    actions = torch.tensor([0, 1, 2, 3, 1])
    for wiring in ("published", "thesis"):
        net = QNetwork(dropout=0.0 if dropout_off == "zero" else 0.25, wiring=wiring)
        net.train(dropout_off == "zero")
        q, raw, hidden = _q_with_dense_values(net, states, actions)
        assert (raw < 0).any() and (raw > 0).any()
        if wiring == "published":
            assert torch.equal(hidden, raw)
        else:
            assert torch.equal(hidden, torch.relu(raw)) and not (hidden < 0).any()
        with torch.no_grad():
            torch.testing.assert_close(q, net.dense2(hidden).squeeze(-1), rtol=0, atol=0)


def test_published_wiring_is_linear_in_the_hidden_layer():
    assert isinstance(QNetwork(wiring="published").hidden_activation, torch.nn.Identity)
    assert isinstance(QNetwork().hidden_activation, torch.nn.ReLU)


@pytest.mark.parametrize("model_cls", [CNNCompressor, ElmanController, QNetwork])
def test_flat_vector_round_trip_is_exact(model_cls):
    torch.manual_seed(2)
    source, target = model_cls(), model_cls()
    vector = model_to_vector(source)
    assert vector.shape == (parameter_count(source),)
    vector_to_model(vector, target)
    for a, b in zip(source.parameters(), target.parameters()):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(model_to_vector(target), vector)


def test_flat_vector_wrong_length_names_both_lengths():
    with pytest.raises(ValueError, match=r"length 993.*length 992"):
        vector_to_model(np.zeros(992), CNNCompressor())
    with pytest.raises(ValueError, match="non-finite value at index 5"):
        bad = np.zeros(33)
        bad[5] = np.nan
        vector_to_model(bad, ElmanController())


def test_preprocess_scales_without_uint8_wraparound():
    frames = torch.tensor([[0, 127, 128, 255]], dtype=torch.uint8).reshape(1, 1, 2, 2)
    out = preprocess_frames(frames)
    torch.testing.assert_close(out.flatten(), torch.tensor([-1.0, -1 / 128, 0.0, 127 / 128]))
    with pytest.raises(TypeError, match="uint8"):
        preprocess_frames(torch.zeros(1, 64, 64))


def test_q_network_weights_start_with_keras_fans():
    import math

    from thesis_lib.networks import keras_fans

    torch.manual_seed(0)
    net = QNetwork()
    conv1, conv2 = net.trunk[0].weight, net.trunk[3].weight
    assert keras_fans(tuple(conv1.shape)) == (64, 16)  # fan_out = filters, not filters x 8 x 8
    assert keras_fans(tuple(conv2.shape)) == (256, 32)
    assert keras_fans(tuple(net.dense1.weight.shape)) == (1156, 256)
    for weight, limit in (
        (conv1, math.sqrt(6 / 80)),  # 3.7x torch's xavier limit sqrt(6 / 1088)
        (conv2, math.sqrt(6 / 288)),  # 1.6x torch's sqrt(6 / 768)
        (net.dense1.weight, math.sqrt(6 / 1412)),
        (net.dense2.weight, math.sqrt(6 / 257)),
    ):
        assert float(weight.detach().abs().max()) <= limit
        assert float(weight.detach().abs().max()) > 0.9 * limit  # uniform on the whole interval
    assert all(
        float(m.bias.detach().abs().max()) == 0 for m in (net.trunk[0], net.trunk[3], net.dense1)
    )
