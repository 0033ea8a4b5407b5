"""``robot-paths-v0`` against a slow per-robot Python loop written from its docstring, plus
hand-computed cases, the interaction graph, defaults and bad input."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl.envs import RobotPaths
from netmorl.envs.base import EnvState

SQRT2 = math.sqrt(2.0)


# ---- the slow reference, straight from the docstring ---------------------------------------
class Reference:
    """Road network and dynamics of the env's docstring, one robot at a time, in plain Python."""

    def __init__(self, layers: list[int], robots_per_start: int = 2, hover_cost: float = 0.5):
        self.layers = layers
        self.hover_cost = hover_cost
        self.node_id: dict[tuple[int, int], int] = {}
        self.layer: list[int] = []
        self.y: list[float] = []
        for k, size in enumerate(layers):
            for p in range(size):
                self.node_id[(k, p)] = sum(layers[:k]) + p
                self.layer.append(k)
                self.y.append(p - (size - 1) / 2)
        # Out-edges of (k, p): every (k+1, q) with |y_p - y_q| <= 1, ordered by target id.
        self.out: list[list[int]] = []
        for k, size in enumerate(layers):
            for p in range(size):
                here = self.node_id[(k, p)]
                targets = []
                if k + 1 < len(layers):
                    for q in range(layers[k + 1]):
                        there = self.node_id[(k + 1, q)]
                        if abs(self.y[here] - self.y[there]) <= 1:
                            targets.append(there)
                self.out.append(sorted(targets))
        self.max_degree = max(len(t) for t in self.out)
        self.start = [r // robots_per_start for r in range(layers[0] * robots_per_start)]

    def edges(self) -> list[tuple[int, int]]:
        return [(u, v) for u, targets in enumerate(self.out) for v in targets]

    def is_goal(self, node: int) -> bool:
        return self.layer[node] == len(self.layers) - 1

    def step(self, nodes: list[int], actions: list[int]) -> tuple[list[int], list[list[float]]]:
        """One step of all robots: ``(next nodes, [time, congestion, energy] per robot)``."""
        nxt, energy = [], []
        for node, action in zip(nodes, actions, strict=True):
            targets = self.out[node]
            if action < len(targets):  # take out-edge `action`
                nxt.append(targets[action])
                energy.append(math.sqrt(1 + (self.y[targets[action]] - self.y[node]) ** 2))
            else:  # action D ("stay"), or an out-edge this node lacks
                nxt.append(node)
                energy.append(self.hover_cost)
        rewards = []
        for i, node in enumerate(nodes):
            if self.is_goal(node):  # already done: nothing at all
                rewards.append([0.0, 0.0, 0.0])
                continue
            others = sum(1 for j, v in enumerate(nxt) if j != i and v == nxt[i])
            congestion = 0 if self.is_goal(nxt[i]) else others
            rewards.append([-1.0, -float(congestion), -energy[i]])
        return nxt, rewards


def rollout_env(env: RobotPaths, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node ids ``[T+1, B, n]``, rewards ``[T, B, n, M]``, done ``[T, B, n]`` of the vectorized
    env under fixed actions ``[T, B, n]`` (one jitted scan)."""

    @jax.jit
    def run(acts: jax.Array) -> tuple[jax.Array, ...]:
        start = env.reset(jax.random.key(0), acts.shape[1])

        def one(state: EnvState, a: jax.Array) -> tuple[EnvState, tuple[jax.Array, ...]]:
            nxt, rew, done = env.step(jax.random.key(0), state, a)
            return nxt, (env.observation(nxt.states), rew, done)

        _, (nodes, rew, done) = jax.lax.scan(one, start, acts)
        return jnp.concatenate([env.observation(start.states)[None], nodes]), rew, done

    return tuple(np.asarray(x) for x in run(jnp.asarray(actions)))  # type: ignore[return-value]


def step_once(
    env: RobotPaths, nodes: list[int], actions: list[int]
) -> tuple[list[int], np.ndarray]:
    """One step of the vectorized env from given node ids (converted to local states)."""
    local = []
    for robot, node in enumerate(nodes):
        row = env.node_of[env.start_of[robot], : env.state_counts[robot]]
        local.append(int(np.flatnonzero(row == node)[0]))
    state = EnvState(jnp.asarray([local], jnp.int32), jnp.zeros(1, jnp.int32))

    @jax.jit
    def run(state: EnvState, acts: jax.Array) -> tuple[jax.Array, jax.Array]:
        nxt, rew, _ = env.step(jax.random.key(0), state, acts)
        return env.observation(nxt.states), rew

    nodes, rew = run(state, jnp.asarray([actions], jnp.int32))
    return np.asarray(nodes)[0].tolist(), np.asarray(rew)[0]


NETWORKS = ["2-1", "3-3-2", "5-5-5-3", "4-6-3", "7-7-7-4"]
# Robots that can meet lie within a window of robot indices; these count congestion by
# shifted comparisons. A deep network with 3 robots per start has a window too wide for that
# and takes the scatter-add path instead: test both.
CASES = [(net, rps) for net in NETWORKS for rps in (1, 2)] + [("6-6-6-6-6-6-2", 3)]


def test_cases_cover_both_congestion_paths() -> None:
    from netmorl.envs.robot_paths import _congestion_window

    windows = [_congestion_window(netmorl.make("robot-paths-v0", network=net,
                                                robots_per_start=rps)) for net, rps in CASES]
    assert None in windows and any(w is not None and w > 0 for w in windows)


@pytest.mark.parametrize(("network", "robots_per_start"), CASES)
def test_vectorized_step_matches_per_robot_loop(network: str, robots_per_start: int) -> None:
    layers = [int(v) for v in network.split("-")]
    env = netmorl.make("robot-paths-v0", network=network, robots_per_start=robots_per_start)
    ref = Reference(layers, robots_per_start)
    assert env.road.edge_list() == ref.edges()
    assert env.spec.num_actions == ref.max_degree + 1
    horizon, batch, n = env.spec.horizon, 6, env.spec.n
    rng = np.random.default_rng(len(network) * 10 + robots_per_start)
    actions = rng.integers(0, env.spec.num_actions, (horizon, batch, n)).astype(np.int32)
    # Bias one episode towards "stay" so crowded waiting is exercised too.
    actions[:, 0] = np.where(rng.random((horizon, n)) < 0.5, ref.max_degree, actions[:, 0])
    nodes, rewards, done = rollout_env(env, actions)
    reached_goal = 0
    for b in range(batch):
        current = list(ref.start)
        assert nodes[0, b].tolist() == current
        for t in range(horizon):
            current, expected = ref.step(current, actions[t, b].tolist())
            assert nodes[t + 1, b].tolist() == current, (network, b, t)
            np.testing.assert_allclose(rewards[t, b], np.asarray(expected), rtol=0, atol=1e-6)
            assert done[t, b].tolist() == [ref.is_goal(v) for v in current]
        reached_goal += sum(ref.is_goal(v) for v in current)
    assert reached_goal > 0  # the episodes did reach the goal layer, so "done" was exercised


# ---- hand-computed cases -------------------------------------------------------------------
EDGES_3_3_2 = [(0, 3), (0, 4), (1, 3), (1, 4), (1, 5), (2, 4), (2, 5), (3, 6), (4, 6), (4, 7),
               (5, 7)]
EDGES_5_5_5_3 = [
    (0, 5), (0, 6), (1, 5), (1, 6), (1, 7), (2, 6), (2, 7), (2, 8), (3, 7), (3, 8), (3, 9),
    (4, 8), (4, 9),
    (5, 10), (5, 11), (6, 10), (6, 11), (6, 12), (7, 11), (7, 12), (7, 13), (8, 12), (8, 13),
    (8, 14), (9, 13), (9, 14),
    (10, 15), (11, 15), (11, 16), (12, 15), (12, 16), (12, 17), (13, 16), (13, 17), (14, 17),
]


def test_edges_by_hand() -> None:
    small = netmorl.make("robot-paths-v0", network="3-3-2")
    assert small.road.edge_list() == EDGES_3_3_2
    np.testing.assert_allclose(small.road.pos[:, 1], [-1, 0, 1, -1, 0, 1, -0.5, 0.5])
    np.testing.assert_allclose(small.road.pos[:, 0], [0, 0, 0, 1, 1, 1, 2, 2])
    assert small.spec.num_actions == 4  # D = 3 out-edges at most, plus "stay"
    big = netmorl.make("robot-paths-v0", network="5-5-5-3")
    assert big.road.edge_list() == EDGES_5_5_5_3
    assert big.road.num_nodes == 18
    # Edge lengths: straight edges 1, diagonal ones sqrt(2) (and sqrt(1.25) into 3-3-2's goal).
    lengths = {(u, int(v)): float(big.road.edge_length[u, d])
               for u in range(18) for d, v in enumerate(big.road.out_edges[u]) if v >= 0}
    assert lengths[(2, 7)] == pytest.approx(1.0) and lengths[(2, 8)] == pytest.approx(SQRT2)
    assert lengths[(12, 16)] == pytest.approx(1.0) and lengths[(11, 15)] == pytest.approx(1.0)
    assert small.road.edge_length[3, 0] == pytest.approx(math.sqrt(1.25))


def test_congestion_at_a_shared_middle_node_and_hover_energy() -> None:
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    # Robots 0, 1 start at node 0; 2, 3 at node 1; 4, 5 at node 2. Action 3 is "stay".
    # Robot 0 takes 0->4 (diagonal), robot 2 takes 1->4: both end at middle node 4.
    nodes, rew = step_once(env, [0, 0, 1, 1, 2, 2], [1, 0, 1, 3, 1, 3])
    assert nodes == [4, 3, 4, 1, 5, 2]
    expected = [[-1, -1, -SQRT2], [-1, 0, -1], [-1, -1, -1], [-1, 0, -0.5], [-1, 0, -1],
                [-1, 0, -0.5]]
    np.testing.assert_allclose(rew, expected, atol=1e-6)


def test_waiting_robots_crowd_their_start_and_missing_edges_mean_stay() -> None:
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    nodes, rew = step_once(env, [0, 0, 1, 1, 2, 2], [3] * 6)
    assert nodes == [0, 0, 1, 1, 2, 2]
    np.testing.assert_allclose(rew, [[-1, -1, -0.5]] * 6, atol=1e-6)
    # Node 0 has two out-edges: action 2 names none, so the robot stays (and hovers).
    cheap = netmorl.make("robot-paths-v0", network="3-3-2", hover_cost=0.2)
    nodes, rew = step_once(cheap, [0, 0, 1, 1, 2, 2], [2, 0, 3, 3, 3, 3])
    assert nodes == [0, 3, 1, 1, 2, 2]
    np.testing.assert_allclose(rew[0], [-1, 0, -0.2], atol=1e-6)
    np.testing.assert_allclose(rew[2], [-1, -1, -0.2], atol=1e-6)


def test_robot_in_last_layer_gets_zero_reward_forever() -> None:
    env = netmorl.make("robot-paths-v0", network="3-3-2", horizon=12)
    # Robots 0 and 1 go 0->3->6 together; the others wait at the start.
    actions = np.full((12, 1, 6), 3, np.int32)
    actions[:2, 0, :2] = 0
    actions[2:, 0, :2] = np.random.default_rng(0).integers(0, 4, (10, 2))  # anything after
    nodes, rewards, done = rollout_env(env, actions)
    assert nodes[1, 0, :2].tolist() == [3, 3] and nodes[2:, 0, :2].tolist() == [[6, 6]] * 11
    # Entering the goal still costs the step: time and energy, but no congestion there
    # (arrived robots crowd nobody).
    np.testing.assert_allclose(rewards[1, 0, 0], [-1, 0, -math.sqrt(1.25)], atol=1e-6)
    np.testing.assert_allclose(rewards[0, 0, 0], [-1, -1, -1], atol=1e-6)  # both at node 3
    assert np.all(rewards[2:, 0, :2] == 0)
    assert done[1:, 0, :2].all() and not done[0, 0, :2].any()
    assert not done[:, 0, 2:].any()


def test_interaction_graph() -> None:
    for network, rps in [("3-3-2", 2), ("5-5-5-3", 2), ("5-5-5-3", 1), ("4-6-3", 3)]:
        env = netmorl.make("robot-paths-v0", network=network, robots_per_start=rps)
        start = np.arange(env.spec.n) // rps
        expected = {(i, j) for i in range(env.spec.n) for j in range(i + 1, env.spec.n)
                    if abs(start[i] - start[j]) <= 1}
        assert {tuple(e) for e in env.spec.graph.edges().tolist()} == expected
    # 3-3-2: robots {0,1} and {4,5} are two hops apart, through {2,3}.
    assert netmorl.make("robot-paths-v0").spec.graph.diameter() == 2


def test_defaults() -> None:
    env = netmorl.make("robot-paths-v0")
    assert env.kwargs["network"] == "3-3-2"
    assert env.spec.n == 6 and env.spec.objectives == ("time", "congestion", "energy")
    assert env.spec.horizon == 10
    np.testing.assert_allclose(env.spec.gamma, [0.9, 0.9, 0.9])
    assert env.hover_cost == 0.5
    big = netmorl.make("robot-paths-v0", network="5-5-5-3")
    assert big.spec.n == 10 and big.spec.horizon == 15
    assert netmorl.make("robot-paths-v0", network="2-1").spec.horizon == 5
    assert netmorl.make("robot-paths-v0", network="7-7-7-4").spec.horizon == 15
    np.testing.assert_allclose(
        netmorl.make("robot-paths-v0", gamma=[0.5, 0.8, 0.9]).spec.gamma, [0.5, 0.8, 0.9]
    )
    # Observations are node ids, local states index the reachable nodes (the env's docstring).
    assert big.num_observations == 18
    assert big.spec.num_states < 18


def test_objective_subset_keeps_documented_order() -> None:
    full = netmorl.make("robot-paths-v0", network="4-6-3")
    sub = netmorl.make("robot-paths-v0", network="4-6-3", objectives=["energy", "time"])
    assert sub.spec.objectives == ("time", "energy")
    only = netmorl.make("robot-paths-v0", network="4-6-3", objectives=("congestion",))
    assert only.spec.objectives == ("congestion",)
    actions = np.random.default_rng(1).integers(0, 4, (10, 3, 8)).astype(np.int32)
    _, r_full, _ = rollout_env(full, actions)
    _, r_sub, _ = rollout_env(sub, actions)
    _, r_only, _ = rollout_env(only, actions)
    np.testing.assert_array_equal(r_sub, r_full[..., [0, 2]])
    np.testing.assert_array_equal(r_only, r_full[..., [1]])


# ---- bad input -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"network": "3-x-2"}, "3-x-2"),
        ({"network": "0-2"}, "0-2"),
        ({"network": ""}, "''"),
        ({"network": "4"}, "'4'"),
        ({"network": "3--2"}, "3--2"),
        ({"objectives": ["speed"]}, "speed"),
        ({"objectives": ["time", "comfort"]}, "comfort"),
        ({"objectives": []}, r"\[\]"),
        ({"objectives": ["time", "time"]}, "time"),
        ({"robots_per_start": 0}, "robots_per_start"),
        ({"hover_cost": -1.0}, "-1.0"),
        ({"horizon": 0}, "horizon"),
        ({"gamma": 1.5}, "1.5"),
        ({"gamma": [0.9, 0.9]}, r"0\.9, 0\.9"),
    ],
)
def test_bad_input_is_a_clear_value_error(kwargs: dict, named: str) -> None:
    with pytest.raises(ValueError, match=named) as info:
        netmorl.make("robot-paths-v0", **kwargs)
    assert "\n" not in str(info.value)
