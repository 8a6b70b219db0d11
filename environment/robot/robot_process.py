"""The simulated robot as its own process, speaking the robot's protocol
(Sections 6.2, 6.6; layouts in :mod:`environment.robot.protocol`).

Run it with ``python -m environment.robot.robot_process --frames ADDR --steps ADDR``
(see ``--help``). It connects a PUB socket (video) and a REQ socket (steps) to
a server, then runs the control loop of Section 6.6:

1. publish the current camera frame (JPEG, stamped with the frame counter);
2. send the step message ``(t, a, r, frame)`` and wait for the reply, re-publishing
   the newest frame every ``--republish`` seconds while waiting (a PUB/SUB
   connection drops messages until it is up, and a resend makes "newest frame"
   reach the server whatever the timing);
3. on ``{"type": "action"}``: hold that action for 5 loop iterations (one
   camera frame each) and go to 1; on ``{"type": "stop"}``: exit 0.

Timing: by default the loop runs in accelerated time, as fast as the server
answers, and only the frame that ends each time step is rendered and
published (the four in between would be overwritten by the server's CONFLATE
before it could read them). ``--realtime`` paces the loop at the camera's
30 fps and renders and publishes every frame, as the real robot's camera does
(``--publish-all-frames`` does the same in accelerated time). In both modes the
loop waits for the server's reply at each step boundary, with the world
frozen meanwhile.

The process never outlives its parent: it asks Linux to send it SIGTERM when
the parent dies (``PR_SET_PDEATHSIG``) and also checks ``os.getppid()`` while
waiting. A server that stays silent for ``--server-timeout`` seconds makes it
exit with status 3 and a message on stderr.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time

import numpy as np
import zmq

from environment.plumbing.lifecycle import die_with_parent
from environment.plumbing.wire import WireError, decode, encode
from environment.robot.protocol import (
    DEFAULT_FRAME_ADDRESS,
    DEFAULT_STEP_ADDRESS,
    PROTOCOL_VERSION,
    encode_frame,
    encode_jpeg,
)
from environment.robot.reward import REWARD_PRESETS
from environment.robot.sim import RobotSim, SimConfig

EXIT_STOPPED, EXIT_SERVER_SILENT, EXIT_PARENT_GONE, EXIT_PROTOCOL = 0, 3, 4, 5


def watch_parent() -> int:
    """Ask the kernel for SIGTERM when the parent dies; returns the parent's pid."""
    parent = os.getppid()
    die_with_parent()
    if os.getppid() != parent:  # the parent died before prctl took effect
        sys.exit(EXIT_PARENT_GONE)
    return parent


