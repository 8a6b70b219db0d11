"""A Gymnasium env that drives any SCR server: the kit's own or a real TORCS with the SCR patch.

:class:`ScrRaceEnv` speaks TORCS's Simulated Car Racing protocol
(:mod:`environment.race.scr.protocol`) over UDP. Its action is Section 7.4's
(steering in [-1, 1], acceleration in [0, 1]); one :meth:`~ScrRaceEnv.step`
is one control step, the action sent for ``ticks_per_step`` ticks (9, as the
kit's 5 Hz control step is 9 physics steps). Its observation is the 64x64
driver's view when the server sends ``img`` (``vision=True``) and the
sensor fields otherwise. ``info`` holds the Section 7.5 measurements
(``distance``, ``damage``, ``max_velocity``, ``control_change``), the score
``fitness`` (:func:`environment.race.reward.race_score`) and the last
``sensors``.

Every wait is bounded: a server that does not answer within ``timeout``
raises :class:`~environment.race.zeromq.transport.ServerTimeout` naming its host
and port. Against a real TORCS (no speed governor of the thesis, gears to
choose) see ``environment/race/README.md``, section "SCR protocol".
"""

from __future__ import annotations

import socket
import time
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from environment.race.env import action_space
from environment.race.reward import race_score
from environment.race.scr.protocol import (
    DEFAULT_ANGLES,
    IDENTIFIED,
    MAX_DATAGRAM,
    RESTART,
    SHUTDOWN,
    Action,
    decode_datagram,
    format_init,
    parse_groups,
)
from environment.race.simulator import RaceConfig
from environment.race.textures import luminance
from environment.race.zeromq.transport import ServerError, ServerTimeout

SENSOR_SIZES = {
    "angle": 1,
    "curLapTime": 1,
    "damage": 1,
    "distFromStart": 1,
    "distRaced": 1,
    "focus": 5,
    "fuel": 1,
    "gear": 1,
    "lastLapTime": 1,
    "opponents": 36,
    "racePos": 1,
    "rpm": 1,
    "speedX": 1,
    "speedY": 1,
    "speedZ": 1,
    "track": 19,
    "trackPos": 1,
    "wheelSpinVel": 4,
    "z": 1,
}
"""Every field of an SCR sensor message and its number of values."""

IMAGE_SHAPE = (64, 64, 3)
"""Shape of the ``img`` field: rows, columns, RGB (the values are interleaved per pixel)."""

IDENTIFY_EVERY = 1.0
"""Seconds between repeated ``init`` messages while the server has not answered."""

_INT_LIMIT = 1 << 62
"""Integers of the img field read as int64 only within this (numpy saturates at 2**63)."""

UPSHIFT_RPM, DOWNSHIFT_RPM = 7000.0, 3000.0
"""Engine speeds at which the client's gearbox shifts (a real TORCS needs a gear)."""


class ScrConnection:
    """A UDP socket to one SCR server, every wait bounded by ``timeout`` seconds."""

    def __init__(self, host: str, port: int, timeout: float = 5.0) -> None:
        self.host, self.port, self.timeout = host, int(port), timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, self.port))  # only this server's datagrams are received

    def send(self, text: str) -> None:
        self.sock.send(text.encode("ascii"))

    def receive(self, timeout: float | None = None) -> str:
        """The next message (text), or :class:`ServerTimeout` naming the server."""
        wait = self.timeout if timeout is None else timeout
        self.sock.settimeout(wait)
        try:
            data = self.sock.recv(MAX_DATAGRAM)
        except TimeoutError:
            raise ServerTimeout(
                f"SCR server at {self.host}:{self.port} sent nothing within {wait:.1f} s; is it "
                "running (python -m environment.race.scr.server, or TORCS with an scr_server car "
                "waiting), on that port, and not racing with another client?"
            ) from None
        except ConnectionRefusedError:
            raise ServerError(
                f"nothing listens on udp://{self.host}:{self.port} (connection refused); start "
                "the SCR server there"
            ) from None
        return decode_datagram(data)[0]

    def identify(self, client_id: str, angles: Sequence[float], timeout: float) -> str:
        """Send ``init`` (again every second) until ``***identified***``; the first sensors."""
        deadline = time.monotonic() + timeout
        init = format_init(client_id, angles)
        while True:
            self.send(init)
            left = deadline - time.monotonic()
            try:
                reply = self.receive(min(IDENTIFY_EVERY, max(left, 0.01)))
            except (ServerTimeout, ServerError) as error:
                if not isinstance(error, ServerTimeout):
                    time.sleep(0.01)  # nothing bound yet: a restarting server
                if time.monotonic() >= deadline:
                    raise ServerTimeout(
                        f"SCR server at {self.host}:{self.port} did not answer the "
                        f"identification {init[:24]!r}... within {timeout:.1f} s"
                    ) from None
                continue
            if reply == IDENTIFIED:
                return self.receive()
            if reply.startswith("("):
                return reply  # a server that skips the answer and sends sensors

    def close(self) -> None:
        self.sock.close()


