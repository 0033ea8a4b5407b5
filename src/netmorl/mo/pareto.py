"""Pareto filtering, hypervolume, IGD and preference weights (NumPy).

Convention: objectives are **maximised** by default (the J^m of docs/method.md eq. (M.4) are
returns), ``maximize=False`` switches to minimisation. Point ``p`` dominates ``q`` under
maximisation when ``p ≥ q`` in every coordinate and ``p > q`` in at least one.
Hypervolume and dominance tests run in moocore, which minimises; maximisation is
handled by negating points (and the reference point).
"""

from __future__ import annotations

import functools
import itertools
import math

import jax
import moocore
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "dominates",
    "epsilon_additive",
    "hypervolume",
    "igd",
    "non_dominated",
    "pareto_front",
    "preference_vectors",
    "random_simplex",
    "simplex_grid",
]


def _as_points(points: ArrayLike, name: str = "points") -> np.ndarray:
    """Validate a point set: finite, 2-D [N, d] with d ≥ 1 (N = 0 allowed)."""
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] < 1:
        raise ValueError(f"{name} must be a 2-D array [N, d] with d >= 1, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array!r}")
    return array


def _to_minimisation(array: np.ndarray, maximize: bool) -> np.ndarray:
    return -array if maximize else array


def non_dominated(points: ArrayLike, maximize: bool = True) -> np.ndarray:
    """Mask of the non-dominated rows.

    Args:
        points: [N, d] objective vectors, one row per solution.
        maximize: True (default) if larger is better in every coordinate.

    Returns:
        [N] bool; True where no other row dominates the row. Of exact duplicates of a
        non-dominated point only the **first** is kept, so the kept rows are distinct
        and mutually non-dominated.
    """
    array = _as_points(points)
    if array.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    # moocore's keep_weakly=False drops every duplicate but the first, as documented above.
    mask = moocore.is_nondominated(_to_minimisation(array, maximize), keep_weakly=False)
    return np.asarray(mask, dtype=bool)


def pareto_front(points: ArrayLike, maximize: bool = True) -> np.ndarray:
    """The non-dominated rows of ``points`` ([N, d]), sorted lexicographically: [K, d].

    Sorting is ascending by the first column, ties by the second, and so on, so the
    result does not depend on the order of the input rows.
    """
    array = _as_points(points)
    front = array[non_dominated(array, maximize=maximize)]
    # np.lexsort sorts by the last key first: feed it the columns reversed.
    sorted_front: np.ndarray = front[np.lexsort(front.T[::-1])]
    return sorted_front


def hypervolume(points: ArrayLike, ref: ArrayLike, maximize: bool = True) -> float:
    """Hypervolume of the region dominated by ``points`` and bounded by ``ref``.

    ``HV = vol( union_p { x : ref ≤ x ≤ p } )`` under maximisation (reverse the inequalities
    for ``maximize=False``).

    Args:
        points: [N, d] objective vectors (N = 0 gives 0).
        ref: [d] reference point; it should be worse than every point of interest.
            Points not strictly better than ``ref`` in every coordinate contribute 0.
        maximize: True (default) if larger is better.

    Returns:
        The hypervolume, a float ≥ 0. Computed by ``moocore.hypervolume``, which
        minimises: for maximisation both points and ``ref`` are negated.
    """
    array = _as_points(points)
    reference = np.asarray(ref, dtype=np.float64)
    if reference.shape != (array.shape[1],):
        raise ValueError(
            f"ref must have shape ({array.shape[1]},) to match points [N, {array.shape[1]}], "
            f"got shape {reference.shape}"
        )
    if not np.all(np.isfinite(reference)):
        raise ValueError(f"ref must be finite, got {reference!r}")
    if array.shape[0] == 0:
        return 0.0
    return float(
        moocore.hypervolume(
            _to_minimisation(array, maximize), ref=_to_minimisation(reference, maximize)
        )
    )


def _two_sets(
    what: str, points: ArrayLike, reference: ArrayLike, name: str
) -> tuple[np.ndarray, np.ndarray]:
    """``points [N, d]`` and a reference set ``[K, d]``, both non-empty with one ``d``."""
    array = _as_points(points)
    ref = _as_points(reference, name=name)
    if array.shape[0] == 0 or ref.shape[0] == 0:
        raise ValueError(
            f"{what} needs non-empty sets, got points {array.shape} and {name} {ref.shape}"
        )
    if ref.shape[1] != array.shape[1]:
        raise ValueError(
            f"{name} must have {array.shape[1]} columns like points, got shape {ref.shape}"
        )
    return array, ref


def igd(points: ArrayLike, reference_front: ArrayLike) -> float:
    """Inverted generational distance, by ``moocore.igd``.

    ``IGD(A, R) = (1/|R|) Σ_{r ∈ R} min_{a ∈ A} ||a - r||₂``: the mean distance from each
    point of the reference front R to its nearest point of A. Lower is better;
    symmetric in the max/min convention (distances only).

    points: [N, d] with N ≥ 1; reference_front: [K, d] with K ≥ 1.
    """
    array, reference = _two_sets("igd", points, reference_front, "reference_front")
    return float(moocore.igd(array, ref=reference))


