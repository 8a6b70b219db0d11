"""A minimal SCR client for the kit's TORCS: a UDP socket in lockstep, and a fast message parser.

The kit's full client is :class:`environment.race.scr.client.ScrRaceEnv` (a
Gymnasium env with Section 7.4's action). This one is for tests, benchmarks,
the training-image capture and the scale measurements: it sends any action
fields (and ``accelmax``, which the robot applies to a TORCS robot's throttle)
and returns the message text; :func:`parse_message` turns it into numbers.
"""

from __future__ import annotations

import json
import socket
import struct
import time
from collections.abc import Sequence
from typing import Self

import numpy as np

from environment.race.scr.client import IMAGE_SHAPE
from environment.race.scr.protocol import DEFAULT_ANGLES


def _groups_slowly(groups: list[tuple[str, str, str]]) -> dict[str, object]:
    """Each ``(name, " ", values)`` group on its own; a malformed group is skipped."""
    out: dict[str, object] = {}
    for name, _, values in groups:
        if name:
            try:
                out[name] = [float(v) for v in values.split()]
            except ValueError:
                continue
    return out


def parse_message(text: str) -> dict[str, object]:
    """``(name v1 v2 ...)(...)`` -> ``{name: [numbers]}``; ``img`` as a (64, 64, 3) uint8 array.

    Fast: one split per message and every number read by one ``json.loads`` of the
    groups written as JSON lists (about 20 µs for the 81 values of a text-mode
    message, against 30 µs for ``float`` on each). A number written without a decimal
    point (``200``) comes back as an ``int``, which behaves as the float it equals. A
    message that is not valid JSON that way (a malformed group, ``nan``) is read group
    by group, skipping a malformed group. The 12288 img values are one numpy call."""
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
    groups = [group.partition(" ") for group in text[1:-1].split(")(")]
    try:
        lists = json.loads("[[" + "],[".join([g[2] for g in groups]).replace(" ", ",") + "]]")
    except ValueError:
        out.update(_groups_slowly(groups))
        return out
    for (name, _, _), values in zip(groups, lists):
        if name:
            out[name] = values
    return out


class ScrClient:
    """A minimal SCR client (UDP, lockstep) for tests and benchmarks; every wait bounded."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: float = 5.0):
        self.address = (host, int(port))
        self.timeout = timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(self.address)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._wait: float | None = None
        """The receive timeout set in the kernel (``SO_RCVTIMEO``), seconds."""

    def _set_wait(self, seconds: float) -> None:
        # A blocking socket with a kernel receive timeout: one recv() system call per
        # message, where Python's settimeout() adds a poll() before each recv().
        if seconds != self._wait:
            whole = int(seconds)
            micro = round((seconds - whole) * 1e6)
            if whole == 0:
                micro = max(1, micro)  # a zero timeout would mean "wait forever"
            self.sock.setsockopt(
                socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", whole, micro)
            )
            self._wait = seconds

    def receive(self, timeout: float | None = None) -> str:
        """The next datagram as text, or :class:`TimeoutError` naming the server."""
        self._set_wait(self.timeout if timeout is None else timeout)
        try:
            return self.sock.recv(1 << 17).decode("ascii").rstrip("\x00")
        except (BlockingIOError, TimeoutError):  # EAGAIN: the kernel's timeout expired
            raise TimeoutError(
                f"no message from TORCS at {self.address} within {self._wait} s"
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
