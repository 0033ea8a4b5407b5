"""The ``contrast`` shrink of the κ-ball critic (docs/gtmoac.md (C.2c)): its TD passes
against a dense slow reference of the contrast penalty, and its limits ρ = 0 and ρ → ∞."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_critic_shrink import (
    _plain_step,
    _robot_batch,
    dense_phi,
    epidemic_sample,
    kappa_zero_gradient,
)

import netmorl
from netmorl.algos import critic_shrink, features, gtmoac, td
from netmorl.algos.actor import actor_gradients


@pytest.fixture(scope="module")
def sample():
    return epidemic_sample()


def contrast_matrix(starts, width):
    """``[n, D, D]``: per agent, ``Σ_k ρ_k C_k`` with ``C_k = I − 1 1ᵀ / A`` on context k's
    ``A`` weights (``starts``: ``[D, n]``, ρ_k at each context's first weight)."""
    num, n = starts.shape
    out = np.zeros((n, num, num))
    for i in range(n):
        for d in np.flatnonzero(starts[:, i]):
            block = slice(d, d + width)
            out[i, block, block] += starts[d, i] * (np.eye(width) - 1.0 / width)
    return out


def _prior(fmap, traj, varied):
    """ρ at every visited context's first weight: 200, or 200 · (1, 2, 3, …) cycling."""
    starts = np.asarray(critic_shrink.context_starts(fmap, traj.states, traj.actions), float)
    scale = 1.0 + np.arange(starts.size).reshape(starts.shape) % 3 if varied else 1.0
    return 200.0 * starts * scale


def _indices(fmap, traj):
    idx = features.batch_indices(fmap, traj.states[:-1], traj.actions)
    return idx, td.visit_counts(fmap, traj.states, traj.actions, idx)


def test_contrast_td_without_prior_is_plain_td(sample):
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "pairwise-t", True)
    rng = np.random.default_rng(0)
    weights = jnp.asarray(0.1 * rng.normal(size=(fmap.num_features, 3, 2)), jnp.float32)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    idx, counts = _indices(fmap, traj)
    anchor = jnp.asarray(rng.normal(size=weights.shape), jnp.float32)  # ignored at ρ = 0
    ours, _ = critic_shrink.contrast_td_update(weights, anchor, fmap, idx, counts,
                                               traj.rewards, gamma, 0.7, 3,
                                               jnp.zeros(counts.shape))
    plain, _ = td.td_update(weights, fmap, traj.states, traj.actions, traj.rewards, gamma,
                            0.7, 3)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(plain), atol=1e-5)


@pytest.mark.parametrize(("name", "varied"), [("local", False), ("pairwise", True),
                                              ("pairwise-t", True)])
