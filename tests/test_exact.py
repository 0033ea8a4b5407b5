"""Exact evaluation (netmorl.exact) against closed forms, a slow per-robot loop, the other
evaluator, Monte Carlo from the environment itself and finite differences."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl.envs.base import FactorisedEvaluator
from netmorl.mo import min_norm_weights_np, random_simplex
from netmorl.testing import sampled_objectives


def _robots(network, robots_per_start=1, **kwargs):
    return netmorl.make(
        "robot-paths-v0", network=network, robots_per_start=robots_per_start, **kwargs
    )


def _random_theta(env, seed, scale=1.0):
    shape = (env.spec.n, env.spec.num_states, env.spec.num_actions)
    return scale * np.random.default_rng(seed).normal(size=shape)


def _uniform(env):
    return np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))


def _geometric(ratio, horizon, offset=0):
    return sum(ratio ** (t + offset) for t in range(horizon))


# ---- closed forms ------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["factorised", "enumeration"])
def test_two_robots_one_edge_closed_form(method):
    # 2-1, one robot per start: each robot has one edge to the goal; under θ = 0 it moves with
    # probability 1/2 per step, so it is still on the road at t with probability 2^-t. The two
    # robots never share a counted node (different starts, the goal is not counted).
    env = _robots("2-1")
    horizon, gamma = env.spec.horizon, 0.9
    edge = float(np.float32(np.sqrt(1.25)))  # Δy = 1/2; env rewards are float32
    on_road = _geometric(gamma / 2, horizon)
    expected = np.array([-1.0, 0.0, -(0.5 * edge + 0.5 * 0.5)]) * on_road
    got = exact.objectives(env, _uniform(env), method=method)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["factorised", "enumeration"])
def test_congestion_closed_form(method):
    # 1-2, two robots on the single start node, three actions (left, right, stay) uniform: a
    # robot is on the road at t w.p. 3^-t; at step t it is crowded (−1) iff both robots stayed
    # at the start through step t, w.p. 9^-(t+1).
    env = _robots("1-2", robots_per_start=2)
    horizon, gamma = env.spec.horizon, 0.9
    edge = float(np.float32(np.sqrt(1.25)))
    on_road = _geometric(gamma / 3, horizon)
    expected = np.array(
        [
            -on_road,
            -sum(gamma**t * 9.0 ** -(t + 1) for t in range(horizon)),
            -on_road * (2 / 3 * edge + 1 / 3 * 0.5),
        ]
    )
    got = exact.objectives(env, _uniform(env), method=method)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


# ---- factorised vs a slow per-robot loop (networks too large to enumerate) ------------------


def _slow_robot_objectives(env, theta):
    """J by per-robot marginals with explicit loops and the pairwise congestion sum
    ``−Σ_{j≠i} Σ_v P(i active at t, i at v at t+1) P(j at v at t+1)``."""
    spec = env.spec
    n, num_states, num_actions = theta.shape
    probs = np.exp(theta - theta.max(axis=-1, keepdims=True))
    probs /= probs.sum(axis=-1, keepdims=True)
    counted = ~env.road.last_layer
    mu = env.initial_distribution().copy()
    per_step = []
    for _ in range(spec.horizon):
        mu_next = np.zeros_like(mu)
        active_then_at = np.zeros((n, env.road.num_nodes))  # P(i active at t, i at v at t+1)
        time, energy = np.zeros(n), np.zeros(n)
        for i in range(n):
            g = env.start_of[i]
            for s in range(num_states):
                active = not env.done_local[g, s]
                time[i] -= mu[i, s] * active
                for a in range(num_actions):
                    p = mu[i, s] * probs[i, s, a]
                    nxt = env.next_local[g, s, a]
                    mu_next[i, nxt] += p
                    if active:
                        energy[i] -= p * np.float32(env.move_cost[g, s, a])
                        active_then_at[i, env.node_of[g, nxt]] += p
        at = np.zeros((n, env.road.num_nodes))
        for j in range(n):
            for s in range(num_states):
                at[j, env.node_of[env.start_of[j], s]] += mu_next[j, s]
        congestion = np.zeros(n)
        for i in range(n):
            for j in range(n):
                if j != i:
                    congestion[i] -= np.sum(counted * active_then_at[i] * at[j])
        all_three = {"time": time, "congestion": congestion, "energy": energy}
        per_step.append([all_three[o].mean() for o in spec.objectives])
        mu = mu_next
    powers = spec.gamma[None, :] ** np.arange(spec.horizon)[:, None]
    return np.sum(np.asarray(per_step) * powers, axis=0)


@pytest.mark.parametrize(
    ("network", "robots_per_start"), [("4-4-3", 2), ("2-4-4-2", 3), ("5-5-5-3", 2)]
)
def test_factorised_matches_slow_loop(network, robots_per_start):
    env = _robots(network, robots_per_start)
    assert not exact.supports(env) or exact.enumeration_size(env) > exact.MAX_ENUMERATION_SIZE
    theta = _random_theta(env, seed=3)
    np.testing.assert_allclose(
        exact.objectives(env, theta), _slow_robot_objectives(env, theta), rtol=1e-12, atol=1e-12
    )


# ---- factorised vs enumeration -----------------------------------------------------------------

# Settings that only change the tables (gamma, hover_cost) share compiled code with the default.
AGREEMENT_CASES = [
    ("2-1", 1, {}),
    ("2-2-1", 1, {}),
    ("3-2", 1, {}),
    ("1-2", 2, {}),
    ("2-2-1", 1, {"objectives": ["congestion"]}),
    ("3-2", 1, {"objectives": ["time", "energy"], "horizon": 4}),
    ("2-2-1", 1, {"gamma": [0.5, 0.99, 0.8], "hover_cost": 0.2}),
    ("3-2", 1, {"gamma": [1.0, 0.7, 0.95]}),
]


@pytest.mark.parametrize(("network", "robots_per_start", "kwargs"), AGREEMENT_CASES)
def test_factorised_matches_enumeration(network, robots_per_start, kwargs):
    env = _robots(network, robots_per_start, **kwargs)
    for seed in range(2):
        theta = _random_theta(env, seed, scale=1.5)
        fac = exact.evaluate(env, theta, method="factorised")
        enum = exact.evaluate(env, theta, method="enumeration")
        assert fac.objectives.shape == (env.spec.num_objectives,)
        assert fac.gradients.shape == (env.spec.num_objectives, *theta.shape)
        np.testing.assert_allclose(fac.objectives, enum.objectives, rtol=0, atol=1e-10)
        np.testing.assert_allclose(fac.gradients, enum.gradients, rtol=0, atol=1e-10)
        assert abs(fac.pareto_stationarity - enum.pareto_stationarity) <= 1e-10


def test_auto_method_picks_evaluator():
    assert exact.evaluator(_robots("3-2")).method == "factorised"
    assert exact.evaluator(netmorl.make("epidemic-v0", n=4)).method == "enumeration"


# ---- Monte Carlo from the environment itself ---------------------------------------------------


@pytest.mark.parametrize(
    ("make", "scale"),
    [
        (lambda: _robots("3-3-2", 2), 1.0),
        (lambda: _robots("2-2-1", 1, gamma=[0.8, 0.95, 0.6]), 1.0),
        (lambda: netmorl.make("epidemic-v0", n=4), 0.7),
    ],
)
def test_objectives_match_monte_carlo(make, scale):
    env = make()
    theta = _random_theta(env, seed=11, scale=scale)
    mean, stderr = sampled_objectives(env, theta, jax.random.key(5), 10_000)
    got = exact.objectives(env, theta)
    assert np.all(stderr > 0)
    # 4 standard errors, plus float32 rounding of the sampled sums.
    assert np.all(np.abs(got - mean) <= 4 * stderr + 1e-5), (got, mean, stderr)


# ---- finite differences ------------------------------------------------------------------------


def _central_differences(env, theta, coords, method, step=1e-5):
    columns = []
    for coord in coords:
        delta = np.zeros_like(theta)
        delta[coord] = step
        up = exact.objectives(env, theta + delta, method=method)
        down = exact.objectives(env, theta - delta, method=method)
        columns.append((up - down) / (2 * step))
    return np.stack(columns, axis=1)  # [M, len(coords)]


@pytest.mark.parametrize(
    ("make", "method", "num_coords"),
    [
        (lambda: _robots("3-2"), "enumeration", None),
        (lambda: _robots("3-2"), "factorised", None),
        (lambda: _robots("5-5-5-3", 2), "factorised", 40),
        (lambda: netmorl.make("epidemic-v0", n=4), "enumeration", None),
    ],
)
def test_gradients_match_finite_differences(make, method, num_coords):
    env = make()
    theta = _random_theta(env, seed=2)
    coords = list(np.ndindex(theta.shape))
    if num_coords is not None:
        # Coordinates on states the robots can reach carry the gradient; sample among them.
        grads = exact.gradients(env, theta, method=method)
        live = [c for c in coords if np.any(grads[(slice(None), *c)] != 0)]
        rng = np.random.default_rng(0)
        coords = [live[k] for k in rng.choice(len(live), num_coords, replace=False)]
    grads = exact.gradients(env, theta, method=method)
    picked = np.stack([grads[(slice(None), *c)] for c in coords], axis=1)
    assert np.abs(picked).max() > 1e-3  # the check is not vacuous
    fd = _central_differences(env, theta, coords, method)
    np.testing.assert_allclose(picked, fd, rtol=1e-6, atol=1e-9)


def test_padding_and_goal_rows_have_zero_gradient():
    env = _robots("3-3-2", 2)
    grads = exact.gradients(env, _random_theta(env, seed=4))
    for i in range(env.spec.n):
        g = env.start_of[i]
        dead = env.done_local[g] | (np.arange(env.spec.num_states) >= env.state_counts[i])
        assert np.all(grads[:, i, dead, :] == 0)


# ---- Pareto-stationarity -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "make", [lambda: _robots("3-3-2", 2), lambda: netmorl.make("epidemic-v0", n=4)]
)
def test_pareto_stationarity_is_the_min_norm(make):
    env = make()
    theta = _random_theta(env, seed=7)
    ps, lam = exact.pareto_stationarity(env, theta, return_weights=True)
    assert exact.pareto_stationarity(env, theta) == ps
    grads = exact.gradients(env, theta).reshape(env.spec.num_objectives, -1)
    assert np.all(lam >= 0) and abs(lam.sum() - 1) < 1e-12
    np.testing.assert_allclose(ps, np.sum((lam @ grads) ** 2), rtol=1e-12)
    reference = min_norm_weights_np(grads @ grads.T)
    np.testing.assert_allclose(ps, np.sum((reference @ grads) ** 2), rtol=1e-6, atol=1e-14)
    others = np.asarray(random_simplex(0, 500, env.spec.num_objectives))
    assert np.all(np.sum((others @ grads) ** 2, axis=1) >= ps - 1e-15)


# ---- caching and API ---------------------------------------------------------------------------


def test_evaluator_is_held_by_the_caller_and_results_read_only():
    env = _robots("3-2")
    before = dict(vars(env))
    ev = exact.evaluator(env)
    assert exact.evaluator(env) is not ev  # built per call: nothing is kept per environment
    assert vars(env).keys() == before.keys()  # and nothing is stored on the environment
    theta = _random_theta(env, seed=0)
    first = ev.gradients(theta)
    with pytest.raises(ValueError):
        first[0, 0, 0, 0] = 1.0  # read-only: the remembered result is shared
    assert ev.gradients(theta.copy()) is first  # the same θ: no second evaluation
    np.testing.assert_array_equal(first, exact.gradients(env, theta))
    result = ev.evaluate(theta)
    assert ev.pareto_stationarity(theta) == result.pareto_stationarity
    np.testing.assert_array_equal(ev.objectives(theta), exact.objectives(env, theta))
    moved = theta.copy()
    moved[1, 0, 0] += 0.5  # robot 1 at its start: changes J (a constant shift would not)
    assert not np.allclose(ev.objectives(moved), ev.objectives(theta))
    with pytest.raises(ValueError, match=r"theta must have shape"):
        ev.objectives(np.zeros((3, 3, 2)))


def test_optional_evaluator_is_none_without_an_exact_one():
    assert exact.optional_evaluator(object()) is None
    assert exact.optional_evaluator(_robots("3-2")).method == "factorised"
    small = netmorl.make("epidemic-v0", n=3)
    assert exact.optional_evaluator(small).method == "enumeration"
    assert exact.optional_evaluator(netmorl.make("epidemic-v0", n=12)) is None


def test_large_robot_network_runs():
    env = _robots("100-100-100-50", 2)
    assert env.spec.n == 200 and exact.supports(env)
    result = exact.evaluate(env, _uniform(env))
    assert np.all(np.isfinite(result.objectives)) and np.all(result.objectives < 0)
    assert np.isfinite(result.pareto_stationarity) and result.pareto_stationarity > 0


# ---- bad input ---------------------------------------------------------------------------------


def test_theta_of_wrong_shape():
    env = _robots("3-2")
    with pytest.raises(ValueError, match=r"theta must have shape \[n, S, A\] = \[3, 3, 3\]"):
        exact.objectives(env, np.zeros((3, 3, 2)))
    with pytest.raises(ValueError, match="got \\[2, 3, 3\\]"):
        exact.pareto_stationarity(env, np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="finite"):
        exact.gradients(env, np.full((3, 3, 3), np.nan))


def test_too_large_to_enumerate():
    env = _robots("5-5-5-3", 2)
    with pytest.raises(ValueError, match=r"too large to enumerate.*entries, the limit is 4194304"):
        exact.objectives(env, _uniform(env), method="enumeration")
    assert exact.supports(env)  # the factorised evaluator still handles it


def test_no_exact_evaluator():
    env = netmorl.make("epidemic-v0", n=12)
    assert not exact.supports(env)
    with pytest.raises(ValueError, match=r"no exact evaluator.*= 6\.872e\+10 > 4194304"):
        exact.objectives(env, _uniform(env))
    with pytest.raises(ValueError, match=r"epidemic-v0 offers no factorised evaluator"):
        exact.objectives(netmorl.make("epidemic-v0", n=4), np.zeros((4, 2, 2)), method="factorised")
    with pytest.raises(ValueError, match="unknown exact method 'fast'"):
        exact.objectives(env, _uniform(env), method="fast")
    with pytest.raises(ValueError, match="needs a NetworkedEnv, got str"):
        exact.objectives("robot-paths-v0", np.zeros(3))
    assert not exact.supports("robot-paths-v0")


# ---- a user's own factorised evaluator through the hook -----------------------------------------
@dataclass(frozen=True)
class _IndependentObjective:
    """J(θ) of agents that move and earn on their own: per-agent marginals forward in time."""

    horizon: int

    def __call__(self, theta, tables):
        probs = jax.nn.softmax(theta, axis=-1)  # [n, S, A]

        def one_step(mu, _):
            joint = mu[:, :, None] * probs  # [n, S, A]
            flow = joint[..., None] * tables["move"]  # [n, S, A, S']
            reward = jnp.einsum("nsat,satm->nm", flow, tables["reward"])
            return flow.sum(axis=(1, 2)), reward

        _, per_step = jax.lax.scan(one_step, tables["mu0"], None, length=self.horizon)
        powers = tables["gamma"] ** jnp.arange(self.horizon)[:, None]  # [H, M]
        return jnp.mean(jnp.sum(per_step * powers[:, None, :], axis=0), axis=0)


_MOVE = np.array([[[0.75, 0.25], [0.25, 0.75]], [[0.5, 0.5], [0.0, 1.0]]])  # [S, A, S']


def _move(nbr, mask, action):
    return jnp.asarray(_MOVE, jnp.float32)[nbr[0], action]


def _earn(nbr, mask, action, nxt):
    return jnp.stack([nxt.astype(jnp.float32), -0.5 * action.astype(jnp.float32)])


class _Independent(netmorl.envs.LocalEnv):
    """Agents on a ring whose moves and rewards ignore the neighbours, with their own
    factorised evaluator (counted, to see that exact calls it once)."""

    calls = 0

    def exact_evaluator(self):
        type(self).calls += 1
        spec = self.spec
        reward = np.zeros((2, 2, 2, 2))
        reward[:, :, :, 0] = np.arange(2)[None, None, :]
        reward[:, :, :, 1] = -0.5 * np.arange(2)[None, :, None]
        tables = {"move": jnp.asarray(_MOVE), "reward": jnp.asarray(reward),
                  "mu0": jnp.asarray(self.initial_distribution()),
                  "gamma": jnp.asarray(spec.gamma)}
        return FactorisedEvaluator(_IndependentObjective(spec.horizon), tables)


def test_user_env_plugs_in_its_own_factorised_evaluator():
    """exact uses a subclass's own evaluator (auto picks it, once per evaluator) and it agrees
    with enumeration of the same model; an env without one enumerates."""
    env = _Independent(netmorl.graphs.ring(3), 2, 2, ("visits", "effort"), 4, _move, _earn,
                       initial=[0.5, 0.5], gamma=[0.9, 0.8])
    theta = _random_theta(env, 7)
    ev = exact.evaluator(env)
    assert ev.method == "factorised" and isinstance(ev.objective_fn, _IndependentObjective)
    assert ev.tables["move"].dtype == np.float64  # built under x64
    own = exact.evaluate(env, theta)
    enumerated = exact.evaluate(env, theta, method="enumeration")
    np.testing.assert_allclose(own.objectives, enumerated.objectives, rtol=1e-12)
    np.testing.assert_allclose(own.gradients, enumerated.gradients, rtol=1e-10, atol=1e-14)
    assert np.abs(own.gradients).max() > 1e-3
    # The held evaluator called the hook once, whatever it evaluates; each module-level call
    # builds its own evaluator (a caller holds one to avoid that).
    calls = _Independent.calls
    ev.objectives(theta + 1), ev.gradients(theta + 2)
    assert _Independent.calls == calls
    exact.objectives(env, theta + 1)
    assert _Independent.calls == calls + 1 and exact.supports(env)
    plain = netmorl.envs.LocalEnv(netmorl.graphs.ring(3), 2, 2, ("visits", "effort"), 4, _move,
                                  _earn, initial=[0.5, 0.5], gamma=[0.9, 0.8])
    assert exact.evaluator(plain).method == "enumeration"
    np.testing.assert_allclose(exact.objectives(plain, theta), own.objectives, rtol=1e-12)


def test_hook_must_return_a_factorised_evaluator():
    class Wrong(_Independent):
        def exact_evaluator(self):
            return {"objective_fn": None}

    env = Wrong(netmorl.graphs.ring(3), 2, 2, ("visits", "effort"), 4, _move, _earn)
    with pytest.raises(ValueError, match="must return a FactorisedEvaluator or None, got dict"):
        exact.evaluator(env)
