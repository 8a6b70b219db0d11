"""The kit's ZeroMQ wire format: a small JSON header plus raw array bytes.

A message is a ZeroMQ multipart message::

    frame 0: UTF-8 JSON object (the header)
    frame 1..n: the raw C-order bytes of each array named in header["arrays"]

``header["arrays"]`` is a list of ``{"name", "dtype", "shape"}`` entries, one per
following frame, in order. dtypes are numpy type strings with explicit byte
order (e.g. ``"|u1"``, ``"<f4"``). Nothing is ever pickled: a peer only has to
parse JSON and reinterpret bytes, so a client in any language can speak it, and
a malicious peer cannot make the receiver execute code.

:func:`decode` validates what it receives (JSON object, frame count, allowed
dtype, byte length matching the shape) and raises :class:`WireError` saying what
was wrong.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

ALLOWED_DTYPES = frozenset(
    {"|u1", "|i1", "<i2", "<u2", "<i4", "<u4", "<i8", "<u8", "<f4", "<f8", "|b1"}
)
MAX_HEADER_BYTES = 1 << 16


class WireError(ValueError):
    """A message that does not follow the wire format."""


def encode(
    header: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None = None
) -> list[bytes]:
    """Build the multipart frames for ``header`` plus named arrays."""
    header = dict(header)
    if "arrays" in header:
        raise WireError("'arrays' is reserved in the header; pass arrays separately")
    frames: list[bytes] = []
    specs = []
    for name, array in (arrays or {}).items():
        array = np.ascontiguousarray(array)
        dtype = array.dtype.newbyteorder("<") if array.dtype.byteorder == ">" else array.dtype
        array = array.astype(dtype, copy=False)
        if dtype.str not in ALLOWED_DTYPES:
            raise WireError(
                f"array {name!r} has dtype {dtype.str}, not one of {sorted(ALLOWED_DTYPES)}"
            )
        specs.append({"name": name, "dtype": dtype.str, "shape": list(array.shape)})
        frames.append(array.tobytes())
    header["arrays"] = specs
    return [json.dumps(header, separators=(",", ":")).encode()] + frames


def decode(frames: Sequence[bytes]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Parse multipart frames into ``(header, arrays)``; raises :class:`WireError`."""
    if not frames:
        raise WireError("empty message")
    raw = bytes(frames[0])
    if len(raw) > MAX_HEADER_BYTES:
        raise WireError(f"header of {len(raw)} bytes exceeds the {MAX_HEADER_BYTES}-byte limit")
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WireError(f"header is not UTF-8 JSON: {exc}") from None
    if not isinstance(header, dict):
        raise WireError(f"header must be a JSON object, got {type(header).__name__}")
    specs = header.pop("arrays", [])
    if not isinstance(specs, list) or len(specs) != len(frames) - 1:
        raise WireError(
            f"header announces {len(specs) if isinstance(specs, list) else '?'} arrays "
            f"but the message carries {len(frames) - 1} data frames"
        )
    arrays: dict[str, np.ndarray] = {}
    for spec, frame in zip(specs, frames[1:]):
        try:
            name, dtype, shape = spec["name"], spec["dtype"], tuple(int(d) for d in spec["shape"])
        except (KeyError, TypeError, ValueError):
            raise WireError(f"malformed array spec {spec!r}") from None
        if dtype not in ALLOWED_DTYPES:
            raise WireError(f"array {name!r}: dtype {dtype!r} is not allowed")
        if any(d < 0 for d in shape):
            raise WireError(f"array {name!r}: negative dimension in shape {shape}")
        expected = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        if len(frame) != expected:
            raise WireError(
                f"array {name!r}: {len(frame)} bytes received, {expected} expected for "
                f"dtype {dtype} and shape {shape}"
            )
        arrays[name] = np.frombuffer(bytes(frame), dtype=dtype).reshape(shape)
    return header, arrays
