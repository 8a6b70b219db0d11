"""The CNN + RNN race controller and POLICY-SEARCH-NEUROEVOLUTION (Algorithm 2, Section 4.2).

The policy of Chapter 7 (Sections 7.3-7.5):

1. the frozen, evolved CNN compressor (Table 7.1, notebook 01) maps each 64x64
   driver's-view frame to 3 features (:func:`thesis_lib.compressor.images_to_tensor`
   scales the pixels exactly as during the compressor's evolution, ``x / 255``);
2. an Elman RNN (:class:`~thesis_lib.networks.ElmanController`, 33 parameters)
   maps the features to 3 linear outputs, its hidden state reset at the start
   of every race;
3. the control mapping of Section 7.4 (:func:`control_mapping`):
   steering = (o1 + o2) / 2 clipped to [-1, 1], acceleration = o3 clipped to [0, 1].

The objective of Section 7.5 is :func:`thesis_lib.objective.race_fitness`
of the race signals (distance, damage, maximum velocity and the mean control
change c, defined in ``environment/race/README.md``). A candidate's fitness is
its **minimum over the two mirror-image tracks** (Section 7.5's text; the 2016 code too), so a
controller that only turns one way scores low.

POLICY-SEARCH-NEUROEVOLUTION (Algorithm 2) is NEUROEVOLUTION (Algorithm 1,
:func:`thesis_lib.neuroevolution.neuroevolution`) over the 33-dimensional RNN
parameter vector with J = policy evaluation. Two evaluators sit behind the
neuroevolution ``Evaluator`` interface:

* :class:`BatchedPolicyEvaluator` (the fast path): a generation of N
  controllers is ONE :class:`~environment.race.simulator.RaceBatch` of
  ``N * len(tracks)`` cars (each controller on each track), one
  ``ElmanController(n_controllers=N * len(tracks))`` holding the population
  once per track, and one CNN forward per control step over all frames.
* :class:`RemotePolicyEvaluator`: one controller at a time per ZeroMQ race
  server (:class:`~environment.race.server.RaceServerPool`), servers driven in
  parallel threads -- the shape of the thesis's 12 parallel TORCS servers,
  for parity; it is far slower. :func:`evaluate_controller_env` is the same
  per-controller evaluation on local ``PixelRaceEnv`` episodes (picklable via
  ``functools.partial`` for :class:`~thesis_lib.neuroevolution.ProcessPoolEvaluator`).

One choice the thesis leaves open: whether the RNN reads the CNN's raw
features or the L2-normalised ones the compressor's fitness was computed on
(Section 7.2). :attr:`PolicyEvaluationConfig.normalise_features` selects it;
the default feeds the normalised features, the representation the compressor
was evolved to make discriminative (raw features of an evolved compressor can
be large and would saturate the tanh units).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import hashlib
import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from environment.race.simulator import CarParams, RaceBatch, RaceConfig
from thesis_lib.compressor import images_to_tensor, normalise_features
from thesis_lib.compressor_forward import WindowLayers, network_features, network_layers
from thesis_lib.flat_params import check_population, model_to_vector, vector_to_model
from thesis_lib.networks import CNNCompressor, ElmanController
from thesis_lib.neuroevolution import (
    NeuroevolutionHyperparameters,
    NeuroevolutionResult,
    neuroevolution,
)
from thesis_lib.objective import race_fitness
from thesis_lib.sweep import plan_runs, run_in_workers, run_sequentially
from thesis_lib.variants import settings_label, split_settings

N_PARAMETERS = ElmanController.parameters_per_controller()
"""Length of one flat RNN controller vector (33, Section 7.3)."""

THESIS_TRACKS = ("track_a", "track_b")
"""The two mirror-image tracks of Section 5.2 every candidate races on."""

THESIS_GRID = ((0.02, 2), (0.02, 10), (0.20, 2), (0.20, 10))
"""Section 7.6.2's (mutation probability α3, tournament size α1) configurations (Figure 7.4)."""

