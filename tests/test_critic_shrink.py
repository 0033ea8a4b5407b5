"""The κ-ball critic shrunk towards the κ = 0 one (docs/gtmoac.md (C.1)–(C.3)), against
closed forms and slow references."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl.algos import critic_shrink, features, gtmoac, td
from netmorl.algos.actor import actor_gradients
from netmorl.rollout import rollout


def epidemic_sample():
    """200 episodes of epidemic-v0 with n = 3 under the uniform policy: ``(env, traj)``."""
    env = netmorl.make("epidemic-v0", n=3, horizon=8)
    return env, rollout(env, jnp.zeros((3, 2, 2)), jax.random.key(0), 200)


@pytest.fixture(scope="module")
def sample():
    return epidemic_sample()


def dense_phi(fmap, states, actions):
    """``[H + 1, B, n, D]`` one-hot features from the affine indices, ``φ(H) = 0``."""
    horizon, batch, n = actions.shape
    phis = np.zeros((horizon + 1, batch, n, fmap.num_features))
    mask = np.asarray(fmap.mask)
    for t in range(horizon):
        idx = np.asarray(features.feature_indices(fmap, jnp.asarray(states[t]), t,
                                                  jnp.asarray(actions[t])))  # [B, n, F]
        for b in range(batch):
            for i in range(n):
                for f in np.flatnonzero(mask[i]):
                    phis[t, b, i, idx[b, i, f]] += 1.0
    return phis


def test_ridge_td_without_prior_is_plain_td(sample):
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "local", True)
    rng = np.random.default_rng(0)
    weights = jnp.asarray(0.1 * rng.normal(size=(fmap.num_features, 3, 2)), jnp.float32)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    idx = features.batch_indices(fmap, traj.states[:-1], traj.actions)
    counts = td.visit_counts(fmap, traj.states, traj.actions, idx)
    anchor = jnp.asarray(rng.normal(size=weights.shape), jnp.float32)  # ignored at ρ = 0
    ours, sq = critic_shrink.ridge_td_update(weights, anchor, fmap, idx, counts, traj.rewards,
                                             gamma, 0.7, 3, 0.0)
    plain, rms = td.td_update(weights, fmap, traj.states, traj.actions, traj.rewards, gamma,
                              0.7, 3)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(plain), atol=1e-5)
    np.testing.assert_allclose(np.sqrt(np.asarray(sq) / traj.actions.size), np.asarray(rms),
                               rtol=1e-4)


@pytest.mark.parametrize(("name", "varied"), [("local", False), ("pairwise", True)])
def test_ridge_td_reaches_the_ridge_fixed_point(sample, name, varied):
    """Many ridge TD passes reach ``(A + diag ρ) w = b + diag ρ · anchor`` (C.2),
    ``A = Σ φ_t (φ_t − γ φ_{t+1})ᵀ``, ``b = Σ φ_t r_t``, solved in closed form per agent and
    objective (unique: every ρ_d > 0), with one ρ or one per weight."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, name, True)
    prior = np.full((fmap.num_features, 3), 200.0)
    if varied:
        prior *= 1.0 + np.arange(prior.size).reshape(prior.shape) % 3
    rewards = np.asarray(traj.rewards) / 3.0
    gamma = np.asarray(env.spec.gamma)
    anchor = 0.3 * np.random.default_rng(1).normal(size=(fmap.num_features, 3, 2))
    idx = features.batch_indices(fmap, traj.states[:-1], traj.actions)
    counts = td.visit_counts(fmap, traj.states, traj.actions, idx)
    weights, _ = critic_shrink.ridge_td_update(
        jnp.zeros((fmap.num_features, 3, 2)), jnp.asarray(anchor, jnp.float32), fmap, idx,
        counts, jnp.asarray(rewards), jnp.asarray(gamma, jnp.float32), 1.0, 400,
        jnp.asarray(prior) if varied else 200.0)
    H, B, n = traj.actions.shape
    phis = dense_phi(fmap, np.asarray(traj.states), np.asarray(traj.actions))
    for i in range(n):
        x, x_next = phis[:H, :, i].reshape(H * B, -1), phis[1:, :, i].reshape(H * B, -1)
        for m in range(2):
            a_mat = x.T @ (x - gamma[m] * x_next) + np.diag(prior[:, i])
            rhs = x.T @ rewards[:, :, i, m].reshape(-1) + prior[:, i] * anchor[:, i, m]
            w_star = np.linalg.solve(a_mat, rhs)
            np.testing.assert_allclose(np.asarray(weights)[:, i, m], w_star, atol=2e-4)