class SimulatedRobotProcess:
    """The robot side of the loop, driving a :class:`RobotSim`."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.sim = RobotSim(SimConfig(rewards=REWARD_PRESETS[args.rewards]))
        self.sim.reset(np.random.default_rng(args.seed), random_start=args.random_start)
        self.ctx = zmq.Context()
        self.pub = self.ctx.socket(zmq.PUB)
        self.pub.setsockopt(zmq.LINGER, 0)
        self.pub.connect(args.frames)
        self.req = self.ctx.socket(zmq.REQ)
        self.req.setsockopt(zmq.LINGER, 0)
        self.req.connect(args.steps)
        self.parent = os.getppid()
        self.t = 0
        self.last_message = b""
        self.started = time.monotonic()

    def log(self, text: str) -> None:
        print(f"[simulated robot pid {os.getpid()}] {text}", file=sys.stderr, flush=True)

    def publish(self) -> None:
        """Render the camera and publish the frame, stamped (Section 6.7)."""
        header = {
            "frame": self.sim.frame_count,
            "step": self.t,
            "time": self.sim.frame_count * self.sim.dt,
            "width": self.sim.config.camera.size,
            "height": self.sim.config.camera.size,
        }
        self.last_message = encode_frame(
            header, encode_jpeg(self.sim.render_rgb(), self.args.jpeg_quality)
        )
        self.pub.send(self.last_message)

    def wait_reply(self) -> dict:
        """Wait for the server's reply, re-publishing the newest frame meanwhile."""
        deadline = time.monotonic() + self.args.server_timeout
        while True:
            if self.req.poll(int(self.args.republish * 1000)):
                header, _ = decode(self.req.recv_multipart())
                return header
            if os.getppid() != self.parent:
                self.log("parent process is gone; exiting")
                sys.exit(EXIT_PARENT_GONE)
            if time.monotonic() > deadline:
                self.log(
                    f"server at {self.args.steps} gave no reply to step {self.t} within "
                    f"{self.args.server_timeout} s; exiting"
                )
                sys.exit(EXIT_SERVER_SILENT)
            self.pub.send(self.last_message)

    def run(self) -> int:
        action, reward, info = None, None, {}
        while True:
            self.publish()
            if self.args.silent_after is not None and self.t > self.args.silent_after:
                self.log(f"going silent after {self.t} steps (--silent-after)")
                while os.getppid() == self.parent:
                    time.sleep(0.1)
                return EXIT_PARENT_GONE
            message = {
                "type": "step",
                "protocol": PROTOCOL_VERSION,
                "step": self.t,
                "frame": self.sim.frame_count,
                "action": action,
                "reward": reward,
                "info": info,
            }
            self.req.send_multipart(encode(message))
            try:
                reply = self.wait_reply()
            except WireError as exc:
                self.log(f"malformed reply from the server: {exc}")
                return EXIT_PROTOCOL
            if reply.get("type") == "stop":
                return EXIT_STOPPED
            if reply.get("type") != "action" or reply.get("action") not in (0, 1, 2, 3):
                self.log(f"reply {reply!r} is neither a stop nor an action in 0..3")
                return EXIT_PROTOCOL
            action = int(reply["action"])
            if self.args.realtime or self.args.publish_all_frames:
                on_frame = (
                    self._paced_publish if self.args.realtime else (lambda sim: self.publish())
                )
                self._next_frame_at = time.monotonic()
                result = self.sim.step(action, on_frame=on_frame)
            else:
                result = self.sim.step(action)
            self.t += 1
            reward = result.reward
            pose = self.sim.pose()
            info = {
                "colour": result.colour,
                "bumper": result.bumper,
                "collided": result.collided,
                "pose": [float(v) for v in pose],
                "reward_parts": result.parts,
                "track_s": float(self.sim.arena.track_coordinates(pose[0], pose[1])[0]),
            }
            if not all(math.isfinite(v) for v in info["pose"]):
                self.log(f"non-finite pose {info['pose']} at step {self.t}")
                return EXIT_PROTOCOL

    def _paced_publish(self, sim: RobotSim) -> None:
        """Real-time mode: publish every frame at the camera's rate (30 fps)."""
        self._next_frame_at += sim.dt
        delay = self._next_frame_at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if sim.frame_count % sim.config.frames_per_step:  # the step's last frame is sent by run()
            self.publish()

    def close(self) -> None:
        self.pub.close(0)
        self.req.close(0)
        self.ctx.term()


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="The simulated robot of Chapter 6, speaking the ZeroMQ protocol."
    )
    p.add_argument(
        "--frames", default=DEFAULT_FRAME_ADDRESS, help="server SUB address to publish frames to"
    )
    p.add_argument(
        "--steps", default=DEFAULT_STEP_ADDRESS, help="server REP address to send steps to"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the start pose and motion noise")
    p.add_argument("--random-start", action="store_true", help="random start pose (seeded)")
    p.add_argument(
        "--rewards", choices=sorted(REWARD_PRESETS), default="thesis", help="reward constants"
    )
    p.add_argument(
        "--realtime", action="store_true", help="pace the loop at 30 fps, publish every frame"
    )
    p.add_argument(
        "--publish-all-frames", action="store_true", help="render every frame in accelerated time"
    )
    p.add_argument("--jpeg-quality", type=int, default=90, help="JPEG quality of the video frames")
    p.add_argument("--server-timeout", type=float, default=10.0, help="seconds to wait for a reply")
    p.add_argument(
        "--republish", type=float, default=0.05, help="resend the newest frame this often, s"
    )
    p.add_argument(
        "--silent-after", type=int, default=None, help="testing: go silent after reporting N steps"
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    watch_parent()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(EXIT_PARENT_GONE))
    robot = SimulatedRobotProcess(args)
    try:
        return robot.run()
    finally:
        robot.close()


if __name__ == "__main__":
    sys.exit(main())
