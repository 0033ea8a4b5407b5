"""Min-norm (MGDA) weights and Pareto-stationarity (docs/method.md eqs. (M.7), (G.12)).

Given per-objective gradients ``g^1..g^M`` and their Gram matrix
``G_{mm'} = <g^m, g^{m'}>``, the min-norm weights solve

    (G.12)  λ̂ = argmin_{λ ∈ Δ_M} λᵀ G λ,    Δ_M = {λ ≥ 0, Σ_m λ_m = 1},

and the Pareto-stationarity measure (M.7) is the optimal value,
``PS = min_{λ ∈ Δ_M} || Σ_m λ_m g^m ||² = λ̂ᵀ G λ̂``.

The JAX solver is exact (no iterations, no step sizes): closed form for M = 2 and
active-set enumeration over the faces of the simplex for M ≥ 3. It is meant for the
small M of multi-objective RL (1..6); the number of faces grows as 2^M.
"""

from __future__ import annotations

import functools
import itertools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

__all__ = ["min_norm_weights", "min_norm_weights_np", "pareto_stationarity"]

# Enumeration solves 2^M - 1 small KKT systems; beyond this it stops being cheap.
_MAX_ENUMERATED_OBJECTIVES = 10


def _check_gram_shape(shape: tuple[int, ...]) -> int:
    if len(shape) != 2 or shape[0] != shape[1] or shape[0] < 1:
        raise ValueError(f"gram must be a square [M, M] matrix with M >= 1, got shape {shape}")
    return int(shape[0])


def _two_objective_weights(gram: jax.Array) -> jax.Array:
    """Exact min-norm weights for M = 2 (closed form of eq. (G.12)).

    ``λ_1 = clip((G22 - G12) / (G11 + G22 - 2 G12), 0, 1)``; the denominator is
    ``||g^1 - g^2||²``. When it is zero the two gradients are equal and every λ is
    optimal, so the symmetric answer [0.5, 0.5] is returned.
    """
    g11, g12, g22 = gram[0, 0], 0.5 * (gram[0, 1] + gram[1, 0]), gram[1, 1]
    gap = g11 + g22 - 2.0 * g12
    has_gap = gap > 0
    # Double-where: keeps the discarded branch (and its gradient) free of 0/0.
    safe_gap = jnp.where(has_gap, gap, jnp.ones_like(gap))
    lam1 = jnp.where(has_gap, jnp.clip((g22 - g12) / safe_gap, 0.0, 1.0), 0.5)
    return jnp.stack([lam1, 1.0 - lam1]).astype(gram.dtype)


