"""The server side of the robot <-> server loop (Sections 6.3, 6.6), and a launcher
for the simulated robot process.

:class:`RobotLink` is what a learning server (e.g. RC-NFQ, Chapter 8) uses to
drive a robot, real or simulated, over ZeroMQ::

    with RobotLink.bind() as link, SimulatedRobot(link):
        frame, a, r, info = link.next_step(timeout=5.0)   # t = 0: a, r are None
        s = frame
        for t in range(5000):
            link.send_action(policy(s))
            s_prime, a, r, info = link.next_step(timeout=5.0)
            store(s, a, r, s_prime)
            s = s_prime
        link.next_step(timeout=5.0); link.send_stop()

(:meth:`RobotLink.collect` runs exactly this loop.) "Newest frame" is made
well defined by the frame stamps: a step message names the frame counter
``k`` of the frame showing the state it reports, and :meth:`RobotLink.next_step`
returns the newest frame whose counter is at least ``k``, waiting for it
(within the timeout) if the step message outran the video. In accelerated time
that frame is exactly frame ``k``; in real time it is the newest one on the
stream, as in the 2016 system. Unstamped frames (bare JPEGs from a minimal
robot) count as new if they arrived after the step message.

Every wait has a timeout; a robot that goes silent raises
:class:`RobotSilentError` naming what was awaited, and a simulated robot whose
process died raises at once with its exit status and the tail of its stderr.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from collections.abc import Callable
from typing import Any, NamedTuple, Self

import numpy as np
import zmq

from environment.plumbing.lifecycle import ChildRegistry, end_process, spawn_module
from environment.plumbing.wire import WireError, decode, encode
from environment.robot.protocol import (
    DEFAULT_FRAME_ADDRESS,
    DEFAULT_STEP_ADDRESS,
    PROTOCOL_VERSION,
    UNSTAMPED,
    Frame,
    decode_frame,
)
from environment.robot.robot import ACTIONS

POLL_SLICE_MS = 50


class RobotSilentError(TimeoutError):
    """The robot sent nothing (step message or frame) within the timeout, or died."""


class RobotProtocolError(RuntimeError):
    """The robot sent something that does not follow the protocol."""


class Step(NamedTuple):
    """One time step as the server sees it: ``(s_prime, action, reward, info)``.

    ``s_prime`` is the 64x64 uint8 grayscale frame of the state reached;
    ``action`` and ``reward`` are the robot's report of the step just ended
    (``None`` at t = 0); ``info`` holds ``t``, ``frame`` (counter of the frame
    returned), ``announced_frame`` (counter named by the step message) and the
    robot's own ``info`` dict."""

    s_prime: np.ndarray
    action: int | None
    reward: float | None
    info: dict[str, Any]