def parse_sensors(text: str, where: str) -> dict[str, Any]:
    """A sensor message -> ``{name: float or array}`` (``img`` as (64, 64, 3) uint8).

    Raises :class:`ServerError` naming ``where`` when a field of
    :data:`SENSOR_SIZES` is missing or has the wrong size; unknown fields are kept."""
    fields = _parse_fields(text)
    missing = sorted(set(SENSOR_SIZES) - set(fields))
    wrong = sorted(k for k, n in SENSOR_SIZES.items() if k in fields and len(fields[k]) != n)
    if missing or wrong:
        raise ServerError(
            f"SCR server at {where} sent a sensor message without {missing} or with the wrong "
            f"number of values in {wrong}: {text[:120]!r}"
        )
    out: dict[str, Any] = {}
    for name, values in fields.items():
        if name == "img":
            out[name] = _image(values, where)
        elif len(values) == 1 and SENSOR_SIZES.get(name, 1) == 1:
            out[name] = values[0]
        else:
            out[name] = np.array(values)
    return out


def _parse_fields(text: str) -> dict[str, Any]:
    """:func:`parse_groups`'s fields, the ``img`` group's values read by numpy in one call.

    The 12288 values of a 64x64 RGB frame as Python floats took about 7 ms a
    message; numpy reads them in about 0.3 ms. The frame's text is cut out
    and a bare ``(img)`` group left in its place, so every other group (and
    the order of the fields) is parsed exactly as before. Anything but one
    ``img`` group of finite numbers goes the old way, so the fields hold the
    same values as :func:`parse_groups` gives (the frame as an array)."""
    start = text.find("(img ")
    end = text.find(")", start)
    if start < 0 or end < 0 or text.find("(img", start + 1) >= 0:
        return parse_groups(text)[0]
    body = text[start + 5 : end]
    values = None if "(" in body else _numbers(body)
    if values is None:
        return parse_groups(text)[0]
    fields, _ = parse_groups(text[:start] + "(img)" + text[end + 1 :])
    fields["img"] = values
    return fields


