"""Tests for netmorl.mo: min-norm weights against closed forms, DAQP and brute force;
Pareto filtering, hypervolume and weights against obvious slow versions (STYLE.md 6, 8)."""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import moocore
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from netmorl.mo import (
    hypervolume,
    igd,
    min_norm_weights,
    min_norm_weights_np,
    non_dominated,
    pareto_front,
    pareto_stationarity,
    random_simplex,
    simplex_grid,
)

FAST = settings(max_examples=50, deadline=None)
# float32 solver vs float64 reference: objective gap relative to the Gram's scale.
F32_RTOL = 1e-5


def objective(weights: np.ndarray, gram: np.ndarray) -> float:
    weights = np.asarray(weights, dtype=np.float64)
    return float(weights @ gram @ weights)


def gram_scale(gram: np.ndarray) -> float:
    """tr G / M, floored so that an all-zero Gram still gets an absolute tolerance."""
    return max(float(np.trace(gram)) / gram.shape[0], 1e-12)


def random_gradients(seed: int, num_objectives: int, dim: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Row scales spread over two orders of magnitude, like objectives with unequal rewards.
    return rng.normal(size=(num_objectives, dim)) * rng.lognormal(size=(num_objectives, 1))


def solve_f32(gram: np.ndarray) -> np.ndarray:
    return np.asarray(min_norm_weights(jnp.asarray(gram, dtype=jnp.float32)), dtype=np.float64)


def grid_minimum(gram: np.ndarray, divisions: int) -> float:
    grid = simplex_grid(gram.shape[0], divisions)
    return float(np.min(np.einsum("cm,mk,ck->c", grid, gram, grid)))


def assert_on_simplex(weights: np.ndarray) -> None:
    assert np.all(np.isfinite(weights))
    assert np.all(weights >= 0.0)
    assert abs(weights.sum() - 1.0) < 1e-6


# ----------------------------------------------------------------------------- min-norm


def test_single_objective_is_one() -> None:
    np.testing.assert_array_equal(np.asarray(min_norm_weights(jnp.array([[3.0]]))), [1.0])
    np.testing.assert_array_equal(min_norm_weights_np([[3.0]]), [1.0])


@pytest.mark.parametrize(
    ("gradients", "expected"),
    [
        ([[1.0, 0.0], [0.0, 1.0]], [0.5, 0.5]),  # orthogonal, equal norms
        ([[2.0, 0.0], [1.0, 0.0]], [0.0, 1.0]),  # parallel: the shorter one, exactly
        ([[1.0, 0.0], [3.0, 0.0]], [1.0, 0.0]),
        ([[1.0, 1.0], [1.0, 1.0]], [0.5, 0.5]),  # equal gradients: any λ, we return 1/2
        ([[0.0, 0.0], [0.0, 0.0]], [0.5, 0.5]),
        ([[1.0, 0.0], [-1.0, 0.0]], [0.5, 0.5]),  # opposite: the origin is reachable
        ([[2.0, 0.0], [0.0, 1.0]], [0.2, 0.8]),  # λ1 = G22 / (G11 + G22) = 1/5
    ],
)
def test_two_objectives_closed_form_known_values(gradients, expected) -> None:
    g = np.asarray(gradients)
    weights = np.asarray(min_norm_weights(jnp.asarray(g @ g.T, dtype=jnp.float32)))
    np.testing.assert_allclose(weights, expected, rtol=0, atol=1e-7)


@FAST
@given(seed=st.integers(0, 2**32 - 1), dim=st.integers(1, 6))
def test_two_objectives_closed_form_vs_daqp_and_grid(seed: int, dim: int) -> None:
    g = random_gradients(seed, 2, dim)
    gram = g @ g.T
    closed = solve_f32(gram)
    reference = min_norm_weights_np(gram)
    line = np.linspace(0.0, 1.0, 100_001)[:, None] * np.array([1.0, -1.0]) + np.array([0.0, 1.0])
    brute = float(np.min(np.einsum("cm,mk,ck->c", line, gram, line)))
    scale = gram_scale(gram)
    assert_on_simplex(closed)
    assert abs(objective(closed, gram) - objective(reference, gram)) <= F32_RTOL * scale
    # The exact optimum is never above the brute-force grid, and the grid comes close.
    assert objective(closed, gram) <= brute + F32_RTOL * scale
    assert brute - objective(reference, gram) <= 1e-8 * scale


def test_three_orthonormal_gradients_give_uniform_weights() -> None:
    weights = solve_f32(np.eye(3))
    np.testing.assert_allclose(weights, [1 / 3, 1 / 3, 1 / 3], atol=1e-6)
    ps, lam = pareto_stationarity(jnp.eye(3, 5))
    assert float(ps) == pytest.approx(1 / 3, rel=1e-6)
    np.testing.assert_allclose(np.asarray(lam), weights, atol=1e-6)


def test_three_objectives_known_face_solution() -> None:
    # g3 is far from the others, so the optimum lies on the edge {1, 2}: (1/2, 1/2, 0).
    g = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [5.0, 5.0, 5.0]])
    weights = solve_f32(g @ g.T)
    np.testing.assert_allclose(weights, [0.5, 0.5, 0.0], atol=1e-6)
    assert weights[2] == 0.0  # an exact zero, not a clipped-away small positive number


