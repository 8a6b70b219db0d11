"""Chapter 7 on the real TORCS (notebook 04): Algorithms 1 and 2 where the thesis ran them.

Every number of notebooks 01 and 02 comes from the kit's own race simulator. This
module runs the same two algorithms on Debian's TORCS 1.3.7 with the kit's SCR robot
(``environment/torcs/README.md``; ``make torcs`` installs it):

* :func:`capture_training_images` -- Section 7.2's 40 training images from TORCS's
  renderer, 20 per mirror-image track (:mod:`environment.torcs.capture`);
* :func:`evolve_compressor` -- Algorithm 1 on those frames
  (:func:`thesis_lib.experiments.chapter7_cnn.run_seeded_sweeps`);
* :func:`evolve_controller` -- Algorithm 2 with J raced on TORCS
  (:class:`thesis_lib.policy_search.torcs.TorcsObjective`), here or on a Dask cluster
  whose every worker runs its own TORCS instances;
* :func:`driver_fitness` -- the yardstick: the kit's simple SCR driver
  (:class:`environment.torcs.driver.SimpleDriver`) raced through the same client,
  control step and fitness;
* :func:`transfer_table` -- a controller evolved in one world raced in the other;
* :func:`scale_table` -- Section 7.5's scale question: the fitness of TORCS drivers
  under each reading of "500 time steps, or approximately 11 seconds" and of the
  10 km/h limit (:func:`environment.torcs.scale.measure_scale`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from environment.race.scr.client import ScrRaceEnv
from environment.torcs.capture import save_training_images
from environment.torcs.driver import SimpleDriver
from environment.torcs.instance import TorcsPool
from environment.torcs.runs import TorcsSettings
from thesis_lib.common.dask import DaskEvaluator, connect
from thesis_lib.data.images import track_labels, training_images
from thesis_lib.experiments.budgets import TORCS, knobs
from thesis_lib.networks import CNNCompressor
from thesis_lib.neuroevolution.ga import NeuroevolutionResult
from thesis_lib.neuroevolution.hyperparameters import NeuroevolutionHyperparameters
from thesis_lib.policy_search.controller import (
    PolicyEvaluationConfig,
    evaluate_population,
    policy_search_neuroevolution,
)
from thesis_lib.policy_search.race_objective import FitnessWeights, race_fitness
from thesis_lib.policy_search.torcs import (
    SCR_TIMEOUT_S,
    TICKS_PER_STEP,
    TorcsObjective,
)

THESIS_BEST_FITNESS = 330.7
"""Section 7.6.2's best fitness (mutation probability 0.20, tournament 10)."""


def settings(budget: str) -> dict[str, Any]:
    """Notebook 04's knobs at ``budget`` (:data:`thesis_lib.experiments.budgets.TORCS`)."""
    return knobs(TORCS, budget)


