"""``robot-paths-v0``: multi-robot path planning on a layered road network.

The environment of the study that GT-MOAC comes from (docs/method.md, section 5).

**Road network.** A layered DAG with layer sizes ``l_1-…-l_K`` given as a string such as
``"3-3-2"`` or ``"5-5-5-3"``. Node ``p`` of layer ``k`` (0-based) has id
``Σ_{k'<k} l_{k'} + p`` and position ``(x, y) = (k, p − (l_k − 1)/2)``. There is an edge from
``(k, p)`` to ``(k+1, q)`` iff ``|y_p − y_q| ≤ 1``; out-edges are ordered by target id and an
edge has length ``sqrt(1 + Δy²)``.

**Agents.** ``robots_per_start`` robots (default 2) on every first-layer node: robot ``r``
starts at first-layer node ``r // robots_per_start``. ``3-3-2`` has 6 robots, ``5-5-5-3`` 10.

**Interaction graph.** Robots ``i`` and ``j`` are adjacent iff the indices of their start nodes
differ by at most 1.

**Local state.** The robot's node. Internally a robot's state is the index of its node in the
sorted list of nodes it can reach from its start (``node_of``), so per-robot tables stay small
on wide networks; the PettingZoo view observes the node id itself (``Discrete(num_nodes)``).

**Actions.** ``0..D−1`` take out-edge ``d`` (``D`` = largest out-degree); ``D`` stays. An
action with no such edge also stays. Moves are deterministic. ``step`` refuses an action
outside ``0..D`` on concrete arrays; inside ``jit`` such an action stays too
(``idle_action = D``).

**Termination.** A robot in the last layer is done; that state is absorbing.

**Rewards** of robot ``i`` at step ``t`` (all zero if it was already done at ``t``), in this
order (a subset may be chosen with ``objectives``):

1. ``time``: −1 per step on the road;
2. ``congestion``: −(number of other robots at the node where ``i`` ends the step), counted only
   when that node is not in the last layer;
3. ``energy``: −(length of the edge taken), or −``hover_cost`` when the robot stays.

**Arguments.** Declared once in :class:`RobotPathsArguments` (type, default and meaning of each;
``netmorl envs robot-paths-v0`` lists them).

**Version.** ``v0``: first release.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import graphs
from netmorl.config import documented
from netmorl.envs import arguments
from netmorl.envs.base import (
    EnvSpec,
    EnvState,
    FactorisedEvaluator,
    NetworkedEnv,
    broadcast_gamma,
)
from netmorl.envs.road_network import RoadNetwork, parse_layers

__all__ = [
    "OBJECTIVES",
    "RoadNetwork",
    "RobotPaths",
    "RobotPathsArguments",
    "RobotPathsObjective",
    "parse_layers",
]

#: An objective's name; :data:`OBJECTIVES` in the documented order.
Objective = Literal["time", "congestion", "energy"]
OBJECTIVES: tuple[str, ...] = typing.get_args(Objective)

#: Largest robot-index window for which congestion is counted by shifted comparisons; wider
#: windows (narrow, converging networks) use one scatter-add over the nodes instead.
_MAX_SHIFT_WINDOW = 16


@dataclass(frozen=True)
class RobotPathsArguments:
    """The arguments of ``robot-paths-v0``."""

    network: str = documented("3-3-2", "Layer sizes joined by dashes ('3-3-2', '5-5-5-3').")
    robots_per_start: int = documented(2, "Robots on every first-layer node.")
    objectives: Objective | tuple[Objective, ...] | None = documented(
        None, "The objectives kept, in the documented order (None: all three).")
    hover_cost: float = documented(0.5, "Energy cost of staying (>= 0).")
    horizon: int | None = documented(None, "Steps per episode (None: 5·(K−1)).")
    gamma: float | tuple[float, ...] = documented(
        0.9, "Discount: a scalar or one per objective.")


class RobotPaths(NetworkedEnv):
    __doc__ = __doc__

    env_id = "robot-paths-v0"

    Arguments = RobotPathsArguments

    def __init__(self, **kwargs: Any) -> None:
        """Build the environment from keyword arguments (:class:`RobotPathsArguments`)."""
        args = arguments.check(RobotPathsArguments, kwargs, self.env_id)
        network, robots_per_start, hover_cost = args.network, args.robots_per_start, args.hover_cost
        horizon, gamma = args.horizon, args.gamma
        layers = parse_layers(network)
        if not _is_integer(robots_per_start) or robots_per_start < 1:
            raise ValueError(
                f"robots_per_start must be a positive integer, got {robots_per_start!r}"
            )
        chosen: tuple[str, ...] = (
            OBJECTIVES if args.objectives is None
            else (args.objectives,) if isinstance(args.objectives, str)  # a name, not letters
            else tuple(args.objectives)
        )
        if not chosen:
            raise ValueError(f"objectives [] is empty; choose a non-empty subset of "
                             f"{list(OBJECTIVES)}")
        if len(set(chosen)) != len(chosen):
            raise ValueError(f"objectives {list(chosen)!r} name one objective twice")
        # Keep the documented order whatever order the user gave.
        objectives = tuple(o for o in OBJECTIVES if o in chosen)
        if (
            isinstance(hover_cost, bool)
            or not isinstance(hover_cost, (int, float, np.integer, np.floating))
            or not np.isfinite(hover_cost)
            or hover_cost < 0
        ):
            raise ValueError(f"hover_cost must be a finite number >= 0, got {hover_cost!r}")
        horizon = 5 * (len(layers) - 1) if horizon is None else horizon
        if not _is_integer(horizon) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")

        self.road = road = RoadNetwork(layers)
        #: The stay action ``D``: what an out-of-range action means inside ``jit``.
        self.idle_action = road.max_out_degree
        num_starts = layers[0]
        n = num_starts * int(robots_per_start)
        self.robots_per_start = int(robots_per_start)
        self.hover_cost = float(hover_cost)
        #: ``[n]`` start node (= first-layer index) of each robot; also its group index.
        self.start_of = np.arange(n) // self.robots_per_start

        # Per start node ("group"): the reachable nodes and the local tables over them.
        lo, hi = road.reachable_intervals()
        per_layer = np.maximum(hi - lo + 1, 0)  # [groups, K]
        counts = per_layer.sum(axis=1)
        num_states = int(counts.max())
        num_actions = road.max_out_degree + 1
        local = np.arange(num_states)
        valid = local[None, :] < counts[:, None]  # [groups, S]
        node_of = np.repeat(np.arange(num_starts)[:, None], num_states, axis=1)  # padding: start
        offset = np.cumsum(per_layer, axis=1) - per_layer
        groups = np.arange(num_starts)
        for k in range(len(layers)):
            for r in range(int(per_layer[:, k].max(initial=0))):
                has = r < per_layer[:, k]
                node_of[groups[has], offset[has, k] + r] = road.layer_start[k] + lo[has, k] + r
        # Local index of a target node: its rank in the group's sorted reachable list, found
        # by one searchsorted over the keys group * num_nodes + node (sorted row by row).
        keys = (np.arange(num_starts)[:, None] * road.num_nodes + node_of)[valid]
        row_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        targets = road.out_edges[node_of]  # [groups, S, D]
        has_edge = (targets >= 0) & valid[..., None]
        target_keys = np.arange(num_starts)[:, None, None] * road.num_nodes + targets
        target_local = np.searchsorted(keys, target_keys) - row_start[:, None, None]
        stay = np.broadcast_to(local[None, :, None], targets.shape)
        next_local = np.concatenate(
            [np.where(has_edge, target_local, stay), local[None, :, None].repeat(num_starts, 0)],
            axis=2,
        ).astype(np.int32)
        move_cost = np.full((num_starts, num_states, num_actions), self.hover_cost, np.float32)
        move_cost[..., :-1] = np.where(has_edge, road.edge_length[node_of], self.hover_cost)
        #: ``[groups, S]`` node id of each local state of a start group.
        self.node_of = node_of = node_of.astype(np.int32)
        #: ``[groups, S, A]`` next local state (int32); ``[groups, S, A]`` energy cost of the
        #: action (float32, as the step computes it).
        self.next_local = next_local
        self.move_cost = move_cost
        #: ``[groups, S]`` local state lies in the last layer.
        self.done_local = road.last_layer[node_of]
        self.state_counts = counts[self.start_of]

        graph = graphs.from_edges(n, _start_adjacent_pairs(self.start_of))
        spec = EnvSpec(
            n=n,
            graph=graph,
            num_states=num_states,
            num_actions=num_actions,
            objectives=objectives,
            horizon=int(horizon),
            gamma=broadcast_gamma(gamma, len(objectives)),
            state_counts=self.state_counts,
        )
        super().__init__(
            spec,
            network=network,
            robots_per_start=self.robots_per_start,
            objectives=list(objectives),
            hover_cost=self.hover_cost,
            horizon=int(horizon),
            gamma=spec.gamma.tolist(),
        )
        self._objective_index = np.array([OBJECTIVES.index(o) for o in objectives])
        if num_starts * num_states * num_actions >= 2**31:
            raise ValueError(
                f"network {network!r} needs {num_starts * num_states * num_actions} table "
                "entries, more than int32 indices address"
            )
        # The fast step's tables, flattened for 1-D gathers with one shared index (see "the
        # fast step" below); :meth:`arrays` hands them to jitted code as arguments.
        #: ``[n]`` ``g_i·S``, the first flat row of robot i's group.
        self._group_base = jnp.asarray(self.start_of * num_states, jnp.int32)
        #: ``[G·S·A]`` next local state and energy cost at ``(g·S + s)·A + a``.
        self._next_flat = jnp.asarray(next_local.reshape(-1), jnp.int32)
        self._cost_flat = jnp.asarray(move_cost.reshape(-1), jnp.float32)
        #: ``[G·S]`` node id and last-layer flag of local state s of group g, at ``g·S + s``.
        self._node_flat = jnp.asarray(node_of.reshape(-1), jnp.int32)
        self._done_flat = jnp.asarray(self.done_local.reshape(-1))
        #: ``[num_nodes]`` True where congestion is counted (every layer but the last).
        self._counted = jnp.asarray(~road.last_layer)
        #: static robot-index window of the congestion count (or None: a scatter-add).
        self._window = _congestion_window(self)

    # ---- the model -----------------------------------------------------------------------
    def initial_distribution(self) -> np.ndarray:
        rho = np.zeros((self.spec.n, self.spec.num_states))
        rho[:, 0] = 1.0  # local state 0 is the start node (the only reachable first-layer node)
        return rho

    def reset(self, key: jax.Array, batch_size: int) -> EnvState:
        del key  # the start is deterministic
        shape = (batch_size, self.spec.n)
        return EnvState(jnp.zeros(shape, jnp.int32), jnp.zeros(batch_size, jnp.int32))

    def next_states(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        """Deterministic move: ``[..., n]`` states and actions → ``[..., n]`` next states."""
        return self._next_flat[self._sa_index(states, actions)]

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        return jax.nn.one_hot(self.next_states(states, actions), self.spec.num_states)

    def terminal(self, states: jax.Array) -> jax.Array:
        return self._done_flat[self._group_base + states]

    def observation(self, states: jax.Array) -> jax.Array:
        return self._node_flat[self._group_base + states]

    @property
    def num_observations(self) -> int:
        return self.road.num_nodes

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        node = self._node_flat[self._group_base + next_states]
        return self._rewards(states, self._sa_index(states, actions), node)

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        del key  # deterministic moves
        sa = self._sa_index(state.states, actions)
        nxt = self._next_flat[sa]
        at_next = self._group_base + nxt
        rewards = self._rewards(state.states, sa, self._node_flat[at_next])
        return EnvState(nxt, state.t + 1), rewards, self._done_flat[at_next]

    # ---- the fast step ---------------------------------------------------------------------
    # Profiled at 10^4 robots, B = 8, in a scan over H (2-core CPU, CPU time): the first form
    # (3-index gathers, a vmapped scatter-add of the robots into [B, num_nodes] counts,
    # rewards stacked from computed columns) cost ~39 ns per agent-step, most of it in
    # gathers whose three index arrays were first interleaved into [B, n, 3], in the batched
    # scatter, and in one output fusion that recomputed every reward column per element.
    # Flat 1-D tables with one shared index, a windowed count of the robots at a node and
    # slot-wise writes of the columns: ~21 ns. See benchmarks/README.md.
    def _sa_index(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        """``[..., n]`` flat table index ``(g_i·S + s_i)·A + a_i`` of each robot."""
        return (self._group_base + states) * self.spec.num_actions + actions

    def _rewards(self, states: jax.Array, sa: jax.Array, node: jax.Array) -> jax.Array:
        """Reward vectors (module docstring) from the flat index and the end nodes.

        Args:
            states: ``[..., n]`` local states before the step.
            sa: ``[..., n]`` flat index of :meth:`_sa_index`.
            node: ``[..., n]`` node id where each robot ends the step.

        Returns:
            ``[..., n, M]`` float32 rewards.
        """
        active = ~self._done_flat[self._group_base + states]
        costs = []  # the cost of each objective, >= 0; the reward is its negative
        for name in self.spec.objectives:
            if name == "time":
                cost = jnp.ones(node.shape, jnp.float32)
            elif name == "congestion":
                others = _others_at_node(node, self._window, self.road.num_nodes)
                cost = jnp.where(self._counted[node], others, 0).astype(jnp.float32)
            else:
                cost = self._cost_flat[sa]
            costs.append(cost)
        # Each column is written into its slot of the last axis rather than stacked: a stack
        # of computed columns compiles (XLA, CPU) to one loop that evaluates every column's
        # gathers and compares for every output element, 1.9x slower for the whole step.
        total = jnp.zeros(node.shape + (len(costs),), jnp.float32)
        for m, cost in enumerate(costs):
            total = total.at[..., m].set(cost)
        return jnp.where(active[..., None], -total, 0.0)  # all zero once a robot is done

    # ---- exact evaluation ----------------------------------------------------------------
    def exact_evaluator(self) -> FactorisedEvaluator:
        """Per-robot marginals forward in time (docs/method.md eq. (E.3)): robots move
        independently given their own actions and the policy is a product, so each robot's
        marginal over its local states propagates on its own and the pairwise congestion
        terms are products of marginals. O(H · n · S · A) per evaluation."""
        spec, group = self.spec, self.start_of
        with jax.enable_x64(True):
            tables = {
                # [n, S]: initial marginal of each robot.
                "mu0": jnp.asarray(self.initial_distribution(), jnp.float64),
                # [n, S, A]: flat index i·S + s' of the deterministic next local state.
                "next_flat": jnp.asarray(
                    self.next_local[group] + spec.num_states * np.arange(spec.n)[:, None, None],
                    jnp.int32,
                ),
                # [n, S, A]: energy cost, rounded to float32 as reward() returns it.
                "move_cost": jnp.asarray(self.move_cost[group].astype(np.float32), jnp.float64),
                # [n, S]: 1 where the robot is still on the road (rewards are zero once done).
                "active": jnp.asarray(~self.done_local[group], jnp.float64),
                # [n, S]: road node of each local state (padding states carry zero mass).
                "node": jnp.asarray(self.node_of[group], jnp.int32),
                # [n, S]: 1 where that node counts for congestion (not the goal layer).
                "counted": jnp.asarray(~self.road.last_layer[self.node_of[group]], jnp.float64),
                "gamma": jnp.asarray(spec.gamma, jnp.float64),
            }
        columns = tuple(OBJECTIVES.index(o) for o in spec.objectives)
        return FactorisedEvaluator(
            RobotPathsObjective(spec.horizon, self.road.num_nodes, columns), tables)

    # ---- rendering -----------------------------------------------------------------------
    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        from netmorl.envs.render import render_robot_paths

        return render_robot_paths(self, states)

    def reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low [M], high [M])`` per step: time ``[−1, 0]``, congestion ``[−(n−1), 0]``,
        energy ``[−(largest edge length or hover cost), 0]``."""
        worst = {"time": 1.0, "congestion": float(self.spec.n - 1),
                 "energy": float(np.max(self.move_cost))}
        low = np.array([-worst[o] for o in self.spec.objectives])
        return low, np.zeros(self.spec.num_objectives)

    def describe(self) -> dict[str, Any]:
        """A short summary (layers, nodes, edges, robots, S, A) for listings."""
        return {
            "layers": self.road.layers,
            "nodes": self.road.num_nodes,
            "edges": len(self.road.edge_list()),
            "robots": self.spec.n,
            "local_states": self.spec.num_states,
            "actions": self.spec.num_actions,
        }


