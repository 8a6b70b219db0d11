"""The online loop of RC-NFQ (Algorithm 3, lines 6-25, Section 4.3) on the robot of Chapter 6.

For each of α_eps episodes: run α_len time steps choosing actions ε-greedily
from the current Q (lines 8-13), record per step the action a, the reward r,
the ε in force and the predicted Q of a greedy action (NaN for a random one, the
2016 ``q_predicted``), append the episode to the replay buffer D (line 14) and
fit Q on all of D (lines 15-24) with the settings Chapter 8 chose for that
batch (Section 8.3.2):

* after episode 1: ``preset("batch1")`` -- 1000 iterations, full batch, η = 1e-3,
  Q̂ every 200 (Figure 8.1);
* after episode 2: ``preset("batch2")`` -- 1650 iterations, full batch,
  η = 2.5e-5, Q̂ every 400 (Figure 8.3, the full-batch result was kept);
* after episode 3: ``preset("batch3")`` -- the same with mini batches (Figure
  8.4, the mini-batch result was kept).

The thesis reports four episodes and three fits (no fit after the last
episode, whose data only enters Tables 8.4 and 8.5); ``fit_after_last`` adds
the fourth fit Algorithm 3 would run.

Two transports behind one interface (:class:`Transport`):

* :class:`InProcessTransport` -- ``gymnasium.make("RobotTrack-v0")`` in this process;
* :class:`ZmqTransport` -- this process is the RC-NFQ *server* of Section 6.3: it
  binds :class:`environment.robot.link.RobotLink` and drives a
  :class:`environment.robot.link.SimulatedRobot` client process over the robot's
  ZeroMQ protocol (the same server code drives a real robot that speaks it).

Both seed episode ``i`` the same way (start pose and motion noise from
:func:`episode_seed`) and, with the default ``jpeg_quality=90``, pass each frame
through the same JPEG round trip, so the two give the same kind of data.

Checkpoints (decisions of this kit): with a ``checkpoint_dir`` the loop writes
each finished episode (kit experience format) and the agent after each episode
and each fit, and a ``progress.json`` last; every fit also checkpoints inside
itself (:meth:`thesis_lib.rcnfq.FittedQ.fit`). A crashed run called again with
the same config resumes at the last finished stage and ends exactly where an
uninterrupted run ends: each episode draws its random actions from its own
generator (:func:`episode_seed`) and each fit seeds torch from the seed and the
fit's number, so no stage depends on RNG state left behind by an earlier one.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch
from tqdm.auto import tqdm

from thesis_lib.data.experience import Episode, ExperienceSet, load_experience, write_experience
from thesis_lib.files import atomic_write_bytes
from thesis_lib.rcnfq import FitHistory, FittedQ, RCNFQHyperparameters, preset, select_action
from thesis_lib.seeding import sub_seed

PROGRESS = "progress.json"
THESIS_FIT_PRESETS = ("batch1", "batch2", "batch3")
"""Section 8.3.2: the settings kept after episodes 1, 2 and 3."""


def episode_seed(seed: int, episode: int) -> int:
    """The seed of episode ``episode`` (0-based): start pose, motion noise, random actions."""
    return sub_seed(seed, episode)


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
    fit_presets: tuple[str, ...] = THESIS_FIT_PRESETS
    """Preset (:data:`thesis_lib.rcnfq.PRESETS`) of the fit after episode k; the last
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
    torch_threads: int | None = None
    """CPU threads for the fits (None: leave torch's setting, which is the core count).
    Results depend on it (floating-point summation order), so pin it (e.g. 1) for data
    that must come out the same on every machine. Speed varies with load: on this busy
    2-core machine 1 thread measured from ~10x faster to ~1.3x slower than 2
    (``benchmarks/rcnfq.py --threads 1,2``). Episodes always run inference with 1 thread (one frame per pass)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "epsilon_schedule", tuple(float(e) for e in self.epsilon_schedule))
        object.__setattr__(self, "fit_presets", tuple(self.fit_presets))
        if len(self.epsilon_schedule) != self.episodes:
            raise ValueError(
                f"epsilon_schedule has {len(self.epsilon_schedule)} entries for "
                f"{self.episodes} episodes; give one ε per episode"
            )
        if self.episode_length < 2:
            raise ValueError(f"episode_length must be at least 2, got {self.episode_length}")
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
        hp = preset(
            name,
            seed=self.seed,
            device=self.device,
            episodes=self.episodes,
            episode_length=self.episode_length,
            epsilon_schedule=self.epsilon_schedule,
            **self.fit_overrides,
        )
        return scaled(hp, self.iteration_scale)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["epsilon_schedule"] = list(self.epsilon_schedule)
        data["fit_presets"] = list(self.fit_presets)
        return data


# ---------------------------------------------------------------------------
# Transports
# ---------------------------------------------------------------------------


class Transport(Protocol):
    """One robot, real or simulated: episodes of (frame, reward, info) steps."""

    def start_episode(self, seed: int) -> np.ndarray:
        """Put the robot at its start; return the first frame s_0 (uint8 64x64)."""

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        """Hold ``action`` for one time step; return (s', r, info)."""

    def end_episode(self) -> None:
        """Stop the robot (it waits while the server fits)."""

    def close(self) -> None: ...


class InProcessTransport:
    """The simulated robot in this process: ``gymnasium.make("RobotTrack-v0")``."""

    def __init__(self, config: OnlineConfig) -> None:
        import gymnasium as gym

        import environment  # noqa: F401 (registers RobotTrack-v0)

        self.env = gym.make(
            "RobotTrack-v0",
            max_episode_steps=config.episode_length,
            rewards=config.rewards,
            jpeg_quality=config.jpeg_quality,
            random_start=config.random_start,
        )

    def start_episode(self, seed: int) -> np.ndarray:
        frame, _ = self.env.reset(seed=seed)
        return frame

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        frame, reward, _, _, info = self.env.step(action)
        return frame, float(reward), info

    def end_episode(self) -> None:
        pass

    def close(self) -> None:
        self.env.close()


class ZmqTransport:
    """This process as the RC-NFQ server of Section 6.3, the simulated robot as its
    client process, over the robot's ZeroMQ protocol (environment/robot/README.md).

    Each episode binds a fresh :class:`RobotLink` on free 127.0.0.1 ports and starts
    a :class:`SimulatedRobot` seeded with the episode's seed; ``end_episode``
    replies "stop" and waits for the robot to exit (a real robot would stay and
    wait). Waits time out after ``step_timeout`` seconds with
    :class:`environment.robot.link.RobotSilentError`.
    """

    def __init__(self, config: OnlineConfig) -> None:
        self.config = config
        self.link = None
        self.robot = None

    def start_episode(self, seed: int) -> np.ndarray:
        from environment.robot.link import RobotLink, SimulatedRobot

        self.end_episode()
        self.link = RobotLink.bind("tcp://127.0.0.1:*", "tcp://127.0.0.1:*")
        self.robot = SimulatedRobot(
            self.link,
            seed=seed,
            rewards=self.config.rewards,
            jpeg_quality=self.config.jpeg_quality,
            random_start=self.config.random_start,
            server_timeout=max(10.0, 2 * self.config.step_timeout),
        ).start()
        first = self.link.next_step(self.config.step_timeout)
        return first.s_prime

    def step(self, action: int) -> tuple[np.ndarray, float, dict[str, Any]]:
        from environment.robot.link import RobotProtocolError

        self.link.send_action(int(action))
        step = self.link.next_step(self.config.step_timeout)
        if step.action != action:
            raise RobotProtocolError(
                f"robot reports action {step.action} at step {step.info['t']}; sent {action}"
            )
        return step.s_prime, float(step.reward), step.info["robot"]

    def end_episode(self) -> None:
        if self.link is not None and self.link._awaiting_reply:
            self.link.send_stop()
        if self.robot is not None:
            try:
                status = self.robot.wait(10.0)
            except subprocess.TimeoutExpired:
                status = None  # close() below terminates it
            self.robot.close()
            if status not in (0, None):
                raise RuntimeError(f"simulated robot exited with status {status} after the episode")
        if self.link is not None:
            self.link.close()
        self.link, self.robot = None, None

    def close(self) -> None:
        if self.robot is not None:
            self.robot.close()
        if self.link is not None:
            self.link.close()
        self.link, self.robot = None, None


def make_transport(config: OnlineConfig) -> Transport:
    return InProcessTransport(config) if config.transport == "inprocess" else ZmqTransport(config)


# ---------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------


@dataclass
class OnlineRun:
    """What the online loop produced: D, the agent, and the per-episode records.

    ``experience.episodes[i]`` carries a, r, ε and q_predicted of episode i;
    ``histories[k]`` is the fit after episode k; ``episode_info[i]`` holds the
    reward parts, bumper steps and wall time of episode i.
    """

    config: OnlineConfig
    experience: ExperienceSet
    agent: FittedQ
    histories: list[FitHistory]
    episode_info: list[dict[str, Any]]
    wall_time: float = 0.0
    checkpoint_dir: Path | None = None

    def rewards_per_episode(self) -> list[np.ndarray]:
        return [e.rewards for e in self.experience.episodes]

    def actions_per_episode(self) -> list[np.ndarray]:
        return [e.actions for e in self.experience.episodes]

    def q_predicted_per_episode(self) -> list[np.ndarray]:
        return [e.q_predicted for e in self.experience.episodes]

    def agent_before_fit(self, k: int) -> FittedQ:
        """The agent as it was before the fit after episode ``k`` (needs a checkpoint_dir),
        e.g. to fit the same data with other settings (Figures 8.2-8.4)."""
        if self.checkpoint_dir is None:
            raise ValueError("agent_before_fit needs a run made with a checkpoint_dir")
        return FittedQ.load(self.checkpoint_dir / f"agent_after_episode_{k}.pt", self.config.device)


def _stages(config: OnlineConfig) -> list[tuple[str, int]]:
    out = []
    for i in range(config.episodes):
        out.append(("episode", i))
        if i < config.n_fits():
            out.append(("fit", i))
    return out


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())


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
    parts = {"markers": 0.0, "bumper": 0.0, "reverse": 0.0}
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