def test_infinite_prior_sets_the_penalised_weights_to_the_anchor(sample):
    """ρ → ∞ on some weights: after one pass they are the anchor's, the others took the
    plain TD step."""
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "local", True)
    idx = features.batch_indices(fmap, traj.states[:-1], traj.actions)
    counts = td.visit_counts(fmap, traj.states, traj.actions, idx)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    rng = np.random.default_rng(4)
    anchor = jnp.asarray(rng.normal(size=(fmap.num_features, 3, 2)), jnp.float32)
    prior = np.zeros((fmap.num_features, 3))
    prior[::2] = 1e12
    ridge, _ = critic_shrink.ridge_td_update(jnp.zeros_like(anchor), anchor, fmap, idx, counts,
                                             traj.rewards, gamma, 1.0, 1, jnp.asarray(prior))
    plain, _ = td.td_update(jnp.zeros_like(anchor), fmap, traj.states, traj.actions,
                            traj.rewards, gamma, 1.0, 1)
    np.testing.assert_allclose(np.asarray(ridge)[::2], np.asarray(anchor)[::2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(ridge)[1::2], np.asarray(plain)[1::2], atol=1e-6)


def _robot_batch(cfg, env, episodes=16, seed=0):
    """One batch of ``env`` at a random θ: ``(θ, states, actions, [r_i / n, r̄])``, the
    stacked rewards of the shrunk critic."""
    spec = env.spec
    tables = gtmoac.make_tables(env, cfg)
    theta = jnp.asarray(0.5 * np.random.default_rng(seed).normal(
        size=(spec.n, spec.num_states, spec.num_actions)), jnp.float32)

    def stacked(r):
        bar = gtmoac.truncated_rewards(r, tables.reward_index, tables.reward_mask)
        return jnp.concatenate([r / r.shape[-2], bar], axis=-1)

    traj = rollout(env, theta, jax.random.key(seed), episodes, stacked, compact=True)
    return tables, theta, traj.states[:-1], traj.actions, traj.rewards


@pytest.fixture(scope="module")
def robot_batch():
    env = netmorl.make("robot-paths-v0", network="2-2")
    cfg = gtmoac.preset("plain", kappa=1, batch_size=16)
    return (env, cfg, *_robot_batch(cfg, env))


def _plain(cfg, gamma):
    return lambda fmap, w, theta, s, a, r: gtmoac.learn_step(fmap, w, theta, s, a, r, gamma,
                                                             cfg)


def _shrunk_step(fmap, gamma, shrunk, cfg):
    """The compiled :func:`critic_shrink.learn_step` ``(critic, θ, states, actions, rewards)``
    under ``shrunk``, its ρ = 0 fit the plain step of ``cfg``."""
    return jax.jit(lambda *batch: critic_shrink.learn_step(fmap, *batch[:5], gamma, shrunk,
                                                           _plain(cfg, gamma)))


def _plain_step(fmap, gamma, cfg):
    """The compiled plain ``gtmoac.learn_step`` ``(critic, θ, states, actions, rewards)``."""
    return jax.jit(lambda *batch: gtmoac.learn_step(fmap, *batch, gamma, cfg))


def kappa_zero_gradient(env, gamma, theta, states, actions, rewards, **fields):
    """``[M, n, S, A]``: the plain κ = 0 learner's gradient on the batch, its critic fitted
    from zero on the own rewards ``rewards[..., :M]`` (``fields``: other config fields)."""
    cfg0 = gtmoac.preset("plain", kappa=0, batch_size=16, **fields)
    fmap0 = gtmoac.make_tables(env, cfg0).fmap
    num_obj = gamma.shape[0]
    _, _, grads0 = _plain_step(fmap0, gamma, cfg0)(
        jnp.zeros((fmap0.num_features, env.spec.n, num_obj)), theta, states, actions,
        rewards[..., :num_obj])
    return grads0


def test_zero_prior_is_the_plain_kappa_ball_critic(robot_batch):
    """``ridge`` with ρ = 0: the κ-ball critic and the gradients of GT-MOAC's plain step,
    bit for bit; the κ = 0 critic beside it is fitted on the own blocks only."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    shrunk = gtmoac.preset("plain", kappa=1, batch_size=16, shrink="ridge")
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * num_obj))
    critic, _, grads, actor_critic = _shrunk_step(tables.fmap, gamma, shrunk, cfg)(
        start, theta, states, actions, rewards)
    plain_critic, _, plain_grads = _plain_step(tables.fmap, gamma, cfg)(
        start[..., num_obj:], theta, states, actions, rewards[..., num_obj:])
    np.testing.assert_array_equal(np.asarray(critic[..., num_obj:]), np.asarray(plain_critic))
    np.testing.assert_array_equal(np.asarray(actor_critic), np.asarray(plain_critic))
    np.testing.assert_array_equal(np.asarray(grads), np.asarray(plain_grads))
    own = np.asarray(critic_shrink.own_slots(tables.fmap))
    assert own.sum() < np.asarray(tables.fmap.mask).sum()
    kappa0 = np.asarray(critic[..., :num_obj])
    assert np.abs(kappa0).max() > 0


@pytest.mark.parametrize("shrink", ["ridge", "blend"])
def test_infinite_prior_gives_the_kappa_zero_gradient(robot_batch, shrink):
    """ρ → ∞: the gradient is GT-MOAC's at κ = 0 on the same batch (own reward, κ = 0 map),
    for ``ridge`` and for ``blend`` (whose difference is then 0)."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    shrunk = gtmoac.preset("plain", kappa=1, batch_size=16, shrink=shrink,
                           shrink_prior=1e12)
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * num_obj))
    _, _, grads, _ = _shrunk_step(tables.fmap, gamma, shrunk, cfg)(start, theta, states,
                                                                    actions, rewards)
    grads0 = kappa_zero_gradient(env, gamma, theta, states, actions, rewards)
    scale = np.abs(np.asarray(grads0)).max()
    assert scale > 1e-3
    np.testing.assert_allclose(np.asarray(grads), np.asarray(grads0), atol=1e-5 * scale)


