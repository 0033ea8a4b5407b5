"""wireless-access-v0: the vectorized step against a per-user loop, hand-computed cases, the
exact evaluator against hand algebra and Monte Carlo, argument errors, the views, the picture
and the CLI."""

from __future__ import annotations

import contextlib
import io
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl.envs.wireless import WirelessAccess
from netmorl.testing import check_env, sampled_objectives


# ---- a slow, obvious model, one user at a time -----------------------------------------------
def _slow_user_step(env, states, actions, u_success, u_arrival):
    """Module docstring of wireless.py read literally: Python loops over users and APs.
    ``states, actions, u_*: [n]`` → ``(next [n], rewards [n, 3])``."""
    n, d = env.spec.n, env.deadline
    corners = np.asarray(env._corner)
    chosen = {}
    for i in range(n):
        buffer = [(states[i] >> (k - 1)) & 1 for k in range(1, d + 1)]
        if 1 <= actions[i] <= 4 and any(buffer):
            chosen[i] = int(corners[i, actions[i] - 1])
    nxt, rewards = np.zeros(n, np.int64), np.zeros((n, 3))
    for i in range(n):
        buffer = [(states[i] >> (k - 1)) & 1 for k in range(1, d + 1)]  # buffer[k-1] = b_k
        success = False
        if i in chosen:
            rivals = [j for j in chosen if j != i and chosen[j] == chosen[i]]
            success = not rivals and u_success[i] < env.ap_probs[chosen[i]]
            if success:
                buffer[buffer.index(1)] = 0  # the earliest packet leaves
        dropped = buffer[0] == 1
        new = buffer[1:] + [int(u_arrival[i] < env.arrival_prob)]
        nxt[i] = sum(b << k for k, b in enumerate(new)) + (int(success) << d)
        rewards[i] = [float(success), -1.0 * (i in chosen), -1.0 * dropped]
    return nxt, rewards


def _slow_success_probability(env, states, actions, i):
    """P(user i delivers) by looping over the other users."""
    corners = np.asarray(env._corner)

    def attempts(j):
        return 1 <= actions[j] <= 4 and states[j] % 2**env.deadline != 0

    if not attempts(i):
        return 0.0
    ap = corners[i, actions[i] - 1]
    rivals = [j for j in range(env.spec.n) if j != i and attempts(j)
              and corners[j, actions[j] - 1] == ap]
    return 0.0 if rivals else float(env.ap_probs[ap])


def _slow_transition_probs(env, states, actions):
    """``[n, S]``: each user's two coins (success, arrival) enumerated, the next state of
    each outcome from :func:`_slow_user_step` with coins forced to heads (0) or tails (2)."""
    n = env.spec.n
    probs = np.zeros((n, env.spec.num_states))
    for i in range(n):
        p = _slow_success_probability(env, states, actions, i)
        q = env.arrival_prob
        for success, p_s in ((True, p), (False, 1.0 - p)):
            for arrival, p_a in ((True, q), (False, 1.0 - q)):
                if p_s * p_a == 0:
                    continue
                nxt, _ = _slow_user_step(env, states, actions, np.full(n, 0.0 if success else
                                         2.0), np.full(n, 0.0 if arrival else 2.0))
                probs[i, nxt[i]] += p_s * p_a
    return probs


CASES = [
    dict(height=1, width=1, users_per_cell=3, deadline=2),  # three users on four APs: collisions
    dict(height=2, width=3, users_per_cell=2, deadline=3, arrival_prob=0.7, ap_seed=4),
    dict(height=1, width=2, users_per_cell=1, deadline=1, ap_success=[0.1, 0.5, 1.0, 0.0, 0.3,
                                                                       0.9]),
]


