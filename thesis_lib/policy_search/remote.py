"""Algorithm 2's policy evaluated one controller at a time, on one race env (local or served).

The batched race (:class:`~thesis_lib.policy_search.controller.BatchedPolicyEvaluator`)
is the fast path. These are the per-controller paths, the shape of the thesis's
TORCS servers, each one race per track with the same CNN, RNN and control mapping:

* :func:`evaluate_controller_env` -- on a local ``PixelRaceEnv`` or a ZeroMQ race
  server's client (``RemotePixelRaceEnv``); its fitness equals the batched race's
  (tested). ``functools.partial`` of it pickles for
  :class:`~thesis_lib.common.evaluators.ProcessPoolEvaluator`.
* :func:`evaluate_controller_scr` -- one race over TORCS's SCR protocol with vision:
  the kit's SCR server or a real TORCS.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from environment.race.env import PixelRaceEnv
from environment.race.scr.client import ScrRaceEnv
from thesis_lib.common.flat_params import vector_to_model
from thesis_lib.networks import CNNCompressor, ElmanController
from thesis_lib.policy_search.controller import (
    PolicyEvaluationConfig,
    check_controllers,
    cnn_features,
    control_mapping,
    prepare_cnn,
    torch_threads,
)
from thesis_lib.policy_search.race_objective import race_fitness


def _run_episode(env, weights: np.ndarray, cnn, config: PolicyEvaluationConfig, track: str):
    """One race of one controller on a Gymnasium env (local or remote); returns its info."""
    obs, info = env.reset(seed=0, options={"track": track})
    return _drive(env, obs, info, weights, cnn, config)


def _drive(env, obs, info, weights: np.ndarray, cnn, config: PolicyEvaluationConfig) -> dict:
    """``config.episode_steps`` control steps of one controller from ``obs``; the last info."""
    controller = ElmanController(n_controllers=1)
    controller.load_population(torch.as_tensor(weights[None, :]))
    controller.reset()
    with torch.inference_mode():
        for _ in range(int(config.episode_steps)):
            features = cnn_features(cnn, obs[None], config.normalise_features)
            action = control_mapping(controller(features).numpy())[0]
            obs, _, _, _, info = env.step(action)
            if info.get("race_over"):  # an SCR server ended the race early
                break
    return info


def evaluate_controller_env(
    weights: Sequence[float] | np.ndarray,
    cnn: CNNCompressor | np.ndarray,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    env: Any = None,
) -> float:
    """Per-controller policy evaluation, one race per track on one Gymnasium env.

    The single-environment path (the thesis's one-controller-per-TORCS shape):
    returns the min-over-tracks fitness. ``env`` is a local ``PixelRaceEnv``
    (the default) or a client of a ZeroMQ race server
    (:class:`~environment.race.zeromq.client.RemotePixelRaceEnv`, whose server must run
    ``config.race_config()``'s car and timing). ``cnn`` may be a flat 993-vector so
    that ``functools.partial(evaluate_controller_env, cnn=vector)`` pickles
    cheaply for :class:`~thesis_lib.common.evaluators.ProcessPoolEvaluator`.
    """

    w = check_controllers(weights)[0]
    if not isinstance(cnn, CNNCompressor):
        cnn = vector_to_model(np.asarray(cnn, dtype=np.float32), CNNCompressor())
    cnn = prepare_cnn(cnn)
    if env is None:
        env = PixelRaceEnv(track=config.tracks[0], config=config.race_config())
    with torch_threads(config.threads):
        fitness = [
            float(race_fitness(_run_episode(env, w, cnn, config, track))) for track in config.tracks
        ]
    return min(fitness)


def evaluate_controller_scr(
    weights: Sequence[float] | np.ndarray,
    cnn: CNNCompressor,
    host: str = "127.0.0.1",
    port: int = 3001,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    timeout: float = 5.0,
    **env_options: Any,
) -> dict:
    """One controller's race on any SCR server with vision, e.g. notebook 02's best one.

    The server is the kit's own (``python -m environment.race.scr.server --vision``,
    :class:`~environment.race.scr.server.ScrServer`) or a real TORCS with the SCR and
    vision patches; its track is the server's. ``config.episode_steps``
    control steps of :class:`~environment.race.scr.client.ScrRaceEnv`
    (``env_options`` go to it, e.g. ``speed_limit_kmh=10`` for a real TORCS,
    which has no governor). Returns the last ``info`` (distance, damage,
    max_velocity, control_change, sensors) with ``fitness``, the Section 7.5
    objective of the race.
    """

    w = check_controllers(weights)[0]
    cnn = prepare_cnn(cnn)
    env = ScrRaceEnv(
        host, port, vision=True, episode_steps=config.episode_steps, timeout=timeout, **env_options
    )
    try:
        with torch_threads(config.threads):
            obs, info = env.reset()
            info = _drive(env, obs, info, w, cnn, config)
    finally:
        env.close()
    return {**info, "fitness": float(race_fitness(info))}


def race_on_server(env: Any, weights: np.ndarray, cnn, config: PolicyEvaluationConfig, track: str):
    """One race of one controller on a served env; returns its last ``info``.

    An SCR server (:class:`~environment.race.scr.client.ScrRaceEnv`, the kit's or a real
    TORCS) races its own track, so ``track`` only names it; a ZeroMQ client is told the
    track to race."""
    if isinstance(env, ScrRaceEnv):
        obs, info = env.reset(seed=0)
        return _drive(env, obs, info, weights, cnn, config)
    return _run_episode(env, weights, cnn, config, track)


class ServedPolicyEvaluator:
    """Algorithm 2's J over race servers, one controller at a time per server set.

    ``servers`` is a list of server sets, each a mapping ``{track: env}`` of one
    Gymnasium env per track of ``config.tracks`` (two TORCS instances, one per
    mirror-image track, each behind a :class:`~environment.race.scr.client.ScrRaceEnv`;
    or one ZeroMQ client for both tracks). The sets work in parallel, one thread each,
    as the thesis's 12 TORCS servers did; a set races its share of the population in
    row order, each controller once per track, and a controller's fitness is its
    minimum Section 7.5 fitness over the tracks. A row's fitness depends on that row
    alone (every race restarts its server), so the GA's memo applies
    (``deterministic``). A dead or silent server raises the env's ``ServerError`` /
    ``ServerTimeout``.
    """

    deterministic = True

    def __init__(
        self,
        servers: Sequence[dict[str, Any]],
        cnn: CNNCompressor,
        config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    ) -> None:
        if not servers:
            raise ValueError("ServedPolicyEvaluator needs at least one server set")
        for index, server_set in enumerate(servers):
            missing = [t for t in config.tracks if t not in server_set]
            if missing:
                raise ValueError(f"server set {index} has no env for track(s) {missing}")
        self.servers = list(servers)
        self.cnn = prepare_cnn(cnn)
        self.config = config
        self.last_infos: dict[int, dict[str, dict]] = {}
        """The last population's race ``info`` per row and track (distance, damage, ...)."""

    def _serve(self, index: int, rows: list[tuple[int, np.ndarray]], out: np.ndarray) -> None:
        server_set = self.servers[index]
        for k, weights in rows:
            infos = {
                t: race_on_server(server_set[t], weights, self.cnn, self.config, t)
                for t in self.config.tracks
            }
            self.last_infos[k] = infos
            out[k] = min(float(race_fitness(info)) for info in infos.values())

    def __call__(self, population: np.ndarray) -> np.ndarray:
        pop = check_controllers(population)
        out = np.full(pop.shape[0], np.nan)
        self.last_infos = {}
        n = len(self.servers)
        shares = [[(k, pop[k]) for k in range(i, pop.shape[0], n)] for i in range(n)]
        with (
            torch_threads(self.config.threads),
            concurrent.futures.ThreadPoolExecutor(n) as pool,
        ):
            for future in [
                pool.submit(self._serve, i, share, out) for i, share in enumerate(shares)
            ]:
                future.result()  # re-raises a server's error
        return out
