"""The CNN + RNN race controller and POLICY-SEARCH-NEUROEVOLUTION (Algorithm 2, Section 4.2).

The policy of Chapter 7 (Sections 7.3-7.5):

1. the frozen, evolved CNN compressor (Table 7.1, notebook 01) maps each 64x64
   driver's-view frame to 3 features (:func:`thesis_lib.networks.images_to_tensor`
   scales the pixels exactly as during the compressor's evolution, ``x / 255``);
2. an Elman RNN (:class:`~thesis_lib.networks.ElmanController`, 33 parameters)
   maps the features to 3 linear outputs, its hidden state reset at the start
   of every race;
3. the control mapping of Section 7.4 (:func:`control_mapping`):
   steering = (o1 + o2) / 2 clipped to [-1, 1], acceleration = o3 clipped to [0, 1].

The objective of Section 7.5 is :func:`thesis_lib.policy_search.race_objective.race_fitness`
of the race signals (distance, damage, maximum velocity and the mean control
change c, defined in ``environment/race/README.md``). A candidate's fitness is
its **minimum over the two mirror-image tracks** (Section 7.5's text; the 2016 code too), so a
controller that only turns one way scores low.

POLICY-SEARCH-NEUROEVOLUTION (Algorithm 2) is NEUROEVOLUTION (Algorithm 1,
:func:`thesis_lib.neuroevolution.ga.neuroevolution`) over the 33-dimensional RNN
parameter vector with J = policy evaluation. Two evaluators sit behind the
neuroevolution ``Evaluator`` interface:

* :class:`BatchedPolicyEvaluator` (the fast path): a generation of N
  controllers is ONE :class:`~environment.race.simulator.RaceBatch` of
  ``N * len(tracks)`` cars (each controller on each track), one
  ``ElmanController(n_controllers=N * len(tracks))`` holding the population
  once per track, and one CNN forward per control step over all frames.
* :func:`~thesis_lib.policy_search.remote.evaluate_controller_env`: one controller at a
  time on one Gymnasium env, local or a ZeroMQ race server's client -- the shape of the
  thesis's 12 parallel TORCS servers; it is far slower (picklable via
  ``functools.partial`` for :class:`~thesis_lib.common.evaluators.ProcessPoolEvaluator`).

One choice the thesis leaves open: whether the RNN reads the CNN's raw
features or the L2-normalised ones the compressor's fitness was computed on
(Section 7.2). :attr:`PolicyEvaluationConfig.normalise_features` selects it;
the default feeds the normalised features, the representation the compressor
was evolved to make discriminative (raw features of an evolved compressor can
be large and would saturate the tanh units).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from environment.race.driver import PurePursuitDriver
from environment.race.simulator import RaceBatch, RaceConfig
from thesis_lib.common.flat_params import check_population
from thesis_lib.networks import CNNCompressor, ElmanController, images_to_tensor
from thesis_lib.neuroevolution.compressor import normalise_features
from thesis_lib.neuroevolution.ga import NeuroevolutionResult, neuroevolution
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.neuroevolution.policy_forward import (
    FrozenCompressor,
    network_features,
    warm_up,
)
from thesis_lib.policy_search.race_objective import race_fitness

N_PARAMETERS = ElmanController.parameters_per_controller()
"""Length of one flat RNN controller vector (33, Section 7.3)."""


THESIS_TRACKS = ("track_a", "track_b")
"""The two mirror-image tracks of Section 5.2 every candidate races on."""


SIGNAL_TERMS = ("distance", "damage", "max_velocity", "control_change", "off_track", "collisions")
"""Race signals kept per track in an evaluation (the fitness terms of Section 7.5 and more)."""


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


def prepare_cnn(cnn: CNNCompressor | FrozenCompressor) -> FrozenCompressor:
    """The frozen compressor's weights, laid out once for :func:`cnn_features` (the
    caller's module is left as is; weights already laid out are returned as they are)."""
    warm_up()  # before any race: a served race (SCR, TORCS) must never wait on the compiler
    return cnn if isinstance(cnn, FrozenCompressor) else FrozenCompressor.of(cnn)


def cnn_features(
    cnn: CNNCompressor | FrozenCompressor, frames: np.ndarray, normalise: bool = True
) -> torch.Tensor:
    """Section 7.3: uint8 frames ``(N, 64, 64)`` -> the RNN's ``(N, 3)`` inputs.

    Float32, and bit-identical for a frame whatever the other frames of the
    batch, so a candidate's fitness never depends on which candidates share its
    race batch, and on any CPU (:mod:`thesis_lib.neuroevolution.policy_forward`).
    """
    with torch.inference_mode():
        features = network_features(cnn, images_to_tensor(frames))
        return normalise_features(features) if normalise else features