@FAST
@given(
    seed=st.integers(0, 2**32 - 1),
    num_objectives=st.sampled_from([3, 4]),
    dim=st.integers(1, 6),
)
def test_enumeration_vs_daqp_and_grid(seed: int, num_objectives: int, dim: int) -> None:
    g = random_gradients(seed, num_objectives, dim)
    gram = g @ g.T
    exact = solve_f32(gram)
    reference = min_norm_weights_np(gram)
    scale = gram_scale(gram)
    assert_on_simplex(exact)
    assert_on_simplex(reference)
    assert abs(objective(exact, gram) - objective(reference, gram)) <= F32_RTOL * scale
    brute = grid_minimum(gram, 120 if num_objectives == 3 else 36)
    assert objective(exact, gram) <= brute + F32_RTOL * scale


@pytest.mark.parametrize("num_objectives", [3, 4, 6])
def test_enumeration_float64_matches_daqp_to_1e6(num_objectives: int) -> None:
    # Dtype-agnostic: in float64 the enumeration agrees with DAQP to the reference's own
    # accuracy, so any gap above is float32 rounding, not the method.
    with jax.enable_x64(True):
        for seed in range(20):
            g = random_gradients(1000 + seed, num_objectives, 4)
            gram = g @ g.T
            exact = np.asarray(min_norm_weights(jnp.asarray(gram, dtype=jnp.float64)))
            assert exact.dtype == np.float64
            reference = min_norm_weights_np(gram)
            gap = objective(exact, gram) - objective(reference, gram)
            assert gap <= 1e-6 * gram_scale(gram)
            assert_on_simplex(exact)


@FAST
@given(
    gradients=st.integers(2, 4).flatmap(
        lambda m: hnp.arrays(
            np.float64,
            (m, 3),
            elements=st.floats(-10, 10, allow_nan=False, width=32),
        )
    ),
    seed=st.integers(0, 2**32 - 1),
)
def test_min_norm_beats_vertices_and_convex_combinations(gradients: np.ndarray, seed: int) -> None:
    gram = gradients @ gradients.T
    weights = solve_f32(gram)
    assert_on_simplex(weights)
    value = objective(weights, gram)
    tol = F32_RTOL * gram_scale(gram)
    assert value <= np.min(np.diag(gram)) + tol  # every vertex e_m
    others = np.random.default_rng(seed).dirichlet(np.ones(gram.shape[0]), size=64)
    assert np.all(value <= np.einsum("cm,mk,ck->c", others, gram, others) + tol)


@pytest.mark.parametrize(
    "gradients",
    [
        [[1.0, 2.0], [1.0, 2.0], [0.5, -1.0]],  # two identical gradients
        [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]],  # all identical
        [[1.0, 2.0], [0.0, 0.0], [3.0, 1.0]],  # a zero gradient
        [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]],  # G = 0
        [[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [-1.0, -1.0]],  # rank-deficient, PS = 0
    ],
)
def test_singular_gram_gives_finite_optimal_weights(gradients) -> None:
    g = np.asarray(gradients)
    gram = g @ g.T
    weights = solve_f32(gram)
    assert_on_simplex(weights)
    reference = min_norm_weights_np(gram)
    gap = objective(weights, gram) - objective(reference, gram)
    assert gap <= F32_RTOL * gram_scale(gram)