def capture_training_images(folder: Path, span: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The 40 TORCS frames (written into ``folder``, reused when present) and their track
    labels (0: ``g-track-1``, 1: its mirror). ``span`` metres of each lap are sampled
    (None: the whole lap, as Section 7.2)."""
    if not (folder / "capture.json").exists():
        save_training_images(folder, span=span)
    images, names = training_images(folder, return_names=True)
    return images, track_labels(names)


def torcs_hyperparameters(budget: str, seed: int, **changes: Any) -> NeuroevolutionHyperparameters:
    """Algorithm 2's GA on TORCS: Section 7.6.2's best setting (0.20 / 10) at ``budget``'s size."""
    knob = settings(budget)
    return NeuroevolutionHyperparameters.rnn_thesis(
        0.20,
        10,
        population_size=knob["population_size"],
        generations=knob["generations"],
        seed=seed,
        **changes,
    )


def evolve_controller(
    cnn: CNNCompressor,
    hyperparameters: NeuroevolutionHyperparameters,
    config: PolicyEvaluationConfig,
    *,
    server_sets: int = 1,
    checkpoint_path: Path | None = None,
    scheduler: Any = None,
    progress: bool = False,
) -> NeuroevolutionResult:
    """POLICY-SEARCH-NEUROEVOLUTION with every race on TORCS, checkpointed every generation.

    Locally ``server_sets`` sets of TORCS instances (one per track) race in parallel.
    With ``scheduler`` (:func:`thesis_lib.common.dask.connect`) each generation is cut
    into one chunk per Dask worker; each worker starts its own TORCS instances the
    first time it scores a chunk (ports offset by its process id)."""
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            objective = TorcsObjective.of(cnn, config, n_sets=server_sets)
            evaluator = stack.enter_context(objective)
        else:
            client = stack.enter_context(connect(scheduler))
            objective = TorcsObjective.of(cnn, config, offset_ports_by_pid=True)
            evaluator = stack.enter_context(DaskEvaluator(client, objective))
        return policy_search_neuroevolution(
            cnn,
            hyperparameters,
            config,
            evaluator=evaluator,
            checkpoint_path=checkpoint_path,
            resume=True,
            progress=progress,
            description="Algorithm 2 on TORCS",
        )


def _drive_simple(env: ScrRaceEnv, steps: int) -> dict:
    """The simple driver through ``env``: its action at each control step, held."""
    driver = SimpleDriver()
    _, info = env.reset()
    for _ in range(steps):
        fields = {k: np.atleast_1d(v) for k, v in info["sensors"].items()}
        steer, accel, _ = driver.act(fields)
        _, _, _, truncated, info = env.step(np.array([steer, accel]))
        if truncated:
            break
    return info


def driver_fitness(config: PolicyEvaluationConfig, base_port: int = 3181) -> dict[str, Any]:
    """The simple SCR driver's Section 7.5 fitness on each TORCS track, raced as a
    controller is (the same client, control step, 10 km/h limit and length), and the
    minimum over the tracks (``"fitness"``)."""
    infos = {}
    for k, track in enumerate(config.tracks):
        with TorcsPool(1, base_port + k, TorcsSettings(track=track)) as pool:
            env = ScrRaceEnv(
                port=pool.ports[0],
                ticks_per_step=TICKS_PER_STEP,
                episode_steps=config.episode_steps,
                timeout=SCR_TIMEOUT_S,
                speed_limit_kmh=config.speed_limit_kmh,
            )
            try:
                infos[track] = _drive_simple(env, config.episode_steps)
            finally:
                env.close()
    per_track = {t: float(race_fitness(i)) for t, i in infos.items()}
    return {"fitness": min(per_track.values()), "per_track": per_track, "infos": infos}


def transfer_table(
    controllers: Mapping[str, tuple[np.ndarray, CNNCompressor]],
    simulator: PolicyEvaluationConfig,
    torcs: PolicyEvaluationConfig,
) -> pd.DataFrame:
    """Each named ``(controller, its CNN)`` raced in both worlds: its fitness (minimum over
    the two mirror tracks) in the kit's simulator and on TORCS, with the same number of
    control steps."""
    rows = []
    for name, (weights, cnn) in controllers.items():
        weights = np.asarray(weights, dtype=np.float64)[None]
        in_simulator = float(evaluate_population(weights, cnn, simulator).fitness[0])
        with TorcsObjective.of(cnn, torcs) as on_torcs:
            torcs_fitness = float(on_torcs(weights)[0])
            infos = on_torcs.last_infos[0]
        rows.append(
            {
                "controller": name,
                "fitness in the simulator": round(in_simulator, 2),
                "fitness on TORCS": round(torcs_fitness, 2),
                "TORCS distance (m, min track)": round(
                    min(float(i["distance"]) for i in infos.values()), 2
                ),
            }
        )
    return pd.DataFrame(rows)


def scale_table(rows: Sequence[dict], weights: FitnessWeights = FitnessWeights()) -> pd.DataFrame:
    """Section 7.5's fitness of each measured race (:func:`environment.torcs.scale.measure_scale`
    rows), under two readings of its control change c: per robot step and at 5 Hz."""
    table = []
    for r in rows:
        terms = {
            "distance": r["distance"],
            "damage": r["damage"],
            "max_velocity": r["max_speed_kmh"],
        }
        table.append(
            {
                "driver": r["driver"],
                "track": r["track"],
                "limit (km/h)": "none" if r["speed_limit_kmh"] is None else r["speed_limit_kmh"],
                "robot steps": r["steps"],
                "seconds": round(r["time"], 2),
                "distance (m)": round(r["distance"], 2),
                "max speed (km/h)": round(r["max_speed_kmh"], 1),
                "damage": r["damage"],
                "fitness (c per step)": round(
                    float(
                        race_fitness({**terms, "control_change": r["control_change_mean"]}, weights)
                    ),
                    2,
                ),
                "fitness (c at 5 Hz)": round(
                    float(
                        race_fitness(
                            {**terms, "control_change": r["control_change_mean_5hz"]}, weights
                        )
                    ),
                    2,
                ),
            }
        )
    return pd.DataFrame(table)


def closest_reading(table: pd.DataFrame, target: float = THESIS_BEST_FITNESS) -> pd.Series:
    """The row whose fitness (either reading of c) is nearest the thesis's best."""
    gaps = np.minimum(
        (table["fitness (c per step)"] - target).abs(),
        (table["fitness (c at 5 Hz)"] - target).abs(),
    )
    return table.loc[gaps.idxmin()]