def _three_objective_weights(gram: jax.Array) -> jax.Array:
    """Exact min-norm weights for M = 3 in closed form, elementwise (vmaps at full speed).

    The optimum lies in the relative interior of a face of Δ_3 (see
    :func:`_enumerated_weights`). Candidates: each edge ``{m, k}`` by the M = 2 closed form
    (which covers the vertices by clipping), and the interior point of ``min λᵀGλ`` s.t.
    ``Σ λ = 1``, which is ``λ ∝ adj(G) 1``: for invertible G this is ``G⁻¹ 1 / 1ᵀG⁻¹1``,
    and for G of rank 2 it is the affine combination with ``Σ_m λ_m g^m = 0``; for rank ≤ 1
    ``adj(G) = 0`` and an edge is optimal. As in the enumeration, each candidate is made
    feasible (clipped, renormalised) and the best under ``λᵀGλ`` wins (the first on ties).

    Written on the six distinct entries of G as scalars, without gathers, scatters or a
    dot: vmapped over 10^5 agents' Grams it is one elementwise pass.
    """
    g = 0.5 * (gram + gram.T)
    g00, g11, g22 = g[0, 0], g[1, 1], g[2, 2]
    g01, g02, g12 = g[0, 1], g[0, 2], g[1, 2]
    zero = jnp.zeros_like(g00)

    def edge(gmm: jax.Array, gmk: jax.Array, gkk: jax.Array) -> jax.Array:
        """λ_m of the M = 2 closed form on the edge {m, k} (:func:`_two_objective_weights`)."""
        gap = gmm + gkk - 2.0 * gmk
        has_gap = gap > 0
        safe_gap = jnp.where(has_gap, gap, jnp.ones_like(gap))
        return jnp.where(has_gap, jnp.clip((gkk - gmk) / safe_gap, 0.0, 1.0), 0.5)

    l01, l02, l12 = edge(g00, g01, g11), edge(g00, g02, g22), edge(g11, g12, g22)
    candidates: list[tuple[jax.Array, ...]] = [
        (l01, 1.0 - l01, zero), (l02, zero, 1.0 - l02), (zero, l12, 1.0 - l12)
    ]
    a00, a11, a22 = g11 * g22 - g12**2, g00 * g22 - g02**2, g00 * g11 - g01**2
    a01, a02, a12 = g02 * g12 - g01 * g22, g01 * g12 - g02 * g11, g01 * g02 - g00 * g12
    interior = [jnp.maximum(v, 0.0) for v in (a00 + a01 + a02, a01 + a11 + a12, a02 + a12 + a22)]
    total = interior[0] + interior[1] + interior[2]
    valid = jnp.isfinite(total) & (total > 0)
    safe_total = jnp.where(valid, total, 1.0)
    candidates.append(tuple(jnp.where(valid, v / safe_total, c)
                            for v, c in zip(interior, candidates[0], strict=True)))

    def objective(lam: tuple[jax.Array, ...]) -> jax.Array:
        x0, x1, x2 = lam
        return (x0 * x0 * g00 + x1 * x1 * g11 + x2 * x2 * g22
                + 2.0 * (x0 * x1 * g01 + x0 * x2 * g02 + x1 * x2 * g12))

    best, best_value = candidates[0], objective(candidates[0])
    for lam in candidates[1:]:
        value = objective(lam)
        better = value < best_value
        best = tuple(jnp.where(better, v, b) for v, b in zip(lam, best, strict=True))
        best_value = jnp.where(better, value, best_value)
    return jnp.stack(best).astype(gram.dtype)


def _support_masks(num_objectives: int) -> np.ndarray:
    """All non-empty faces of Δ_M as 0/1 masks: [2^M - 1, M] (a static constant)."""
    return np.array(
        [bits for bits in itertools.product((0.0, 1.0), repeat=num_objectives) if any(bits)]
    )


def _enumerated_weights(gram: jax.Array, ridge: float) -> jax.Array:
    """Exact min-norm weights for M ≥ 3 by enumerating the faces of the simplex.

    The minimiser of a convex quadratic over Δ_M lies in the relative interior of some
    face S, where it is the minimiser of ``λᵀGλ`` on the affine hull of S:

        [ G_SS  1 ] [λ_S]   [0]
        [ 1ᵀ    0 ] [nu ] = [1],     λ_j = 0 for j ∉ S.

    The bordered system is used rather than ``G_SS⁻¹ 1`` because it stays non-singular
    whenever the gradients on S are affinely independent, even if G_SS is singular
    (e.g. g and -g, optimum 0), and by Carathéodory some optimal point has such a
    support. The ridge is only a backstop for the remaining degenerate faces.

    Every face's system is solved at once with static shapes (off-support rows and
    columns replaced by the identity so that λ_j = 0 there). Each candidate is then
    mapped onto the simplex (negative entries clipped, renormalised), which makes every
    candidate a feasible point: the true optimum is among them, and infeasible or
    ill-conditioned faces can only offer worse points, never wrong ones. The best
    candidate under the *unregularised* objective wins. Vertices always give a
    well-posed system, so at least M finite candidates exist.

    gram: [M, M]; returns λ: [M].
    """
    num_objectives = gram.shape[0]
    dtype = gram.dtype
    gram = 0.5 * (gram + gram.T)
    # ridge · (trace / M) · I: scale-free regularisation so that a singular G (equal or
    # zero gradients) still gives non-singular KKT systems on the larger faces.
    scale = jnp.trace(gram) / num_objectives
    scale = jnp.where(scale > 0, scale, jnp.ones_like(scale))
    regularised = gram + ridge * scale * jnp.eye(num_objectives, dtype=dtype)

    masks = jnp.asarray(_support_masks(num_objectives), dtype=dtype)  # [F, M]
    outer = masks[:, :, None] * masks[:, None, :]  # [F, M, M]
    off_support = jax.vmap(jnp.diag)(1.0 - masks)  # [F, M, M]
    top_left = outer * regularised[None] + off_support
    kkt = jnp.concatenate(
        [
            jnp.concatenate([top_left, masks[:, :, None]], axis=2),
            jnp.concatenate([masks[:, None, :], jnp.zeros_like(masks[:, :1, None])], axis=2),
        ],
        axis=1,
    )  # [F, M + 1, M + 1]
    rhs = jnp.zeros((masks.shape[0], num_objectives + 1), dtype=dtype).at[:, -1].set(1.0)
    solution = jnp.linalg.solve(kkt, rhs[..., None])[..., 0]  # [F, M + 1]

    candidates = jnp.clip(solution[:, :num_objectives], 0.0, None) * masks
    totals = candidates.sum(axis=1, keepdims=True)
    valid = jnp.all(jnp.isfinite(candidates), axis=1) & (totals[:, 0] > 0)
    candidates = jnp.where(valid[:, None], candidates / jnp.where(valid[:, None], totals, 1.0), 0.0)
    objective = jnp.einsum("fm,mk,fk->f", candidates, gram, candidates)
    objective = jnp.where(valid, objective, jnp.inf)
    return candidates[jnp.argmin(objective)]