def test_one_contrast_pass_is_the_proximal_step_of_the_contrast_prior(sample, name, varied):
    """One pass: the TD step ``y``, then ``argmin_w ½ Σ_d (w_d − y_d)² / (α P_d)
    + ½ Σ_k ρ_k ‖C_k (w − anchor)‖²`` (C.2c), solved densely per agent and objective."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, name, True)
    prior = _prior(fmap, traj, varied)
    rng = np.random.default_rng(5)
    weights = 0.3 * rng.normal(size=(fmap.num_features, 3, 2))
    anchor = 0.3 * rng.normal(size=weights.shape)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    idx, counts = _indices(fmap, traj)
    lr = 0.7
    ours, _ = critic_shrink.contrast_td_update(
        jnp.asarray(weights, jnp.float32), jnp.asarray(anchor, jnp.float32), fmap, idx, counts,
        traj.rewards, gamma, lr, 1, jnp.asarray(prior, jnp.float32))
    step, _ = td.td_update(jnp.asarray(weights, jnp.float32), fmap, traj.states, traj.actions,
                           traj.rewards, gamma, lr, 1)
    metric = 1.0 / (lr * np.asarray(td.preconditioner(fmap, counts), np.float64))  # [D, n]
    penalty = contrast_matrix(prior, env.spec.num_actions)
    y = np.asarray(step, np.float64)
    for i in range(3):
        lhs = np.diag(metric[:, i]) + penalty[i]
        for m in range(2):
            rhs = metric[:, i] * y[:, i, m] + penalty[i] @ anchor[:, i, m]
            np.testing.assert_allclose(np.asarray(ours)[:, i, m], np.linalg.solve(lhs, rhs),
                                       atol=2e-5)
    assert np.abs(np.asarray(ours) - y).max() > 1e-2  # the prior moved something


@pytest.mark.parametrize("name", ["local", "pairwise-t"])
def test_contrast_td_reaches_the_contrast_ridge_fixed_point(sample, name):
    """Many passes solve ``(A + Σ_k ρ_k C_k) w = b + Σ_k ρ_k C_k anchor`` (C.2c),
    ``A = Σ φ_t (φ_t − γ φ_{t+1})ᵀ``, ``b = Σ φ_t r_t`` from the dense features (the free
    context means can make the system singular: its residual is checked), and the
    diagonal prior of ``ridge``, ``(A + diag ρ)``, does not."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, name, True)
    prior = _prior(fmap, traj, True)
    rewards = np.asarray(traj.rewards) / 3.0
    gamma = np.asarray(env.spec.gamma)
    anchor = 0.3 * np.random.default_rng(1).normal(size=(fmap.num_features, 3, 2))
    idx, counts = _indices(fmap, traj)
    weights, _ = critic_shrink.contrast_td_update(
        jnp.zeros((fmap.num_features, 3, 2)), jnp.asarray(anchor, jnp.float32), fmap, idx,
        counts, jnp.asarray(rewards), jnp.asarray(gamma, jnp.float32), 1.0, 600,
        jnp.asarray(prior, jnp.float32))
    w = np.asarray(weights, np.float64)
    H, B, n = traj.actions.shape
    phis = dense_phi(fmap, np.asarray(traj.states), np.asarray(traj.actions))
    penalty = contrast_matrix(prior, env.spec.num_actions)
    for i in range(n):
        x, x_next = phis[:H, :, i].reshape(H * B, -1), phis[1:, :, i].reshape(H * B, -1)
        for m in range(2):
            a_mat = x.T @ (x - gamma[m] * x_next)
            rhs = x.T @ rewards[:, :, i, m].reshape(-1)
            residual = (a_mat + penalty[i]) @ w[:, i, m] - rhs - penalty[i] @ anchor[:, i, m]
            assert np.abs(residual).max() < 1e-3 * np.abs(rhs).max()
            diagonal = a_mat @ w[:, i, m] - rhs + np.diag(penalty[i]) * (w - anchor)[:, i, m]
            assert np.abs(diagonal).max() > 0.1 * np.abs(rhs).max()


