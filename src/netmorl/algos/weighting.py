"""GT-MOAC's Pareto weights (docs/method.md, eqs. (G.12)–(G.14)).

The per-objective gradients ``g^m`` of all agents are combined by the min-norm weights λ of
their Gram matrix ``G = Σ_i ⟨g_i^m, g_i^{m'}⟩``: found centrally (one exact ``G``), by K rounds
of Metropolis consensus over the interaction graph (each agent then solves its own M×M
problem), or fixed to a preference (linear scalarization); with momentum
``λ ← (1 − η_λ) λ + η_λ λ̂``.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos.reduce import sum_last
from netmorl.mo import min_norm_weights

__all__ = [
    "WeightSettings",
    "consensus_average",
    "consensus_error",
    "local_grams",
    "metropolis_weights",
    "pareto_weights",
]


class WeightSettings(Protocol):
    """The settings the Pareto weights read (:class:`netmorl.algos.gtmoac.Config` has them)."""

    @property
    def lambda_mode(self) -> str: ...  # "central", "consensus" or "fixed"
    @property
    def lambda_momentum(self) -> float: ...  # η_λ
    @property
    def consensus_rounds(self) -> int: ...  # K


def local_grams(grads: jax.Array) -> jax.Array:
    """Each agent's block of the Gram matrix, ``⟨g_i^m, g_i^{m'}⟩``: ``[M, n, S, A]`` →
    ``[n, M, M]``; ``G = Σ_i`` of it.

    One pair of objectives at a time (the matrix is symmetric), each sum over ``(s, a)`` a
    tree of adds (:func:`~netmorl.algos.reduce.sum_last`): on CPU, ``jnp.sum`` of a product
    or an einsum (a dot batched over n) is several times slower. Built as ``[n, M, M]``,
    XLA computes every entry of an agent in one pass over its gradients (six separate
    ``[n]`` sums would stream the gradients six times: 1.9x slower at 10^5 agents)."""
    num_obj = grads.shape[0]
    flat = grads.reshape(num_obj, grads.shape[1], -1)  # [M, n, S·A]
    return _symmetric({(m, k): sum_last(flat[m] * flat[k])
                       for m in range(num_obj) for k in range(m, num_obj)}, num_obj)


def _symmetric(upper: dict[tuple[int, int], jax.Array], num_obj: int) -> jax.Array:
    """The symmetric ``[..., M, M]`` matrix whose entries ``(m, k)``, ``m ≤ k``, are
    ``upper[m, k]`` (each ``[...]``), built by stacking (no scatter)."""
    rows = [jnp.stack([upper[min(m, k), max(m, k)] for k in range(num_obj)], axis=-1)
            for m in range(num_obj)]
    return jnp.stack(rows, axis=-2)


def metropolis_weights(graph: Any) -> tuple[np.ndarray, np.ndarray]:
    """Metropolis consensus weights on the interaction graph, as padded neighbour arrays.

    ``W_ij = 1 / (1 + max(d_i, d_j))`` on each edge, ``W_ii = 1 − Σ_j W_ij``: symmetric and
    doubly stochastic, so repeated averaging keeps the mean and, on a connected graph,
    converges to it.

    Returns:
        ``(neighbours [n, K], weights [n, K])``: 1-hop neighbours (padded with the agent
        itself) and ``W_ij`` (0 on padding). The self weight is implicit.
    """
    nbh = graph.neighbourhoods(1)
    index, mask = nbh.index[:, 1:], nbh.mask[:, 1:]
    if index.shape[1] == 0:  # no edges at all
        index, mask = nbh.index[:, :1], np.zeros_like(nbh.mask[:, :1])
    degree = graph.degrees()
    weights = np.where(mask, 1.0 / (1.0 + np.maximum(degree[:, None], degree[index])), 0.0)
    return index.astype(np.int32), weights


def consensus_average(values: jax.Array, neighbours: Any, weights: Any, rounds: Any) -> jax.Array:
    """``rounds`` rounds of ``x_i ← x_i + Σ_j W_ij (x_j − x_i)`` (Metropolis averaging).

    Args:
        values: ``[n, ...]`` each agent's value.
        neighbours, weights: ``[n, K]`` from :func:`metropolis_weights`.
        rounds: K ≥ 0 (a Python int, or traced).

    Returns:
        ``[n, ...]``: every round preserves the mean over agents.
    """
    nbrs = jnp.asarray(neighbours)
    w = jnp.asarray(weights, values.dtype).reshape(weights.shape + (1,) * (values.ndim - 1))

    def one_round(_: int, x: jax.Array) -> jax.Array:
        # One neighbour slot at a time: no [n, K, ...] temporary, gathers of whole rows.
        # (Rounds stay in a loop: unrolled, XLA fuses gathers of gathers and recomputes.)
        total = x
        for k in range(nbrs.shape[1]):
            total = total + w[:, k] * (x[nbrs[:, k]] - x)
        return total

    return jax.lax.fori_loop(0, rounds, one_round, values)


def pareto_weights(
    grads: jax.Array,
    lam: jax.Array,
    cfg: WeightSettings,
    consensus: tuple[Any, Any] | None = None,
    preference: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Every agent's Pareto weights (G.12)–(G.14), with momentum ``λ ← (1 − η_λ) λ + η_λ λ̂``.

    Args:
        grads: ``[M, n, S, A]`` sampled gradients.
        lam: ``[n, M]`` previous weights.
        cfg: uses ``lambda_mode``, ``lambda_momentum``, ``consensus_rounds``.
        consensus: :func:`metropolis_weights` of the graph (``consensus`` mode).
        preference: ``[M]`` fixed λ (``fixed`` mode).

    Returns:
        ``(lam [n, M], ps_sample, lam_central [M])``: the new weights; the Pareto-stationarity
        of the sampled gradients ``min_λ ‖Σ_m λ_m g^m‖² = λ̂ᵀGλ̂`` (an *estimate*: the noise
        in the gradients biases it upwards; taken from G, which makes float32 rounding
        matter only below ~1e-7·tr G, far under that noise); and the central min-norm
        weights behind it.

    G is built once: by one ``[M, ·] @ [·, M]`` product for small gradients, else as the
    sum of the local blocks :func:`local_grams` (which consensus mode needs anyway). On CPU
    the product is the faster at 6·10⁴ numbers per objective, 1.5x slower at 6·10⁵ and 5x
    slower at 6·10⁶ (``python -m benchmarks.reductions``).

    Consensus mode averages the ``M(M+1)/2`` distinct entries of each symmetric block, not
    all ``M²``: every round moves that many numbers per edge.
    """
    num_obj, n = grads.shape[0], lam.shape[0]
    flat = grads.reshape(num_obj, -1)
    local = None
    if cfg.lambda_mode == "consensus" or flat.shape[1] >= _LOCAL_GRAM_SIZE:
        local = local_grams(grads)  # [n, M, M]
        gram = local.sum(axis=0)
    else:
        gram = flat @ flat.T
    lam_central = min_norm_weights(gram)
    ps = jnp.maximum(lam_central @ gram @ lam_central, 0.0)
    if cfg.lambda_mode == "fixed":
        if preference is None:
            raise ValueError("lambda_mode 'fixed' needs the preference weights")
        return jnp.broadcast_to(preference, lam.shape), ps, lam_central
    if cfg.lambda_mode == "central":
        lam_hat = jnp.broadcast_to(lam_central, lam.shape)
    else:
        if consensus is None or local is None:  # (local is always set in this mode)
            raise ValueError("lambda_mode 'consensus' needs the graph's metropolis_weights")
        # Each agent holds n·G_i so that the consensus average is G itself; its distinct
        # entries are averaged, not all M².
        upper = [(m, k) for m in range(num_obj) for k in range(m, num_obj)]
        packed = jnp.stack([local[:, m, k] for m, k in upper], axis=-1)  # [n, M(M+1)/2]
        held = consensus_average(n * packed, *consensus, cfg.consensus_rounds)
        lam_hat = jax.vmap(min_norm_weights)(
            _symmetric({mk: held[:, p] for p, mk in enumerate(upper)}, num_obj))
    eta = cfg.lambda_momentum
    return (1.0 - eta) * lam + eta * lam_hat, ps, lam_central


def consensus_error(lam: jax.Array, lam_prev: jax.Array, lam_central: jax.Array,
                    cfg: WeightSettings) -> jax.Array:
    """``max_i ‖λ̂_i − λ̂‖_∞``: how far the weights the agents found this iteration (before
    momentum, recovered from :func:`pareto_weights`' output as
    ``λ̂_i = (λ_i − (1 − η_λ) λ_prev,i) / η_λ``) are from the central min-norm weights of the
    same gradients. 0 in ``central`` mode by construction; in ``consensus`` mode it is what
    K rounds of averaging leave; not reported (0) in ``fixed`` mode."""
    if cfg.lambda_mode != "consensus":
        return jnp.zeros((), lam.dtype)
    eta = cfg.lambda_momentum
    lam_hat = (lam - (1.0 - eta) * lam_prev) / eta
    return jnp.max(jnp.abs(lam_hat - lam_central[None, :]))


#: Gradient size (numbers per objective) from which the central Gram is summed from the
#: local blocks rather than computed by a product.
_LOCAL_GRAM_SIZE = 2**19