SIGNAL_TERMS = ("distance", "damage", "max_velocity", "control_change", "off_track", "collisions")
"""Race signals kept per track in an evaluation (the fitness terms of Section 7.5 and more)."""


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PolicyEvaluationConfig:
    """How one policy evaluation (J of Algorithm 2, Section 7.5) is run."""

    tracks: tuple[str, ...] = THESIS_TRACKS
    """Tracks each candidate races on; its fitness is the minimum over them."""
    episode_steps: int = 500
    """Control steps per race (500 x 0.198 s = 99 s; Section 7.5, see the race README)."""
    speed_limit_kmh: float | None = 10.0
    """Speed governor of the car (Section 7.4's 10 km/h); ``None`` switches it off."""
    normalise_features: bool = True
    """Feed the RNN the L2-normalised CNN features (True) or the raw ones (False)."""
    threads: int | None = 1
    """Torch intra-op threads during an evaluation (``None``: leave as is). One, like the
    race renderer: the per-step tensors are small, and switching the thread count per
    frame (the renderer uses one) or waiting on busy cores was measured ~10x slower."""
    race_overrides: dict[str, Any] = field(default_factory=dict)
    """Further :class:`~environment.race.simulator.RaceConfig` fields (e.g. ``supersample``)."""

    def __post_init__(self) -> None:
        if not self.tracks:
            raise ValueError("PolicyEvaluationConfig.tracks must name at least one track")
        if int(self.episode_steps) < 1:
            raise ValueError(
                f"PolicyEvaluationConfig.episode_steps = {self.episode_steps}: must be >= 1"
            )

    def race_config(self) -> RaceConfig:
        """The :class:`RaceConfig` of every race (episode counted in control steps)."""
        return dataclasses.replace(
            RaceConfig(),
            episode_steps=int(self.episode_steps),
            episode_unit="control",
            speed_limit_kmh=self.speed_limit_kmh,
            **self.race_overrides,
        )

    def replace(self, **changes: Any) -> PolicyEvaluationConfig:
        return dataclasses.replace(self, **changes)

    def description(self) -> str:
        """The races in words, e.g. "races of 120 control steps (24 s) on track_a, track_b"."""
        seconds = self.episode_steps * self.race_config().control_dt
        return (
            f"races of {self.episode_steps} control steps ({seconds:.0f} s) on "
            f"{', '.join(self.tracks)}"
        )


# --------------------------------------------------------------------------- the policy


def control_mapping(outputs: torch.Tensor | np.ndarray) -> np.ndarray:
    """Section 7.4: RNN outputs ``(..., 3)`` -> actions ``(..., 2)`` = (steering, acceleration).

    steering = (o1 + o2) / 2 clipped to [-1, 1]; acceleration = o3 clipped to [0, 1].
    """
    o = np.asarray(outputs, dtype=np.float64)
    if o.shape[-1] != 3:
        raise ValueError(f"the RNN has 3 outputs; got an array of shape {o.shape}")
    steer = np.clip((o[..., 0] + o[..., 1]) / 2.0, -1.0, 1.0)
    accel = np.clip(o[..., 2], 0.0, 1.0)
    return np.stack([steer, accel], axis=-1)


def prepare_cnn(cnn: CNNCompressor | WindowLayers) -> WindowLayers:
    """The frozen compressor's weights, laid out once for :func:`cnn_features` (the
    caller's module is left as is; weights already laid out are returned as they are)."""
    return cnn if isinstance(cnn, list) else network_layers(cnn)


def cnn_features(
    cnn: CNNCompressor | WindowLayers, frames: np.ndarray, normalise: bool = True
) -> torch.Tensor:
    """Section 7.3: uint8 frames ``(N, 64, 64)`` -> the RNN's ``(N, 3)`` inputs.

    Float32, and bit-identical for a frame whatever the other frames of the
    batch, so a candidate's fitness never depends on which candidates share its
    race batch (:mod:`thesis_lib.compressor_forward` says how).
    """
    with torch.inference_mode():
        features = network_features(cnn, images_to_tensor(frames))
        return normalise_features(features) if normalise else features


def _check_population(population: np.ndarray) -> np.ndarray:
    return check_population(population, N_PARAMETERS, "controller")


# --------------------------------------------------------------------------- evaluation


@dataclass
class PopulationEvaluation:
    """Result of one batched policy evaluation of N controllers on T tracks."""

    fitness: np.ndarray
    """``(N,)`` candidate fitness: the minimum over the tracks."""
    track_fitness: np.ndarray
    """``(N, T)`` Section 7.5 fitness of each race."""
    signals: dict[str, np.ndarray]
    """Each of :data:`SIGNAL_TERMS` as ``(N, T)`` at the end of the race;
    ``ever_off_track`` counts the control steps a car ended off the asphalt."""
    tracks: tuple[str, ...]