def run_online(
    config: OnlineConfig,
    checkpoint_dir: str | Path | None = None,
    *,
    progress: bool = True,
    stop_after_stage: int | None = None,
) -> OnlineRun:
    """Run the online loop of Algorithm 3 (lines 6-25) on the simulated robot.

    Args:
        config: episodes, ε schedule, fit presets, transport, seed (:class:`OnlineConfig`).
        checkpoint_dir: if given, each finished episode and fit is checkpointed
            there and a run with the same config resumes from it exactly; a
            directory made with another config is refused.
        progress: tqdm bars for the steps and the fits.
        stop_after_stage: stop after this many stages (episode, fit, episode, ...)
            in total, as if the run crashed there (for tests and step-by-step use).
    """
    stages = _stages(config)
    ckpt = Path(checkpoint_dir) if checkpoint_dir is not None else None
    done: list[dict[str, Any]] = []
    agent_file: str | None = None
    if ckpt is not None:
        ckpt.mkdir(parents=True, exist_ok=True)
        progress_path = ckpt / PROGRESS
        if progress_path.exists():
            state = json.loads(progress_path.read_text())
            if state["config"] != config.to_dict():
                raise ValueError(
                    f"{ckpt} holds a run with another config:\n  {state['config']}\n"
                    f"  not {config.to_dict()}\ndelete it or choose another checkpoint_dir"
                )
            done, agent_file = state["done"], state["agent"]

    agent = FittedQ(config.fit_hyperparameters(0))
    if agent_file is not None:
        agent = FittedQ.load(ckpt / agent_file, config.device)
    experience = ExperienceSet()
    episode_info: list[dict[str, Any]] = []
    for entry in done:
        if entry["stage"] == "episode":
            loaded = load_experience(ckpt / entry["dir"])
            experience.append(loaded)
            episode_info.append(entry["info"])

    wall = sum(entry.get("seconds", 0.0) for entry in done)
    transport = None
    try:
        for number, (kind, k) in enumerate(stages):
            if number < len(done):
                continue
            if stop_after_stage is not None and number >= stop_after_stage:
                break
            start = time.perf_counter()
            if kind == "episode":
                if transport is None:
                    transport = make_transport(config)
                episode, info = run_episode(agent, transport, config, k, progress)
                experience.append(episode)
                episode_info.append(info)
                entry = {"stage": kind, "index": k, "info": info}
                if ckpt is not None:
                    entry["dir"] = f"episode_{k:03d}"
                    write_experience(
                        ExperienceSet([episode]),
                        ckpt / entry["dir"],
                        generator=f"rcnfq_online episode {k + 1}",
                        seed=config.seed,
                        overwrite=True,
                    )
                    agent_name = f"agent_after_episode_{k}.pt"
            else:
                torch.manual_seed(episode_seed(config.seed, 1000 + k))
                threads = torch.get_num_threads()
                torch.set_num_threads(config.torch_threads or threads)
                try:
                    agent.fit(
                        experience,
                        hyperparameters=config.fit_hyperparameters(k),
                        checkpoint_dir=ckpt / f"fit_{k}" if ckpt is not None else None,
                        progress=progress,
                    )
                finally:
                    torch.set_num_threads(threads)
                entry = {"stage": kind, "index": k}
                agent_name = f"agent_after_fit_{k}.pt"
            entry["seconds"] = time.perf_counter() - start
            wall += entry["seconds"]
            done.append(entry)
            if ckpt is not None:
                agent.save(ckpt / agent_name)
                _write_json(
                    ckpt / PROGRESS, {"config": config.to_dict(), "done": done, "agent": agent_name}
                )
                if kind == "fit":
                    shutil.rmtree(ckpt / f"fit_{k}", ignore_errors=True)
    finally:
        if transport is not None:
            transport.close()
    return OnlineRun(
        config=config,
        experience=experience,
        agent=agent,
        histories=list(agent.histories),
        episode_info=episode_info,
        wall_time=wall,
        checkpoint_dir=ckpt,
    )