def _numbers(body: str) -> np.ndarray | None:
    """The space-separated numbers of ``body`` (integers as int64), or None if one is not finite.

    Integers (what servers send for pixels) are read as int64, ten times faster
    than floats; integers near int64's limits (where numpy saturates) and
    other numbers are read as float64."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # older numpy warns, newer raises, on unread text
        try:
            values = np.fromstring(body, dtype=np.int64, sep=" ")
            if values.size and not (-_INT_LIMIT < values.min() and values.max() < _INT_LIMIT):
                raise ValueError("beyond int64's safe range")
        except (ValueError, DeprecationWarning):
            try:
                values = np.fromstring(body, dtype=np.float64, sep=" ")
            except (ValueError, DeprecationWarning):
                return None
    separators = body.count(" ") - int(body.startswith(" ")) - int(body.endswith(" "))
    if values.size != separators + 1 or not np.isfinite(values).all():
        return None  # another spacing than single spaces, or nan/inf: the old way decides
    return values


def _image(values: list[float] | np.ndarray, where: str) -> np.ndarray:
    if len(values) != int(np.prod(IMAGE_SHAPE)):
        raise ServerError(
            f"SCR server at {where} sent img with {len(values)} values; expected 64 x 64 x 3 = "
            f"{int(np.prod(IMAGE_SHAPE))}"
        )
    return np.clip(np.rint(values), 0, 255).astype(np.uint8).reshape(IMAGE_SHAPE)


def shift_gear(gear: int, rpm: float) -> int:
    """The client's gearbox: first gear from rest, up above 7000 rpm, down below 3000."""
    if gear < 1:
        return 1
    if gear < 6 and rpm > UPSHIFT_RPM:
        return gear + 1
    if gear > 1 and rpm < DOWNSHIFT_RPM:
        return gear - 1
    return gear


