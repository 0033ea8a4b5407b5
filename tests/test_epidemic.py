"""epidemic-v0: the vectorized model against a per-agent loop, hand-computed cases, the exact
evaluator against hand algebra, Monte Carlo and the first release's model, contact graphs of
every kind, argument errors and the views."""

from __future__ import annotations

import contextlib
import io
import warnings

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

import netmorl
from netmorl import exact, graphs
from netmorl.envs import LocalEnv
from netmorl.envs.epidemic import Epidemic
from netmorl.testing import check_env, sampled_objectives


def _slow_infection(env, states, actions):
    """``[n]`` P(infected after the step), agent by agent over its neighbours (docstring)."""
    r, chosen = env.rates, env.interventions
    distancing = [a >= 1 and a <= len(chosen) and chosen[a - 1] == "distancing" for a in actions]
    tested = [a >= 1 and a <= len(chosen) and chosen[a - 1] == "testing" for a in actions]
    out = np.zeros(env.spec.n)
    for i in range(env.spec.n):
        if states[i] == 1:
            out[i] = 1.0 - (r["delta_treated"] if tested[i] else r["delta"])
            continue
        escape = 1.0
        for j in env.spec.graph.neighbours_of(i):
            if states[j] == 1:
                c_i = r["distancing_factor"] if distancing[i] else 1.0
                c_j = r["distancing_factor"] if distancing[j] else 1.0
                p_i = r["protection"] if tested[i] else 1.0
                escape *= 1.0 - r["beta"] * c_i * c_j * p_i
        out[i] = 1.0 - escape
    return out


def _slow_rewards(env, actions, next_states):
    """``[n, M]`` rewards agent by agent (docstring)."""
    chosen, c = env.interventions, env.costs
    rows = []
    for i in range(env.spec.n):
        x = float(next_states[i] == 1)
        a = actions[i]
        name = chosen[a - 1] if 1 <= a <= len(chosen) else None
        cost = c[f"{name}_cost"] if name else 0.0
        nbrs = env.spec.graph.neighbours_of(i)
        disparity = abs(x - np.mean([next_states[j] == 1 for j in nbrs])) if len(nbrs) else 0.0
        values = {"health": -x, "economy": -cost - c["sickness_cost"] * x, "equity": -disparity}
        rows.append([values[o] for o in env.spec.objectives])
    return np.array(rows)


FULL = dict(graph=nx.barbell_graph(3, 2), interventions=["distancing", "testing"],
            objectives=["health", "economy", "equity"], sickness_cost=0.5, testing_cost=2.0,
            beta=0.6, distancing_factor=0.5)


@pytest.mark.parametrize("kwargs", [FULL, dict(n=6, interventions="distancing",
                                                objectives="equity")])
def test_vectorized_model_matches_a_per_agent_loop(kwargs):
    env = netmorl.make("epidemic-v0", **kwargs)
    n = env.spec.n
    rng = np.random.default_rng(2)
    batch = 32
    states = rng.integers(0, 2, (batch, n))
    actions = rng.integers(-1, env.spec.num_actions + 2, (batch, n))  # some out of range
    key = jax.random.key(4)
    step = jax.jit(env.step)(key, netmorl.envs.EnvState(jnp.asarray(states, jnp.int32),
                                                        jnp.zeros(batch, jnp.int32)),
                             jnp.asarray(actions, jnp.int32))
    uniforms = np.asarray(jax.random.uniform(key, (batch, n)))
    probs = np.asarray(env.transition_probs(jnp.asarray(states), jnp.asarray(actions)))
    for b in range(batch):
        want = _slow_infection(env, states[b], actions[b])
        np.testing.assert_allclose(probs[b, :, 1], want, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(step[0].states[b]), uniforms[b] < want)
        np.testing.assert_allclose(np.asarray(step[1][b]),
                                   _slow_rewards(env, actions[b], np.asarray(step[0].states[b])),
                                   atol=1e-6)