def dominates(a: ArrayLike, b: ArrayLike, maximize: bool = True) -> bool:
    """``a`` Pareto-dominates ``b``: at least as good in every coordinate, better in one.

    ``a, b``: ``[d]`` objective vectors (maximised unless ``maximize=False``).
    """
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"dominates needs two vectors of one shape, got {x.shape} and {y.shape}")
    if not maximize:
        x, y = -x, -y
    return bool(np.all(x >= y) and np.any(x > y))


def epsilon_additive(points: ArrayLike, reference_set: ArrayLike, maximize: bool = True) -> float:
    """The additive ε-indicator ``I_ε+(A, R)``, by ``moocore.epsilon_additive``.

    Under maximisation, the smallest ε such that every ``r ∈ R`` is weakly dominated by some
    ``a + ε·1`` with ``a ∈ A``::

        I_ε+(A, R) = max_{r ∈ R} min_{a ∈ A} max_m (r_m − a_m)

    (``a_m − r_m`` under minimisation). ``I_ε+(A, R) ≤ 0`` iff A weakly dominates R.

    points (A): ``[N, d]``, N ≥ 1; reference_set (R): ``[K, d]``, K ≥ 1.
    """
    array, reference = _two_sets("epsilon_additive", points, reference_set, "reference_set")
    return float(moocore.epsilon_additive(array, ref=reference, maximise=maximize))


def simplex_grid(num_objectives: int, divisions: int) -> np.ndarray:
    """All weight vectors with entries k / divisions summing to 1.

    Returns:
        [C(divisions + M - 1, M - 1), M] float64, rows in lexicographically increasing
        order (the first row is the vertex e_M, the last e_1).

    Built by stars and bars: each choice of M - 1 bar positions among
    divisions + M - 1 slots is one composition of ``divisions`` into M parts.
    """
    if num_objectives < 1:
        raise ValueError(f"num_objectives must be >= 1, got {num_objectives}")
    if divisions < 1:
        raise ValueError(f"divisions must be >= 1, got {divisions}")
    slots = divisions + num_objectives - 1
    rows = []
    for bars in itertools.combinations(range(slots), num_objectives - 1):
        edges = (-1, *bars, slots)
        rows.append([edges[k + 1] - edges[k] - 1 for k in range(num_objectives)])
    return np.array(rows, dtype=np.float64) / divisions


def preference_vectors(count: int, num_objectives: int) -> np.ndarray:
    """``count`` preference vectors spread over the simplex Δ_M, ``[count, M]``.

    The rows of the coarsest :func:`simplex_grid` with at least ``count`` points; when it has
    more, a deterministic farthest-point subset that starts from the vertices (so 3 vectors
    for M = 2 are (1, 0), (½, ½), (0, 1)), in the grid's order.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"the number of preferences must be a positive integer, got {count!r}")
    if num_objectives == 1:
        return np.ones((1, 1))
    divisions = 1
    while math.comb(divisions + num_objectives - 1, num_objectives - 1) < count:
        divisions += 1
    grid = simplex_grid(num_objectives, divisions)
    if len(grid) == count:
        return grid
    vertices = [int(np.flatnonzero(np.all(np.isclose(grid, e), axis=1))[0])
                for e in np.eye(num_objectives)]
    chosen = vertices[:count]
    while len(chosen) < count:
        dist = np.min(np.linalg.norm(grid[:, None] - grid[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(dist)))
    return grid[sorted(chosen)]


@functools.partial(jax.jit, static_argnums=(1, 2))
def _dirichlet_ones(key: jax.Array, count: int, num_objectives: int) -> jax.Array:
    # Dirichlet(1, …, 1) is normalised i.i.d. Exp(1): exact, and far cheaper to compile
    # than jax.random.dirichlet's general gamma sampler.
    draws = jax.random.exponential(key, (count, num_objectives))
    return draws / draws.sum(axis=1, keepdims=True)


def random_simplex(key_or_seed: jax.Array | int, count: int, num_objectives: int) -> jax.Array:
    """``count`` weight vectors drawn uniformly from the simplex Δ_M (Dirichlet(1, …, 1)).

    Args:
        key_or_seed: a JAX PRNG key, or an int seed (turned into ``jax.random.key``).
        count: number of vectors.
        num_objectives: M.

    Returns:
        [count, M] JAX array (default float dtype); the same key or seed gives the same
        vectors.
    """
    if num_objectives < 1 or count < 0:
        raise ValueError(
            f"need num_objectives >= 1 and count >= 0, got {num_objectives} and {count}"
        )
    if isinstance(key_or_seed, (int, np.integer)):
        key = jax.random.key(int(key_or_seed))
    else:
        key = key_or_seed
    weights: jax.Array = _dirichlet_ones(key, int(count), int(num_objectives))
    return weights