class RobotLink:
    """Server end of the robot protocol (see :mod:`environment.robot.protocol`)."""

    def __init__(
        self, frame_address: str, step_address: str, context: zmq.Context | None = None
    ) -> None:
        self._own_context = context is None
        self.context = context or zmq.Context()
        self.sub = self.context.socket(zmq.SUB)
        self.sub.setsockopt(zmq.CONFLATE, 1)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.setsockopt(zmq.LINGER, 0)
        self.rep = self.context.socket(zmq.REP)
        self.rep.setsockopt(zmq.LINGER, 0)
        try:
            self.sub.bind(frame_address)
            self.rep.bind(step_address)
        except zmq.ZMQError as exc:
            self._close_sockets()
            raise OSError(
                f"cannot bind the robot link to {frame_address} (video) and {step_address} "
                f"(steps): {exc}; is another server running? Pass other addresses, "
                "or 'tcp://127.0.0.1:*' for free ports"
            ) from None
        self.frame_address = self.sub.getsockopt(zmq.LAST_ENDPOINT).decode()
        self.step_address = self.rep.getsockopt(zmq.LAST_ENDPOINT).decode()
        self._latest: Frame | None = None
        self._latest_arrival = 0
        self._arrivals = 0
        self._awaiting_reply = False
        self._last_t: int | None = None
        self._checks: list[Callable[[], str | None]] = []
        self.closed = False

    @classmethod
    def bind(
        cls,
        frame_address: str = DEFAULT_FRAME_ADDRESS,
        step_address: str = DEFAULT_STEP_ADDRESS,
        context: zmq.Context | None = None,
    ) -> RobotLink:
        """Bind the video SUB and step REP sockets (127.0.0.1 by default; use
        ``tcp://0.0.0.0:PORT`` deliberately to accept a robot on the network)."""
        return cls(frame_address, step_address, context)

    def add_liveness_check(self, check: Callable[[], str | None]) -> None:
        """Register ``check()`` returning an error text when the robot is known dead."""
        self._checks.append(check)

    def remove_liveness_check(self, check: Callable[[], str | None]) -> None:
        """Unregister ``check`` (a robot that was closed no longer speaks for the link)."""
        self._checks = [c for c in self._checks if c != check]

    def _check_alive(self) -> None:
        for check in self._checks:
            problem = check()
            if problem:
                raise RobotSilentError(problem)

    def _receive_frames(self, timeout_ms: int) -> None:
        if self.sub.poll(timeout_ms):
            while True:
                try:
                    message = self.sub.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                try:
                    self._latest = decode_frame(message)
                except WireError as exc:
                    raise RobotProtocolError(
                        f"bad video message on {self.frame_address}: {exc}"
                    ) from None
                self._arrivals += 1
                self._latest_arrival = self._arrivals

    def next_step(self, timeout: float = 5.0) -> Step:
        """Wait for the robot's next step message and its frame; returns a :class:`Step`.

        Raises :class:`RobotSilentError` if no step message arrives within
        ``timeout`` seconds, or the frame it names does not arrive within
        ``timeout`` seconds after it."""
        if self.closed:
            raise RuntimeError("RobotLink is closed")
        if self._awaiting_reply:
            raise RuntimeError(
                "next_step() called twice: reply with send_action() or send_stop() first"
            )
        deadline = time.monotonic() + timeout
        while not self.rep.poll(POLL_SLICE_MS):
            self._check_alive()
            self._receive_frames(0)
            if time.monotonic() > deadline:
                after = (
                    "no step yet"
                    if self._last_t is None
                    else f"the last one was step {self._last_t}"
                )
                raise RobotSilentError(
                    f"robot silent: no step message on {self.step_address} within {timeout} s "
                    f"({after}); check that the robot runs and connects to this address"
                )
        try:
            header, _ = decode(self.rep.recv_multipart())
        except WireError as exc:
            raise RobotProtocolError(f"bad step message on {self.step_address}: {exc}") from None
        self._awaiting_reply = True
        if header.get("type") != "step" or header.get("protocol") != PROTOCOL_VERSION:
            raise RobotProtocolError(
                f"expected a step message of protocol {PROTOCOL_VERSION}, got {header!r} "
                f"on {self.step_address}"
            )
        announced = int(header.get("frame", UNSTAMPED))
        arrivals_at_request = self._arrivals
        deadline = time.monotonic() + timeout
        while not self._fresh_enough(announced, arrivals_at_request):
            self._check_alive()
            self._receive_frames(POLL_SLICE_MS)
            if self._fresh_enough(announced, arrivals_at_request):
                break
            if time.monotonic() > deadline:
                have = "none" if self._latest is None else f"frame {self._latest.frame}"
                raise RobotSilentError(
                    f"robot sent step {header.get('step')} naming frame {announced}, but no frame that "
                    f"new arrived on {self.frame_address} within {timeout} s (newest: {have}); "
                    "is the robot's video publisher connected?"
                )
        self._receive_frames(0)  # take anything newer that is already queued
        self._last_t = int(header.get("step", -1))
        action = header.get("action")
        reward = header.get("reward")
        info = {
            "t": self._last_t,
            "frame": self._latest.frame,
            "announced_frame": announced,
            "robot": header.get("info", {}),
        }
        return Step(
            self._latest.gray,
            None if action is None else int(action),
            None if reward is None else float(reward),
            info,
        )

    def _fresh_enough(self, announced: int, arrivals_at_request: int) -> bool:
        f = self._latest
        if f is None:
            return False
        if announced == UNSTAMPED or f.frame == UNSTAMPED:
            return self._latest_arrival > arrivals_at_request or announced == UNSTAMPED
        return f.frame >= announced

    @property
    def awaiting_reply(self) -> bool:
        """Whether the last step message still waits for an action or stop reply."""
        return self._awaiting_reply

    def act(self, action: int, timeout: float = 5.0) -> Step:
        """Reply with ``action``, wait for the next step, and check the robot echoed it.

        Raises :class:`RobotProtocolError` if the robot reports another action."""
        self.send_action(action)
        step = self.next_step(timeout)
        if step.action != action:
            raise RobotProtocolError(
                f"robot reports action {step.action} at step {step.info['t']}; sent {action}"
            )
        return step

    def send_action(self, action: int) -> None:
        """Reply to the last step message with the next action (0..3, Section 6.8)."""
        if not isinstance(action, (int, np.integer)) or not 0 <= int(action) < len(ACTIONS):
            raise ValueError(
                f"action {action!r} is not one of 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})"
            )
        self._reply({"type": "action", "step": self._last_t, "action": int(action)})

    def send_stop(self) -> None:
        """Reply to the last step message telling the robot to stop its loop."""
        self._reply({"type": "stop"})

    def _reply(self, header: dict) -> None:
        if not self._awaiting_reply:
            raise RuntimeError("no step message to reply to: call next_step() first")
        self.rep.send_multipart(encode(header))
        self._awaiting_reply = False

    def collect(
        self,
        policy: Callable[[np.ndarray, int], int],
        n_steps: int,
        timeout: float = 5.0,
        stop: bool = True,
    ) -> dict[str, np.ndarray]:
        """Run ``n_steps`` time steps and assemble the (s, a, r, s') tuples (Section 6.6).

        ``policy(s, t)`` picks each action from the current frame. Returns
        ``s`` and ``s_prime`` as (N, 64, 64) uint8, ``a`` int32, ``r`` float32,
        plus the robot's reported ``pose`` (N, 3) when it sends one (else NaN).
        Ends with a stop reply if ``stop``."""
        first = self.next_step(timeout)
        s = first.s_prime
        out: dict[str, list] = {"s": [], "a": [], "r": [], "s_prime": [], "pose": []}
        for t in range(n_steps):
            action = int(policy(s, t))
            step = self.act(action, timeout)
            out["s"].append(s)
            out["a"].append(action)
            out["r"].append(step.reward)
            out["s_prime"].append(step.s_prime)
            out["pose"].append(step.info["robot"].get("pose", [np.nan] * 3))
            s = step.s_prime
        if stop:
            self.send_stop()
        return {
            "s": np.array(out["s"], dtype=np.uint8).reshape(-1, *s.shape),
            "a": np.array(out["a"], dtype=np.int32),
            "r": np.array(out["r"], dtype=np.float32),
            "s_prime": np.array(out["s_prime"], dtype=np.uint8).reshape(-1, *s.shape),
            "pose": np.array(out["pose"], dtype=np.float64).reshape(-1, 3),
        }

    def _close_sockets(self) -> None:
        self.sub.close(0)
        self.rep.close(0)
        if self._own_context:
            self.context.term()

    def close(self) -> None:
        """Close the sockets (idempotent)."""
        if not self.closed:
            self.closed = True
            self._close_sockets()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_LIVE_ROBOTS = ChildRegistry(lambda robot: robot.close())