def test_infinite_prior_sets_the_contexts_to_the_anchor_plus_a_constant(sample):
    """ρ → ∞ on some contexts: after one pass each differs from the anchor by one number
    (the mean of its TD step's differences); every other weight took the plain TD step."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "pairwise", True)
    idx, counts = _indices(fmap, traj)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    anchor = jnp.asarray(np.random.default_rng(4).normal(size=(fmap.num_features, 3, 2)),
                         jnp.float32)
    starts = np.asarray(critic_shrink.context_starts(fmap, traj.states, traj.actions))
    chosen = starts * (np.arange(starts.shape[0]) % 2 == 0)[:, None]
    ours, _ = critic_shrink.contrast_td_update(jnp.zeros_like(anchor), anchor, fmap, idx,
                                               counts, traj.rewards, gamma, 1.0, 1,
                                               jnp.asarray(1e12 * chosen, jnp.float32))
    plain, _ = td.td_update(jnp.zeros_like(anchor), fmap, traj.states, traj.actions,
                            traj.rewards, gamma, 1.0, 1)
    width = env.spec.num_actions
    inside = np.zeros(starts.shape, bool)
    for d, i in zip(*np.nonzero(chosen), strict=True):
        diff = np.asarray(ours)[d:d + width, i] - np.asarray(anchor)[d:d + width, i]
        np.testing.assert_allclose(diff, np.broadcast_to(diff.mean(axis=0), diff.shape),
                                   atol=1e-5)
        inside[d:d + width, i] = True
    assert inside.sum() > 0 and (~inside).sum() > 0
    np.testing.assert_allclose(np.asarray(ours)[~inside], np.asarray(plain)[~inside],
                               atol=1e-6)


@pytest.fixture(scope="module", params=["local", "pairwise-t"])
def robot_batch(request):
    env = netmorl.make("robot-paths-v0", network="2-2")
    cfg = gtmoac.preset("plain", kappa=1, batch_size=16, features=request.param)
    return (env, cfg, *_robot_batch(cfg, env))


def _step(fmap, gamma, shrunk, cfg):
    """The compiled :func:`critic_shrink.learn_step` under ``shrunk``."""
    def plain(fmap, w, theta, s, a, r):
        return gtmoac.learn_step(fmap, w, theta, s, a, r, gamma, cfg)
    return jax.jit(lambda *batch: critic_shrink.learn_step(fmap, *batch[:5], gamma, shrunk,
                                                           plain))


def _contrast(cfg, prior):
    return gtmoac.preset("plain", kappa=1, batch_size=16, features=cfg.features,
                         shrink="contrast", shrink_prior=prior)


def test_tiny_prior_is_the_plain_kappa_ball_critic(robot_batch):
    """``contrast`` with ρ = 1e-6: the κ-ball critic and gradients of GT-MOAC's plain step."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * num_obj))
    critic, _, grads, _ = _step(tables.fmap, gamma, _contrast(cfg, 1e-6), cfg)(
        start, theta, states, actions, rewards)
    plain, _, plain_grads = _plain_step(tables.fmap, gamma, cfg)(
        start[..., num_obj:], theta, states, actions, rewards[..., num_obj:])
    np.testing.assert_allclose(np.asarray(critic[..., num_obj:]), np.asarray(plain), atol=1e-5)
    scale = np.abs(np.asarray(plain_grads)).max()
    np.testing.assert_allclose(np.asarray(grads), np.asarray(plain_grads), atol=1e-4 * scale)


def test_infinite_prior_gives_the_kappa_zero_gradient(robot_batch):
    """ρ → ∞ from zero: the gradient of the κ = 0 learner fitted on the same batch."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * num_obj))
    _, _, grads, _ = _step(tables.fmap, gamma, _contrast(cfg, 1e12), cfg)(
        start, theta, states, actions, rewards)
    grads0 = kappa_zero_gradient(env, gamma, theta, states, actions, rewards,
                                 features=cfg.features)
    scale = np.abs(np.asarray(grads0)).max()
    assert scale > 1e-3
    np.testing.assert_allclose(np.asarray(grads), np.asarray(grads0), atol=1e-5 * scale)


def test_infinite_prior_from_any_critic_gives_the_anchors_gradient(robot_batch):
    """ρ → ∞ from a random critic (as after earlier iterations, where the weights of actions
    this batch does not take hold old values): the gradient is the fitted ``w⁰``'s. Each
    visited context of ``w`` ends at ``w⁰`` plus one number, which the baseline removes."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    fmap = tables.fmap
    start = np.random.default_rng(7).normal(size=(fmap.num_features, env.spec.n, 2 * num_obj))
    critic, _, grads, _ = _step(fmap, gamma, _contrast(cfg, 1e12), cfg)(
        jnp.asarray(start, jnp.float32), theta, states, actions, rewards)
    expected = actor_gradients(theta, critic[..., :num_obj], fmap, states, actions, gamma, True)
    scale = np.abs(np.asarray(expected)).max()
    assert scale > 1e-3
    np.testing.assert_allclose(np.asarray(grads), np.asarray(expected), atol=1e-5 * scale)


