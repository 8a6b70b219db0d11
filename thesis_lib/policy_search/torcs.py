"""Algorithm 2's J on the real TORCS: the controller drives a TORCS car through SCR with vision.

The thesis evaluated its controllers on TORCS (Section 5.3: 12 servers in parallel,
one car each, frames from TORCS's renderer). The kit runs Debian's TORCS 1.3.7
with its own robot (``environment/torcs/README.md``, installed by ``make torcs``):
every instance is an SCR server on ``127.0.0.1`` whose ``img`` field is the
64 x 64 driver's view, rendered once per robot step.

* :data:`TORCS_TRACKS` -- Section 5.2's two mirror-image training tracks on TORCS:
  ``g-track-1`` and its exact mirror, ``g-track-1-mirror``.
* :func:`torcs_server_sets` -- N sets of one TORCS instance per track, each behind a
  :class:`~environment.race.scr.client.ScrRaceEnv`, stopped on leaving the block.
* :class:`TorcsObjective` -- J as a picklable batched objective: on first use in a
  process it starts its own server sets (so a Dask worker that receives it runs
  its own TORCS), then scores a population with
  :class:`~thesis_lib.policy_search.remote.ServedPolicyEvaluator`. Each race restarts
  its server, so a row's fitness depends on that row alone (``deterministic``).

The control step is the kit's: ``ticks_per_step`` robot ticks (9 x 0.02 s = 0.18 s,
against the kit simulator's 9 x 0.022 s), with the action held; the 10 km/h limit is
the client's (a real TORCS has no governor: the throttle is cut above it).
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from environment.race.scr.client import ScrRaceEnv
from environment.torcs.installation import DEFAULT_TRACK, MIRROR_TRACK
from environment.torcs.instance import TorcsPool
from environment.torcs.runs import TorcsSettings
from thesis_lib.common.flat_params import model_to_vector, vector_to_model
from thesis_lib.networks import CNNCompressor
from thesis_lib.policy_search.controller import PolicyEvaluationConfig
from thesis_lib.policy_search.remote import ServedPolicyEvaluator

TORCS_TRACKS = (DEFAULT_TRACK[0], MIRROR_TRACK)
"""Section 5.2's mirror-image pair on TORCS: ``g-track-1`` and ``g-track-1-mirror``."""

TICKS_PER_STEP = 9
"""Robot ticks (0.02 s each) per control step, the action held: the kit's 9 physics steps."""

CLIENT_SILENCE_S = 600.0
"""Seconds a TORCS instance of a server set waits for its client before ending the race."""

SCR_TIMEOUT_S = 30.0
"""Seconds a client waits for a TORCS message (pixel mode's first frame takes about 1 s)."""


def torcs_config(**changes: Any) -> PolicyEvaluationConfig:
    """:class:`PolicyEvaluationConfig` racing :data:`TORCS_TRACKS` (any field overridable)."""
    return PolicyEvaluationConfig(tracks=TORCS_TRACKS).replace(**changes)


@contextlib.contextmanager
def torcs_server_sets(
    n_sets: int,
    config: PolicyEvaluationConfig,
    base_port: int = 3101,
    vision: bool = True,
    ticks_per_step: int = TICKS_PER_STEP,
) -> Iterator[list[dict[str, ScrRaceEnv]]]:
    """``n_sets`` dicts ``{track: ScrRaceEnv}``, one TORCS instance per track of
    ``config.tracks`` each, on ports ``base_port`` and up (20 per track).

    A set's client races its tracks one after the other, so each instance waits for it
    while the others race: the robot's silence limit is :data:`CLIENT_SILENCE_S`, not
    TORCS's default 30 s (under load a race of the other track can take that long)."""
    settings = {"vision": vision, "client_timeout": CLIENT_SILENCE_S}
    pools = [
        TorcsPool(n_sets, base_port + 20 * k, TorcsSettings(**settings, track=track))
        for k, track in enumerate(config.tracks)
    ]
    envs: list[ScrRaceEnv] = []
    with contextlib.ExitStack() as stack:
        for pool in pools:
            stack.enter_context(pool)
        sets = []
        for i in range(int(n_sets)):
            server_set = {}
            for track, pool in zip(config.tracks, pools):
                env = ScrRaceEnv(
                    port=pool.ports[i],
                    vision=vision,
                    ticks_per_step=ticks_per_step,
                    episode_steps=config.episode_steps,
                    timeout=SCR_TIMEOUT_S,
                    speed_limit_kmh=config.speed_limit_kmh,
                )
                envs.append(env)
                server_set[track] = env
            sets.append(server_set)
        try:
            yield sets
        finally:
            for env in envs:
                env.close()


def _udp_port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port_block(base_port: int, size: int, start: int, blocks: int = 50) -> int:
    """The first port of ``size`` free UDP ports on 127.0.0.1, trying the blocks
    ``base_port + 100 k`` from ``k = start % blocks`` on (a process passes its pid, so
    two Dask workers on one host start in different blocks)."""
    for step in range(blocks):
        first = base_port + 100 * ((start + step) % blocks)
        if all(_udp_port_free(first + i) for i in range(size)):
            return first
    raise RuntimeError(f"no {size} free UDP ports in {blocks} blocks from {base_port}")


@dataclass
class TorcsObjective:
    """Algorithm 2's J on TORCS, ``(N, 33) -> (N,)``: the minimum Section 7.5 fitness over
    the tracks, each controller racing one TORCS car per track through its frames.

    Picklable (the CNN travels as its flat vector); the TORCS instances start on first
    use, in the process that uses it, on ports from ``base_port`` (on a Dask worker,
    ``offset_ports_by_pid``: the first free block from one chosen by the process id, so
    two workers on one host do not collide), and stop with :meth:`close` or the process."""

    cnn_vector: np.ndarray
    config: PolicyEvaluationConfig
    n_sets: int = 1
    base_port: int = 3101
    offset_ports_by_pid: bool = False
    deterministic = True

    def __post_init__(self) -> None:
        self._stack: contextlib.ExitStack | None = None
        self._evaluator: ServedPolicyEvaluator | None = None

    @classmethod
    def of(cls, cnn: CNNCompressor, config: PolicyEvaluationConfig, **options: Any):
        return cls(model_to_vector(cnn), config, **options)

    def _start(self) -> ServedPolicyEvaluator:
        port = self.base_port
        if self.offset_ports_by_pid:
            port = free_port_block(self.base_port, 20 * len(self.config.tracks), os.getpid())
        self._stack = contextlib.ExitStack()
        sets = self._stack.enter_context(torcs_server_sets(self.n_sets, self.config, port))
        cnn = vector_to_model(self.cnn_vector, CNNCompressor())
        return ServedPolicyEvaluator(sets, cnn, self.config)

    def __call__(self, population: np.ndarray) -> np.ndarray:
        if self._evaluator is None:
            self._evaluator = self._start()
        return self._evaluator(population)

    @property
    def last_infos(self) -> dict[int, dict[str, dict]]:
        """The last population's race ``info`` per row and track."""
        return {} if self._evaluator is None else self._evaluator.last_infos

    def close(self) -> None:
        if self._stack is not None:
            self._stack.close()
        self._stack, self._evaluator = None, None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("_stack", "_evaluator")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._stack, self._evaluator = None, None