@pytest.mark.parametrize("kwargs", CASES)
def test_vectorized_step_matches_a_per_user_loop(kwargs):
    env = netmorl.make("wireless-access-v0", **kwargs)
    n, num_states = env.spec.n, env.spec.num_states
    rng = np.random.default_rng(1)
    batch = 64
    states = rng.integers(0, num_states, (batch, n))
    actions = rng.integers(-1, 7, (batch, n))  # -1, 5 and 6 are out of range: idle
    u_s, u_a = rng.random((batch, n)), rng.random((batch, n))
    nxt, rewards = jax.jit(env.advance)(states, actions, u_s, u_a)
    probs = np.asarray(jax.jit(env.transition_probs)(states, actions))
    model_rewards = np.asarray(env.reward(states, actions, nxt))
    for b in range(batch):
        want_next, want_rewards = _slow_user_step(env, states[b], actions[b], u_s[b], u_a[b])
        np.testing.assert_array_equal(np.asarray(nxt[b]), want_next)
        np.testing.assert_array_equal(np.asarray(rewards[b]), want_rewards)
        np.testing.assert_array_equal(model_rewards[b], want_rewards)
        if b < 16:
            np.testing.assert_allclose(probs[b], _slow_transition_probs(env, states[b],
                                                                         actions[b]), atol=1e-6)


def test_hand_computed_collision_and_delivery():
    # One cell, two users; APs 0..3 with p = (1, 1, 0.5, 0); deadline 2.
    env = netmorl.make("wireless-access-v0", height=1, width=1, users_per_cell=2, deadline=2,
                       arrival_prob=0.0, ap_success=[1.0, 1.0, 0.5, 0.0])
    full = 0b11  # packets with 1 and 2 steps left
    u = jnp.zeros((1, 2))
    # Both send to AP 0: they collide, the packets with one step left are dropped.
    nxt, r = env.advance(jnp.array([[full, full]]), jnp.array([[1, 1]]), u, u + 0.5)
    assert nxt.tolist() == [[0b01, 0b01]]
    assert r[0].tolist() == [[0, -1, -1], [0, -1, -1]]
    # Different APs with p = 1: both deliver their earliest packet, nothing is dropped.
    nxt, r = env.advance(jnp.array([[full, 0b10]]), jnp.array([[1, 2]]), u, u + 0.5)
    assert nxt.tolist() == [[0b101, 0b100]]
    assert r[0].tolist() == [[1, -1, 0], [1, -1, 0]]
    # An empty buffer idles whatever it chooses; an AP with p = 0 never delivers.
    nxt, r = env.advance(jnp.array([[0, 0b10]]), jnp.array([[3, 4]]), u, u + 0.5)
    assert nxt.tolist() == [[0, 0b01]]
    assert r[0].tolist() == [[0, 0, 0], [0, -1, 0]]
    probs = env.transition_probs(jnp.array([0b01, 0b01]), jnp.array([3, 0]))
    # user 0 sends to AP 2 (p = 0.5): half the time delivered (state 0b100), else dropped (0)
    np.testing.assert_allclose(probs[0, [0, 0b100]], [0.5, 0.5])
    np.testing.assert_allclose(probs[1, 0], 1.0)


def test_out_of_range_actions_idle():
    env = netmorl.make("wireless-access-v0", height=1, width=2)
    state = env.reset(jax.random.key(0), 3)
    state = state._replace(states=jnp.full_like(state.states, 0b11))
    key = jax.random.key(4)
    step = jax.jit(env.step)
    bad = step(key, state, jnp.array([[-3, 5], [99, -1], [6, 2**20]], jnp.int32))
    idle = step(key, state, jnp.zeros((3, env.spec.n), jnp.int32))
    for x, y in zip(jax.tree.leaves(bad), jax.tree.leaves(idle), strict=True):
        np.testing.assert_array_equal(x, y)


def test_interaction_graph_joins_users_that_share_an_access_point():
    env = netmorl.make("wireless-access-v0", height=2, width=3)
    # cells (r, c) = user r*3 + c; neighbours differ by at most one row and column
    assert env.spec.graph.neighbours_of(0).tolist() == [1, 3, 4]
    assert env.spec.graph.neighbours_of(4).tolist() == [0, 1, 2, 3, 5]
    crowded = netmorl.make("wireless-access-v0", height=1, width=3, users_per_cell=2)
    assert crowded.spec.graph.neighbours_of(0).tolist() == [1, 2, 3]
    assert crowded.spec.graph.neighbours_of(5).tolist() == [2, 3, 4]