def test_contrast_differs_from_ridge_on_pairwise_t():
    """At the same ρ the two priors give different gradients where neighbour blocks read
    ``a_i`` (``pairwise-t``), and the ``ridge`` option's numbers are unchanged by it."""
    env = netmorl.make("robot-paths-v0", network="2-2")
    cfg = gtmoac.preset("plain", kappa=1, batch_size=16, features="pairwise-t")
    tables, theta, states, actions, rewards = _robot_batch(cfg, env)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * gamma.shape[0]))
    out = {}
    for shrink in ("ridge", "contrast"):
        shrunk = dataclasses.replace(_contrast(cfg, 64.0), shrink=shrink)
        out[shrink] = np.asarray(_step(tables.fmap, gamma, shrunk, cfg)(
            start, theta, states, actions, rewards)[2])
    assert np.abs(out["ridge"] - out["contrast"]).max() > 0.05 * np.abs(out["ridge"]).max()


@pytest.mark.parametrize("name", ["local", "pairwise-t"])
def test_context_starts_are_the_visited_cells_of_the_action_blocks(sample, name):
    """The first weight (``a_i = 0``) of every cell of a block that reads ``a_i`` which the
    batch visits, from the dense features of the action blocks taken at ``a_i = 0``."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, name, True)
    marked = np.asarray(critic_shrink.context_starts(fmap, traj.states, traj.actions))
    reads = np.asarray(fmap.action_stride, bool)[None, :]
    acting = dataclasses.replace(fmap, mask=np.asarray(fmap.mask) & reads)
    first = np.zeros_like(np.asarray(traj.actions))
    expected = dense_phi(acting, np.asarray(traj.states), first).sum(axis=(0, 1)).T > 0
    np.testing.assert_array_equal(marked == 1.0, expected)
    assert np.all((marked == 0.0) | (marked == 1.0)) and expected.sum() > 0
    covered = np.asarray(critic_shrink.context_spread(jnp.asarray(marked),
                                                      env.spec.num_actions))
    assert covered.max() == 1.0  # contexts are A wide and never overlap


def test_context_sums_and_spread_match_the_obvious_loops():
    values = np.random.default_rng(6).normal(size=(11, 2, 3))
    width = 3
    sums = np.asarray(critic_shrink.context_sums(jnp.asarray(values), width))
    spread = np.asarray(critic_shrink.context_spread(jnp.asarray(values), width))
    for d in range(11):
        np.testing.assert_allclose(sums[d], values[d:d + width].sum(axis=0), atol=1e-6)
        np.testing.assert_allclose(spread[d], values[max(0, d - width + 1):d + 1].sum(axis=0),
                                   atol=1e-6)


def test_contrast_needs_a_map_with_own_blocks():
    with pytest.raises(ValueError, match="shrink 'contrast' needs features"):
        gtmoac.preset("plain", kappa=1, features="joint-t", shrink="contrast",
                      shrink_prior=64.0)


def test_the_ridge_diagnosis_measures_match_their_closed_forms():
    """``benchmarks/ridge_contrast.py``: the advantage errors of a fit off by 0.5 on the rare
    actions only, and the cosines of ``2 g`` and ``−g`` to ``g``."""
    from benchmarks.ridge_contrast import RARE, _advantage_errors, _cosines

    rng = np.random.default_rng(8)
    target = rng.normal(size=(4, 5, 3, 4, 2))
    pi = rng.dirichlet(np.full(4, 0.3), size=(4, 5, 3))
    rare = pi < RARE
    assert rare.any() and (~rare).any()
    fit = target + 0.5 * rare[..., None]
    error, rare_error = _advantage_errors(fit, target, pi)
    power = np.sum(pi[..., None] * target**2, axis=(0, 1, 2, 3))
    expected = np.sqrt(np.sum(pi * rare) * 0.25 / power)
    np.testing.assert_allclose(error, expected, rtol=1e-12)
    assert rare_error == pytest.approx(0.5)
    assert _advantage_errors(target, target, np.full_like(pi, 0.25))[1] is None
    g = rng.normal(size=(2, 3, 4, 5))
    np.testing.assert_allclose(_cosines(2 * g, g), [1.0, 1.0])
    np.testing.assert_allclose(_cosines(-g, g), [-1.0, -1.0])
