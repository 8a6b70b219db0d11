"""The built-in driver laps the kit's SCR server through the SCR client env: lap time,
damage, trackPos range and ticks per second in synchronous mode.

    python benchmarks/scr.py [--tracks track_a track_b]

The machine's load average is printed next to the ticks per second: the
figure is wall-clock and shares the CPU with whatever else runs.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from environment.race.driver import PurePursuitDriver
from environment.race.scr.sensors import pose_from_sensors
from environment.race.scr.server import ScrServer
from environment.race.tracks import get_track


def lap_through_scr(track_name: str, max_steps: int = 900) -> dict:
    """Drive one lap with the built-in driver through SCR; the race's figures."""
    track = get_track(track_name)
    driver = PurePursuitDriver()
    with ScrServer(track=track_name, port=0) as server:
        env = server.client()
        info = env.reset()[1]
        positions, steps = [], 0
        start = time.perf_counter()
        while info["sensors"]["lap"] < 1 and steps < max_steps:
            s = info["sensors"]
            pose = pose_from_sensors(track, s)
            action = driver.act_on(track, pose, [s["distFromStart"]], [abs(s["speedX"])])[0]
            info = env.step(action)[4]
            positions.append(info["sensors"]["trackPos"])
            steps += 1
        seconds = time.perf_counter() - start
        env.close()
    return {
        "track": track_name,
        "lap_time_s": info["sensors"]["lastLapTime"],
        "damage": info["damage"],
        "track_pos_min": float(np.min(positions)),
        "track_pos_max": float(np.max(positions)),
        "ticks_per_s": steps * env.ticks_per_step / seconds,
        "load_average": os.getloadavg()[0],
        "cpus": os.cpu_count(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", nargs="+", default=["track_a", "track_b"])
    for name in parser.parse_args().tracks:
        r = lap_through_scr(name)
        print(
            f"{r['track']}: lap {r['lap_time_s']:.3f} s, damage {r['damage']:g}, trackPos "
            f"[{r['track_pos_min']:+.4f}, {r['track_pos_max']:+.4f}], "
            f"{r['ticks_per_s']:.0f} ticks/s synchronous (load average {r['load_average']:.2f} "
            f"on {r['cpus']} CPUs)"
        )


if __name__ == "__main__":
    main()