def refit_offline(
    experience: ExperienceSet, config: OnlineConfig, progress: bool = True
) -> tuple[list[FittedQ], list[FitHistory]]:
    """Algorithm 3's fits (lines 15-24) replayed on recorded episodes, e.g. the thesis's
    released data: fit k runs on episodes 0..k with ``config.fit_hyperparameters(k)``,
    starting from the result of fit k - 1. Returns the agent *before* each fit (copies,
    to fit the same data with other settings) and each fit's history."""
    import copy

    agent = FittedQ(config.fit_hyperparameters(0))
    before, histories = [], []
    n_fits = min(config.n_fits(), experience.n_episodes)
    for k in range(n_fits):
        before.append(copy.deepcopy(agent))
        torch.manual_seed(episode_seed(config.seed, 1000 + k))
        histories.append(
            agent.fit(
                first_episodes(experience, k + 1),
                hyperparameters=config.fit_hyperparameters(k),
                progress=progress,
            )
        )
    return before, histories


def first_episodes(
    experience: ExperienceSet, n_episodes: int, max_steps: int | None = None
) -> ExperienceSet:
    """Episodes 0..n_episodes-1 of ``experience`` (the replay buffer D after that many
    episodes), each cut to its first ``max_steps`` steps if given (a small subset for
    quick sweeps; the validation split stays the last 10% of the result)."""
    episodes = experience.episodes[:n_episodes]
    if max_steps is not None:
        episodes = [
            Episode(
                frames=e.frames[: max_steps + 1],
                actions=e.actions[:max_steps],
                rewards=e.rewards[:max_steps],
                epsilon=None if e.epsilon is None else e.epsilon[:max_steps],
                q_predicted=None if e.q_predicted is None else e.q_predicted[:max_steps],
                source=e.source,
            )
            for e in episodes
        ]
    return ExperienceSet(episodes, pixel_scaling=experience.pixel_scaling)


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


__all__ = [
    "THESIS_FIT_PRESETS",
    "InProcessTransport",
    "OnlineConfig",
    "OnlineRun",
    "Transport",
    "ZmqTransport",
    "episode_seed",
    "evaluate_policy",
    "first_episodes",
    "make_transport",
    "refit_offline",
    "run_episode",
    "run_online",
    "scaled",
]