def test_blend_gradient_is_the_kappa_zero_one_plus_beta_times_the_difference(robot_batch):
    """``blend`` at ρ = 0: ``g(w⁰) + β (g(w) − g(w⁰))`` with β of (C.3) from the halves'
    differences, every piece recomputed by the plain actor."""
    env, cfg, tables, theta, states, actions, rewards = robot_batch
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    num_obj = gamma.shape[0]
    shrunk = gtmoac.preset("plain", kappa=1, batch_size=16, shrink="blend")
    start = jnp.zeros((tables.fmap.num_features, env.spec.n, 2 * num_obj))
    critic, _, grads, _ = _shrunk_step(tables.fmap, gamma, shrunk, cfg)(start, theta, states,
                                                                         actions, rewards)
    fmap = tables.fmap

    def g(w, part=slice(None)):
        return np.asarray(actor_gradients(theta, jnp.asarray(w, jnp.float32), fmap,
                                          states[:, part], actions[:, part], gamma, True),
                          np.float64)

    w0, w = np.asarray(critic[..., :num_obj]), np.asarray(critic[..., num_obj:])
    diff_a, diff_b = g(w - w0, slice(0, 8)), g(w - w0, slice(8, 16))
    expected = g(w0).copy()
    for m in range(num_obj):
        a, b = diff_a[m].ravel(), diff_b[m].ravel()
        mean = 0.5 * (a + b)
        beta = min(max(a @ b / (mean @ mean), 0.0), 1.0)
        expected[m] += beta * (g(w)[m] - g(w0)[m])
    np.testing.assert_allclose(np.asarray(grads), expected, atol=1e-5 * np.abs(expected).max())


def test_blend_coefficients_match_the_obvious_formula():
    rng = np.random.default_rng(2)
    half_a, half_b = rng.normal(size=(2, 3, 4, 5, 2)) + np.array([0.0, 1.0, 3.0])[:, None,
                                                                                  None, None]
    beta = np.asarray(critic_shrink.blend_coefficients(jnp.asarray(half_a),
                                                       jnp.asarray(half_b)))
    for m in range(3):
        a, b = half_a[m].ravel(), half_b[m].ravel()
        whole = 0.5 * (a + b)
        expected = min(max(a @ b / (whole @ whole), 0.0), 1.0)
        assert beta[m] == pytest.approx(expected, abs=1e-5)
    g = jnp.asarray(half_a)
    np.testing.assert_allclose(critic_shrink.blend_coefficients(g, g), 1.0, atol=1e-6)
    np.testing.assert_allclose(critic_shrink.blend_coefficients(g, -g), 0.0)  # no agreement
    zero = jnp.zeros((2, 6))
    np.testing.assert_array_equal(critic_shrink.blend_coefficients(zero, zero), 0.0)