@functools.partial(jax.jit, static_argnames=("ridge",))
def _min_norm_weights_jit(gram: jax.Array, ridge: float) -> jax.Array:
    # Compiled once per (M, dtype): the enumeration is dozens of small ops, slow eagerly.
    num_objectives = gram.shape[0]
    if num_objectives == 1:
        return jnp.ones((1,), dtype=gram.dtype)
    if num_objectives == 2:
        weights = _two_objective_weights(gram)
    elif num_objectives == 3:
        weights = _three_objective_weights(gram)
    else:
        weights = _enumerated_weights(gram, ridge)
    # A NaN/inf Gram (e.g. diverged gradients) must surface as NaN weights, not as a
    # plausible-looking λ that a jitted training loop would silently keep using.
    return jnp.where(jnp.all(jnp.isfinite(gram)), weights, jnp.nan)


def min_norm_weights(gram: ArrayLike, ridge: float = 1e-12) -> jax.Array:
    """Min-norm weights ``λ̂ = argmin_{λ ∈ Δ_M} λᵀ G λ`` (docs/method.md eq. (G.12)), exactly.

    Args:
        gram: [M, M] symmetric positive semi-definite Gram matrix,
            ``G_{mm'} = <g^m, g^{m'}>``. Any float dtype; the result has the same dtype
            (integers are promoted to the default float).
        ridge: relative ridge for M ≥ 3, ``G + ridge · (tr G / M) · I`` in the KKT
            systems only, so that singular G is handled. The returned λ is chosen by the
            unregularised objective.

    Returns:
        λ: [M], on the simplex (λ ≥ 0, Σ λ = 1); all NaN if gram is not finite (M ≥ 2).

    M = 1 gives [1]; M = 2 uses the closed form (equal gradients give [0.5, 0.5]); M = 3
    the closed form over the faces of Δ_3 (an adjugate for the interior); M ≥ 4 enumerates
    the 2^M - 1 faces of Δ_M by small linear solves. Pure and shape-static: works under
    ``jit`` and ``vmap`` (vmap over a batch of [M, M] matrices).
    """
    gram = jnp.asarray(gram)
    num_objectives = _check_gram_shape(tuple(gram.shape))
    if num_objectives > _MAX_ENUMERATED_OBJECTIVES:
        raise ValueError(
            f"min_norm_weights enumerates 2^M faces; M = {num_objectives} is too large "
            f"(at most {_MAX_ENUMERATED_OBJECTIVES})"
        )
    if not jnp.issubdtype(gram.dtype, jnp.floating):
        gram = gram.astype(jnp.result_type(float))
    weights: jax.Array = _min_norm_weights_jit(gram, ridge=float(ridge))
    return weights