def evaluate_population(
    population: np.ndarray,
    cnn: CNNCompressor,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    *,
    record: bool = False,
) -> PopulationEvaluation | tuple[PopulationEvaluation, dict[str, np.ndarray]]:
    """Policy evaluation of a whole generation as ONE race batch (Algorithm 2's J, batched).

    Car ``t * N + k`` is controller ``k`` on track ``t``. Each control step runs
    one CNN forward over all ``N * T`` frames, one step of one
    ``ElmanController(n_controllers=N * T)`` and one ``RaceBatch.step``. With
    ``record=True`` it also returns the per-step ``poses`` ``(S+1, N*T, 3)``,
    ``frames`` ``(S+1, N*T, 64, 64)`` (the frame seen before each action; the
    last one after the race), ``actions`` ``(S, N*T, 2)`` and ``outputs``
    ``(S, N*T, 3)``.
    """
    with torch_threads(config.threads):
        return _evaluate_population(_check_population(population), cnn, config, record)


@contextlib.contextmanager
def torch_threads(threads: int | None):
    """Run a block with ``torch.set_num_threads(threads)``, restoring the old count after."""
    previous = torch.get_num_threads()
    if threads is not None and threads != previous:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)


def _evaluate_population(pop: np.ndarray, cnn, config: PolicyEvaluationConfig, record: bool):
    n, tracks = pop.shape[0], tuple(config.tracks)
    cnn = prepare_cnn(cnn)
    batch = RaceBatch([t for t in tracks for _ in range(n)], config.race_config())
    controller = ElmanController(n_controllers=n * len(tracks))
    controller.load_population(torch.as_tensor(np.tile(pop, (len(tracks), 1))))
    controller.reset()  # the hidden state is reset at the start of every race
    frames = batch.reset()
    off_steps = np.zeros(batch.num_cars, dtype=np.int64)
    log: dict[str, list[np.ndarray]] = {"poses": [], "frames": [], "actions": [], "outputs": []}
    steps = config.race_config().episode_control_steps
    with torch.inference_mode():
        for _ in range(steps):
            if record:
                log["poses"].append(batch.pose.copy())
                log["frames"].append(frames.copy())
            features = cnn_features(cnn, frames, config.normalise_features)
            outputs = controller(features).numpy()
            actions = control_mapping(outputs)
            frames, signals = batch.step(actions, observe=True)
            off_steps += signals["off_track"]
            if record:
                log["actions"].append(actions)
                log["outputs"].append(outputs.astype(np.float64))
    if record:
        log["poses"].append(batch.pose.copy())
        log["frames"].append(frames.copy())
    signals = batch.signals()
    per_track = race_fitness(signals).reshape(len(tracks), n).T
    kept = {k: np.asarray(signals[k]).reshape(len(tracks), n).T for k in SIGNAL_TERMS}
    kept["ever_off_track"] = off_steps.reshape(len(tracks), n).T
    result = PopulationEvaluation(per_track.min(axis=1), per_track, kept, tracks)
    if record:
        return result, {k: np.stack(v) for k, v in log.items()}
    return result


