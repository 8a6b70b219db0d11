"""The kit's real TORCS 1.3.7 as SCR servers: the one import for users, and a command line.

The pieces live in modules of their own; this module gathers them:

- :mod:`~environment.torcs.installation`: the kit folder, :func:`check_installed`;
- :mod:`~environment.torcs.instance`: :class:`TorcsInstance` (one TORCS per episode on
  one UDP port, kept up by a watcher thread), :class:`TorcsPool` (N of them on
  consecutive ports);
- :mod:`~environment.torcs.runs`: :class:`TorcsSettings`, the run folder, and
  :func:`run_text_race` (one text-mode TORCS to its end, no client);
- :mod:`~environment.torcs.scr_client`: the minimal :class:`ScrClient` and
  :func:`parse_message` (the kit's full client is ``environment.race.scr.client.ScrRaceEnv``);
- :mod:`~environment.torcs.driver`: the simple driver, :func:`drive`.

::

    with TorcsPool(2, base_port=3001, settings=TorcsSettings(vision=True)) as pool:
        envs = [ScrRaceEnv(port=p, vision=True) for p in pool.ports]

    python -m environment.torcs.launcher --instances 2 --port 3001 [--vision] [--demo 3000]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from environment.race.scr.client import IMAGE_SHAPE
from environment.race.scr.protocol import DEFAULT_ANGLES
from environment.torcs.driver import SimpleDriver, drive
from environment.torcs.installation import (
    DEFAULT_TRACK,
    MIRROR_TRACK,
    ROBOT,
    SYSTEM_LIB,
    TorcsNotInstalled,
    check_installed,
    installed,
    kit_home,
)
from environment.torcs.instance import TorcsInstance, TorcsPool
from environment.torcs.race_file import race_xml
from environment.torcs.runs import (
    READY_TIMEOUT,
    STOP_TIMEOUT,
    TorcsError,
    TorcsSettings,
    run_text_race,
)
from environment.torcs.scr_client import ScrClient, parse_message

__all__ = [
    "DEFAULT_ANGLES",
    "DEFAULT_TRACK",
    "IMAGE_SHAPE",
    "MIRROR_TRACK",
    "READY_TIMEOUT",
    "ROBOT",
    "STOP_TIMEOUT",
    "SYSTEM_LIB",
    "ScrClient",
    "SimpleDriver",
    "TorcsError",
    "TorcsInstance",
    "TorcsNotInstalled",
    "TorcsPool",
    "TorcsSettings",
    "check_installed",
    "drive",
    "installed",
    "kit_home",
    "main",
    "parse_message",
    "race_xml",
    "run_text_race",
]


def _demo(pool: TorcsPool, ticks: int) -> None:
    for port in pool.ports:
        with ScrClient(port) as client:
            t0 = time.monotonic()
            last = drive(client, ticks)
            dt = time.monotonic() - t0
            client.step(meta=1)
        print(
            f"port {port}: {ticks} ticks in {dt:.2f} s ({ticks / dt:.0f}/s), "
            f"distRaced {last['distRaced'][0]:.1f} m, speed {last['speedX'][0]:.1f} km/h"
        )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Run TORCS SCR servers on consecutive UDP ports.")
    p.add_argument("--instances", type=int, default=1)
    p.add_argument("--port", type=int, default=3001, help="first UDP port (the next on +1, ...)")
    p.add_argument("--track", default=DEFAULT_TRACK[0])
    p.add_argument("--category", default=DEFAULT_TRACK[1])
    p.add_argument("--vision", action="store_true", help="pixel mode (graphical TORCS under Xvfb)")
    p.add_argument(
        "--driver", default=None, help="MODULE:INDEX, a TORCS robot drives (e.g. inferno:3)"
    )
    p.add_argument(
        "--demo",
        type=int,
        default=0,
        metavar="TICKS",
        help="drive each instance for TICKS ticks with the simple driver, then exit",
    )
    args = p.parse_args(argv)
    settings = TorcsSettings(
        track=args.track, category=args.category, vision=args.vision, driver=args.driver
    )
    try:
        pool = TorcsPool(args.instances, args.port, settings).start()
    except TorcsNotInstalled as exc:
        print(exc, file=sys.stderr)
        return 2
    with pool:
        print("TORCS SCR servers on udp://127.0.0.1:" + ",".join(map(str, pool.ports)), flush=True)
        if args.demo:
            _demo(pool, args.demo)
            return 0
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":
    sys.exit(main())
