"""The robot <-> server protocol over ZeroMQ (Sections 6.1-6.3, 6.6), as the
2016 system ran it. The full description for someone writing a robot side is
in ``environment/robot/README.md``; this module holds the message layouts.

Two connections, both bound by the server (so a robot only needs the server's
address) and both connected by the robot:

* **Video**: robot ``PUB`` -> server ``SUB`` (subscribed to everything, with
  ``ZMQ_CONFLATE`` so only the newest frame is kept). One frame per message.
  ZeroMQ's CONFLATE keeps single-part messages only, so a frame is ONE
  ZeroMQ frame laid out as::

      b"RBF1" | uint32 little-endian n | n bytes UTF-8 JSON header | JPEG bytes

  The header holds at least ``"frame"`` (the robot's loop-iteration counter,
  strictly increasing) and ``"step"`` (the time step the frame belongs to). A
  bare JPEG (a message starting with ``FF D8``) is also accepted and treated as
  an unstamped frame (for a minimal real robot).
* **Steps**: robot ``REQ`` -> server ``REP``, messages in the kit's wire format
  (:mod:`environment.plumbing.wire`, JSON header, no arrays). At each time step the
  robot sends ``{"type": "step", "protocol": 1, "step": t, "frame": k,
  "action": a, "reward": r, "info": {...}}`` where ``a`` is the action held
  during the step that just ended (``null`` at t = 0), ``r`` its reward
  (``null`` at t = 0) and ``k`` the frame counter of the frame that shows the
  state reached. The server replies ``{"type": "action", "step": t, "action":
  a_next}`` or ``{"type": "stop"}``.
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from PIL import Image

from environment.plumbing.wire import WireError

PROTOCOL_VERSION = 1
FRAME_MAGIC = b"RBF1"
JPEG_MAGIC = b"\xff\xd8"
DEFAULT_FRAME_ADDRESS = "tcp://127.0.0.1:5560"
"""Where the server's SUB socket binds (the robot's PUB connects here)."""
DEFAULT_STEP_ADDRESS = "tcp://127.0.0.1:5561"
"""Where the server's REP socket binds (the robot's REQ connects here)."""
UNSTAMPED = -1


@dataclass(frozen=True)
class Frame:
    """A decoded video frame: grayscale pixels plus its stamp."""

    gray: np.ndarray
    frame: int
    step: int
    header: dict[str, Any]


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """JPEG-encode an RGB (or grayscale) uint8 image with Pillow."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=int(quality))
    return buf.getvalue()


def encode_frame(header: dict[str, Any], jpeg: bytes) -> bytes:
    """Build a single-part video message (see the module docstring)."""
    raw = json.dumps(header, separators=(",", ":")).encode()
    return FRAME_MAGIC + struct.pack("<I", len(raw)) + raw + jpeg


def decode_frame(message: bytes) -> Frame:
    """Parse a video message into a :class:`Frame`, decoding the JPEG to grayscale
    the way the server does (Section 6.7: Pillow ``convert("L")``, BT.601 luma)."""
    message = bytes(message)
    if message.startswith(JPEG_MAGIC):
        header, jpeg = {}, message
    elif message.startswith(FRAME_MAGIC):
        if len(message) < 8:
            raise WireError(f"video message of {len(message)} bytes is too short for its header")
        (n,) = struct.unpack("<I", message[4:8])
        if 8 + n > len(message):
            raise WireError(
                f"video header announces {n} bytes but the message holds {len(message) - 8}"
            )
        try:
            header = json.loads(message[8 : 8 + n].decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise WireError(f"video header is not UTF-8 JSON: {exc}") from None
        if not isinstance(header, dict):
            raise WireError("video header must be a JSON object")
        jpeg = message[8 + n :]
    else:
        raise WireError(
            f"video message starts with {message[:4]!r}; expected {FRAME_MAGIC!r} (stamped frame) "
            "or a bare JPEG (FF D8)"
        )
    try:
        image = Image.open(io.BytesIO(jpeg))
        gray = np.asarray(image.convert("L"))
    except (OSError, ValueError, SyntaxError) as exc:  # Pillow's errors for corrupt data
        raise WireError(f"video payload is not a decodable JPEG: {exc}") from None
    return Frame(
        gray=gray,
        frame=int(header.get("frame", UNSTAMPED)),
        step=int(header.get("step", UNSTAMPED)),
        header=header,
    )