class BatchedPolicyEvaluator:
    """EVALUATE-FITNESS-PARALLEL for Algorithm 2: ``(N, 33) -> (N,)`` min-over-tracks fitness.

    Every call is one :func:`evaluate_population` (one race batch of all cars).
    ``last`` keeps the most recent :class:`PopulationEvaluation`.
    """

    deterministic = True
    """A controller's fitness depends on its own genes alone: every car races on its own,
    the renderer draws a car's frame with the same bits in any batch
    (:mod:`environment.race.render`) and the CNN forward is batch-invariant
    (:mod:`thesis_lib.compressor_forward`), so
    :func:`~thesis_lib.neuroevolution.neuroevolution` races each distinct genome once.
    ``tests/test_row_invariance.py`` checks whole races alone and in batches of 2, 7 and
    64, at this CPU's dispatch level and at the older ones (:mod:`thesis_lib.cpu`)."""

    def __init__(
        self, cnn: CNNCompressor, config: PolicyEvaluationConfig = PolicyEvaluationConfig()
    ) -> None:
        self.cnn = prepare_cnn(cnn)
        self.config = config
        self.last: PopulationEvaluation | None = None

    def __call__(self, population: np.ndarray) -> np.ndarray:
        self.last = evaluate_population(population, self.cnn, self.config)
        return self.last.fitness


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
) -> float:
    """Per-controller policy evaluation on local ``PixelRaceEnv`` episodes (one per track).

    The single-environment path (the thesis's one-controller-per-TORCS shape):
    returns the min-over-tracks fitness. ``cnn`` may be a flat 993-vector so
    that ``functools.partial(evaluate_controller_env, cnn=vector)`` pickles
    cheaply for :class:`~thesis_lib.neuroevolution.ProcessPoolEvaluator`.
    """
    from environment.race.env import PixelRaceEnv

    w = _check_population(weights)[0]
    if not isinstance(cnn, CNNCompressor):
        cnn = vector_to_model(np.asarray(cnn, dtype=np.float32), CNNCompressor())
    cnn = prepare_cnn(cnn)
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

    The server is the kit's own (``python -m environment.race.scr --vision``,
    :class:`~environment.race.scr.ScrServer`) or a real TORCS with the SCR and
    vision patches; its track is the server's. ``config.episode_steps``
    control steps of :class:`~environment.race.scr_client.ScrRaceEnv`
    (``env_options`` go to it, e.g. ``speed_limit_kmh=10`` for a real TORCS,
    which has no governor). Returns the last ``info`` (distance, damage,
    max_velocity, control_change, sensors) with ``fitness``, the Section 7.5
    objective of the race.
    """
    from environment.race.scr_client import ScrRaceEnv

    w = _check_population(weights)[0]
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


class RemotePolicyEvaluator:
    """Policy evaluation over ZeroMQ race servers (Section 5.3.1), for parity with the thesis.

    ``clients`` are :class:`~environment.race.client.RemotePixelRaceEnv`
    (``RaceServerPool(n, episode_steps=..., speed_limit_kmh=...).clients()``).
    Each server runs one controller's races at a time; the servers work in
    parallel, one thread each (a socket is only ever used by its own thread).
    A dead or silent server raises the client's ``ServerError``/``ServerTimeout``.
    """

    def __init__(
        self,
        clients: Sequence[Any],
        cnn: CNNCompressor,
        config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    ) -> None:
        if not clients:
            raise ValueError("RemotePolicyEvaluator needs at least one race server client")
        self.clients = list(clients)
        self.cnn = prepare_cnn(cnn)
        self.config = config
        for index, client in enumerate(self.clients):
            self._check_server_config(index, client)

    def _check_server_config(self, index: int, client: Any) -> None:
        """Refuse a server whose car or timing differs from ``config`` (its races would differ)."""
        served_config = getattr(client, "served_config", None)
        if served_config is None:
            return  # not a RemotePixelRaceEnv; nothing to ask
        served = served_config()
        wanted = json.loads(json.dumps(dataclasses.asdict(self.config.race_config()), default=str))
        keys = ("physics_dt", "physics_steps_per_control", "speed_limit_kmh", "image_size", "car")
        differ = [k for k in keys if served.get(k) != wanted.get(k)]
        if differ:
            listed = ", ".join(
                f"{k}: server {served.get(k)!r} vs {wanted.get(k)!r}" for k in differ
            )
            raise ValueError(
                f"race server {index} ({getattr(client, 'endpoint', '?')}) runs another race "
                f"configuration ({listed}); start the pool with the same RaceConfig fields, e.g. "
                f"RaceServerPool(n, speed_limit_kmh={self.config.speed_limit_kmh!r})"
            )

    def _serve(self, index: int, rows: list[tuple[int, np.ndarray]], out: np.ndarray) -> None:
        env = self.clients[index]
        for k, weights in rows:
            infos = [
                _run_episode(env, weights, self.cnn, self.config, t) for t in self.config.tracks
            ]
            out[k] = min(float(race_fitness(info)) for info in infos)

    def __call__(self, population: np.ndarray) -> np.ndarray:
        pop = _check_population(population)
        out = np.full(pop.shape[0], np.nan)
        shares = [
            [(k, pop[k]) for k in range(i, pop.shape[0], len(self.clients))]
            for i in range(len(self.clients))
        ]
        with concurrent.futures.ThreadPoolExecutor(len(self.clients)) as pool:
            for future in [pool.submit(self._serve, i, s, out) for i, s in enumerate(shares)]:
                future.result()
        return out


# --------------------------------------------------------------------------- one controller


@dataclass
class ControllerRun:
    """One controller's races (:func:`evaluate_single`), indexed by track name."""

    tracks: tuple[str, ...]
    fitness: float
    """Min over the tracks (the candidate's GA fitness)."""
    track_fitness: dict[str, float]
    terms: dict[str, dict[str, float]]
    """Per track: the Section 7.5 terms (distance, damage, max_velocity,
    control_change) plus off_track (at the end), ever_off_track (steps) and collisions."""
    poses: dict[str, np.ndarray]
    """Per track ``(S+1, 3)``: x, y, heading from the start line to the end."""
    frames: dict[str, np.ndarray]
    """Per track ``(S+1, 64, 64)`` uint8: what the controller saw."""
    actions: dict[str, np.ndarray]
    """Per track ``(S, 2)``: steering and acceleration applied."""
    outputs: dict[str, np.ndarray]
    """Per track ``(S, 3)``: the raw RNN outputs."""

    @property
    def paths(self) -> list[np.ndarray]:
        """``(S+1, 2)`` positions per track, in ``tracks`` order (for ``figure_5_2``)."""
        return [self.poses[t][:, :2] for t in self.tracks]

    @property
    def stays_on_track(self) -> bool:
        """No control step on any track ended off the asphalt."""
        return all(self.terms[t]["ever_off_track"] == 0 for t in self.tracks)

    def terms_table(self) -> pd.DataFrame:
        """One row per track: the Section 7.5 terms, the off-track counts and the fitness."""
        table = pd.DataFrame(self.terms).T.assign(fitness=pd.Series(self.track_fitness))
        return table.reset_index(names="track")

    def summary(self, ga_fitness: float, driver_fitness: float) -> str:
        """What to check in a replay: that it reproduces the GA's fitness, how it compares
        with the built-in driver, whether it stays on the asphalt, and the wall contacts."""
        same = self.fitness == ga_fitness
        check = (
            "identical"
            if same
            else f"DIFFERENT by {self.fitness - ga_fitness:+.2e} (the race is chaotic; float "
            "rounding on this machine differs between batch sizes)"
        )
        steps = len(next(iter(self.actions.values())))
        off = ", ".join(f"{t} {int(self.terms[t]['ever_off_track'])}" for t in self.tracks)
        hits = ", ".join(f"{t} {int(self.terms[t]['collisions'])}" for t in self.tracks)
        where = (
            "stays on the asphalt on both tracks"
            if self.stays_on_track
            else f"control steps ending off the asphalt (of {steps}): {off}"
        )
        return (
            f"replay fitness {self.fitness:.4f} vs GA fitness {ga_fitness:.4f}: {check}\n"
            f"fitness {self.fitness:.1f} (min over tracks), {self.fitness / driver_fitness:.0%} of "
            f"the built-in driver; {where}; wall contacts (physics steps): {hits}"
        )


