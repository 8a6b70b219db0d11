"""The online loop of RC-NFQ (Algorithm 3, lines 6-25, Section 4.3) on the robot of Chapter 6.

:func:`rc_nfq` is Algorithm 3 itself. For each of α_eps episodes it runs α_len
time steps choosing actions ε-greedily from the current Q (lines 8-13),
recording per step the action a, the reward r, the ε in force, the predicted
Q of a greedy action (NaN for a random one, the 2016 ``q_predicted``) and the
predicted Q of the action taken, random or greedy (``q_taken``, NaN only when ε = 1
and the network does not run; Table 8.5's statistic). It
appends the episode to the replay buffer D (line 14) and fits Q (lines 15-24)
with the settings Chapter 8 chose for that batch (Section 8.3.2):

* after episode 1: ``preset("batch1")`` -- 1000 iterations, full batch, η = 1e-3,
  Q̂ every 200 (Figure 8.1);
* after episode 2: ``preset("batch2")`` -- 1650 iterations, full batch,
  η = 2.5e-5, Q̂ every 400 (Figure 8.3, the full-batch result was kept);
* after episode 3: ``preset("batch3")`` -- the same with mini batches (Figure
  8.4, the mini-batch result was kept).

**Which tuples a fit sees** (``OnlineConfig.replay``). Section 8.3.1: "The data
from each episode forms a batch for training. Each batch consists of 5000 time
steps, and the data is split into 90% training and 10% validation sets." The
2016 server trained on one episode's history at a time too, carrying the
weights over. So by default (``replay="episode"``) fit k trains on episode k's
4500 first tuples and validates on its last 500. ``replay="accumulate"`` reads
Algorithm 3's line 14 literally instead: fit k sees all of D so far (4500, then
9000, then 13500 training tuples), validating on the last 10 % of D.

The thesis reports four episodes and three fits (no fit after the last
episode, whose data only enters Tables 8.4 and 8.5); ``fit_after_last`` adds
the fourth fit Algorithm 3 would run.

**Side fits.** Chapter 8 compares settings on the same batch from the same
start: the learning-rate sweep of Figure 8.2, the other batch mode in Figures
8.3 and 8.4, and the no-dropout run of Figure 8.7. A :class:`SideFit` names
one: the batch of loop fit k, the agent as it was before that fit, other
hyperparameters. They do not change the loop; they are submitted as soon as
their inputs exist, so they run beside it.

**Fits run side by side** (:class:`FitRunner`): ``workers=2`` runs two fits at
once in spawned processes, each on ``torch_threads`` threads (1 by default).
Every fit is seeded from the run's seed and its own name, reads its inputs from
the run folder and writes its results there, so the numbers are identical for
any number of workers.

Two transports behind one interface (:class:`Transport`):

* :class:`InProcessTransport` -- ``gymnasium.make("RobotTrack-v0")`` in this process;
* :class:`ZmqTransport` -- this process is the RC-NFQ *server* of Section 6.3: it
  binds :class:`environment.robot.link.RobotLink` and drives a
  :class:`environment.robot.link.SimulatedRobot` client process over the robot's
  ZeroMQ protocol (the same server code drives a real robot that speaks it).

Both seed episode ``i`` the same way (start pose and motion noise from
:func:`episode_seed`) and, with the default ``jpeg_quality=90``, pass each frame
through the same JPEG round trip, so the two give the same kind of data.

**Checkpoints** (:class:`RunFolder`, decisions of this kit). Everything a run
makes is a file in its folder, written atomically, and its existence says the
step is done: ``episode_<i>/`` (kit experience format) with
``episode_<i>.json``; ``agent_before_fit_<k>.pt``; ``fits/<name>/`` with
``history.json`` and ``agent.pt`` for each loop and side fit (and, while a fit
runs, its own checkpoint, :meth:`thesis_lib.rcnfq.fit.FittedQ.fit`). A crashed run
called again with the same config resumes where it stopped and ends exactly
where an uninterrupted run ends: each episode draws its random actions from
its own generator (:func:`episode_seed`) and each fit seeds torch from the seed
and its name, so nothing depends on RNG state left behind by an earlier step.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tqdm import tqdm

from environment.robot.reward import no_reward_parts
from environment.robot.transports import InProcessTransport, Transport, ZmqTransport
from thesis_lib.common.dask import connect
from thesis_lib.common.files import atomic_write_json
from thesis_lib.common.seeding import sub_seed
from thesis_lib.data.episodes import Episode, ExperienceSet
from thesis_lib.data.kit_format import load_experience, write_experience
from thesis_lib.rcnfq.fit import FittedQ
from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.hyperparameters import RCNFQHyperparameters, preset
from thesis_lib.rcnfq.jobs import FitJob, FitRunner
from thesis_lib.rcnfq.policy import select_action
from thesis_lib.rcnfq.summaries import recover_q_taken

THESIS_FIT_PRESETS = ("batch1", "batch2", "batch3")
"""Section 8.3.2: the settings kept after episodes 1, 2 and 3."""


RUN_FILE = "run.json"


def episode_seed(seed: int, episode: int) -> int:
    """The seed of episode ``episode`` (0-based): start pose, motion noise, random actions."""
    return sub_seed(seed, episode)


def fit_seed(seed: int, name: str) -> int:
    """The torch seed of the fit called ``name`` (dropout masks; mini-batch order is the
    fitter's own generator)."""
    return sub_seed(seed, 1000 + zlib.crc32(name.encode()) % 1_000_000)


def scaled(hp: RCNFQHyperparameters, iteration_scale: float) -> RCNFQHyperparameters:
    """``hp`` with α_iters and α_freq multiplied by ``iteration_scale`` (each at least 1).

    ``iteration_scale=1`` is the thesis's budget; 1/20 runs the thesis's episodes
    with 1/20 of its fitted-Q iterations, keeping α_iters / α_freq."""
    if not iteration_scale > 0:
        raise ValueError(f"iteration_scale must be positive, got {iteration_scale}")
    if iteration_scale == 1:
        return hp
    return replace(
        hp,
        iterations=max(1, round(hp.iterations * iteration_scale)),
        target_update_every=max(1, round(hp.target_update_every * iteration_scale)),
    )


@dataclass(frozen=True)
class OnlineConfig:
    """Settings of the online loop (Algorithm 3, lines 6-25; Chapter 8)."""

    episodes: int = 4
    """α_eps: number of episodes (4, Section 8.3.1)."""
    episode_length: int = 5000
    """α_len: time steps per episode (5000, Section 8.3.1)."""
    epsilon_schedule: tuple[float, ...] = (1.0, 0.5, 0.5, 0.2)
    """ε per episode (Section 8.1, Table 8.4)."""
    replay: Literal["episode", "accumulate"] = "episode"
    """The tuples of fit k: ``"episode"``, episode k's (Section 8.3.1, the default), or
    ``"accumulate"``, all of D so far (Algorithm 3, line 14, read literally)."""
    fit_presets: tuple[str, ...] = THESIS_FIT_PRESETS
    """Preset (:data:`thesis_lib.rcnfq.hyperparameters.PRESETS`) of the fit after episode k; the last
    entry is reused for later fits."""
    iteration_scale: float = 1.0
    """Multiplies every fit's α_iters and α_freq (1 = the thesis's budget)."""
    fit_overrides: dict[str, Any] = field(default_factory=dict)
    """Hyperparameters set in every fit (e.g. ``{"wiring": "published"}``)."""
    fit_after_last: bool = False
    """Also fit after the last episode (Algorithm 3 does; the thesis reports 3 fits)."""
    transport: Literal["inprocess", "zmq"] = "inprocess"
    """Where the robot runs: in this process, or as a client process over ZeroMQ."""
    rewards: str = "thesis"
    """Reward constants of the simulated robot (``"thesis"`` or ``"client2016"``)."""
    jpeg_quality: int | None = 90
    """JPEG round trip of each frame (the video path of Section 6.7); None skips it
    (in-process only: the ZeroMQ video always carries JPEG)."""
    random_start: bool = False
    """Start each episode at a seeded random pose instead of the lower straight."""
    softmax_temperature: float | None = None
    """If set, greedy steps draw from softmax(Q / T) instead of argmax (Section 9.3)."""
    step_timeout: float = 10.0
    """Seconds the server waits for the robot's next step (ZeroMQ transport)."""
    seed: int = 0
    """Drives the Q-network's initial weights, each fit's dropout and order, each
    episode's start, motion noise and random actions."""
    device: str | None = None
    """Torch device (None: CUDA when present)."""
    torch_threads: int | None = 1
    """CPU threads of each fit. Results depend on it (floating-point summation order),
    so it is pinned: 1 by default, which lets two fits share a 2-core machine
    (``workers=2``). None leaves torch's setting. Episodes always run inference with
    1 thread (one frame per pass)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "epsilon_schedule", tuple(float(e) for e in self.epsilon_schedule))
        object.__setattr__(self, "fit_presets", tuple(self.fit_presets))
        if len(self.epsilon_schedule) != self.episodes:
            raise ValueError(
                f"epsilon_schedule has {len(self.epsilon_schedule)} entries for "
                f"{self.episodes} episodes; give one ε per episode"
            )
        if any(not 0.0 <= e <= 1.0 for e in self.epsilon_schedule):
            raise ValueError(f"every ε must be in [0, 1], got {self.epsilon_schedule}")
        if self.episode_length < 2:
            raise ValueError(f"episode_length must be at least 2, got {self.episode_length}")
        if self.replay not in ("episode", "accumulate"):
            raise ValueError(f"replay must be 'episode' or 'accumulate', got {self.replay!r}")
        if self.transport not in ("inprocess", "zmq"):
            raise ValueError(f"transport must be 'inprocess' or 'zmq', got {self.transport!r}")
        if self.transport == "zmq" and self.jpeg_quality is None:
            raise ValueError("the ZeroMQ video path always carries JPEG; set jpeg_quality")
        if not self.fit_presets:
            raise ValueError("fit_presets must name at least one preset")
        for name in self.fit_presets:
            preset(name)  # raises for an unknown name

    def n_fits(self) -> int:
        return self.episodes if self.fit_after_last else self.episodes - 1

    def fit_hyperparameters(self, k: int) -> RCNFQHyperparameters:
        """Settings of the fit after episode ``k`` (0-based)."""
        name = self.fit_presets[min(k, len(self.fit_presets) - 1)]
        hp = preset(name, seed=self.seed, device=self.device, **self.fit_overrides)
        return scaled(hp, self.iteration_scale)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["epsilon_schedule"] = list(self.epsilon_schedule)
        data["fit_presets"] = list(self.fit_presets)
        return data


@dataclass(frozen=True)
class SideFit:
    """A fit beside the loop: loop fit ``after_episode``'s batch and starting agent,
    other hyperparameters (Figures 8.2-8.4, 8.7). ``max_steps`` cuts each episode of
    the batch to its first steps (a small subset for quick sweeps)."""

    name: str
    after_episode: int
    hyperparameters: RCNFQHyperparameters
    max_steps: int | None = None


def make_transport(config: OnlineConfig) -> Transport:
    """The robot ``config`` names: in this process, or a client process over ZeroMQ."""
    robot = {
        "rewards": config.rewards,
        "jpeg_quality": config.jpeg_quality,
        "random_start": config.random_start,
    }
    if config.transport == "inprocess":
        return InProcessTransport(config.episode_length, **robot)
    return ZmqTransport(step_timeout=config.step_timeout, **robot)


def run_episode(
    agent: FittedQ,
    transport: Transport,
    config: OnlineConfig,
    episode: int,
    progress: bool = True,
) -> tuple[Episode, dict[str, Any]]:
    """Algorithm 3, lines 8-13: one episode of ε-greedy steps with the current Q."""
    epsilon = config.epsilon_schedule[episode]
    seed = episode_seed(config.seed, episode)
    rng = np.random.default_rng(seed)
    n = config.episode_length
    frames = np.empty((n + 1, 64, 64), dtype=np.uint8)
    actions = np.empty(n, dtype=np.int64)
    rewards = np.empty(n, dtype=np.float32)
    q_pred = np.empty(n, dtype=np.float32)
    q_taken = np.full(n, np.nan, dtype=np.float32)
    parts = no_reward_parts()
    bumper_steps = 0
    start = time.perf_counter()
    frames[0] = transport.start_episode(seed)
    no_q = np.zeros(agent.q.n_actions)
    bar = tqdm(
        range(n), disable=not progress, desc=f"episode {episode + 1} (ε={epsilon:g})", leave=False
    )
    threads = torch.get_num_threads()
    # One frame per forward pass: a second thread only adds synchronisation, and on a
    # busy 2-core machine the spinning OpenMP pool made each pass ~60 ms instead of ~0.5 ms.
    torch.set_num_threads(1)
    try:
        for t in bar:
            # with ε = 1 every action is random: skip the network (same draws from rng)
            q = agent.q_values(frames[t]) if epsilon < 1.0 else no_q
            a, q_a = select_action(q, epsilon, rng, config.softmax_temperature)
            frames[t + 1], rewards[t], info = transport.step(a)
            actions[t], q_pred[t] = a, q_a
            if epsilon < 1.0:
                q_taken[t] = q[a]
            bumper_steps += bool(info.get("bumper", False))
            for key in parts:
                parts[key] += float(info.get("reward_parts", {}).get(key, 0.0))
    finally:
        torch.set_num_threads(threads)
        bar.close()
    transport.end_episode()
    record = Episode(
        frames=frames,
        actions=actions,
        rewards=rewards,
        epsilon=np.full(n, epsilon, dtype=np.float32),
        q_predicted=q_pred,
        q_taken=q_taken,
        source=f"online episode {episode + 1}",
    )
    info = {
        "episode": episode + 1,
        "epsilon": epsilon,
        "steps": n,
        "average_reward": float(rewards.mean()),
        "total_reward": float(rewards.sum(dtype=np.float64)),
        "reward_parts": parts,
        "bumper_steps": bumper_steps,
        "seconds": time.perf_counter() - start,
    }
    return record, info


class RunFolder:
    """The files of one online run (see the module doc, "Checkpoints")."""

    def __init__(self, path: Path, config: OnlineConfig) -> None:
        self.path = path
        self.config = config
        path.mkdir(parents=True, exist_ok=True)
        run_file = path / RUN_FILE
        if run_file.exists():
            recorded = json.loads(run_file.read_text())["config"]
            if recorded != config.to_dict():
                raise ValueError(
                    f"{path} holds a run with another config:\n  {recorded}\n"
                    f"  not {config.to_dict()}\ndelete it or choose another checkpoint_dir"
                )
        else:
            atomic_write_json(run_file, {"config": config.to_dict()})

    def episode_dir(self, i: int) -> Path:
        return self.path / f"episode_{i:03d}"

    def has_episode(self, i: int) -> bool:
        return (self.path / f"episode_{i:03d}.json").exists()

    def save_episode(self, i: int, episode: Episode, info: dict[str, Any]) -> None:
        write_experience(
            ExperienceSet([episode]),
            self.episode_dir(i),
            generator=f"rcnfq_online episode {i + 1}",
            seed=self.config.seed,
            overwrite=True,
        )
        atomic_write_json(self.path / f"episode_{i:03d}.json", info)  # last: the episode is done

    def episode(self, i: int) -> tuple[ExperienceSet, dict[str, Any]]:
        info = json.loads((self.path / f"episode_{i:03d}.json").read_text())
        return load_experience(self.episode_dir(i)), info

    def agent_before_fit(self, k: int, agent: FittedQ) -> str:
        """Save (once) the agent that fit ``k`` and its side fits start from."""
        path = self.path / f"agent_before_fit_{k}.pt"
        if not path.exists():
            agent.save(path)
        return str(path)

    def fit_job(self, name: str, k: int, hp: RCNFQHyperparameters, max_steps=None) -> FitJob:
        """The job of a fit after episode ``k`` on Section 8.3.1's batch (or all of D)."""
        first = k if self.config.replay == "episode" else 0
        return FitJob(
            name=name,
            start_agent=str(self.path / f"agent_before_fit_{k}.pt"),
            episode_dirs=tuple(str(self.episode_dir(i)) for i in range(first, k + 1)),
            hyperparameters=hp,
            seed=fit_seed(self.config.seed, name),
            folder=str(self.path / "fits" / name),
            torch_threads=self.config.torch_threads,
            max_steps=max_steps,
        )


@dataclass
class OnlineRun:
    """What the online loop produced: D, the agent, and the per-episode records.

    ``experience.episodes[i]`` carries a, r, ε, q_predicted and q_taken of episode i;
    ``histories[k]`` is the loop's fit after episode k; ``side_histories[name]``
    each :class:`SideFit`'s; ``episode_info[i]`` holds the reward parts, bumper
    steps and wall time of episode i.
    """

    config: OnlineConfig
    experience: ExperienceSet
    agent: FittedQ
    histories: list[FitHistory]
    side_histories: dict[str, FitHistory]
    episode_info: list[dict[str, Any]]
    wall_time: float = 0.0

    def rewards_per_episode(self) -> list[np.ndarray]:
        return [e.rewards for e in self.experience.episodes]

    def actions_per_episode(self) -> list[np.ndarray]:
        return [e.actions for e in self.experience.episodes]

    def q_predicted_per_episode(self) -> list[np.ndarray]:
        return [e.q_predicted for e in self.experience.episodes]

    def q_taken_per_episode(self) -> list[np.ndarray | None]:
        return [e.q_taken for e in self.experience.episodes]


def rc_nfq(
    config: OnlineConfig,
    folder: RunFolder,
    fits: FitRunner,
    side_fits: tuple[SideFit, ...] = (),
    progress: bool = True,
    stop_after_stage: int | None = None,
    recover_q: bool = True,
) -> OnlineRun:
    """Algorithm 3 (RC-NFQ), lines 2-26, with each step's result kept in ``folder``.

    An episode or fit already in the folder is read back instead of run again;
    ``stop_after_stage`` stops after that many new episodes and loop fits, as if the
    run crashed there. An episode the folder holds without ``q_taken`` (recorded
    before the loop kept it) gets it recomputed from the agent that acted in it, the
    current one, when ``recover_q`` (:func:`thesis_lib.rcnfq.summaries.recover_q_taken`;
    False for recorded data, which no agent of this run drove).
    """
    start = time.perf_counter()
    agent = FittedQ(config.fit_hyperparameters(0))  # lines 2-4: Q, Q̂ = Q
    experience = ExperienceSet()  # line 5: the replay buffer D
    histories, side, side_histories, episode_info = [], {}, {}, []
    new_stages = 0

    def stopping() -> bool:
        return stop_after_stage is not None and new_stages >= stop_after_stage

    transport = None
    try:
        for i in range(config.episodes):  # line 6
            if not folder.has_episode(i):
                if stopping():
                    break
                transport = transport or make_transport(config)
                episode, info = run_episode(agent, transport, config, i, progress)  # lines 7-13
                folder.save_episode(i, episode, info)
                new_stages += 1
            episode, info = folder.episode(i)
            if recover_q and episode.episodes[0].q_taken is None:
                network_ran = config.epsilon_schedule[i] < 1.0
                episode = ExperienceSet([recover_q_taken(episode.episodes[0], agent, network_ran)])
            experience.append(episode)  # line 14: append D~ to D
            episode_info.append(info)
            if i >= config.n_fits():
                continue
            folder.agent_before_fit(i, agent)
            job = folder.fit_job(f"fit_{i}", i, config.fit_hyperparameters(i))
            if not job.done():
                if stopping():
                    break
                new_stages += 1
            loop_fit = fits.submit(job)  # lines 15-24, on Section 8.3.1's batch
            for s in (s for s in side_fits if s.after_episode == i):
                side[s.name] = fits.submit(
                    folder.fit_job(s.name, i, s.hyperparameters, s.max_steps)
                )
            histories.append(fits.result(loop_fit))
            agent = FittedQ.load(job.agent_path, config.device)  # Q_{i+1}: the best parameters
        side_histories = {name: fits.result(future) for name, future in side.items()}
    finally:
        if transport is not None:
            transport.close()
    return OnlineRun(
        config=config,
        experience=experience,
        agent=agent,
        histories=histories,
        side_histories=side_histories,
        episode_info=episode_info,
        wall_time=time.perf_counter() - start,
    )


def run_online(
    config: OnlineConfig,
    checkpoint_dir: str | Path | None = None,
    *,
    side_fits: tuple[SideFit, ...] = (),
    recorded: ExperienceSet | None = None,
    workers: int = 1,
    progress: bool = True,
    stop_after_stage: int | None = None,
    scheduler: Any = None,
) -> OnlineRun:
    """Run Algorithm 3 (:func:`rc_nfq`) on the simulated robot, or replay its fits on
    ``recorded`` episodes (e.g. the thesis's released data: episode i of the data is
    taken as episode i of the run, and no robot runs).

    Args:
        config: episodes, ε schedule, fit presets, replay protocol, transport, seed.
        checkpoint_dir: the run folder (:class:`RunFolder`); a run with the same
            config resumes from it exactly, one with another config is refused.
            None: a temporary folder, removed at the end.
        side_fits: extra fits beside the loop (:class:`SideFit`).
        workers: fits run side by side in this many processes (results do not
            depend on it).
        progress: tqdm bars for the steps and the fits.
        scheduler: run the fits as tasks on a Dask cluster instead of ``workers``
            processes (:func:`thesis_lib.common.dask.connect`: ``"local"``, an
            address or a ``distributed.Client``); the episodes still run here. The run
            folder must be visible at the same path on every worker (a shared folder
            when the workers are on other machines). The results are the same.
        stop_after_stage: stop after this many new episodes and loop fits in
            total, as if the run crashed there (for tests and step-by-step use).
    """
    with contextlib.ExitStack() as stack:
        if checkpoint_dir is None:
            checkpoint_dir = stack.enter_context(tempfile.TemporaryDirectory())
        folder = RunFolder(Path(checkpoint_dir).resolve(), config)
        if recorded is not None:
            config = replace(config, episodes=min(config.episodes, recorded.n_episodes))
            for i in range(config.episodes):
                if not folder.has_episode(i):
                    episode = recorded.episodes[i]
                    folder.save_episode(i, episode, summarize_episode(episode, i, 0.0))
        client = stack.enter_context(connect(scheduler))
        fits = stack.enter_context(FitRunner(workers, progress, client=client))
        return rc_nfq(config, folder, fits, side_fits, progress, stop_after_stage, recorded is None)


def summarize_episode(episode: Episode, index: int, seconds: float) -> dict[str, Any]:
    """The per-episode record of a recorded episode (no reward parts are known)."""
    epsilon = float(episode.epsilon[0]) if episode.epsilon is not None else float("nan")
    return {
        "episode": index + 1,
        "epsilon": epsilon,
        "steps": episode.n_steps,
        "average_reward": float(np.mean(episode.rewards)),
        "total_reward": float(np.sum(episode.rewards, dtype=np.float64)),
        "seconds": seconds,
    }


def evaluate_policy(
    agent: FittedQ | None,
    n_steps: int,
    seed: int,
    epsilon: float = 0.0,
    transport: Literal["inprocess", "zmq"] = "inprocess",
    jpeg_quality: int | None = 90,
) -> dict[str, Any]:
    """Run one episode of ``n_steps`` with ε-greedy ``agent`` (``None``: uniformly random)
    and return its average reward and action counts (no learning)."""
    config = OnlineConfig(
        episodes=1,
        episode_length=n_steps,
        epsilon_schedule=(1.0 if agent is None else epsilon,),
        transport=transport,
        jpeg_quality=jpeg_quality,
        seed=seed,
    )
    transport_ = make_transport(config)
    try:
        episode, info = run_episode(
            agent if agent is not None else FittedQ(config.fit_hyperparameters(0)),
            transport_,
            config,
            0,
            progress=False,
        )
    finally:
        transport_.close()
    info["action_counts"] = np.bincount(episode.actions, minlength=4).tolist()
    return info


def replay_poses(
    config: OnlineConfig, episode_index: int, episode: Episode, steps: int | None = None
) -> np.ndarray:
    """The robot's poses ``(steps + 1, 3)`` (x, y, heading) during the first ``steps``
    steps (default: all) of a recorded episode.

    The loop records frames, actions and rewards, not where the robot was. The world
    is deterministic given the episode's seed and the actions, so this drives a fresh
    in-process robot with the same settings through the same actions. Every replayed
    frame is compared with the recorded one, and a ``ValueError`` says where they part
    (an episode recorded elsewhere, e.g. the thesis's robot, cannot be replayed).
    """
    replay = make_transport(replace(config, episode_length=episode.n_steps, transport="inprocess"))
    try:
        frame = replay.start_episode(episode_seed(config.seed, episode_index))
        poses = [np.array(replay.env.unwrapped.sim.pose(), dtype=np.float64)]
        for t, action in enumerate(episode.actions[:steps]):
            if not np.array_equal(frame, episode.frames[t]):
                raise ValueError(
                    f"episode {episode_index + 1} does not replay: frame {t} differs from the "
                    "recorded one (was it recorded with other settings, or on another robot?)"
                )
            frame, _, info = replay.step(int(action))
            poses.append(np.array(info["pose"], dtype=np.float64))
    finally:
        replay.close()
    return np.asarray(poses, dtype=np.float64)