class SimulatedRobot:
    """Launch the simulated robot process (:mod:`environment.robot.robot_process`)
    against a :class:`RobotLink`; a context manager that leaves no orphan.

    The child asks the kernel for SIGTERM when this process dies
    (``PR_SET_PDEATHSIG``) and polls its parent pid; :meth:`close` (also run on
    context exit and at interpreter exit) terminates and, if needed, kills it.
    Linux sends PDEATHSIG when the *thread* that started the child exits, so
    start it from a thread that outlives it (a notebook cell's main thread does).
    Extra keyword arguments become command-line options of the robot process
    (``realtime=True`` -> ``--realtime``, ``silent_after=10`` ->
    ``--silent-after 10``)."""

    def __init__(self, link: RobotLink, seed: int = 0, **options: Any) -> None:
        self.link = link
        self.args = [
            "--frames",
            link.frame_address,
            "--steps",
            link.step_address,
            "--seed",
            str(seed),
        ]
        for key, value in options.items():
            flag = "--" + key.replace("_", "-")
            if value is True:
                self.args.append(flag)
            elif value not in (False, None):
                self.args += [flag, str(value)]
        self.process: subprocess.Popen | None = None
        self._stderr = None

    def start(self) -> SimulatedRobot:
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (kept open for the process's life)
        self.process = spawn_module(
            "environment.robot.robot_process",
            self.args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )
        _LIVE_ROBOTS.add(self)
        self.link.add_liveness_check(self.failure)
        return self

    def stderr_tail(self, n_chars: int = 2000) -> str:
        if self._stderr is None:
            return ""
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")[-n_chars:]

    def failure(self) -> str | None:
        """An error text if the robot process has exited, else None."""
        if self.process is None or self.process.poll() is None:
            return None
        return (
            f"simulated robot process (pid {self.process.pid}) exited with status "
            f"{self.process.returncode}; its stderr ends:\n{self.stderr_tail()}"
        )

    def wait(self, timeout: float = 10.0) -> int:
        """Wait for the process to exit by itself (after a stop); returns its status."""
        assert self.process is not None
        return self.process.wait(timeout)

    def close(self) -> None:
        """Terminate the process if it still runs, kill it if it ignores that."""
        if self.process is not None and self.process.poll() is None:
            end_process(self.process, 3.0, wait_first=False)
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        self.link.remove_liveness_check(self.failure)  # the link may serve another robot next
        _LIVE_ROBOTS.discard(self)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