def check_controllers(population: np.ndarray) -> np.ndarray:
    return check_population(population, N_PARAMETERS, "controller")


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

    Car ``t * N + k`` is controller ``k`` on track ``t``. Each control step of
    :func:`race_population` runs one CNN forward over all ``N * T`` frames, one step of one
    ``ElmanController(n_controllers=N * T)`` and one ``RaceBatch.step``. With
    ``record=True`` it also returns the per-step ``poses`` ``(S+1, N*T, 3)``,
    ``frames`` ``(S+1, N*T, 64, 64)`` (the frame seen before each action; the
    last one after the race), ``actions`` ``(S, N*T, 2)`` and ``outputs``
    ``(S, N*T, 3)``.
    """
    with torch_threads(config.threads):
        return _evaluate_population(check_controllers(population), cnn, config, record)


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
    log = RaceLog(record)
    per_track, signals = race_population(pop, prepare_cnn(cnn), config, log)
    kept = {k: np.asarray(signals[k]).reshape(len(tracks), n).T for k in SIGNAL_TERMS}
    kept["ever_off_track"] = log.off_steps.reshape(len(tracks), n).T
    result = PopulationEvaluation(per_track.min(axis=1), per_track, kept, tracks)
    return (result, log.arrays()) if record else result


def race_population(
    population: np.ndarray, cnn: FrozenCompressor, config: PolicyEvaluationConfig, log: RaceLog
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The races of Algorithm 2's J (line 3; Sections 7.3-7.5): every controller drives every
    track of ``config`` at once, car ``t * N + k`` being controller ``k`` on track ``t``.
    Returns the ``(N, T)`` Section 7.5 fitness of each race and the race signals."""
    n, tracks = len(population), tuple(config.tracks)
    batch = RaceBatch([t for t in tracks for _ in range(n)], config.race_config())
    controller = ElmanController(n_controllers=n * len(tracks))
    controller.load_population(torch.as_tensor(np.tile(population, (len(tracks), 1))))
    controller.reset()  # h_0 = 0: the hidden state is reset at the start of every race
    frames = batch.reset()  # every car on its start line, at rest
    with torch.inference_mode():
        for _ in range(config.race_config().episode_control_steps):
            log.observed(batch.pose, frames)
            features = cnn_features(cnn, frames, config.normalise_features)  # x_t
            outputs = controller(features).numpy()  # h_t from x_t and h_{t-1}; o_t
            actions = control_mapping(outputs)  # steering, acceleration (Section 7.4)
            # 9 physics steps; the car adds to its distance, damage, top speed and c
            frames, signals = batch.step(actions, observe=True)
            log.acted(actions, outputs, signals["off_track"])
    log.observed(batch.pose, frames)  # where the race ended
    signals = batch.signals()
    return race_fitness(signals).reshape(len(tracks), n).T, signals


RECORDED = ("poses", "frames", "actions", "outputs")
"""The per-step arrays a recording :class:`RaceLog` keeps."""


class RaceLog:
    """What :func:`race_population` keeps of a race besides its signals: the control steps
    each car ended off the asphalt and, with ``record=True``, every step's ``poses``,
    ``frames`` (the frame seen before each action, and the last one), ``actions`` and
    ``outputs``."""

    def __init__(self, record: bool = False) -> None:
        self.record = record
        self.off_steps: np.ndarray | None = None
        """``(N*T,)`` control steps each car ended off the asphalt (None before the first)."""
        self.steps: dict[str, list[np.ndarray]] = {k: [] for k in RECORDED}

    def observed(self, poses: np.ndarray, frames: np.ndarray) -> None:
        """Where the cars are and what they see, before a control step (and at the end)."""
        if self.record:
            self.steps["poses"].append(poses.copy())
            self.steps["frames"].append(frames.copy())

    def acted(self, actions: np.ndarray, outputs: np.ndarray, off_track: np.ndarray) -> None:
        """A control step's actions and RNN outputs, and which cars it left off the asphalt."""
        if self.off_steps is None:
            self.off_steps = np.zeros(len(off_track), dtype=np.int64)
        self.off_steps += off_track
        if self.record:
            self.steps["actions"].append(actions)
            self.steps["outputs"].append(outputs.astype(np.float64))

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded steps stacked: ``poses (S+1, N*T, 3)``, ``frames (S+1, N*T, 64, 64)``,
        ``actions (S, N*T, 2)``, ``outputs (S, N*T, 3)``."""
        return {k: np.stack(v) for k, v in self.steps.items()}


class BatchedPolicyEvaluator:
    """EVALUATE-FITNESS-PARALLEL for Algorithm 2: ``(N, 33) -> (N,)`` min-over-tracks fitness.

    Every call is one :func:`evaluate_population` (one race batch of all cars).
    ``last`` keeps the most recent :class:`PopulationEvaluation`.
    """

    deterministic = True
    """A controller's fitness depends on its own genes alone: every car races on its own,
    the renderer draws a car's frame with the same bits in any batch
    (:mod:`environment.race.render`) and the CNN forward is batch-invariant
    (:mod:`thesis_lib.neuroevolution.policy_forward`), so
    :func:`~thesis_lib.neuroevolution.ga.neuroevolution` races each distinct genome once.
    ``tests/test_row_invariance.py`` checks whole races alone and in batches of 2, 7 and
    64, at this CPU's dispatch level and at the older ones (:mod:`thesis_lib.common.cpu`)."""

    def __init__(
        self, cnn: CNNCompressor, config: PolicyEvaluationConfig = PolicyEvaluationConfig()
    ) -> None:
        self.cnn = prepare_cnn(cnn)
        self.config = config
        self.last: PopulationEvaluation | None = None

    def __call__(self, population: np.ndarray) -> np.ndarray:
        self.last = evaluate_population(population, self.cnn, self.config)
        return self.last.fitness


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

    batch = RaceBatch(list(config.tracks), config.race_config())
    driver = PurePursuitDriver()
    for _ in range(config.race_config().episode_control_steps):
        batch.step(driver.act(batch), observe=False)
    fitness = race_fitness(batch.signals())
    out = {t: float(f) for t, f in zip(config.tracks, fitness)}
    out["min"] = float(fitness.min())
    return out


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
    :class:`BatchedPolicyEvaluator`; pass a
    ``ProcessPoolEvaluator(partial(evaluate_controller_env, cnn=..., config=...))``
    for the per-controller path. Checkpointing and exact resume are those of
    :func:`~thesis_lib.neuroevolution.ga.neuroevolution`.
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