# ---- exact evaluation ----------------------------------------------------------------------
def _always(env, action, logit=60.0):
    theta = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    theta[..., action] = logit
    return theta


def test_exact_objectives_of_one_user_by_hand():
    # deadline 1, arrival q, AP success p at the chosen corner, H = 3, always send there.
    q, p, g = 0.6, 0.7, 0.8
    env = netmorl.make("wireless-access-v0", height=1, width=1, deadline=1, arrival_prob=q,
                       ap_success=[p, 0.2, 0.3, 0.4], horizon=3, gamma=g)
    got = exact.objectives(env, _always(env, 1))
    # t = 0: the buffer is empty; t = 1, 2: a packet waits with probability q (it always
    # arrived the step before) and is then sent: delivered w.p. p, dropped otherwise.
    want = (g + g**2) * q * np.array([p, -1.0, -(1.0 - p)])
    np.testing.assert_allclose(got, want, rtol=1e-6)
    idle = exact.objectives(env, _always(env, 0))
    np.testing.assert_allclose(idle, (g + g**2) * q * np.array([0.0, 0.0, -1.0]), atol=1e-12)


def test_exact_objectives_of_two_colliding_users_by_hand():
    # Two users, deadline 1, arrivals certain; both always send to AP 0 (p = 1): from t = 1
    # they collide every step; if user 1 sends to AP 1 instead, both always deliver.
    env = netmorl.make("wireless-access-v0", height=1, width=1, users_per_cell=2, deadline=1,
                       arrival_prob=1.0, ap_success=[1.0, 1.0, 1.0, 1.0], horizon=4, gamma=1.0)
    assert exact.evaluator(env).method == "enumeration"
    same = exact.objectives(env, _always(env, 1))
    np.testing.assert_allclose(same, [0.0, -3.0, -3.0], atol=1e-9)
    theta = _always(env, 1)
    theta[1] = _always(env, 2)[1]
    np.testing.assert_allclose(exact.objectives(env, theta), [3.0, -3.0, 0.0], atol=1e-9)


def test_exact_objectives_match_monte_carlo():
    env = netmorl.make("wireless-access-v0", height=1, width=2, deadline=1, horizon=6,
                       arrival_prob=0.7, ap_seed=2)
    theta = np.random.default_rng(3).normal(0.0, 1.0, (env.spec.n, env.spec.num_states,
                                                       env.spec.num_actions))
    mean, stderr = sampled_objectives(env, theta, jax.random.key(8), 10_000)
    got = exact.objectives(env, theta)
    assert np.all(stderr > 0)
    assert np.all(np.abs(got - mean) <= 4 * stderr + 1e-5), (got, mean, stderr)


# ---- conformance ------------------------------------------------------------------------------
def test_check_env_on_a_crowded_grid():
    # the defaults are checked with every registered env; here collisions are frequent
    check_env(netmorl.make("wireless-access-v0", **CASES[1]), parallel=False, batch_size=3)