def test_hand_computed_infection_probabilities():
    # A star: the centre 0 infected, leaves 1..3 susceptible; actions 0 none, 1 distancing,
    # 2 testing.
    env = netmorl.make("epidemic-v0", n=4, topology="star", beta=0.4, distancing_factor=0.5,
                       protection=0.25, delta=0.1, delta_treated=0.7,
                       interventions=["testing", "distancing"])
    states = jnp.array([1, 0, 0, 0])
    p = env.infection_probability(states, jnp.array([0, 0, 1, 2]))
    np.testing.assert_allclose(p, [0.9, 0.4, 0.2, 0.1], rtol=1e-6)
    p = env.infection_probability(states, jnp.array([1, 1, 1, 0]))  # both ends distance
    np.testing.assert_allclose(p, [0.9, 0.1, 0.1, 0.2], rtol=1e-6)
    p = env.infection_probability(states, jnp.array([2, 0, 0, 0]))  # the centre is treated
    np.testing.assert_allclose(p, [0.3, 0.4, 0.4, 0.4], rtol=1e-6)
    # two infected neighbours: 1 - (1 - β)^2
    line = netmorl.make("epidemic-v0", n=3, topology="line", beta=0.4)
    np.testing.assert_allclose(line.infection_probability(jnp.array([1, 0, 1]),
                                                          jnp.array([0, 0, 0]))[1], 0.64)


def test_exact_objectives_of_two_agents_by_hand():
    beta, delta, gamma = 0.3, 0.2, 0.9
    env = netmorl.make("epidemic-v0", n=2, topology="line", beta=beta, delta=delta, horizon=1,
                       gamma=gamma, interventions="none",
                       objectives=["health", "economy", "equity"], initial_infected=[0])
    theta = np.zeros((2, 2, 1))
    # after one step: agent 0 still infected w.p. 1 − δ, agent 1 infected w.p. β
    health = -((1 - delta) + beta) / 2
    unequal = (1 - delta) * (1 - beta) + delta * beta  # P(x_0 ≠ x_1)
    np.testing.assert_allclose(exact.objectives(env, theta), [health, 0.0, -unequal],
                               rtol=1e-6)


def test_defaults_are_the_first_release_model():
    """The defaults against the first release's model, rebuilt here from local functions."""
    beta, delta, delta_treated, protection = 0.3, 0.2, 0.6, 0.3

    def transition(nbr, mask, a):
        k = jnp.sum((nbr[1:] == 1) & mask[1:])
        b = jnp.where(a == 1, beta * protection, beta)
        p1 = jnp.where(nbr[0] == 1, 1.0 - jnp.where(a == 1, delta_treated, delta),
                       1.0 - (1.0 - b) ** k)
        return jnp.stack([1.0 - p1, p1])

    def reward(nbr, mask, a, nxt):
        return -jnp.stack([nxt == 1, a == 1]).astype(jnp.float32)

    initial = np.zeros((5, 2))
    initial[np.arange(5) % 4 == 0, 1] = 1.0
    initial[np.arange(5) % 4 != 0, 0] = 1.0
    old = LocalEnv(graphs.ring(5), 2, 2, ("health", "economy"), 10, transition, reward,
                   initial=initial, gamma=0.95)
    new = netmorl.make("epidemic-v0", n=5)
    theta = np.random.default_rng(0).normal(size=(5, 2, 2))
    np.testing.assert_allclose(exact.objectives(new, theta), exact.objectives(old, theta),
                               rtol=1e-6)


def test_exact_objectives_match_monte_carlo():
    env = netmorl.make("epidemic-v0", **{**FULL, "graph": nx.path_graph(4)})
    theta = np.random.default_rng(5).normal(0.0, 0.8, (4, 2, 3))
    mean, stderr = sampled_objectives(env, theta, jax.random.key(3), 10_000)
    got = exact.objectives(env, theta)
    assert np.all(stderr > 0)
    assert np.all(np.abs(got - mean) <= 4 * stderr + 1e-5), (got, mean, stderr)


