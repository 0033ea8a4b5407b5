"""The step-by-step critic solve (netmorl.algos.critic_solve) against the dense TD system, the
TD passes it replaces, and the exact gradient it estimates."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import critic_solve, gtmoac
from netmorl.rollout import rollout


@pytest.fixture(scope="module")
def small_epidemic():
    """3 agents on a line: dense one-hot rows of every map fit in memory."""
    return netmorl.make("epidemic-v0", topology="line", n=3)


def _batch(env, cfg, episodes, seed=0):
    """``(states [H, B, n], actions, truncated rewards [H, B, n, M])`` at a random θ."""
    spec = env.spec
    tables = gtmoac.make_tables(env, cfg)
    theta = np.random.default_rng(seed).normal(size=(spec.n, spec.num_states, spec.num_actions))
    traj = rollout(env, jnp.asarray(theta, jnp.float32), jax.random.key(seed), episodes,
                   lambda r: gtmoac.truncated_rewards(r, tables.reward_index, tables.reward_mask),
                   compact=True)
    return traj.states[:-1], traj.actions, traj.rewards


def test_fixed_point_equals_the_dense_td_system(small_epidemic):
    """Step by step, in chunks, equals the least-metric solution of the whole coupled system
    A w = b (every step at once, dense), weights and all, for every time-crossed map (at
    κ = 1 the end agents have a padded slot); the chunk size changes nothing."""
    env = small_epidemic
    spec = env.spec
    states, actions, rewards = _batch(env, gtmoac.preset("plain", kappa=1), 40)
    for name in critic_solve.TIME_CROSSED:
        fmap = gtmoac._feature_map(env, gtmoac.preset("plain", kappa=1, features=name,
                                                      hash_bits=3))
        solved = np.asarray(critic_solve.fixed_point(fmap, spec.num_states, states, actions,
                                                     rewards, spec.gamma, chunk=20))
        reference = critic_solve.fixed_point_reference(fmap, states, actions, rewards,
                                                       spec.gamma)
        scale = np.abs(reference).max()
        assert scale > 0.5
        np.testing.assert_allclose(solved, reference, atol=2e-6 * scale, err_msg=name)
        if name == "pairwise-t":
            whole = critic_solve.fixed_point(fmap, spec.num_states, states, actions, rewards,
                                             spec.gamma)
            np.testing.assert_allclose(whole, solved, atol=1e-4 * scale)


def test_min_norm_solve_is_the_least_metric_least_squares_solution():
    """On a rank-deficient Gram of one-hot rows (two blocks that both sum to one, a feature
    never visited): the normal equations hold and the metric norm is the least (any null
    direction added makes it larger)."""
    rng = np.random.default_rng(3)
    rows = np.zeros((30, 7))
    rows[np.arange(30), rng.integers(0, 3, 30)] = 1.0  # block one: features 0-2
    rows[np.arange(30), 3 + rng.integers(0, 3, 30)] = 1.0  # block two: 3-5; 6 never visited
    y = rng.normal(size=(30, 2))
    gram, rhs = rows.T @ rows, rows.T @ y
    w = critic_solve.min_norm_solve(gram, rhs)
    np.testing.assert_allclose(gram @ w, rhs, atol=1e-10)
    assert np.all(w[6] == 0)
    metric = np.maximum(np.diag(gram), 1.0)
    null = np.array([1, 1, 1, -1, -1, -1, 0.0])  # rows @ null = 0
    np.testing.assert_allclose(rows @ null, 0)
    base = np.sum(metric[:, None] * w**2)
    for step in (1e-3, -1e-3):
        assert np.sum(metric[:, None] * (w + step * null[:, None]) ** 2) > base


def test_step_solve_gives_the_gradient_of_the_td_passes():
    """On 3-3-2 with few episodes, the gradient under the solved critic is the one under the
    TD passes run to a tight tolerance (the iteration the solve replaces)."""
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    spec = env.spec
    cfg = gtmoac.preset("plain", kappa=2, features="pairwise-t")
    theta = np.random.default_rng(0).normal(size=(spec.n, spec.num_states, spec.num_actions))
    solved = gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 32)
    passes = gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 32, solve="td",
                                       max_passes=20000, tol=1e-7)
    assert np.abs(passes).max() > 0
    np.testing.assert_allclose(solved, passes, atol=1e-4 * np.abs(passes).max())


def test_sampled_error_at_the_diameter_falls_with_episodes():
    """hashed-t (2^8 buckets, no collision: no bias) at κ = the diameter of a 5-agent line
    epidemic: the sampled error against exact.gradients falls at every fourfold of episodes
    and is under 5 % at 16384 episodes (0.31, 0.12, 0.063, 0.033 at this seed)."""
    env = netmorl.make("epidemic-v0", n=5, topology="line")
    spec = env.spec
    theta = np.zeros((spec.n, spec.num_states, spec.num_actions))
    cfg = gtmoac.preset("plain", kappa=spec.graph.diameter(), features="hashed-t",
                        hash_bits=8)
    reference = exact.gradients(env, theta)
    errors = [float(tr.relative_error(gtmoac.estimate_gradients(jax.random.key(1), env, cfg,
                                                                theta, episodes),
                                      reference).max())
              for episodes in (256, 1024, 4096, 16384)]
    assert all(a > b for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 0.05, errors


def test_estimates_beyond_one_chunk_are_deterministic(small_epidemic, monkeypatch):
    """Episodes sampled in several chunks (the last one short): same key, same numbers."""
    monkeypatch.setattr(critic_solve, "CHUNK_EPISODES", 64)
    env = small_epidemic
    cfg = gtmoac.preset("plain", kappa=1, features="joint-t")
    theta = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    estimate = gtmoac.make_gradient_estimator(env, cfg, 130)
    first = estimate(jax.random.key(2), theta)
    np.testing.assert_array_equal(first, estimate(jax.random.key(2), theta))
    assert not np.array_equal(first, estimate(jax.random.key(3), theta))


def test_bad_solve_and_map_are_refused(small_epidemic):
    env = small_epidemic
    cfg = gtmoac.preset("plain", features="pairwise-t")
    theta = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    with pytest.raises(ValueError, match="solve must be 'auto' or 'td', got 'exact'"):
        gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 8, solve="exact")
    fmap = gtmoac._feature_map(env, gtmoac.preset("plain", features="pairwise"))
    with pytest.raises(ValueError, match="time-crossed map"):
        critic_solve.cell_layout(fmap, env.spec.num_states, env.spec.horizon)


def test_cells_too_large_are_refused_and_estimates_fall_back_to_td(small_epidemic,
                                                                   monkeypatch):
    env = small_epidemic
    spec = env.spec
    fmap = gtmoac._feature_map(env, gtmoac.preset("plain", kappa=1, features="pairwise-t"))
    assert critic_solve.solvable(fmap, spec.num_states, spec.horizon)
    monkeypatch.setattr(critic_solve, "MAX_GRAM_ENTRIES", 10)
    assert not critic_solve.solvable(fmap, spec.num_states, spec.horizon)
    states, actions, rewards = _batch(env, gtmoac.preset("plain", kappa=1), 4)
    with pytest.raises(ValueError, match="Gram entries per step"):
        critic_solve.fixed_point(fmap, spec.num_states, states, actions, rewards, spec.gamma)
    joint = gtmoac._feature_map(env, gtmoac.preset("plain", kappa=1, features="joint-t"))
    assert critic_solve.solvable(joint, spec.num_states, spec.horizon)  # one feature a cell