def _flatten_objective_gradients(grads: Any) -> jax.Array:
    """[M, ...] array, or a pytree whose leaves all lead with M, → [M, D]."""
    leaves = jax.tree_util.tree_leaves(grads)
    if not leaves:
        raise ValueError("grads is empty: expected an array [M, ...] or a pytree of them")
    num_objectives = jnp.shape(leaves[0])[0] if jnp.ndim(leaves[0]) > 0 else None
    flat = []
    for leaf in leaves:
        leaf = jnp.asarray(leaf)
        if leaf.ndim == 0 or leaf.shape[0] != num_objectives:
            raise ValueError(
                f"every gradient leaf must lead with the objective axis M = {num_objectives}, "
                f"got shape {leaf.shape}"
            )
        flat.append(leaf.reshape(leaf.shape[0], -1))
    return jnp.concatenate(flat, axis=1)


def pareto_stationarity(grads: Any) -> tuple[jax.Array, jax.Array]:
    """Pareto-stationarity ``PS = min_{λ ∈ Δ_M} || Σ_m λ_m g^m ||²`` (docs/method.md eq. (M.7)).

    Args:
        grads: [M, ...] per-objective gradients (any trailing shape), or a pytree whose
            leaves all have leading axis M (e.g. one leaf per agent).

    Returns:
        (ps, λ): ps is a scalar ≥ 0, λ: [M] the min-norm weights of eq. (G.12).

    λ comes from the Gram matrix ``G = g gᵀ``; ps is the squared norm of the combined
    gradient ``Σ_m λ_m g^m`` itself, which cannot come out negative by rounding the way
    ``λᵀGλ`` can.
    """
    flat = _flatten_objective_gradients(grads)  # [M, D]
    gram = flat @ flat.T
    weights = min_norm_weights(gram)
    # A weighted sum of rows, not a [M] @ [M, D] dot, which is several times slower on CPU.
    combined = jnp.sum(weights[:, None] * flat, axis=0)
    return jnp.vdot(combined, combined), weights


def min_norm_weights_np(gram: ArrayLike) -> np.ndarray:
    """Reference min-norm weights in NumPy/float64, by the QP solver DAQP.

    Solves eq. (G.12), ``min ½ λᵀ(2G)λ  s.t.  0 ≤ λ ≤ 1, 1ᵀλ = 1``, with ``daqp.solve``
    (its automatic proximal regularisation handles singular G). Slow next to
    :func:`min_norm_weights`; meant as the independent reference in tests.

    gram: [M, M] symmetric PSD; returns λ: [M] float64 on the simplex.
    """
    import daqp  # optional: only the reference solver needs it

    matrix = np.asarray(gram, dtype=np.float64)
    num_objectives = _check_gram_shape(matrix.shape)
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"gram must be finite, got {matrix!r}")
    if num_objectives == 1:
        return np.ones(1)
    matrix = 0.5 * (matrix + matrix.T)
    # The first M bounds are simple bounds on λ; the last row of A is the equality Σλ = 1.
    upper = np.concatenate([np.ones(num_objectives), [1.0]])
    lower = np.concatenate([np.zeros(num_objectives), [1.0]])
    sense = np.concatenate([np.zeros(num_objectives), [5]]).astype(np.int32)  # 5: equality
    weights, _, exitflag, _ = daqp.solve(
        2.0 * matrix,
        np.zeros(num_objectives),
        np.ones((1, num_objectives)),
        upper,
        lower,
        sense,
    )
    if exitflag < 1:
        raise RuntimeError(f"daqp failed on gram={matrix!r} (exitflag {exitflag})")
    # Remove the solver's feasibility slack (~1e-6) so the result is exactly on Δ_M.
    feasible: np.ndarray = np.clip(np.asarray(weights, dtype=np.float64), 0.0, None)
    normalised: np.ndarray = feasible / feasible.sum()
    return normalised