def test_contact_graphs_of_every_kind_give_the_same_env():
    karate = nx.karate_club_graph()
    from_nx = netmorl.make("epidemic-v0", graph=karate)
    assert from_nx.spec.n == 34 and from_nx.spec.graph.num_edges == karate.number_of_edges()
    edges = netmorl.make("epidemic-v0", graph=from_nx.kwargs["graph"], n=34)
    same = netmorl.make("epidemic-v0", graph=from_nx.spec.graph)
    for env in (edges, same):
        np.testing.assert_array_equal(env.spec.graph.edges(), from_nx.spec.graph.edges())
    rebuilt = netmorl.make("epidemic-v0", **from_nx.kwargs)  # kwargs rebuild the env
    np.testing.assert_array_equal(rebuilt.spec.graph.edges(), from_nx.spec.graph.edges())
    assert from_nx.kwargs["interventions"] == ["testing"]


def test_interventions_set_the_actions():
    assert netmorl.make("epidemic-v0", interventions="none").spec.num_actions == 1
    both = netmorl.make("epidemic-v0", interventions=["testing", "distancing"])
    assert both.spec.num_actions == 3 and both.interventions == ("distancing", "testing")
    assert netmorl.make("epidemic-v0", objectives=["equity", "health"]).spec.objectives == (
        "health", "equity")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"beta": 1.5}, r"beta must be a probability in \[0, 1\], got 1.5"),
        ({"distancing_factor": -0.1}, "distancing_factor must be a probability"),
        ({"testing_cost": -1}, "testing_cost must be a finite number >= 0, got -1"),
        ({"sickness_cost": float("inf")}, "sickness_cost must be a finite number"),
        ({"interventions": ["masks"]}, "bad interventions \\['masks'\\]"),
        ({"interventions": ["testing", "testing"]}, "bad interventions"),
        ({"objectives": ["wealth"]}, "bad objectives \\['wealth'\\]"),
        ({"objectives": []}, "bad objectives"),
        ({"graph": nx.path_graph(3), "n": 4}, "graph has 3 agents but n=4"),
        ({"graph": nx.DiGraph([(0, 1)])}, "undirected"),
        ({"graph": "ring"}, "graph must be a networkx.Graph"),
        ({"initial_infected": [9]}, r"initial_infected \[9\] names an agent outside 0..7"),
        ({"topology": "torus"}, "unknown topology 'torus'"),
        ({"horizon": 0}, "horizon must be a positive integer"),
        ({"seed_every": 0}, "seed_every must be a positive integer"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Epidemic(**kwargs)


def test_check_env_with_both_interventions_and_equity():
    check_env(netmorl.make("epidemic-v0", **FULL), parallel=False, batch_size=3)


def test_momaland_and_pettingzoo_api_tests_with_three_objectives():
    from momaland.test.api_test import api_test
    from momaland.utils.conversions import mo_parallel_to_aec
    from pettingzoo.test import parallel_api_test

    env = netmorl.make("epidemic-v0", **FULL)
    views = [env.parallel_env(), env.parallel_env()]
    for view, seed in zip(views, (0, 5), strict=True):
        for i, agent in enumerate(view.possible_agents):
            view.action_space(agent).seed(seed + i)
    with contextlib.redirect_stdout(io.StringIO()) as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(views[0], num_cycles=30)
        api_test(mo_parallel_to_aec(views[1]), num_cycles=30)
    assert "Passed Parallel API test" in out.getvalue() and "Passed API test" in out.getvalue()
    space = views[0].reward_space("agent_0")
    assert space.low.tolist() == [-1.0, -2.5, -1.0] and space.high.tolist() == [0, 0, 0]


def test_picture_colours_the_infected():
    pytest.importorskip("matplotlib")
    env = netmorl.make("epidemic-v0", graph=nx.cycle_graph(5))
    start, other = env.render_rgb(), env.render_rgb(np.array([0, 1, 1, 0, 0]))
    assert start.dtype == np.uint8 and start.shape == other.shape
    assert not np.array_equal(start, other)