def evaluate_single(
    weights: Sequence[float] | np.ndarray,
    cnn: CNNCompressor,
    tracks: Sequence[str] = THESIS_TRACKS,
    config: PolicyEvaluationConfig | None = None,
) -> ControllerRun:
    """Replay one controller on each track and keep its trajectory, frames and signals."""
    config = (config or PolicyEvaluationConfig()).replace(tracks=tuple(tracks))
    result, log = evaluate_population(weights, cnn, config, record=True)
    names = result.tracks
    terms = {
        t: {k: float(result.signals[k][0, i]) for k in (*SIGNAL_TERMS, "ever_off_track")}
        for i, t in enumerate(names)
    }
    return ControllerRun(
        tracks=names,
        fitness=float(result.fitness[0]),
        track_fitness={t: float(result.track_fitness[0, i]) for i, t in enumerate(names)},
        terms=terms,
        poses={t: log["poses"][:, i] for i, t in enumerate(names)},
        frames={t: log["frames"][:, i] for i, t in enumerate(names)},
        actions={t: log["actions"][:, i] for i, t in enumerate(names)},
        outputs={t: log["outputs"][:, i] for i, t in enumerate(names)},
    )


def builtin_driver_fitness(config: PolicyEvaluationConfig = PolicyEvaluationConfig()) -> dict:
    """Section 7.5 fitness of the built-in ``PurePursuitDriver`` under the same episode settings.

    Returns ``{track: fitness, ..., "min": min over tracks}``, the reference the
    evolved controllers are compared with.
    """
    from environment.race.driver import PurePursuitDriver

    batch = RaceBatch(list(config.tracks), config.race_config())
    driver = PurePursuitDriver()
    for _ in range(config.race_config().episode_control_steps):
        batch.step(driver.act(batch), observe=False)
    fitness = race_fitness(batch.signals())
    out = {t: float(f) for t, f in zip(config.tracks, fitness)}
    out["min"] = float(fitness.min())
    return out


