"""Sums written as trees of adds: what XLA:CPU runs fast when the summand is computed.

XLA on the CPU sends a reduction of an array in memory to a fast vectorised library kernel,
but a reduction *fused with the computation of its operand* (``jnp.sum(a * b, axis=-1)``)
becomes a loop that adds one element at a time in order (float adds are not reassociated),
at the latency of one add per element. The same sum as a tree, halving the axis with slices
and adds, is elementwise work that XLA fuses into one vectorised pass over the operands:
for the local Gram blocks of 10^5 agents (six ``Σ_k a_k b_k`` over 64 entries per agent) it
is 4x faster than the fused ``jnp.sum``, and the central Gram summed from those blocks 3.5x
faster than whole-array ``jnp.sum`` of products and 5x faster than the ``[M, ·] @ [·, M]``
product (``python -m benchmarks.reductions``; ``benchmarks/results/reductions.json``).
The numbers differ from ``jnp.sum`` only by float rounding.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["sum_last"]

#: Widest axis one fused tree sums (log2 of it levels of slice-and-add in one kernel; the
#: kernel's code doubles with every level, so wider axes are summed in stages).
TREE_WIDTH = 64


def sum_last(x: jax.Array) -> jax.Array:
    """``x.sum(axis=-1)`` as a tree of adds: ``[..., k]`` → ``[...]``.

    Halves the last axis until one entry is left (an odd entry is carried to the next
    level); XLA fuses the levels into one pass over ``x``. A wider axis than
    :data:`TREE_WIDTH` is first summed in blocks of that many consecutive entries (one such
    pass), then the block sums, and so on.
    """
    while x.shape[-1] > TREE_WIDTH:
        whole = x.shape[-1] // TREE_WIDTH * TREE_WIDTH
        blocks = x[..., :whole].reshape(*x.shape[:-1], -1, TREE_WIDTH)
        x = jnp.concatenate([_tree(blocks), x[..., whole:]], axis=-1)
    return _tree(x)


def _tree(x: jax.Array) -> jax.Array:
    while x.shape[-1] > 1:
        half = x.shape[-1] // 2
        pairs = x[..., :half] + x[..., half : 2 * half]
        x = pairs if x.shape[-1] % 2 == 0 else jnp.concatenate([pairs, x[..., 2 * half :]], -1)
    return x[..., 0]