def test_zero_gradient_makes_pareto_stationary() -> None:
    ps, weights = pareto_stationarity(jnp.array([[1.0, 2.0], [0.0, 0.0], [3.0, 1.0]]))
    assert float(ps) <= 1e-10
    np.testing.assert_allclose(np.asarray(weights), [0.0, 1.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("num_objectives", [2, 4])
def test_vmap_over_grams_equals_loop(num_objectives: int) -> None:
    grams = np.stack(
        [(g @ g.T) for g in (random_gradients(s, num_objectives, 3) for s in range(8))]
    )
    batched = np.asarray(jax.jit(jax.vmap(min_norm_weights))(jnp.asarray(grams, jnp.float32)))
    looped = np.stack([solve_f32(gram) for gram in grams])
    assert batched.shape == (8, num_objectives)
    np.testing.assert_allclose(batched, looped, atol=1e-5)


def test_pareto_stationarity_matches_definition_and_accepts_pytrees() -> None:
    g = random_gradients(7, 3, 12)
    ps, weights = pareto_stationarity(jnp.asarray(g.reshape(3, 3, 4), jnp.float32))
    reference = min_norm_weights_np(g @ g.T)
    expected = objective(reference, g @ g.T)
    assert float(ps) == pytest.approx(expected, rel=F32_RTOL, abs=1e-7)
    combined = np.asarray(weights, dtype=np.float64) @ g
    assert float(ps) == pytest.approx(float(combined @ combined), rel=1e-5)
    # The same gradients split across agents as a pytree (one leaf per agent).
    tree = {"agent0": jnp.asarray(g[:, :5]), "agent1": jnp.asarray(g[:, 5:].reshape(3, 7, 1))}
    ps_tree, weights_tree = pareto_stationarity(tree)
    assert float(ps_tree) == pytest.approx(float(ps), rel=1e-5)
    np.testing.assert_allclose(np.asarray(weights_tree), np.asarray(weights), atol=1e-5)
    # One objective: PS is the squared gradient norm.
    ps_one, lam_one = pareto_stationarity(jnp.array([[3.0, 4.0]]))
    assert float(ps_one) == pytest.approx(25.0)
    np.testing.assert_array_equal(np.asarray(lam_one), [1.0])
    # Under jit (M = 2 keeps the compile short) it agrees with the eager call.
    two = jnp.asarray(g[:2], jnp.float32)
    ps_jit, lam_jit = jax.jit(pareto_stationarity)(two)
    ps_eager, lam_eager = pareto_stationarity(two)
    assert float(ps_jit) == pytest.approx(float(ps_eager), rel=1e-6)
    np.testing.assert_allclose(np.asarray(lam_jit), np.asarray(lam_eager), atol=1e-6)


@pytest.mark.parametrize("num_objectives", [2, 3])
def test_non_finite_gram_gives_nan_weights(num_objectives: int) -> None:
    gram = np.eye(num_objectives)
    gram[0, 1] = gram[1, 0] = np.nan
    weights = np.asarray(min_norm_weights(jnp.asarray(gram, dtype=jnp.float32)))
    assert weights.shape == (num_objectives,)
    assert np.all(np.isnan(weights))


def test_min_norm_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        min_norm_weights(jnp.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(3,\)"):
        min_norm_weights_np(np.zeros(3))


# ----------------------------------------------------------------------------- Pareto


def brute_non_dominated(points: np.ndarray, maximize: bool = True) -> np.ndarray:
    """O(N²) Python loop: dominated rows and later copies of a kept row are dropped."""
    sign = 1.0 if maximize else -1.0
    keep = np.ones(len(points), dtype=bool)
    for j, q in enumerate(points):
        for i, p in enumerate(points):
            if i == j:
                continue
            dominates = np.all(sign * p >= sign * q) and np.any(sign * p > sign * q)
            earlier_duplicate = i < j and np.array_equal(p, q)
            if dominates or earlier_duplicate:
                keep[j] = False
                break
    return keep


# Small integer coordinates: plenty of ties and exact duplicates.
point_sets = st.integers(1, 4).flatmap(
    lambda d: hnp.arrays(
        np.float64, st.tuples(st.integers(0, 25), st.just(d)), elements=st.integers(0, 5)
    )
)


@FAST
@given(points=point_sets, maximize=st.booleans())
def test_non_dominated_matches_brute_force(points: np.ndarray, maximize: bool) -> None:
    np.testing.assert_array_equal(
        non_dominated(points, maximize=maximize), brute_non_dominated(points, maximize)
    )


@FAST
@given(points=point_sets, maximize=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_pareto_front_properties(points: np.ndarray, maximize: bool, seed: int) -> None:
    front = pareto_front(points, maximize=maximize)
    sign = 1.0 if maximize else -1.0
    # Idempotent and independent of the order of the rows.
    np.testing.assert_array_equal(pareto_front(front, maximize=maximize), front)
    permuted = points[np.random.default_rng(seed).permutation(len(points))]
    np.testing.assert_array_equal(pareto_front(permuted, maximize=maximize), front)
    # Sorted, distinct, mutually non-dominated.
    assert len(np.unique(front, axis=0)) == len(front)
    np.testing.assert_array_equal(front, np.unique(front, axis=0))  # unique sorts lexically
    for p, q in itertools.permutations(front, 2):
        assert not np.all(sign * p >= sign * q)
    # Every dropped point is dominated by, or equal to, a kept one; none is lost.
    for q in points:
        assert any(np.all(sign * p >= sign * q) for p in front)
    # max on P is min on -P.
    np.testing.assert_array_equal(non_dominated(points), non_dominated(-points, maximize=False))


def test_non_dominated_keeps_first_duplicate_and_drops_dominated() -> None:
    points = np.array([[1.0, 1.0], [0.0, 1.0], [1.0, 1.0], [2.0, 0.0], [0.5, 0.5]])
    np.testing.assert_array_equal(non_dominated(points), [True, False, False, True, False])
    np.testing.assert_array_equal(
        non_dominated(points, maximize=False), [False, True, False, True, True]
    )
    np.testing.assert_array_equal(pareto_front(points), [[1.0, 1.0], [2.0, 0.0]])
    assert non_dominated(np.zeros((0, 3))).shape == (0,)


# ----------------------------------------------------------------------------- hypervolume


def test_hypervolume_staircase_closed_form() -> None:
    staircase = np.array([[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]])
    assert hypervolume(staircase, [0.0, 0.0]) == pytest.approx(6.0)  # 3 + 2 + 1
    assert hypervolume(staircase, [4.0, 4.0], maximize=False) == pytest.approx(6.0)
    assert hypervolume(staircase, [1.0, 0.0]) == pytest.approx(3.0)  # (1, 3) on the boundary
    assert hypervolume(np.zeros((0, 2)), [0.0, 0.0]) == 0.0
    assert hypervolume([[2.0, 3.0, 4.0]], [1.0, 1.0, 1.0]) == pytest.approx(1 * 2 * 3)


def unit_cell_hypervolume(points: np.ndarray) -> int:
    """Integer points in [0, 5]^d, ref 0, maximisation: count covered unit cells."""
    cells = itertools.product(range(5), repeat=points.shape[1])
    return sum(bool(np.any(np.all(points >= np.add(c, 1), axis=1))) for c in cells)


@FAST
@given(points=point_sets.filter(lambda p: p.shape[1] <= 3), extra=st.lists(st.integers(0, 5)))
def test_hypervolume_exact_monotone_and_dominated_adds_nothing(points, extra) -> None:
    d = points.shape[1]
    ref = np.zeros(d)
    value = hypervolume(points, ref)
    assert value == pytest.approx(unit_cell_hypervolume(points))
    # Conventions against moocore itself, both ways.
    assert value == pytest.approx(moocore.hypervolume(points, ref=ref, maximise=True))
    assert hypervolume(points, np.full(d, 6.0), maximize=False) == pytest.approx(
        moocore.hypervolume(points, ref=np.full(d, 6.0))
    )
    # Adding a point never lowers it; adding a dominated (or ref-touching) point is free.
    new_point = np.resize(np.asarray([*extra, 3], dtype=np.float64), d)
    assert hypervolume(np.vstack([points, new_point]), ref) >= value - 1e-12
    if len(points):
        dominated = np.maximum(points[0] - 1.0, 0.0)
        assert hypervolume(np.vstack([points, dominated]), ref) == pytest.approx(value)
    on_ref = new_point.copy()
    on_ref[0] = 0.0
    assert hypervolume(np.vstack([points, on_ref]), ref) == pytest.approx(value)


def test_hypervolume_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match=r"ref must have shape \(2,\).*got shape \(3,\)"):
        hypervolume([[1.0, 2.0]], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"points must be a 2-D.*\(2,\)"):
        hypervolume([1.0, 2.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="points must be finite"):
        hypervolume([[np.nan, 1.0]], [0.0, 0.0])


def test_igd_known_value_and_definition() -> None:
    assert igd([[1.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]) == pytest.approx(1.0)
    rng = np.random.default_rng(3)
    points, reference = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    distances = np.linalg.norm(reference[:, None, :] - points[None, :, :], axis=-1)
    assert igd(points, reference) == pytest.approx(distances.min(axis=1).mean())
    with pytest.raises(ValueError, match="reference_front"):
        igd(points, reference[:, :2])


# ----------------------------------------------------------------------------- weights


@pytest.mark.parametrize(("num_objectives", "divisions"), [(1, 3), (2, 4), (3, 5), (4, 6)])
def test_simplex_grid_count_and_sums(num_objectives: int, divisions: int) -> None:
    grid = simplex_grid(num_objectives, divisions)
    count = math.comb(divisions + num_objectives - 1, num_objectives - 1)
    assert grid.shape == (count, num_objectives)
    np.testing.assert_allclose(grid.sum(axis=1), 1.0, atol=1e-12)
    steps = grid * divisions
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.all(grid >= 0)
    assert len(np.unique(grid, axis=0)) == count
    np.testing.assert_array_equal(grid[-1], np.eye(num_objectives)[0])


def test_simplex_grid_small_case_exactly() -> None:
    expected = [[0.0, 1.0], [0.5, 0.5], [1.0, 0.0]]
    np.testing.assert_array_equal(simplex_grid(2, 2), expected)
    with pytest.raises(ValueError, match="divisions"):
        simplex_grid(3, 0)


def test_random_simplex_is_uniform_and_deterministic() -> None:
    weights = np.asarray(random_simplex(0, 20_000, 2), dtype=np.float64)
    assert weights.shape == (20_000, 2)
    assert np.all(weights >= 0)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)
    # Dirichlet(1, 1): the first weight is uniform on [0, 1] (mean 1/2, variance 1/12).
    assert weights[:, 0].mean() == pytest.approx(0.5, abs=0.01)
    assert weights[:, 0].var() == pytest.approx(1 / 12, abs=0.003)
    three = np.asarray(random_simplex(jax.random.key(1), 5, 3))
    np.testing.assert_array_equal(three, np.asarray(random_simplex(jax.random.key(1), 5, 3)))
    np.testing.assert_array_equal(three, np.asarray(random_simplex(1, 5, 3)))
    assert not np.allclose(three, np.asarray(random_simplex(2, 5, 3)))


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dim=st.integers(1, 6),
       rank_one=st.booleans())
def test_three_objective_closed_form_equals_enumeration(seed: int, dim: int,
                                                        rank_one: bool) -> None:
    """M = 3 has its own closed form; it must reach the objective of the face enumeration
    (float64), also for singular Grams (rank 1: all gradients parallel)."""
    from netmorl.mo.min_norm import _enumerated_weights, _three_objective_weights

    g = random_gradients(seed, 3, dim)
    if rank_one:
        g = g[:, :1] * np.ones((1, dim))
    gram = g @ g.T
    with jax.enable_x64(True):
        ours = np.asarray(_three_objective_weights(jnp.asarray(gram, jnp.float64)))
        ref = np.asarray(_enumerated_weights(jnp.asarray(gram, jnp.float64), 1e-12))
    assert ours.dtype == np.float64
    assert ours.min() >= 0 and abs(ours.sum() - 1) < 1e-9
    assert objective(ours, gram) <= objective(ref, gram) + 1e-9 * gram_scale(gram)
