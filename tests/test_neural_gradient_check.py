"""The zero critic head, and benchmarks/neural_gradient_check.py's two gradients: the exact
one pulled back through the actor against finite differences of the exact objective, the
sampled one against the learner's own fixed-λ step."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import netmorl
from benchmarks import neural_gradient_check as check
from netmorl import exact
from netmorl.algos import neural
from netmorl.envs.observed import rollout


@pytest.fixture(scope="module")
def paths():
    return netmorl.make("robot-paths-v0", network="3-3-2")


def _q_at_start(env, cfg):
    pieces = neural.learner(env.observed_spec, cfg)
    state = pieces.init(jax.random.key(0))
    obs = jax.random.uniform(jax.random.key(1), (5, env.spec.n, env.observed_spec.obs_dim))
    rows = neural.critic_inputs(pieces.tables, obs)
    time = jnp.zeros((5, env.spec.n, env.spec.horizon)).at[..., 0].set(1.0)
    agents = jnp.arange(env.spec.n)
    return np.asarray(pieces.critic.apply(state.critic, *rows, time, agents))


def test_zero_critic_head_starts_at_q_zero_and_lecun_does_not(paths):
    zero = _q_at_start(paths, neural.preset("exact-check"))
    lecun = _q_at_start(paths, neural.preset("exact-check-slow-critic"))
    assert zero.shape == lecun.shape == (5, paths.spec.n, 3, paths.spec.num_actions)
    np.testing.assert_array_equal(zero, 0.0)
    assert np.abs(lecun).max() > 1e-2


def test_exact_gradients_match_finite_differences_of_the_exact_objective(paths):
    cfg = neural.preset("exact-check", hidden=8)
    state = neural.init(jax.random.key(0), paths, cfg)
    flat, unravel = ravel_pytree(state.actor)
    flat = flat + 0.3 * jax.random.normal(jax.random.key(1), flat.shape)
    state = state._replace(actor=unravel(flat))
    evaluator = exact.evaluator(paths)
    grads = check.exact_gradients(state, paths, evaluator)  # [M, P]
    direction = np.array(jax.random.normal(jax.random.key(2), flat.shape), np.float64)
    direction /= np.linalg.norm(direction)

    def j(w):
        theta = neural.tabulate(state._replace(actor=unravel(jnp.asarray(w, jnp.float32))),
                                paths)
        return np.asarray(evaluator.objectives(np.asarray(theta, np.float64)))

    eps = 1e-2
    fd = (j(np.asarray(flat) + eps * direction) - j(np.asarray(flat) - eps * direction)) / (
        2 * eps)
    np.testing.assert_allclose(grads @ direction, fd, rtol=2e-2, atol=2e-4)


def test_objective_probes_sum_to_the_learners_fixed_lambda_step(paths):
    """With λ fixed to a preference p and the plain unclipped step of size 1, the learner's
    step is Σ_m p_m g^m: the probes' gradients, weighted by p, must give it."""
    cfg = neural.preset("exact-check", hidden=8)
    state = neural.init(jax.random.key(0), paths, cfg)
    act = neural.learner(paths.observed_spec, cfg).act
    batch = rollout(paths, act, state.actor, jax.random.key(3), cfg.batch_size)
    key = jax.random.key(4)
    probes = check.objective_probes(paths, cfg)
    g = np.stack([np.asarray(probe(state, batch, key)) for probe in probes])
    preference = (0.2, 0.3, 0.5)
    mixed = dataclasses.replace(cfg, lambda_mode="fixed", preference=preference,
                                actor_optimizer="sgd", actor_lr=1.0, max_grad_norm=1e30)
    pieces = neural.learner(paths.observed_spec, mixed)
    blank = pieces.init(jax.random.key(0))
    new, _ = pieces.learn(state._replace(actor_opt=blank.actor_opt, lam=blank.lam), batch,
                          key)
    step = np.asarray(ravel_pytree(new.actor)[0] - ravel_pytree(state.actor)[0])
    assert np.linalg.norm(g, axis=1).min() > 0
    np.testing.assert_allclose(np.asarray(preference) @ g, step, rtol=1e-3,
                               atol=1e-4 * np.abs(step).max())


def test_cosine_of_parallel_opposite_and_zero_vectors():
    a = np.array([1.0, 2.0, -1.0])
    assert check.cosine(a, 3 * a) == pytest.approx(1.0)
    assert check.cosine(a, -a) == pytest.approx(-1.0)
    assert check.cosine(a, np.zeros(3)) == 0.0
