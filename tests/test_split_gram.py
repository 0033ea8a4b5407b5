"""The split-batch Gram of GT-MOAC's min-norm weights (docs/gtmoac.md (G.12s))."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl.algos import gtmoac
from netmorl.algos.split_gram import split_gram, split_gram_weights
from netmorl.mo import min_norm_weights


def test_split_gram_of_equal_halves_is_the_gram():
    g = jax.random.normal(jax.random.key(0), (3, 4, 5, 2))
    flat = np.asarray(g).reshape(3, -1)
    np.testing.assert_allclose(split_gram(g, g), flat @ flat.T, rtol=1e-5, atol=1e-5)


def test_split_gram_is_psd_and_symmetric():
    a, b = jax.random.normal(jax.random.key(1), (2, 3, 50))
    gram = np.asarray(split_gram(a, b))
    np.testing.assert_allclose(gram, gram.T, atol=1e-6)
    assert np.linalg.eigvalsh(gram).min() >= -1e-5


def test_split_gram_removes_the_noise_that_tilts_the_batch_weights():
    # Two objectives with equal true gradient norms, the second estimated with far more
    # noise: the batch Gram's diagonal grows with the noise and min-norm moves λ to the
    # quiet objective; averaged over draws, the split Gram is the noiseless one.
    mean = np.zeros((2, 400))
    mean[0, 0], mean[1, 1] = 1.0, 1.0  # orthogonal, equal norms: λ = (1/2, 1/2)
    noise = np.array([0.01, 0.2])[:, None]
    rng = np.random.default_rng(0)
    batch, split = np.zeros((2, 2)), np.zeros((2, 2))
    draws = 200
    for _ in range(draws):
        half_a = mean + noise * rng.normal(size=mean.shape)
        half_b = mean + noise * rng.normal(size=mean.shape)
        whole = 0.5 * (half_a + half_b)
        batch += whole @ whole.T / draws
        split += np.asarray(split_gram(jnp.asarray(half_a), jnp.asarray(half_b))) / draws
    truth = mean @ mean.T
    assert batch[1, 1] > truth[1, 1] + 5.0  # the noise, 400 · 0.2² / 2 = 8, on the diagonal
    np.testing.assert_allclose(split, truth, atol=0.3)
    lam_batch = np.asarray(min_norm_weights(jnp.asarray(batch)))
    lam_split = np.asarray(min_norm_weights(jnp.asarray(split)))
    assert lam_batch[0] > 0.85 and abs(lam_split[0] - 0.5) < 0.1


def test_split_gram_weights_move_by_the_momentum():
    g = jnp.asarray([[1.0, 0.0], [0.0, 2.0]])
    lam = jnp.full((3, 2), 0.5)
    new, ps, central = split_gram_weights(g, g, lam, 0.5)
    np.testing.assert_allclose(central, [0.8, 0.2], atol=1e-6)  # min-norm of diag(1, 4)
    np.testing.assert_allclose(new, np.broadcast_to([0.65, 0.35], (3, 2)), atol=1e-6)
    assert float(ps) == pytest.approx(0.8**2 + 4 * 0.2**2, abs=1e-5)


def test_split_gram_config_is_checked():
    # the split Gram is central λ's: fixed λ has none, consensus averages the batch one
    assert gtmoac.Config(gram="split").split_gram
    for mode in ("fixed", "consensus"):
        assert not gtmoac.Config(gram="split", lambda_mode=mode).split_gram
    with pytest.raises(ValueError, match="batch_size >= 2"):
        gtmoac.Config(gram="split", batch_size=1)
    env = netmorl.make("robot-paths-v0", network="2-2")
    key = jax.random.key(1)
    states = [gtmoac.make_update(env, cfg)(gtmoac.init(key, env, cfg), key)[0]
              for cfg in (gtmoac.Config(gram=g, lambda_mode="fixed", batch_size=4)
                          for g in ("split", "batch"))]
    np.testing.assert_array_equal(np.asarray(states[0].theta), np.asarray(states[1].theta))
    with pytest.raises(ValueError, match="unknown gram"):
        gtmoac.Config(gram="halves")
