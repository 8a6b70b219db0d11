"""Speed of the real TORCS as an SCR server through Python (environment/torcs), in one run.

- text mode: lockstep steps/s per instance (one step = one sensor message
  received and parsed to floats, one action sent; 10 physics steps of 2 ms);
- pixel mode: 64x64 RGB frames/s per instance (the same step with the ``img``
  field, decoded to a (64, 64, 3) array), each instance its own Xvfb.

For 1 and 2 instances at once; each instance is driven by its own client
process (so the clients do not share one GIL). Targets: >= 10,000 steps/s and
>= 150 frames/s per instance.

- text mode on one instance with ``parse_message`` reading the numbers by one
  ``json.loads`` (now) and by ``float`` per value (before), alternating, and their ratio.

- ScrRaceEnv in vision mode (the kit's Gymnasium client, 9 ticks per step):
  ticks/s with the ``img`` group read by numpy (now) and by per-value Python
  floats (before), in alternating rounds on the same instance, and their ratio.

    python benchmarks/torcs.py [--seconds 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from environment.race.scr import client as scr_client
from environment.race.scr.protocol import parse_groups
from environment.torcs import launcher as L

BASE_PORT = 3600


def parse_per_value(text: str) -> dict[str, object]:
    """The baseline: parse_message as it was before it read the numbers with json.loads."""
    out: dict[str, object] = {}
    text = text.strip("\x00 ")
    for group in text[1:-1].split(")("):
        parts = group.split()
        if parts:
            try:
                out[parts[0]] = list(map(float, parts[1:]))
            except ValueError:
                continue
    return out


def _client(port: int, seconds: float, vision: bool, out: mp.Queue, fast: bool = True) -> None:
    parse = L.parse_message if fast or vision else parse_per_value
    with L.ScrClient(port, timeout=30) as client:
        fields = parse(client.identify(timeout=30))
        for _ in range(50):  # warm-up
            fields = parse(client.step(accel=0.5, gear=1))
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            steer = max(-1.0, min(1.0, (fields["angle"][0] - 0.5 * fields["trackPos"][0]) / 0.37))
            fields = parse(client.step(accel=0.4, gear=1, steer=steer))
            if vision and "img" not in fields:
                raise RuntimeError("pixel mode sent no img")
            n += 1
        rate = n / (time.perf_counter() - t0)
        client.step(meta=1)
    out.put((port, rate))


def measure(n: int, vision: bool, seconds: float, fast: bool = True) -> list[float]:
    settings = L.TorcsSettings(vision=vision, action_timeout=5.0)
    base = BASE_PORT + (100 if vision else 0)
    with L.TorcsPool(n, base, settings) as pool:
        out: mp.Queue = mp.get_context("fork").Queue()
        procs = [
            mp.get_context("fork").Process(target=_client, args=(p, seconds, vision, out, fast))
            for p in pool.ports
        ]
        for p in procs:
            p.start()
        rates = [out.get(timeout=seconds + 120)[1] for _ in procs]
        for p in procs:
            p.join(timeout=30)
    return rates


def _env_rate(env: scr_client.ScrRaceEnv, seconds: float) -> float:
    _, info = env.reset()
    ticks, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        s = info["sensors"]
        steer = max(-1.0, min(1.0, (s["angle"] - 0.5 * s["trackPos"]) / 0.37))
        _, _, _, truncated, info = env.step([steer, 0.4])
        ticks += env.ticks_per_step
        if truncated:
            _, info = env.reset()
    return ticks / (time.perf_counter() - t0)


def measure_env_vision(seconds: float, rounds: int = 3) -> dict[str, float]:
    """ScrRaceEnv(vision=True) ticks/s, img by numpy against per-value floats (alternating)."""
    fast_parse = scr_client._parse_fields
    rates: dict[str, list[float]] = {"numpy": [], "floats": []}
    settings = L.TorcsSettings(vision=True, action_timeout=5.0)
    port = BASE_PORT + 200
    with L.TorcsInstance(port, settings):
        env = scr_client.ScrRaceEnv(port=port, vision=True, timeout=30)
        try:
            for _ in range(rounds):
                for name in ("numpy", "floats"):
                    scr_client._parse_fields = (
                        fast_parse if name == "numpy" else (lambda text: parse_groups(text)[0])
                    )
                    rates[name].append(_env_rate(env, seconds / rounds))
        finally:
            scr_client._parse_fields = fast_parse
            env.close()
    return {name: sum(r) / len(r) for name, r in rates.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    try:
        L.check_installed()
    except L.TorcsNotInstalled as exc:
        print(exc)
        return 2
    results = {"cpus": os.cpu_count(), "seconds": args.seconds}
    modes = [("text", False, "steps/s", 10_000)]
    if L.installed(vision=True):
        modes.append(("pixel", True, "frames/s", 150))
    print(f"{'mode':6} {'instances':>9} {'per instance':>24} {'total':>10}  target")
    for name, vision, unit, target in modes:
        for n in (1, 2):
            rates = measure(n, vision, args.seconds)
            results[f"{name}_{n}"] = rates
            per = ", ".join(f"{r:,.0f}" for r in rates)
            ok = "ok" if min(rates) >= target else "BELOW"
            print(
                f"{name:6} {n:9d} {per:>24} {sum(rates):10,.0f}  >= {target:,} {unit} per instance: {ok}",
                flush=True,
            )
    rounds = {True: [], False: []}
    for _ in range(3):  # alternating, one instance: json.loads against float per value
        for fast in (True, False):
            rounds[fast] += measure(1, False, args.seconds / 2, fast)
    fast_rate, before = (sum(rounds[f]) / 3 for f in (True, False))
    results["text_parsers"] = {"json": fast_rate, "per_value": before}
    print(
        f"text mode, 1 instance: {fast_rate:,.0f} steps/s reading the numbers with json.loads, "
        f"{before:,.0f} with float per value: {fast_rate / before:.2f}x",
        flush=True,
    )
    if L.installed(vision=True):
        env = measure_env_vision(args.seconds * 2)
        results["scr_env_vision_ticks"] = env
        print(
            f"ScrRaceEnv vision: {env['numpy']:,.0f} ticks/s with img read by numpy, "
            f"{env['floats']:,.0f} with per-value floats: {env['numpy'] / env['floats']:.2f}x",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
