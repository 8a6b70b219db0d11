"""Reinforcement learning from the ground up on a toy MDP (Chapter 2, Sections 2.1 and 2.5).

Notebook 00's Part 0 builds, on a problem small enough to solve exactly, every idea that
RC-NFQ (Algorithm 3, Section 4.3, notebook 03) stands on: the return and its recursion,
V^π, Q^π and Q*, the Bellman equations, value iteration, tabular Q-learning with its TD
error, and fitted Q iteration from a dataset gathered by a uniformly random policy.

An MDP here is a :class:`TabularMDP`: arrays ``P[s, a, s']`` and ``R[s, a, s']``, so the
Bellman equations are a few lines of numpy. Two are built in:

- :func:`corridor`, the course's toy problem: six cells in a row, two actions (left,
  right), a goal at the right end, and a chance that a move slips the other way (the
  slip makes the expectation in the Bellman equation do some work).
- :func:`rolling_corridor`, a cart that keeps rolling: its state is (position,
  velocity), and an observation of the position alone hides the velocity, as one frame
  of ``PixelRace-v0`` hides the car's speed. :func:`aliasing_study` shows what that
  does to fitted Q iteration, and that two stacked positions fix it.

Decision (recorded here, as the notebook says): the toy MDPs are plain arrays with a
``reset``/``step`` sampler rather than Gymnasium environments, because the lesson needs
P and R themselves to compute Q* exactly; the sampler's ``step`` returns what
Gymnasium's does except ``truncated`` (a toy episode is cut only by ``max_steps``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

LEFT, RIGHT = 0, 1
"""The corridor's two actions."""
COAST, REVERSE = 0, 1
"""The rolling corridor's two actions: keep rolling, or reverse the velocity."""


@dataclass(frozen=True)
class TabularMDP:
    """A finite MDP of Section 2.1, as arrays (S states, A actions)."""

    transitions: np.ndarray
    """(S, A, S) P(s' | s, a); each ``transitions[s, a]`` sums to 1."""
    rewards: np.ndarray
    """(S, A, S) the reward r_{t+1} paid on the transition s --a--> s'."""
    terminal: np.ndarray
    """(S,) bool: the episode ends on entering this state (its value is 0)."""
    start: np.ndarray
    """(S,) the distribution of s_0."""
    gamma: float
    """The discount factor γ of Section 2.5.1."""
    state_labels: tuple[str, ...]
    """A short name per state, for plots."""
    action_labels: tuple[str, ...]
    """A short name per action, for plots."""

    @property
    def n_states(self) -> int:
        return self.transitions.shape[0]

    @property
    def n_actions(self) -> int:
        return self.transitions.shape[1]

    def reset(self, rng: np.random.Generator) -> int:
        """A start state s_0, drawn from :attr:`start`."""
        return int(rng.choice(self.n_states, p=self.start))

    def step(self, s: int, a: int, rng: np.random.Generator) -> tuple[int, float, bool]:
        """One step from ``s`` with action ``a``: (s', r, terminated)."""
        s_next = int(rng.choice(self.n_states, p=self.transitions[s, a]))
        return s_next, float(self.rewards[s, a, s_next]), bool(self.terminal[s_next])


def corridor(
    n_cells: int = 6,
    slip: float = 0.1,
    step_reward: float = -0.1,
    goal_reward: float = 1.0,
    gamma: float = 0.9,
) -> TabularMDP:
    """The toy MDP of notebook 00's Part 0: cells 0 … n_cells − 1 in a row, the goal in
    the last one (terminal). Action ``LEFT`` or ``RIGHT`` moves one cell that way, except
    that with probability ``slip`` it moves the other way; the walls at cell 0 keep the
    agent in. Entering the goal pays ``goal_reward``, every other step ``step_reward``.
    Every episode starts in cell 0."""
    if not 0.0 <= slip < 0.5:
        raise ValueError(f"slip must be in [0, 0.5) so that a move mostly goes its way, not {slip}")
    goal = n_cells - 1
    P = np.zeros((n_cells, 2, n_cells))
    for s in range(goal):
        left, right = max(s - 1, 0), s + 1
        P[s, LEFT, left] += 1.0 - slip
        P[s, LEFT, right] += slip
        P[s, RIGHT, right] += 1.0 - slip
        P[s, RIGHT, left] += slip
    P[goal, :, goal] = 1.0  # never left: the episode has ended
    R = np.full(P.shape, step_reward)
    R[:, :, goal] = goal_reward
    R[goal] = 0.0
    terminal = np.arange(n_cells) == goal
    start = np.eye(n_cells)[0]
    labels = tuple(f"{s}" for s in range(goal)) + ("goal",)
    return TabularMDP(P, R, terminal, start, gamma, labels, ("left", "right"))


