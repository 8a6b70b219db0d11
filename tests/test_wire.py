import json

import numpy as np
import pytest

from environment.plumbing.wire import WireError, decode, encode


def test_round_trip_keeps_header_and_arrays():
    frame = np.arange(64 * 64, dtype=np.uint8).reshape(64, 64)
    pose = np.array([1.5, -2.0, 0.25], dtype=np.float64)
    header, arrays = decode(encode({"type": "step", "t": 3}, {"frame": frame, "pose": pose}))
    assert header == {"type": "step", "t": 3}
    np.testing.assert_array_equal(arrays["frame"], frame)
    np.testing.assert_array_equal(arrays["pose"], pose)


def test_object_arrays_are_refused_never_pickled():
    with pytest.raises(WireError, match="dtype"):
        encode({}, {"bad": np.array([object()], dtype=object)})


@pytest.mark.parametrize(
    "frames, message",
    [
        ([], "empty"),
        ([b"\x80not json"], "JSON"),
        ([b"[1, 2]"], "JSON object"),
        (
            [json.dumps({"arrays": [{"name": "x", "dtype": "<f4", "shape": [2]}]}).encode()],
            "carries 0",
        ),
        (
            [
                json.dumps({"arrays": [{"name": "x", "dtype": "<f4", "shape": [2]}]}).encode(),
                b"123",
            ],
            "3 bytes",
        ),
        (
            [json.dumps({"arrays": [{"name": "x", "dtype": "|O", "shape": [1]}]}).encode(), b"1"],
            "not allowed",
        ),
    ],
)
def test_malformed_messages_are_clear_errors(frames, message):
    with pytest.raises(WireError, match=message):
        decode(frames)
