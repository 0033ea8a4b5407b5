"""The critic's kernels (netmorl.kernels): each fast kernel against its one-hot / segment_sum
reference and a plain NumPy loop, on random inputs and edge cases (empty batch, one agent,
padding columns, repeated rows, more columns than are unrolled), and the reference kernels
through a whole GT-MOAC training run."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import kernels
from netmorl.algos import features, gtmoac, td
from netmorl.kernels import columns

# (lead batch shape, columns F, agents n): an ordinary case, an empty batch, one agent, and
# more columns than the fast kernels unroll (their fori_loop path).
CASES = [((3, 2), 4, 5), ((0,), 3, 4), ((2,), 3, 1), ((2,), columns.UNROLL_COLUMNS + 3, 3)]


def _inputs(seed: int, lead: tuple[int, ...], num_cols: int, n: int, num_rows: int = 11):
    """Random table [N, M], rows [..., F, n] (repeats likely), a mask with padding columns."""
    rng = np.random.default_rng(seed)
    table = jnp.asarray(rng.normal(size=(num_rows, 2)), jnp.float32)
    rows = jnp.asarray(rng.integers(0, num_rows - 3, size=(*lead, num_cols, n)), jnp.int32)
    mask = rng.random((num_cols, n)) < 0.7
    mask[0] = False  # a whole padding column
    return table, rows, jnp.asarray(mask, jnp.float32), rng


def _loop_gather(table, rows, mask, cols, moves=(0,)):
    """``Σ_f mask · table[rows + move]`` by Python loops: ``[..., n, len(moves), M]``."""
    table, rows, mask = np.asarray(table), np.asarray(rows), np.asarray(mask)
    lead, n = rows.shape[:-2], rows.shape[-1]
    out = np.zeros((*lead, n, len(moves), table.shape[1]))
    for index in np.ndindex(*lead):
        for f in cols:
            for i in range(n):
                for a, move in enumerate(moves):
                    out[index + (i, a)] += mask[f, i] * table[rows[index + (f, i)] + move]
    return out


@pytest.mark.parametrize(("lead", "num_cols", "n"), CASES)
def test_gathers_match_reference_and_loop(lead, num_cols, n):
    table, rows, mask, _ = _inputs(1, lead, num_cols, n)
    cols = np.arange(1, num_cols)[::2]
    fast = columns.gather_columns(table, rows, mask, cols)
    ref = columns.gather_columns(table, rows, mask, cols, "reference")
    assert fast.shape == ref.shape == (*lead, n, 2)
    np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ref, _loop_gather(table, rows, mask, cols)[..., 0, :], rtol=1e-5,
                               atol=1e-6)
    init = jnp.ones((*lead, n, 1, 2))
    fast_a = columns.gather_action_columns(table, rows, mask, cols, 3, 1, init)
    ref_a = columns.gather_action_columns(table, rows, mask, cols, 3, 1, init, "reference")
    assert fast_a.shape == (*lead, n, 3, 2)
    np.testing.assert_allclose(fast_a, ref_a, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ref_a, 1 + _loop_gather(table, rows, mask, cols, (0, 1, 2)),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(("lead", "num_cols", "n"), CASES)
def test_scatters_match_reference_and_loop(lead, num_cols, n):
    table, rows, mask, rng = _inputs(2, lead, num_cols, n)
    values = jnp.asarray(rng.normal(size=(*lead, n, 2)), jnp.float32)
    cols = np.arange(num_cols)
    fast = columns.scatter_columns(table, rows, mask, values, cols)
    ref = columns.scatter_columns(table, rows, mask, values, cols, "reference")
    np.testing.assert_allclose(fast, ref, rtol=1e-5, atol=1e-5)
    expected = np.array(table, np.float64)
    r, m, v = np.asarray(rows), np.asarray(mask), np.asarray(values)
    for index in np.ndindex(*lead):
        for f in cols:
            for i in range(n):
                expected[r[index + (f, i)]] += m[f, i] * v[index + (i,)]
    np.testing.assert_allclose(ref, expected, rtol=1e-5, atol=1e-5)
    # Rows that no column reads stay as they were.
    untouched = np.setdiff1d(np.arange(table.shape[0]), r[..., cols, :][..., m[cols] > 0])
    np.testing.assert_array_equal(np.asarray(fast)[untouched], np.asarray(table)[untouched])


def test_contiguous_rows_match_reference():
    table, _, _, rng = _inputs(3, (1,), 1, 1)
    values = jnp.asarray(rng.normal(size=(4, 2)), jnp.float32)
    start = jnp.asarray(5)  # traced starts, as inside the scans
    for kernel in kernels.KERNELS:
        np.testing.assert_array_equal(columns.read_rows(table, start, 4, kernel), table[5:9])
        added = columns.add_rows(table, start, values, kernel)
        np.testing.assert_allclose(added, table.at[5:9].add(values), rtol=1e-7)
        assert columns.read_rows(table, start, 0, kernel).shape == (0, 2)


def test_scan_batch_matches_the_python_loop():
    """Chunks of episodes in (t, j) order, forwards and backwards: the same carry and ys."""
    x = jnp.arange(4 * 6 * 2, dtype=jnp.float32).reshape(4, 6, 2)

    def body(carry, t, j):
        part = kernels.batch_slice(x, t, j, 2)  # [2, 2]
        return carry * 0.5 + part.sum(), part.mean(axis=0)

    for reverse in (False, True):
        fast = kernels.scan_batch(body, jnp.zeros(()), 4, 6, 2, reverse)
        ref = kernels.scan_batch_reference(body, jnp.zeros(()), 4, 6, 2, reverse)
        assert fast[1].shape == ref[1].shape == (4, 3, 2)
        np.testing.assert_allclose(fast[0], ref[0], rtol=1e-6)
        np.testing.assert_allclose(fast[1], ref[1], rtol=1e-6)


@pytest.mark.parametrize(("n", "block"), [(7, 3), (6, 3), (4, 8), (1, 1)])
def test_agent_blocks_fit_each_agent_once(n, block):
    """Blocks in a loop plus the rest give every agent the fit it gets all at once."""
    rng = np.random.default_rng(4)
    weights = jnp.asarray(rng.normal(size=(3, n, 2)), jnp.float32)
    rewards = jnp.asarray(rng.normal(size=(5, n, 2)), jnp.float32)

    def fit(w, start, count, r):
        ids = start + jnp.arange(count)  # the agents' own ids must line up with their data
        new = w + r.sum(axis=0) * (1.0 + ids[:, None])
        return new, jnp.sum(new**2, axis=(0, 1))

    blocked, sq = kernels.over_agent_blocks(fit, weights, rewards, block)
    whole, sq_whole = fit(weights, 0, n, rewards)
    np.testing.assert_allclose(blocked, whole, rtol=1e-6)
    np.testing.assert_allclose(sq, sq_whole, rtol=1e-5)


def test_kernel_names_are_checked():
    with pytest.raises(ValueError, match="unknown kernel 'slow'; choose one of"):
        columns.gather_columns(jnp.zeros((2, 1)), jnp.zeros((1, 1, 1), jnp.int32),
                               jnp.ones((1, 1)), np.arange(1), "slow")
    robots = netmorl.make("robot-paths-v0", network="3-3-2")
    with pytest.raises(ValueError, match="unknown kernel 'slow'"):
        features.make_feature_map(robots.spec, 1, kernel="slow")
    with pytest.raises(ValueError, match="unknown kernel"), kernels.using("slow"):
        pass
    assert features.make_feature_map(robots.spec, 1).kernel == "fast"
    with kernels.using("reference"):
        assert features.make_feature_map(robots.spec, 1).kernel == "reference"
    assert kernels.default_kernel() == "fast"


def test_feature_products_on_reference_kernels():
    """Values, action values, visit counts and TD steps of the default map (its step block
    read and written as slabs) with padding slots (a star: neighbourhoods of different
    sizes) give the same numbers on both kernels."""
    name = "local"
    env = netmorl.make("epidemic-v0", n=5, topology="star", horizon=3)
    spec = env.spec
    fast = features.make_feature_map(spec, 1, name, True)
    ref = features.make_feature_map(spec, 1, name, True, kernel="reference")
    assert not fast.mask.all()  # padding slots present
    rng = np.random.default_rng(5)
    batch = 3
    states = jnp.asarray(rng.integers(0, 2, (spec.horizon + 1, batch, spec.n)), jnp.int32)
    actions = jnp.asarray(rng.integers(0, spec.num_actions, (spec.horizon, batch, spec.n)),
                          jnp.int32)
    rewards = jnp.asarray(rng.normal(size=(spec.horizon, batch, spec.n, 2)), jnp.float32)
    gamma = jnp.asarray([0.9, 0.8], jnp.float32)
    weights = jnp.asarray(rng.normal(size=(fast.num_features, spec.n, 2)), jnp.float32)

    @jax.jit
    def products(fmap, weights):
        idx = features.feature_indices(fmap, states[0], 0, actions[0])
        return (features.linear_values(weights, fmap, idx),
                features.action_values(weights, fmap, states[1], 1),
                td.visit_counts(fmap, states, actions),
                *td.td_update(weights, fmap, states, actions, rewards, gamma, 1.0, 2))

    ours, theirs = products(fast, weights), products(ref, weights)
    for name, x, y in zip(["values", "action values", "counts", "weights", "td_rms"], ours,
                          theirs, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(ours[2], theirs[2])  # counts are exact integers
    w_fast = ours[3]
    assert float(jnp.max(jnp.abs(w_fast - weights))) > 1e-3  # the step did something


def test_whole_gtmoac_run_on_reference_kernels():
    """Two GT-MOAC iterations on the reference kernels (feature maps built inside
    ``kernels.using``) give the parameters and metrics of the fast kernels. The pairwise map
    takes the general actor path, so the actor's critic reads go through the kernels too."""
    cfg = gtmoac.Config(batch_size=4, critic_passes=2, features="pairwise")
    env = netmorl.make("robot-paths-v0", network="3-3-2", robots_per_start=2, horizon=4)
    key = jax.random.key(0)
    fast_state, fast_metrics = jax.jit(gtmoac.make_train(env, cfg, 2))(key)
    with kernels.using("reference"):
        train_ref = gtmoac.make_train(env, cfg, 2)
    ref_state, ref_metrics = jax.jit(train_ref)(key)
    for name in ("theta", "critic", "lam"):
        np.testing.assert_allclose(getattr(ref_state, name), getattr(fast_state, name),
                                   rtol=1e-4, atol=1e-6, err_msg=name)
    for name in ("J_sample", "td_error", "ps_sample"):
        np.testing.assert_allclose(ref_metrics[name], fast_metrics[name], rtol=1e-4, atol=1e-7,
                                   err_msg=name)
    assert float(jnp.max(jnp.abs(fast_state.theta))) > 0  # the actor moved