def _is_integer(value: Any) -> bool:
    """An integer, and not a bool (which Python counts as one)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _congestion_window(env: RobotPaths) -> int | None:
    """Largest index distance ``|i − j|`` of two robots that can end a step at the same
    counted (not last-layer) node, or None when it exceeds ``_MAX_SHIFT_WINDOW``.

    Robots are numbered by start node and a node is reached only from an interval of start
    nodes, so robots that can meet lie within this window of each other: counting matches
    among the ``2·window`` nearest robot indices is exact.
    """
    groups, num_states = env.node_of.shape
    counts = env.state_counts[:: env.robots_per_start]  # [groups] reachable nodes per group
    valid = np.arange(num_states)[None, :] < counts[:, None]
    nodes = env.node_of[valid]
    group = np.repeat(np.arange(groups), counts)
    keep = ~env.road.last_layer[nodes]
    nodes, group = nodes[keep], group[keep]
    if nodes.size == 0:
        return 0
    lowest = np.full(env.road.num_nodes, groups)
    highest = np.full(env.road.num_nodes, -1)
    np.minimum.at(lowest, nodes, group)
    np.maximum.at(highest, nodes, group)
    reached = highest >= 0
    spread = (highest - lowest)[reached].max() * env.robots_per_start + env.robots_per_start - 1
    window = min(int(spread), env.spec.n - 1)
    return window if window <= _MAX_SHIFT_WINDOW else None


def _others_at_node(node: jax.Array, window: int | None, num_nodes: int) -> jax.Array:
    """``[..., n]`` int32: number of *other* robots ending at the same node as each robot.

    With a window (:func:`_congestion_window`) it compares each robot with the robots within
    ``window`` indices of it, ``2·window`` fused vector compares; otherwise one scatter-add of
    every robot into flat ``[rows · num_nodes]`` counts and a gather back.

    Args:
        node: ``[..., n]`` node ids.
        window: static comparison window, or None for the scatter-add.
        num_nodes: number of nodes of the road network.
    """
    n = node.shape[-1]
    if window is not None:
        edge = [(0, 0)] * (node.ndim - 1) + [(window, window)]
        padded = jnp.pad(node, edge, constant_values=-1)  # -1 matches no node
        count = jnp.zeros(node.shape, jnp.int32)
        for offset in range(-window, window + 1):
            if offset != 0:
                count = count + (padded[..., window + offset : window + offset + n] == node)
        return count
    rows = node.reshape(-1, n)
    keys = (rows + num_nodes * jnp.arange(rows.shape[0], dtype=jnp.int32)[:, None]).reshape(-1)
    counts = jnp.zeros(rows.shape[0] * num_nodes, jnp.int32).at[keys].add(1)
    return (counts[keys] - 1).reshape(node.shape)


def _start_adjacent_pairs(start_of: np.ndarray) -> np.ndarray:
    """``[E, 2]`` robot pairs ``i < j`` whose start indices differ by at most 1, built by
    joining sorted groups (O(E), not O(n²)). Assumes ``start_of`` is sorted."""
    n = start_of.shape[0]
    pairs = []
    for offset in range(1, n):
        i = np.arange(n - offset)
        j = i + offset
        close = start_of[j] - start_of[i] <= 1
        if not close.any():
            break  # sorted starts: larger offsets are farther still
        pairs.append(np.stack([i[close], j[close]], axis=1))
    return np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=np.int64)


# ---- exact evaluation ---------------------------------------------------------------------
@dataclass(frozen=True)
class RobotPathsObjective:
    """J(θ) of robot paths from per-robot marginals (eqs. (E.3)–(E.4)).

    With ``μ_t[i, s] = P(s_i(t) = s)`` and ``x_t[i, s, a] = μ_t[i, s] π_i(a|s)``, robot i's
    expected rewards at step t are

    * time: ``−Σ_s μ_t[i,s] active[i,s]``;
    * energy: ``−Σ_{s,a} x_t[i,s,a] active[i,s] cost[i,s,a]``;
    * congestion: ``−Σ_{s'} ν_t[i,s'] counted[i,s'] (O_{t+1}(node(i,s')) − μ_{t+1}[i,s'])``,
      where ``ν_t[i,s'] = P(i active at t, s_i(t+1) = s')`` and
      ``O_{t+1}(v) = Σ_j P(robot j at node v at t+1)``: robots are independent (product
      policy, deterministic moves), so ``E[1{i active, i at v} 1{j at v}]`` is a product of
      marginals, and summing over ``j ≠ i`` is the total occupancy minus i's own term.

    Cost O(n · S · A + num_nodes) per step. Attributes: the horizon, the number of road
    nodes and the reward columns (indices into ``(time, congestion, energy)``) of the env's
    objectives.
    """

    horizon: int
    num_nodes: int
    columns: tuple[int, ...]

    def __call__(self, theta: jax.Array, tables: Any) -> jax.Array:
        return jnp.mean(self.per_agent(theta, tables), axis=0)

    def per_agent(self, theta: jax.Array, tables: Any) -> jax.Array:
        """``[n, M]`` each robot's own discounted expected reward ``J^{(i),m}``; J is their
        mean over robots."""
        n, num_states, _ = theta.shape
        probs = jax.nn.softmax(theta, axis=-1)  # [n, S, A]
        active = tables["active"]
        next_flat = tables["next_flat"].reshape(-1)

        def forward(mass: jax.Array) -> jax.Array:
            """[n, S, A] mass on (s_t, a_t) → [n, S] mass on s_{t+1} (deterministic moves)."""
            flat = jax.ops.segment_sum(mass.reshape(-1), next_flat, n * num_states)
            return flat.reshape(n, num_states)

        def one_step(mu: jax.Array, _: None) -> tuple[jax.Array, jax.Array]:
            joint = mu[:, :, None] * probs  # [n, S, A]: P(s_i(t) = s, a_i(t) = a)
            on_road = joint * active[:, :, None]
            mu_next = forward(joint)
            moved_on_road = forward(on_road)  # ν_t
            occupancy = jax.ops.segment_sum(
                mu_next.reshape(-1), tables["node"].reshape(-1), self.num_nodes
            )  # [V]
            others = occupancy[tables["node"]] - mu_next  # [n, S]
            time = jnp.sum(mu * active, axis=1)
            congestion = jnp.sum(moved_on_road * tables["counted"] * others, axis=1)
            energy = jnp.sum(on_road * tables["move_cost"], axis=(1, 2))
            return mu_next, -jnp.stack([time, congestion, energy], axis=-1)  # [n, 3]

        _, per_step = jax.lax.scan(one_step, tables["mu0"], None, length=self.horizon)
        per_step = per_step[:, :, list(self.columns)]  # [H, n, M]
        powers = tables["gamma"] ** jnp.arange(self.horizon, dtype=tables["gamma"].dtype)[:, None]
        return jnp.sum(per_step * powers[:, None, :], axis=0)