# --------------------------------------------------------------------------- Algorithm 2


def policy_search_neuroevolution(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    *,
    evaluator: Any | None = None,
    checkpoint_path: str | Path | None = None,
    resume: bool = False,
    progress: bool = False,
    description: str = "policy search",
) -> NeuroevolutionResult:
    """POLICY-SEARCH-NEUROEVOLUTION (Algorithm 2): NEUROEVOLUTION over the 33 RNN parameters.

    J is the policy evaluation: a candidate's fitness is its minimum Section
    7.5 fitness over ``config.tracks``. ``evaluator`` defaults to
    :class:`BatchedPolicyEvaluator`; pass a :class:`RemotePolicyEvaluator` or a
    ``ProcessPoolEvaluator(partial(evaluate_controller_env, cnn=..., config=...))``
    for the per-controller paths. Checkpointing and exact resume are those of
    :func:`~thesis_lib.neuroevolution.neuroevolution`.
    """
    evaluator = evaluator if evaluator is not None else BatchedPolicyEvaluator(cnn, config)
    return neuroevolution(
        N_PARAMETERS,
        evaluator,
        hyperparameters,
        checkpoint_path=checkpoint_path,
        resume=resume,
        progress=progress,
        description=description,
    )


def variant_settings(
    hyperparameters: NeuroevolutionHyperparameters, config: PolicyEvaluationConfig, **changes: Any
) -> tuple[NeuroevolutionHyperparameters, PolicyEvaluationConfig]:
    """``hyperparameters`` and ``config`` with ``changes``, each a setting given by name: a
    field of :class:`~thesis_lib.neuroevolution.NeuroevolutionHyperparameters`
    (``elitism=1``, ``tournament_size=1``), of :class:`PolicyEvaluationConfig`
    (``normalise_features=False``, ``episode_steps=60``) or of the car of every race,
    :class:`~environment.race.simulator.CarParams` (``runoff_drag=0.0``). Raises
    ``ValueError`` for any other name or an invalid value, before anything runs."""
    split = split_settings(
        changes,
        {
            "Hyperparameters": NeuroevolutionHyperparameters.field_names(),
            "evaluation (PolicyEvaluationConfig)": {
                f.name for f in dataclasses.fields(PolicyEvaluationConfig)
            },
            "car (CarParams)": {f.name for f in dataclasses.fields(CarParams)},
        },
    )
    hp = hyperparameters.replace(**split["Hyperparameters"])
    evaluation = split["evaluation (PolicyEvaluationConfig)"]
    car = split["car (CarParams)"]
    if car:
        overrides = {**config.race_overrides, **evaluation.get("race_overrides", {})}
        overrides["car"] = dataclasses.replace(overrides.get("car", CarParams()), **car)
        evaluation["race_overrides"] = overrides
    changed = config.replace(**evaluation)
    changed.race_config()  # raises now for a bad race setting
    return hp, changed


def run_variant(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig,
    *,
    progress: bool = False,
    **changes: Any,
) -> NeuroevolutionResult:
    """One run of Algorithm 2 with some settings changed (:func:`variant_settings`), for the
    exercises of notebook 02: ``run_variant(cnn, hp, config, elitism=1)``. No checkpoint is
    written: meant for short runs."""
    hp, changed = variant_settings(hyperparameters, config, **changes)
    return policy_search_neuroevolution(
        cnn, hp, changed, progress=progress, description=settings_label(changes)
    )