def test_blend_coefficient_is_the_signal_share_of_noisy_halves():
    """Halves ``ḡ + ε_A``, ``ḡ + ε_B`` with independent noise: β estimates
    ``‖ḡ‖² / (‖ḡ‖² + E‖ε̄‖²)``, the MSE-optimal factor on their mean (C.3)."""
    rng = np.random.default_rng(3)
    d, sigma = 2000, 0.05
    mean = np.zeros((1, d))
    mean[0, :10] = 0.3  # ‖ḡ‖² = 0.9; E‖ε̄‖² = d σ² / 2 = 2.5
    half_a = mean + sigma * rng.normal(size=mean.shape)
    half_b = mean + sigma * rng.normal(size=mean.shape)
    beta = float(critic_shrink.blend_coefficients(jnp.asarray(half_a), jnp.asarray(half_b))[0])
    assert beta == pytest.approx(0.9 / (0.9 + d * sigma**2 / 2), abs=0.05)


def test_action_weights_are_the_visited_weights_of_blocks_that_read_the_action(sample):
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "local", True)
    idx = features.batch_indices(fmap, traj.states[:-1], traj.actions)
    marked = np.asarray(critic_shrink.action_weights(fmap, traj.states, traj.actions, idx))
    # local: the (s_i, a_i) block, S·A wide, after the neighbours' state blocks
    width = fmap.num_features - env.spec.horizon  # without the step block
    start = width - env.spec.num_states * env.spec.num_actions
    phis = dense_phi(fmap, np.asarray(traj.states), np.asarray(traj.actions))
    visited = phis.sum(axis=(0, 1)).T > 0  # [D, n]
    expected = np.zeros_like(visited)
    expected[start:width] = visited[start:width]
    np.testing.assert_array_equal(marked == 1.0, expected)
    assert expected.sum() > 0


def test_own_map_keeps_the_blocks_that_read_the_own_state_only(sample):
    env, traj = sample
    fmap = features.make_feature_map(env.spec, 1, "local", True)
    own = critic_shrink.own_map(fmap)
    kappa0 = features.make_feature_map(env.spec, 0, "local", True)
    # The own (s_i, a_i) and step blocks of the κ-ball map: as many as the κ = 0 map has.
    np.testing.assert_array_equal(np.asarray(own.mask).sum(axis=1),
                                  np.asarray(kappa0.mask).sum(axis=1))
    fitted, _ = td.td_update(jnp.zeros((fmap.num_features, 3, 2)), own, traj.states,
                             traj.actions, traj.rewards, jnp.asarray(env.spec.gamma), 1.0, 3)
    phis = dense_phi(own, np.asarray(traj.states), np.asarray(traj.actions))
    unseen = phis.sum(axis=(0, 1)).T == 0  # [D, n]: the neighbour blocks
    assert unseen.sum() > 0 and np.all(np.asarray(fitted)[unseen] == 0.0)


@pytest.mark.slow
def test_zero_prior_trains_the_plain_learner_bit_for_bit():
    """Training with ``ridge`` at ρ = 0 ends at the θ of the unshrunk GT-MOAC exactly; a
    finite prior moves it."""
    env = netmorl.make("robot-paths-v0", network="2-2")
    keys = jax.random.split(jax.random.key(0), 2)

    def finals(**overrides):
        cfg = gtmoac.preset("plain", batch_size=8, kappa=1, **overrides)
        states, _ = gtmoac.make_train_seeds(env, cfg, 5, 2)(keys)
        return np.asarray(states.theta)

    plain = finals()
    np.testing.assert_array_equal(finals(shrink="ridge"), plain)
    shrunk = finals(shrink="ridge", shrink_prior=30.0)
    assert np.max(np.abs(shrunk - plain)) > 1e-3
    assert np.all(np.isfinite(exact.evaluator(env).objectives(shrunk[0].astype(np.float64))))


def test_bad_shrink_settings_are_refused():
    with pytest.raises(ValueError, match="shrink_prior must be a finite number >= 0, got -1"):
        gtmoac.Config(shrink="ridge", shrink_prior=-1.0)
    with pytest.raises(ValueError, match="shrink 'ridge' needs features in"):
        gtmoac.Config(shrink="ridge", features="joint-t")
    with pytest.raises(ValueError, match="unknown shrink 'lasso'"):
        gtmoac.Config(shrink="lasso")
    env = netmorl.make("robot-paths-v0", network="2-2")
    with pytest.raises(ValueError, match="shrink 'blend' needs the whole iteration"):
        gtmoac._update_fn(env, gtmoac.Config(shrink="blend"), learn=gtmoac.learn_step)
