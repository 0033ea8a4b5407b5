"""Walking a batch of episodes a few at a time, so that per-step temporaries stay small.

The critic and the actor read a batch ``[H, B, n, ·]`` one time step and one chunk of
episodes at a time (:func:`scan_batch`), each step's slice read in place
(:func:`batch_slice`); :func:`batch_chunk` picks the chunk so that one step handles at most
:data:`CHUNK_ELEMENTS` samples × features, whatever ``B · n`` is. The reference,
:func:`scan_batch_reference`, is the Python loop over the same steps.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

__all__ = [
    "CHUNK_ELEMENTS",
    "batch_chunk",
    "batch_slice",
    "over_agent_blocks",
    "scan_batch",
    "scan_batch_reference",
]

#: Samples × features that one scan step handles at most (``chunk · n · F``). Large batches of
#: many agents are processed a few episodes at a time, so that the per-step temporaries
#: (indices, gathered weights, scatter updates) stay small whatever ``B · n`` is.
CHUNK_ELEMENTS = 2**20


def batch_chunk(batch: int, per_episode: int) -> int:
    """Episodes per scan step: the largest divisor of ``batch`` with
    ``chunk · per_episode ≤`` :data:`CHUNK_ELEMENTS` (at least 1)."""
    fits = [c for c in range(1, batch + 1) if batch % c == 0 and c * per_episode <= CHUNK_ELEMENTS]
    return max(fits, default=1)


def scan_batch(
    body: Callable[[Any, jax.Array, jax.Array], tuple[Any, Any]],
    init: Any,
    horizon: int,
    batch: int,
    chunk: int,
    reverse: bool = False,
) -> tuple[Any, Any]:
    """Scan ``body(carry, t, j) -> (carry, y)`` over every step ``t < H`` and every chunk ``j``
    of ``chunk`` episodes (``t`` outer, ascending or, with ``reverse``, descending).

    The batch arrays stay where they are: ``body`` reads its slice with :func:`batch_slice`
    (a dynamic slice of a loop constant), so no reordered copy of a ``[H, B, n, ·]`` array is
    made. Returns ``(carry, ys)`` with ys stacked as ``[H, B / chunk, ...]``.
    """
    num_chunks = batch // chunk

    def step(carry: Any, k: jax.Array) -> tuple[Any, Any]:
        return body(carry, k // num_chunks, k % num_chunks)

    carry, ys = jax.lax.scan(step, init, jnp.arange(horizon * num_chunks), reverse=reverse)
    ys = jax.tree_util.tree_map(lambda y: y.reshape(horizon, num_chunks, *y.shape[1:]), ys)
    return carry, ys


def scan_batch_reference(
    body: Callable[[Any, jax.Array, jax.Array], tuple[Any, Any]],
    init: Any,
    horizon: int,
    batch: int,
    chunk: int,
    reverse: bool = False,
) -> tuple[Any, Any]:
    """:func:`scan_batch` as a Python loop over the same ``(t, j)`` in the same order."""
    num_chunks = batch // chunk
    order = [(t, j) for t in range(horizon) for j in range(num_chunks)]
    carry, ys = init, {}
    for t, j in reversed(order) if reverse else order:
        carry, ys[t, j] = body(carry, jnp.asarray(t), jnp.asarray(j))
    stacked = [jax.tree_util.tree_map(lambda *y: jnp.stack(y), *[ys[t, j] for j in
                                                                   range(num_chunks)])
               for t in range(horizon)]
    return carry, jax.tree_util.tree_map(lambda *y: jnp.stack(y), *stacked)


def batch_slice(x: jax.Array, t: jax.Array, j: jax.Array, chunk: int) -> jax.Array:
    """``x[t, j·chunk : (j+1)·chunk]`` of a time-major ``[T, B, ...]`` array."""
    return jax.lax.dynamic_slice_in_dim(x[t], j * chunk, chunk, axis=0)


def over_agent_blocks(
    fit: Callable[[jax.Array, Any, int, jax.Array], tuple[jax.Array, jax.Array]],
    weights: jax.Array,
    rewards: jax.Array,
    block: int,
) -> tuple[jax.Array, jax.Array]:
    """Fit agents ``block`` at a time, when each agent's fit reads only its own weights and
    rewards: the accumulators are a block's, not n agents', and a block's weights stay in
    cache (benchmarks/README.md).

    Args:
        fit: ``fit(w_b, start, count, r_b) -> (w_b, sq [M])`` for agents ``start …
            start + count − 1`` (``start`` traced inside the loop, ``count`` static), given
            their ``w_b = weights[:, start : start + count]`` and
            ``r_b = rewards[..., start : start + count, :]``.
        weights: ``[D, n, M]``; rewards: ``[..., n, M]``.
        block: agents per block (full blocks in a ``fori_loop``, then the rest).

    Returns:
        ``(weights, Σ sq over the blocks)``. One block of all n agents calls ``fit`` once.
    """
    n = weights.shape[1]
    block = max(1, min(block, n))
    full, rest = divmod(n, block)
    if full == 1 and rest == 0:
        return fit(weights, 0, n, rewards)

    def one_block(k: jax.Array, carry: tuple[jax.Array, jax.Array]):
        weights, sq = carry
        start = k * block
        w_b, sq_b = fit(jax.lax.dynamic_slice_in_dim(weights, start, block, axis=1), start,
                        block, jax.lax.dynamic_slice_in_dim(rewards, start, block, axis=-2))
        return jax.lax.dynamic_update_slice_in_dim(weights, w_b, start, axis=1), sq + sq_b

    init = (weights, jnp.zeros(weights.shape[-1], weights.dtype))
    weights, sq = jax.lax.fori_loop(0, full, one_block, init)
    if rest:
        start = full * block
        w_b, sq_b = fit(weights[:, start:], start, rest, rewards[..., start:, :])
        weights, sq = weights.at[:, start:].set(w_b), sq + sq_b
    return weights, sq