def evaluation_fingerprint(cnn: CNNCompressor, config: PolicyEvaluationConfig) -> str:
    """A short hash of the CNN's weights, the evaluation config and the race world.

    The full :class:`RaceConfig` (car constants included) is hashed, so a checkpoint
    written under other physics is never resumed as if it were this run's.
    """
    digest = hashlib.sha256(model_to_vector(cnn).tobytes())
    digest.update(repr(config).encode())
    digest.update(repr(config.race_config()).encode())
    return digest.hexdigest()[:10]


def evolution_settings(
    budget: str,
) -> tuple[NeuroevolutionHyperparameters, PolicyEvaluationConfig]:
    """Notebook 02's Algorithm 2 at ``budget`` (Section 7.6.2;
    :data:`thesis_lib.budgets.RNN_EVOLUTION`): the GA's hyperparameters (the budget's
    population and generations, uniform initial genes in [-1.5, 1.5], no elitism, as
    published) and the races (the budget's length, 10 km/h, both tracks)."""
    from thesis_lib.budgets import RNN_EVOLUTION, knobs

    settings = knobs(RNN_EVOLUTION, budget)
    hp = NeuroevolutionHyperparameters.rnn_thesis(
        population_size=settings["population_size"], generations=settings["generations"]
    )
    return hp, PolicyEvaluationConfig(episode_steps=settings["episode_steps"])


def save_best_controller(
    runs: dict[tuple[float, int], NeuroevolutionResult],
    replay: ControllerRun,
    config: PolicyEvaluationConfig,
    results_dir: str | Path,
    budget: str,
    seed: int,
    driver_fitness: float,
    cnn_origin: str,
) -> list[Path]:
    """Save the fittest controller of the grid (``{(α3, α1): result}``; Algorithm 2's answer)
    as ``<results_dir>/rnn_best_controller.npy``, the flat 33-vector in ``ElmanController``
    order, and ``rnn_best_controller.json``, where it came from: its fitness, its ``replay``'s
    per-track fitness and whether it stays on the track, its configuration, the notebook's
    ``budget`` and ``seed``, the run's own seed, the races of ``config``, the built-in
    driver's ``driver_fitness`` and the compressor's ``cnn_origin``. Returns the two paths."""
    from thesis_lib.files import atomic_write_json

    key = max(runs, key=lambda k: runs[k].best_fitness)
    best = runs[key]
    vector_path = Path(results_dir) / "rnn_best_controller.npy"
    vector_path.parent.mkdir(parents=True, exist_ok=True)
    np.save(vector_path, best.best_individual)
    record = {
        "fitness": best.best_fitness,
        "track_fitness": replay.track_fitness,
        "mutation_probability": key[0],
        "tournament_size": key[1],
        "budget": budget,
        "seed": seed,
        "run_seed": best.hyperparameters.seed,
        "episode_steps": config.episode_steps,
        "speed_limit_kmh": config.speed_limit_kmh,
        "normalise_features": config.normalise_features,
        "builtin_driver_fitness": driver_fitness,
        "stays_on_track": replay.stays_on_track,
        "cnn": cnn_origin,
    }
    return [vector_path, atomic_write_json(vector_path.with_suffix(".json"), record)]