class ScrRaceEnv(gym.Env):
    """One car of an SCR server as a Gymnasium env (Section 7.4's action).

    ``vision=True`` reads the ``img`` field: the observation is its BT.601
    luminance, (64, 64) uint8 like ``PixelRace-v0``'s (or the colour frame with
    ``observation="rgb"``). ``img_bottom_first`` flips the rows of a server
    that sends the bottom row first. ``speed_limit_kmh`` cuts the throttle
    above that speed (the thesis's 10 km/h on a real TORCS; the kit's server
    has its own governor). ``reset`` restarts the race (``meta 1``), or
    identifies again after ``***shutdown***``; the track is the server's.
    """

    metadata: ClassVar[dict] = {"render_modes": [], "render_fps": 5}

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 3001,
        vision: bool = False,
        observation: str = "luma",
        ticks_per_step: int = RaceConfig().physics_steps_per_control,
        episode_steps: int = RaceConfig().episode_steps,
        timeout: float = 5.0,
        angles: Sequence[float] = DEFAULT_ANGLES,
        client_id: str = "SCR",
        speed_limit_kmh: float | None = None,
        img_bottom_first: bool = False,
    ) -> None:
        if observation not in ("luma", "rgb"):
            raise ValueError(f"observation must be 'luma' or 'rgb', got {observation!r}")
        if int(ticks_per_step) < 1 or int(episode_steps) < 1:
            raise ValueError(
                f"ticks_per_step ({ticks_per_step}) and episode_steps ({episode_steps}) must be >= 1"
            )
        self.where = f"{host}:{port}"
        self.vision = vision
        self.observation = observation
        self.ticks_per_step = int(ticks_per_step)
        self.episode_steps = int(episode_steps)
        self.timeout = timeout
        self.angles = tuple(angles)
        self.client_id = client_id
        self.speed_limit_kmh = speed_limit_kmh
        self.img_bottom_first = img_bottom_first
        self._conn = ScrConnection(host, port, timeout)
        self._racing = False
        self.action_space = action_space()
        self.observation_space = self._observation_space()

    def _observation_space(self) -> gym.spaces.Space:
        if self.vision:
            shape = IMAGE_SHAPE if self.observation == "rgb" else IMAGE_SHAPE[:2]
            return gym.spaces.Box(0, 255, shape, dtype=np.uint8)
        return gym.spaces.Dict(
            {k: gym.spaces.Box(-np.inf, np.inf, (n,), np.float64) for k, n in SENSOR_SIZES.items()}
        )

    # ------------------------------------------------------------------ episodes

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(
                f"ScrRaceEnv takes no reset options (got {sorted(options)}): an SCR server "
                "races one track; start one server per track"
            )
        if self._racing:
            self._restart()
        self.sensors = parse_sensors(
            self._conn.identify(self.client_id, self.angles, self.timeout), self.where
        )
        self._racing = True
        self._gear = 1
        self._last_action: np.ndarray | None = None
        self._control_change = 0.0
        self._control_steps = 0
        self._max_speed = abs(self.sensors["speedX"])
        # TORCS's distRaced counts from the start line, so a car on the grid starts below 0;
        # the Section 7.5 distance is the distance covered since this reset
        self._start_distance = float(self.sensors["distRaced"])
        self._last_score = 0.0
        return self._observe(), self._info()

    def _restart(self) -> None:
        """Ask for a restart (``meta 1``) and wait for the server to confirm it.

        A server that is gone or restarting meanwhile (a TORCS instance relaunched by its
        watcher after the race ended on its side) sends no confirmation; the new race
        then starts with the identification, whose own bounded wait reports a server
        that does not come back."""
        try:
            self._conn.send(Action(meta=1).message())
            deadline = time.monotonic() + self.timeout
            while time.monotonic() < deadline:
                reply = self._conn.receive()
                if reply in (RESTART, SHUTDOWN):
                    break
        except (ServerError, ConnectionRefusedError):
            pass  # ServerTimeout is a ServerError: no answer, so no race to end
        self._racing = False

    def step(self, action):
        if not self._racing:
            raise RuntimeError("call reset() first: the race has not started or is over")
        a = np.asarray(action, dtype=np.float64).reshape(2)
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite (steering, acceleration), got {a.tolist()}")
        a = np.array([np.clip(a[0], -1.0, 1.0), np.clip(a[1], 0.0, 1.0)])
        if self._last_action is not None:
            self._control_change += float(np.abs(a - self._last_action).mean())
        self._last_action = a
        self._control_steps += 1
        over = False
        for _ in range(self.ticks_per_step):
            self._conn.send(self._scr_action(a).message())
            reply = self._conn.receive()
            if reply in (SHUTDOWN, RESTART):
                self._racing, over = False, True  # the race is over; reset() starts another
                break
            self.sensors = parse_sensors(reply, self.where)
            self._max_speed = max(self._max_speed, abs(self.sensors["speedX"]))
        info = self._info()
        reward = info["fitness"] - self._last_score
        self._last_score = info["fitness"]
        truncated = over or self._control_steps >= self.episode_steps
        return self._observe(), float(reward), False, bool(truncated), info

    def _scr_action(self, a: np.ndarray) -> Action:
        """Section 7.4's (steering, acceleration) as an SCR action, with a gear and governor."""
        self._gear = shift_gear(self._gear, float(self.sensors["rpm"]))
        accel = a[1]
        if self.speed_limit_kmh is not None and self.sensors["speedX"] >= self.speed_limit_kmh:
            accel = 0.0
        return Action(accel=float(accel), gear=self._gear, steer=float(a[0]))

    # ------------------------------------------------------------------ outputs

    def _observe(self):
        if not self.vision:
            return {k: np.atleast_1d(np.asarray(self.sensors[k], np.float64)) for k in SENSOR_SIZES}
        if "img" not in self.sensors:
            raise ServerError(
                f"SCR server at {self.where} sends no img field; start it with vision on "
                "(python -m environment.race.scr.server --vision, or TORCS's vision patch) or pass "
                "vision=False"
            )
        frame = self.sensors["img"][::-1] if self.img_bottom_first else self.sensors["img"]
        return frame.copy() if self.observation == "rgb" else luminance(frame)

    def _info(self) -> dict[str, Any]:
        s = self.sensors
        info = {
            "distance": float(s["distRaced"]) - self._start_distance,
            "damage": float(s["damage"]),
            "max_velocity": float(self._max_speed),
            "speed": abs(float(s["speedX"])),
            "control_change": self._control_change / max(self._control_steps, 1),
            "control_change_sum": self._control_change,
            "off_track": abs(float(s["trackPos"])) > 1.0,
            "control_step": self._control_steps,
            "race_over": not self._racing,
            "sensors": {k: v for k, v in s.items() if k != "img"},
        }
        info["fitness"] = float(race_score(info))
        return info

    def close(self) -> None:
        self._conn.close()
        super().close()