def rolling_corridor(
    n_cells: int = 6, start_cell: int = 2, step_reward: float = -0.1, goal_reward: float = 1.0
) -> TabularMDP:
    """A cart that keeps rolling, for the Markov-property cell of Part 0. Its state is
    (x, v): cell x of a corridor and velocity v = ±1, state id ``2 * x + (v > 0)``. Each
    step ``COAST`` keeps v and ``REVERSE`` flips it, then the cart rolls to x + v; at the
    left wall it bounces (stays in cell 0 with v = +1). The goal is the last cell
    (terminal, either velocity). An episode starts in ``start_cell`` rolling either way
    with probability 1/2. Deterministic; γ = 0.9."""
    n_states = 2 * n_cells
    P = np.zeros((n_states, 2, n_states))
    for x in range(n_cells):
        for v in (-1, 1):
            for a in (COAST, REVERSE):
                P[rolling_state(x, v), a, _roll(x, v if a == COAST else -v, n_cells)] = 1.0
    goal = np.array([s // 2 == n_cells - 1 for s in range(n_states)])
    P[goal] = np.eye(n_states)[goal][:, None, :]
    R = np.where(goal[None, None, :], goal_reward, step_reward) * np.ones(P.shape)
    R[goal] = 0.0
    start = np.zeros(n_states)
    start[[rolling_state(start_cell, -1), rolling_state(start_cell, 1)]] = 0.5
    labels = tuple(f"{x}{'→' if v > 0 else '←'}" for x in range(n_cells) for v in (-1, 1))
    return TabularMDP(P, R, goal, start, 0.9, labels, ("coast", "reverse"))


def rolling_state(x: int, v: int) -> int:
    """The rolling corridor's state id of cell ``x`` and velocity ``v`` (±1)."""
    return 2 * x + int(v > 0)


def _roll(x: int, v: int, n_cells: int) -> int:
    """The state after rolling from cell x with velocity v (a bounce at the left wall;
    the goal, the last cell, absorbs)."""
    if x == n_cells - 1:
        return rolling_state(x, v)
    if x + v < 0:
        return rolling_state(0, 1)
    return rolling_state(x + v, v)


# --------------------------------------------------------------------------- returns


def sample_episode(
    mdp: TabularMDP,
    policy: Callable[[int, np.random.Generator], int],
    rng: np.random.Generator,
    max_steps: int = 200,
) -> dict[str, np.ndarray]:
    """Run ``policy(s, rng) -> a`` from a start state until the goal or ``max_steps``:
    arrays ``s`` (s_0 … s_{T−1}), ``a``, ``r`` (r_1 … r_T), ``s_next``, ``terminated``."""
    steps = []
    s = mdp.reset(rng)
    for _ in range(max_steps):
        a = policy(s, rng)
        s_next, r, terminated = mdp.step(s, a, rng)
        steps.append((s, a, r, s_next, terminated))
        s = s_next
        if terminated:
            break
    columns = zip(*steps, strict=True)
    names = ("s", "a", "r", "s_next", "terminated")
    return {name: np.asarray(column) for name, column in zip(names, columns, strict=True)}


def returns_backward(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t for every step t of an episode whose rewards are r_1 … r_T, by the recursion
    G_t = r_{t+1} + γ G_{t+1} with G_T = 0, computed from the end (Section 2.5.1)."""
    returns = np.zeros(len(rewards))
    g = 0.0
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        returns[t] = g
    return returns


def uniform_policy(s: int, rng: np.random.Generator, n_actions: int = 2) -> int:
    """The uniformly random behaviour policy (ε = 1): any action, whatever the state."""
    return int(rng.integers(n_actions))


# --------------------------------------------------------------------------- Bellman


def bellman_optimality_backup(mdp: TabularMDP, q: np.ndarray) -> np.ndarray:
    """One sweep of the Bellman optimality operator, for every (s, a) at once:
    Q(s, a) ← Σ_{s'} P(s' | s, a) [R(s, a, s') + γ max_{a'} Q(s', a')], where a terminal
    s' contributes no future (its row of ``q`` is never read)."""
    future = np.where(mdp.terminal, 0.0, q.max(axis=1))
    return np.einsum("sap,sap->sa", mdp.transitions, mdp.rewards + mdp.gamma * future)


def value_iteration(
    mdp: TabularMDP, tolerance: float = 1e-12, max_sweeps: int = 10_000
) -> tuple[np.ndarray, list[float]]:
    """Q* by repeating :func:`bellman_optimality_backup` from Q = 0 until a sweep changes
    no entry by more than ``tolerance`` (the operator is a γ-contraction, so it converges
    whenever γ < 1). Returns Q* and each sweep's largest change."""
    q = np.zeros((mdp.n_states, mdp.n_actions))
    changes: list[float] = []
    for _ in range(max_sweeps):
        q_new = bellman_optimality_backup(mdp, q)
        changes.append(float(np.abs(q_new - q).max()))
        q = q_new
        if changes[-1] <= tolerance:
            return q, changes
    raise RuntimeError(f"value iteration did not converge in {max_sweeps} sweeps; is γ < 1?")


def policy_q(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """Q^π exactly, for a policy given as ``policy[s, a]`` = π(a | s): the Bellman
    expectation equation Q = r̄ + γ P_π Q is linear in Q, so it is solved directly."""
    n = mdp.n_states * mdp.n_actions
    expected_reward = np.einsum("sap,sap->sa", mdp.transitions, mdp.rewards).reshape(n)
    alive = np.where(mdp.terminal, 0.0, 1.0)
    # next_pair[(s, a), (s', a')] = P(s' | s, a) π(a' | s'), zero for a terminal s'
    next_pair = np.einsum("sap,p,pb->sapb", mdp.transitions, alive, policy).reshape(n, n)
    q = np.linalg.solve(np.eye(n) - mdp.gamma * next_pair, expected_reward)
    return q.reshape(mdp.n_states, mdp.n_actions)


def greedy_policy(q: np.ndarray) -> np.ndarray:
    """The deterministic policy argmax_a Q(s, a), as ``policy[s, a]`` (ties to the lowest a)."""
    return np.eye(q.shape[1])[q.argmax(axis=1)]


def start_value(mdp: TabularMDP, q: np.ndarray, policy: np.ndarray) -> float:
    """E[G_0] = Σ_s start(s) Σ_a π(a | s) Q(s, a): what an episode earns on average."""
    return float(mdp.start @ (policy * q).sum(axis=1))


# --------------------------------------------------------------------------- Q-learning


def q_learning_update(
    q: np.ndarray,
    s: int,
    a: int,
    r: float,
    s_next: int,
    terminated: bool,
    alpha: float,
    gamma: float,
) -> float:
    """Tabular Q-learning's update (Section 2.5.1): moves Q(s, a) a step α along the TD
    error δ = r + γ max_{a'} Q(s', a') − Q(s, a) (no future after a terminal s');
    updates ``q`` in place and returns δ."""
    target = r if terminated else r + gamma * q[s_next].max()
    delta = target - q[s, a]
    q[s, a] += alpha * delta
    return float(delta)


def epsilon_greedy(q_row: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """A uniformly random action with probability ε, else argmax_a Q(s, a) (ties broken
    at random, so an all-zero table does not always pick action 0)."""
    if rng.random() < epsilon:
        return int(rng.integers(len(q_row)))
    return int(rng.choice(np.flatnonzero(q_row == q_row.max())))


def q_learning(
    mdp: TabularMDP,
    episodes: int,
    alpha: float,
    epsilon: float,
    rng: np.random.Generator,
    update: Callable[..., float] = q_learning_update,
    q_star: np.ndarray | None = None,
    max_steps: int = 200,
) -> tuple[np.ndarray, list[float]]:
    """Tabular Q-learning with ε-greedy exploration, from Q = 0, for ``episodes``
    episodes; ``update`` is :func:`q_learning_update` or a student's own. Returns Q and,
    when ``q_star`` is given, max |Q − Q*| over the non-terminal states after each episode."""
    q = np.zeros((mdp.n_states, mdp.n_actions))
    errors: list[float] = []
    for _ in range(episodes):
        s = mdp.reset(rng)
        for _ in range(max_steps):
            a = epsilon_greedy(q[s], epsilon, rng)
            s_next, r, terminated = mdp.step(s, a, rng)
            update(q, s, a, r, s_next, terminated, alpha, mdp.gamma)
            s = s_next
            if terminated:
                break
        if q_star is not None:
            errors.append(max_error(mdp, q, q_star))
    return q, errors


def max_error(mdp: TabularMDP, q: np.ndarray, q_star: np.ndarray) -> float:
    """max |Q(s, a) − Q*(s, a)| over the non-terminal states (a terminal state's row is
    never used, so it is left out)."""
    return float(np.abs(q - q_star)[~mdp.terminal].max())


# --------------------------------------------------------------------------- fitted Q iteration


def random_dataset(
    mdp: TabularMDP, n_episodes: int, rng: np.random.Generator, max_steps: int = 50
) -> dict[str, np.ndarray]:
    """Transitions (s, a, r, s', terminated) of ``n_episodes`` episodes of the uniformly
    random policy, concatenated: the off-policy data of fitted Q iteration, like the
    thesis's first robot episode (ε = 1, Section 8.3.1)."""

    def behaviour(s: int, g: np.random.Generator) -> int:
        return uniform_policy(s, g, mdp.n_actions)

    episodes = [sample_episode(mdp, behaviour, rng, max_steps) for _ in range(n_episodes)]
    return {key: np.concatenate([e[key] for e in episodes]) for key in episodes[0]}


def one_hot_features(states: np.ndarray, actions: np.ndarray, n_states: int, n_actions: int):
    """(N, n_states · n_actions) features φ(s, a): a 1 in column s · n_actions + a."""
    return np.eye(n_states * n_actions)[np.asarray(states) * n_actions + np.asarray(actions)]


def fitted_q_iteration(
    data: dict[str, np.ndarray], n_states: int, n_actions: int, gamma: float, iterations: int
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Fitted Q iteration (Section 2.5; Algorithm 3's loop with a least-squares
    regressor in place of the CNN): each iteration builds the targets
    y = r + γ max_{a'} Q(s', a') from the CURRENT estimate (bootstrapping; y = r after a
    terminal s'), then fits Q(s, a) = φ(s, a) · w to them by least squares. Returns the
    last Q and the Q of every iteration."""
    features = one_hot_features(data["s"], data["a"], n_states, n_actions)
    fit = np.linalg.pinv(features)  # least squares: weights = pinv(Φ) y, Φ never changes
    alive = 1.0 - data["terminated"].astype(np.float64)
    q = np.zeros((n_states, n_actions))
    history = []
    for _ in range(iterations):
        targets = data["r"] + gamma * alive * q[data["s_next"]].max(axis=1)
        q = (fit @ targets).reshape(n_states, n_actions)
        history.append(q)
    return q, history


# --------------------------------------------------------------------------- the Markov property


def one_frame(n_cells: int = 6) -> np.ndarray:
    """The rolling corridor seen through one frame: observation id = the cell x alone,
    per state id (the velocity is hidden, as one camera frame hides the car's speed)."""
    return np.arange(2 * n_cells) // 2


def two_frames(n_cells: int = 6) -> np.ndarray:
    """The rolling corridor seen through the last two frames (x_{t−1}, x_t), as id
    x_{t−1} · n_cells + x_t, per state id. Every step moves the cart, so x_{t−1} = x − v,
    except after a bounce at the left wall (then x_{t−1} = x = 0); an episode starts
    already rolling, its frame before s_0 being the cell it came from. So two frames
    carry the hidden velocity, and the observation is Markov again."""
    x, v = np.arange(2 * n_cells) // 2, np.where(np.arange(2 * n_cells) % 2 == 1, 1, -1)
    previous = np.where(x - v < 0, x, x - v)
    return previous * n_cells + x


def observed(data: dict[str, np.ndarray], observation: np.ndarray) -> dict[str, np.ndarray]:
    """A dataset of states turned into one of observations (``observation[s]`` per state)."""
    return {**data, "s": observation[data["s"]], "s_next": observation[data["s_next"]]}


def aliasing_study(
    mdp: TabularMDP,
    observations: dict[str, np.ndarray],
    data: dict[str, np.ndarray],
    iterations: int = 60,
) -> dict[str, float]:
    """For each named observation (an id per state), fitted Q iteration on the dataset as
    that observation shows it, then the exact expected return E[G_0] of acting greedily
    on what it sees; plus "optimal", E[G_0] under Q*'s greedy policy."""
    n_ids = {name: int(obs.max()) + 1 for name, obs in observations.items()}
    returns = {}
    for name, obs in observations.items():
        q_seen, _ = fitted_q_iteration(
            observed(data, obs), n_ids[name], mdp.n_actions, mdp.gamma, iterations
        )
        policy = greedy_policy(q_seen[obs])  # the same action in states that look alike
        returns[name] = start_value(mdp, policy_q(mdp, policy), policy)
    q_star, _ = value_iteration(mdp)
    optimal = greedy_policy(q_star)
    returns["optimal"] = start_value(mdp, q_star, optimal)
    return returns
