"""The tree sums of netmorl.algos.reduce against NumPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netmorl.algos.reduce import sum_last


@pytest.mark.parametrize("width", [1, 2, 3, 7, 63, 64, 65, 130, 64 * 64 + 5])
def test_sum_last_is_the_sum_over_the_last_axis(width):
    """Every width, one tree or several stages of them (above TREE_WIDTH = 64)."""
    rng = np.random.default_rng(width)
    x = rng.normal(size=(3, 5, width)).astype(np.float32)
    got = jax.jit(sum_last)(jnp.asarray(x))
    assert got.shape == (3, 5)
    np.testing.assert_allclose(got, x.astype(np.float64).sum(axis=-1), rtol=1e-5, atol=1e-5)
    # Small integers are summed exactly, whatever the order.
    ints = rng.integers(-50, 50, size=(4, width)).astype(np.float32)
    np.testing.assert_array_equal(sum_last(jnp.asarray(ints)), ints.sum(axis=-1))