def run_configuration_grid(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    grid: Sequence[tuple[float, int]] = THESIS_GRID,
    seed: int = 0,
    checkpoint_dir: str | Path | None = None,
    progress: bool = False,
    workers: int = 1,
    scheduler: Any = None,
) -> dict[tuple[float, int], NeuroevolutionResult]:
    """Section 7.6.2: one Algorithm 2 run per (mutation probability, tournament size).

    Run ``i`` uses seed ``sub_seed(seed, i)`` (:mod:`thesis_lib.sweep`); with
    ``checkpoint_dir`` each run checkpoints to ``rnn_seed<seed>_mutpb<p>_tour<t>_<tag>.npz``
    and resumes from it. ``<tag>`` fingerprints the frozen CNN's weights and the evaluation
    config (:func:`evaluation_fingerprint`): a fitness only means something for
    the compressor and races it was measured with, so a run made with another
    CNN (e.g. after re-running notebook 01) starts afresh instead of resuming.

    ``workers > 1`` runs that many configurations at once, each in its own
    (spawned) process. An evaluation uses one thread (``config.threads``), so on
    a 2-core machine two runs side by side take about the time of one. Each run
    is the same computation as in the sequential case (its own seed, its own
    checkpoint), so the results do not depend on ``workers``: the workers write
    their checkpoints, and this process reads the finished runs back from them
    (a temporary folder when ``checkpoint_dir`` is None). A worker that dies
    raises ``BrokenProcessPool`` here instead of hanging.

    ``scheduler`` (:func:`thesis_lib.dask_evaluation.connect`: ``"local"``, an address
    such as ``"tcp://host:8786"`` or a ``distributed.Client``) runs every configuration
    as one task on a Dask cluster instead, ``workers`` unused: the same worker function,
    the frozen CNN and the config scattered once, and the same results. The checkpoints
    are written by the workers into ``checkpoint_dir`` (a folder every host sees at the
    same path; README, "Several machines").
    """
    if int(workers) < 1:
        raise ValueError(f"workers = {workers}: must be >= 1")
    tag = evaluation_fingerprint(cnn, config)
    runs = plan_runs(
        hyperparameters,
        [
            ((float(m), int(t)), {"mutation_probability": float(m), "tournament_size": int(t)})
            for m, t in grid
        ],
        seed,
        checkpoint_name=lambda key: f"rnn_seed{seed}_mutpb{key[0]:.2f}_tour{key[1]}_{tag}.npz",
        description=_describe,
        label=lambda key: f"{key[0]:.2f}/{key[1]}",
    )
    if scheduler is not None:
        from thesis_lib.dask_evaluation import connect
        from thesis_lib.sweep import run_on_client

        folder = None if checkpoint_dir is None else Path(checkpoint_dir).resolve()
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
        with connect(scheduler) as client:
            return run_on_client(
                client,
                runs,
                _grid_run,
                (model_to_vector(cnn), config),
                folder,
                progress,
                "configuration grid",
            )
    if int(workers) == 1 or len(runs) == 1:
        evaluator = BatchedPolicyEvaluator(cnn, config)
        return run_sequentially(
            runs,
            lambda run, checkpoint: policy_search_neuroevolution(
                cnn,
                run.hyperparameters,
                config,
                evaluator=evaluator,
                checkpoint_path=checkpoint,
                resume=True,
                progress=progress,
                description=run.description,
            ),
            checkpoint_dir,
        )
    with contextlib.ExitStack() as stack:
        if checkpoint_dir is None:
            checkpoint_dir = stack.enter_context(tempfile.TemporaryDirectory())
        folder = Path(checkpoint_dir)
        folder.mkdir(parents=True, exist_ok=True)
        run_in_workers(
            runs,
            _grid_run,
            (model_to_vector(cnn), config),
            folder,
            workers,
            progress,
            "configuration grid",
        )
        # The finished runs, read back from their checkpoints (no evaluation happens).
        return run_sequentially(
            runs,
            lambda run, checkpoint: policy_search_neuroevolution(
                cnn,
                run.hyperparameters,
                config,
                evaluator=_no_evaluation,
                checkpoint_path=checkpoint,
                resume=True,
            ),
            folder,
        )


def _describe(key: tuple[float, int]) -> str:
    return f"mutpb {key[0]:.2f} tournament {key[1]}"


def _grid_run(vector, config, hp, checkpoint, description) -> NeuroevolutionResult:
    """One configuration of :func:`run_configuration_grid` in a worker process or a Dask
    task (no bar of its own: the parent's bar shows every run)."""
    cnn = vector_to_model(vector, CNNCompressor())
    return policy_search_neuroevolution(
        cnn, hp, config, checkpoint_path=checkpoint, resume=True, description=description
    )


def _no_evaluation(population):
    raise RuntimeError("a finished grid run was asked to evaluate again; its checkpoint is short")


def random_search(
    cnn: CNNCompressor,
    n_evaluations: int,
    config: PolicyEvaluationConfig = PolicyEvaluationConfig(),
    seed: int = 0,
    bound: float = 1.5,
) -> tuple[np.ndarray, float]:
    """Baseline: the best of ``n_evaluations`` controllers drawn uniformly in [-bound, bound]."""
    population = np.random.default_rng(seed).uniform(-bound, bound, (n_evaluations, N_PARAMETERS))
    fitness = evaluate_population(population, cnn, config).fitness
    best = int(np.argmax(fitness))
    return population[best], float(fitness[best])
