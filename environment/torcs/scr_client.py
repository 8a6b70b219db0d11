"""A minimal SCR client for the kit's TORCS: a UDP socket in lockstep, and a fast message parser.

The kit's full client is :class:`environment.race.scr.client.ScrRaceEnv` (a
Gymnasium env with Section 7.4's action). This one is for tests, benchmarks,
the training-image capture and the scale measurements: it sends any action
fields (and ``accelmax``, which the robot applies to a TORCS robot's throttle)
and returns the message text; :func:`parse_message` turns it into numbers.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Sequence
from typing import Self

import numpy as np

from environment.race.scr.client import IMAGE_SHAPE
from environment.race.scr.protocol import DEFAULT_ANGLES

_GROUP_MEMO: dict[str, tuple[str, tuple[float, ...]]] = {}
"""Parsed groups by their text: a group repeated exactly (``opponents`` with no
opponent, ``racePos``, ``gear``, ``damage``...) is parsed once. Identical text
gives identical floats, so the result is the same as parsing it again."""
_GROUP_MEMO_SIZE = 20_000
"""The memo is emptied when it holds this many groups (a few MB at most)."""


def parse_message(text: str) -> dict[str, object]:
    """``(name v1 v2 ...)(...)`` -> ``{name: (floats)}``; ``img`` as a (64, 64, 3) uint8 array.

    Fast: a split per message; a group's text seen before is looked up in
    :data:`_GROUP_MEMO` instead of converted again (Python's ``float`` costs
    about 0.2 µs a value, and 36 of a message's 81 values are the empty
    ``opponents``); the 12288 img values in one numpy call. Values are tuples,
    because a parsed group is shared between messages. A malformed group is
    skipped."""
    out: dict[str, object] = {}
    text = text.strip("\x00 ")
    i = text.find("(img ")
    if i >= 0:
        j = text.find(")", i)
        values = np.fromstring(text[i + 5 : j], dtype=np.uint8, sep=" ")
        if values.size == int(np.prod(IMAGE_SHAPE)):
            out["img"] = values.reshape(IMAGE_SHAPE)
        text = text[:i] + text[j + 1 :]
    if not (text.startswith("(") and text.endswith(")")):
        return out
    memo = _GROUP_MEMO
    for group in text[1:-1].split(")("):
        parsed = memo.get(group)
        if parsed is None:
            parts = group.split()
            if not parts:
                continue
            try:
                parsed = (parts[0], tuple(map(float, parts[1:])))
            except ValueError:
                continue
            if len(memo) >= _GROUP_MEMO_SIZE:
                memo.clear()
            memo[group] = parsed
        out[parsed[0]] = parsed[1]
    return out


class ScrClient:
    """A minimal SCR client (UDP, lockstep) for tests and benchmarks; every wait bounded."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 5.0):
        self.address = (host, int(port))
        self.timeout = timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(self.address)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)

    def receive(self, timeout: float | None = None) -> str:
        """The next datagram as text, or :class:`TimeoutError` naming the server."""
        self.sock.settimeout(self.timeout if timeout is None else timeout)
        try:
            return self.sock.recv(1 << 17).decode("ascii").rstrip("\x00")
        except TimeoutError:
            raise TimeoutError(
                f"no message from TORCS at {self.address} within {self.sock.gettimeout()} s"
            ) from None

    def identify(
        self,
        angles: Sequence[float] = DEFAULT_ANGLES,
        client_id: str = "SCR",
        timeout: float | None = None,
    ) -> str:
        """Send ``ID(init ...)`` until ``***identified***`` (retried every 0.2 s); the first sensors."""
        init = f"{client_id}(init {' '.join(str(float(a)) for a in angles)})".encode()
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while time.monotonic() < deadline:
            try:
                self.sock.send(init)
                if self.receive(0.2) == "***identified***":
                    return self.receive()
            except (TimeoutError, ConnectionRefusedError):
                time.sleep(0.002)  # not bound yet (a fresh process is starting)
        raise TimeoutError(
            f"TORCS at {self.address} did not identify the client within the timeout"
        )

    def step(
        self,
        accel: float = 0.0,
        brake: float = 0.0,
        gear: int = 1,
        steer: float = 0.0,
        clutch: float = 0.0,
        focus: float = 0.0,
        meta: int = 0,
        accelmax: float | None = None,
    ) -> str:
        """Send one action; the next message (sensors, or ``***restart***``/``***shutdown***``).

        ``accelmax`` caps the throttle of a TORCS robot that drives the car
        (``TorcsSettings.driver``); the robot ignores the other fields then."""
        text = (
            f"(accel {accel})(brake {brake})(gear {gear})(steer {steer})(clutch {clutch})"
            f"(focus {focus})(meta {meta})"
        )
        if accelmax is not None:
            text += f"(accelmax {accelmax})"
        self.sock.send(text.encode())
        return self.receive()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