def test_momaland_and_pettingzoo_api_tests():
    from momaland.test.api_test import api_test
    from momaland.utils.conversions import mo_parallel_to_aec
    from pettingzoo.test import parallel_api_test

    env = netmorl.make("wireless-access-v0")
    views = [env.parallel_env(), env.parallel_env()]
    for view, seed in zip(views, (0, 5), strict=True):
        for i, agent in enumerate(view.possible_agents):
            view.action_space(agent).seed(seed + i)
    with contextlib.redirect_stdout(io.StringIO()) as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(views[0], num_cycles=30)
        api_test(mo_parallel_to_aec(views[1]), num_cycles=30)
    assert "Passed Parallel API test" in out.getvalue() and "Passed API test" in out.getvalue()
    bounds = views[0].reward_space("agent_0")
    assert bounds.low.tolist() == [0, -1, -1] and bounds.high.tolist() == [1, 0, 0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"height": 0}, "height must be a positive integer, got 0"),
        ({"width": 1.5}, "bad width 1.5 for wireless-access-v0: expected int$"),
        ({"users_per_cell": -1}, "users_per_cell must be a positive integer"),
        ({"deadline": 13}, "deadline must be at most 12"),
        ({"arrival_prob": 1.2}, r"arrival_prob must be a probability in \[0, 1\], got 1.2"),
        ({"arrival_prob": "x"}, "bad arrival_prob 'x' for wireless-access-v0: expected float$"),
        ({"ap_success": [0.5] * 3}, "one probability per access point \\(9 for a 2x2 grid\\)"),
        ({"ap_success": [2.0] * 9}, "ap_success must hold probabilities"),
        ({"ap_seed": "a"}, "bad ap_seed 'a' for wireless-access-v0: expected int$"),
        ({"horizon": 0}, "horizon must be a positive integer"),
        ({"gamma": [0.9, 0.9]}, "gamma must be a scalar or have one entry per objective"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        WirelessAccess(**kwargs)


def test_ap_seed_draws_the_access_points_reproducibly():
    a = netmorl.make("wireless-access-v0", ap_seed=3).ap_probs
    assert np.array_equal(a, netmorl.make("wireless-access-v0", ap_seed=3).ap_probs)
    assert not np.array_equal(a, netmorl.make("wireless-access-v0", ap_seed=4).ap_probs)
    assert np.all((a >= 0) & (a <= 1)) and a.shape == (9,)


def test_picture_shows_the_state():
    pytest.importorskip("matplotlib")
    env = netmorl.make("wireless-access-v0", height=1, width=2, users_per_cell=2)
    empty = env.render_rgb()
    full = env.render_rgb(np.array([3, 3, 7, 0]))
    assert empty.dtype == np.uint8 and empty.ndim == 3 and empty.shape[2] == 3
    assert empty.shape == full.shape and not np.array_equal(empty, full)
    with pytest.raises(ValueError, match="out of range"):
        env.render_rgb(np.array([8, 0, 0, 0]))


# ---- the command line ------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("env_id", "arg", "message"),
    [("wireless-access-v0", "deadline=0", "deadline must be a positive integer, got 0"),
     ("epidemic-v0", "interventions=masks", "bad interventions 'masks'"),
     ("momaland:mobeach_v0", "reward_mode=solo",
      "unknown reward_mode 'solo' for momaland:mobeach_v0; choose one of ['individual', 'team']"),
     ("robot-paths-v0", "horizon=ten",
      "bad horizon 'ten' for robot-paths-v0: expected int | None"),
     ("robot-paths-v0", "speed=2",
      "unknown argument 'speed' for robot-paths-v0; it takes network, "),
     ("momaland:mogem_mining_v0", "min_workers=9", "min_workers 9 exceeds max_workers 5")],
)
def test_cli_names_a_bad_environment_argument(env_id, arg, message, tmp_path):
    from typer.testing import CliRunner

    from netmorl.cli import app

    out = tmp_path / "picture.png"
    result = CliRunner().invoke(app, ["show", env_id, "--env-arg", arg, "--out", str(out)])
    assert result.exit_code == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not out.exists()


@pytest.mark.slow
def test_cli_trains_gtmoac_on_a_tiny_instance_with_exact_objectives(tmp_path):
    import json

    from typer.testing import CliRunner

    from netmorl.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, [
        "train", "--env", "wireless-access-v0", "--env-arg", "height=1", "--env-arg", "width=1",
        "--env-arg", "users_per_cell=2", "--env-arg", "deadline=1", "--iterations", "3",
        "--no-progress", "--out", str(out)])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["J_exact"] is True
    assert summary["objectives"] == ["throughput", "energy", "latency"]
    assert len(summary["J"]) == 3 and all(np.isfinite(summary["J"]))
