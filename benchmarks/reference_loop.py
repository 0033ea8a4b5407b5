"""The robot-paths step as a plain per-robot Python loop: the benchmark's side-by-side reference.

This is the step of ``robot-paths-v0`` (its docstring) written the way most research code
for multi-robot path planning is written: every robot is a node id in a Python list, the
batch and the robots are walked one at a time, and congestion is counted with a dictionary
of node occupancy. :mod:`benchmarks.throughput` times it beside the jitted JAX step on the
same network in the same process and reports the ratio.

It works on node ids (its natural state); the JAX environment works on each robot's local
index into its reachable nodes. :func:`to_nodes` converts, and :func:`check_against_jax`
checks once that both give the same next nodes, rewards and terminal flags along random
episodes (the benchmark runs it before it times anything).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.envs.robot_paths import RobotPaths

__all__ = ["LoopRobotPaths", "LoopTiming", "check_against_jax", "time_loop", "to_nodes"]


class LoopRobotPaths:
    """The robot-paths dynamics of an environment as plain Python lists and loops.

    Args:
        env: the :class:`~netmorl.envs.RobotPaths` whose road network, objectives and hover
            cost to use (only its road network is read, never its JAX tables).
    """

    def __init__(self, env: RobotPaths) -> None:
        road = env.road
        self.out_edges: list[list[int]] = [
            [int(v) for v in row if v >= 0] for row in road.out_edges
        ]
        self.edge_length: list[list[float]] = [
            [float(length) for v, length in zip(row, lengths, strict=True) if v >= 0]
            for row, lengths in zip(road.out_edges, road.edge_length, strict=True)
        ]
        self.is_goal: list[bool] = [bool(g) for g in road.last_layer]
        self.hover_cost = float(env.hover_cost)
        self.objectives = tuple(env.spec.objectives)
        self.num_objectives = len(self.objectives)

    def step_one(self, nodes: list[int], actions: list[int]) -> tuple[list[int], list[list[float]]]:
        """One step of one episode.

        Args:
            nodes: ``[n]`` node id of each robot.
            actions: ``[n]`` action of each robot (``d`` takes out-edge d, anything without
                such an edge stays).

        Returns:
            ``(next nodes [n], rewards [n][M])`` in the environment's objective order.
        """
        next_nodes: list[int] = []
        energy: list[float] = []
        for node, action in zip(nodes, actions, strict=True):
            targets = self.out_edges[node]
            if action < len(targets):
                next_nodes.append(targets[action])
                energy.append(self.edge_length[node][action])
            else:
                next_nodes.append(node)
                energy.append(self.hover_cost)
        occupancy: dict[int, int] = {}
        for node in next_nodes:
            occupancy[node] = occupancy.get(node, 0) + 1
        rewards: list[list[float]] = []
        for i, node in enumerate(nodes):
            if self.is_goal[node]:  # already done: all rewards are zero
                rewards.append([0.0] * self.num_objectives)
                continue
            end = next_nodes[i]
            values = {
                "time": -1.0,
                "congestion": 0.0 if self.is_goal[end] else -float(occupancy[end] - 1),
                "energy": -energy[i],
            }
            rewards.append([values[name] for name in self.objectives])
        return next_nodes, rewards

    def step(
        self, nodes: list[list[int]], actions: list[list[int]]
    ) -> tuple[list[list[int]], list[list[list[float]]], list[list[bool]]]:
        """One step of a batch: ``[B][n]`` nodes and actions → next nodes, rewards
        ``[B][n][M]`` and terminal flags ``[B][n]``."""
        next_nodes, rewards, done = [], [], []
        for row_nodes, row_actions in zip(nodes, actions, strict=True):
            nxt, rew = self.step_one(row_nodes, row_actions)
            next_nodes.append(nxt)
            rewards.append(rew)
            done.append([self.is_goal[v] for v in nxt])
        return next_nodes, rewards, done


def to_nodes(env: RobotPaths, states: np.ndarray) -> np.ndarray:
    """Local states ``[..., n]`` of the JAX environment → node ids ``[..., n]``."""
    return env.node_of[env.start_of, np.asarray(states)]


def check_against_jax(env: RobotPaths, batch_size: int = 3, seed: int = 0) -> int:
    """Run random-action episodes through the loop and the jitted JAX step side by side.

    Actions are drawn uniformly from all ``A`` actions (so robots also try edges they lack)
    for the full horizon; next nodes, rewards and terminal flags must be equal at every step.

    Returns:
        The number of agent-steps compared.

    Raises:
        AssertionError: naming the first step where they differ.
    """
    loop = LoopRobotPaths(env)
    rng = np.random.default_rng(seed)
    shape = (batch_size, env.spec.n)
    state = env.reset(jax.random.key(seed), batch_size)
    nodes = to_nodes(env, np.asarray(state.states)).tolist()
    step = jax.jit(env.step)
    for t in range(env.spec.horizon):
        actions = rng.integers(0, env.spec.num_actions, size=shape)
        state, rewards, done = step(jax.random.key(t), state, jnp.asarray(actions, jnp.int32))
        nodes, loop_rewards, loop_done = loop.step(nodes, actions.tolist())
        where = f"step {t} of {env!r}"
        if not np.array_equal(to_nodes(env, np.asarray(state.states)), np.asarray(nodes)):
            raise AssertionError(f"next nodes differ at {where}")
        if not np.array_equal(np.asarray(rewards), np.asarray(loop_rewards, np.float32)):
            raise AssertionError(f"rewards differ at {where}")
        if not np.array_equal(np.asarray(done), np.asarray(loop_done)):
            raise AssertionError(f"terminal flags differ at {where}")
    return batch_size * env.spec.n * env.spec.horizon


@dataclass(frozen=True)
class LoopTiming:
    """Timing of the loop step.

    Attributes:
        agent_steps_per_s: robots stepped per second.
        agent_steps: robots stepped in the timed window.
        seconds: length of the timed window.
    """

    agent_steps_per_s: float
    agent_steps: int
    seconds: float


def time_loop(env: RobotPaths, batch_size: int, budget_s: float, seed: int = 0) -> LoopTiming:
    """Time the loop on random-action episodes of ``batch_size`` rows.

    The unit of work is one row-step (one episode, one time step, all n robots); row-steps
    run in batch order, episodes restart from the start nodes after ``H`` steps and replay
    the same actions, until ``budget_s`` seconds have passed (at least one row-step: at large
    n a few steps are all the budget allows). The actions are drawn before the clock starts.
    """
    loop = LoopRobotPaths(env)
    n, horizon = env.spec.n, env.spec.horizon
    start_nodes = to_nodes(env, np.zeros(n, np.int64)).tolist()
    # No more actions than the budget can use at ~3·10^6 robot updates per second (well
    # above what the loop reaches): drawing them is not free at 10^5 robots.
    rows = max(1, min(batch_size * horizon, int(3e6 * budget_s) // n + 1))
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, env.spec.num_actions, size=(rows, n)).tolist()
    nodes = [list(start_nodes) for _ in range(batch_size)]
    done = 0
    started = time.perf_counter()
    while True:
        b, t = done % batch_size, (done // batch_size) % horizon
        if t == 0:
            nodes[b] = list(start_nodes)
        nodes[b], _ = loop.step_one(nodes[b], actions[done % rows])
        done += 1
        seconds = time.perf_counter() - started
        if seconds >= budget_s:
            return LoopTiming(done * n / seconds, done * n, seconds)
