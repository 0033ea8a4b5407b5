"""How a feature map's products run on the row kernels: feature-major rows, sparse columns
and dense step slabs.

The critic's weights ``[D, n, M]`` are feature-major, so agent i's feature d is row
``d·n + i`` of the ``[D·n, M]`` table (:func:`feature_rows`, :func:`batch_rows`): the rows
that one step of a batch touches for one slot lie in ``S`` bands of ``n`` consecutive rows
instead of one row per agent ``D·M`` floats apart, which makes the gathers and scatters
several times more cache-friendly at large n. A map's
columns split in two: the step block (its position depends on t alone, the same for every
agent) is read and written as one dense ``[n, M]`` slab per step (:func:`step_slab`,
:func:`add_step_slabs`); every other column is *sparse*, gathered and scattered through
:mod:`netmorl.kernels.columns` (:func:`sparse_columns`). Every function here takes the map
(a :class:`~netmorl.algos.features.FeatureMap`; its arrays, sizes and ``kernel``) and routes
each gather and scatter to the map's kernel, ``"fast"`` or ``"reference"``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.kernels.columns import (
    add_rows,
    gather_action_columns,
    gather_columns,
    read_rows,
    scatter_columns,
)

__all__ = [
    "action_values_rows",
    "add_step_slabs",
    "agent_block",
    "batch_rows",
    "feature_rows",
    "is_step_column",
    "scatter_sparse",
    "sparse_columns",
    "step_action_values",
    "step_columns",
    "step_slab",
    "step_values",
]


def feature_rows(fmap: Any, idx: jax.Array) -> jax.Array:
    """Row of the feature-major ``weights.reshape(D·n, M)``: ``idx[..., i, f] · n + i``."""
    return idx * fmap.num_agents + jnp.arange(fmap.num_agents, dtype=jnp.int32)[:, None]


def step_slab(table: jax.Array, fmap: Any, column: int, t: Any) -> jax.Array:
    """Rows ``(offset_f + t)·n … + n`` of the table: the step block's ``[n, M]`` slab at step t
    (column ``f`` is a step column: its offset is the same for every agent, its strides 0)."""
    n = fmap.num_agents
    start = (jnp.asarray(fmap.offset)[0, column] + t) * n
    return read_rows(table, start, n, fmap.kernel)


def is_step_column(fmap: Any) -> np.ndarray:
    """``[F]`` bool: the step block's columns, whose position depends on t alone (static, so
    it also holds for maps sliced inside compiled code). A map crossed with t (``-t``) has
    no step block: its columns step by a whole block's width and are gathered like the rest."""
    if fmap.name.endswith("-t"):
        return np.zeros(len(fmap.step_stride), bool)
    return np.asarray(fmap.step_stride) != 0


def step_columns(fmap: Any) -> np.ndarray:
    """Static indices of the step columns (read and written as dense slabs at a scalar t)."""
    return np.flatnonzero(is_step_column(fmap))


def sparse_columns(fmap: Any) -> np.ndarray:
    """Static indices of the columns that are gathered and scattered: all but the step block
    (whose position depends on t alone)."""
    return np.flatnonzero(~is_step_column(fmap))


def action_values_rows(table: jax.Array, fmap: Any, rows: jax.Array,
                       t: Any = None) -> jax.Array:
    """:func:`~netmorl.algos.features.action_values` from the rows of ``a_i = 0`` in
    column-major ``[..., F', n]``: over all columns, or, with a scalar ``t``, over the
    :func:`sparse_columns` only (step slabs are read densely)."""
    cols = np.arange(fmap.num_slots) if t is None else sparse_columns(fmap)
    mask = jnp.asarray(fmap.mask, table.dtype).T[cols]  # [F', n]
    uses_action = np.asarray(fmap.action_stride, bool)[cols]
    fixed = gather_columns(table, rows, mask, np.flatnonzero(~uses_action),
                                   fmap.kernel)  # [..., n, M]
    if t is not None:
        for f in step_columns(fmap):
            fixed = fixed + step_slab(table, fmap, int(f), t)
    # Action a moves the index by a, the feature-major row by a·n.
    return gather_action_columns(table, rows, mask, np.flatnonzero(uses_action),
                                         fmap.num_actions, fmap.num_agents, fixed[..., None, :],
                                         fmap.kernel)


def batch_rows(fmap: Any, idx: jax.Array) -> jax.Array:
    """Feature-major rows ``d · n + i`` of compact
    :func:`~netmorl.algos.features.batch_indices` ``[..., F', n]`` (int32, same layout)."""
    return idx.astype(jnp.int32) * fmap.num_agents + jnp.arange(fmap.num_agents,
                                                                dtype=jnp.int32)


def scatter_sparse(acc: jax.Array, fmap: Any, rows: jax.Array,
                    values: jax.Array) -> jax.Array:
    """``acc[rows[..., k, :]] += mask · values`` for every sparse column k (``values:
    [..., n, M']``, rows ``[..., F', n]``). The step block is added apart
    (:func:`add_step_slabs`)."""
    cols = sparse_columns(fmap)
    mask = jnp.asarray(fmap.mask, acc.dtype).T[cols]  # [F', n]
    return scatter_columns(acc, rows, mask, values, np.arange(len(cols)), fmap.kernel)


def add_step_slabs(acc: jax.Array, fmap: Any, per_step: jax.Array) -> jax.Array:
    """Add ``per_step: [H, n, M']`` (a batch's values summed over episodes at each t) to the
    step block's rows ``(offset + t)·n + i``: one contiguous ``H·n`` slab, written once per
    batch instead of once per scan step."""
    n = fmap.num_agents
    flat = per_step.reshape(-1, per_step.shape[-1]).astype(acc.dtype)
    for f in step_columns(fmap):
        start = jnp.asarray(fmap.offset)[0, int(f)] * n
        acc = add_rows(acc, start, flat, fmap.kernel)
    return acc


def step_values(table: jax.Array, fmap: Any, rows: jax.Array, t: Any) -> jax.Array:
    """``φ_iᵀ w_i`` at one scalar step t from rows ``[..., F', n]`` → ``[..., n, M]``."""
    cols = sparse_columns(fmap)
    mask = jnp.asarray(fmap.mask, table.dtype).T[cols]
    q = gather_columns(table, rows, mask, np.arange(len(cols)), fmap.kernel)
    for f in step_columns(fmap):
        q = q + step_slab(table, fmap, int(f), t)
    return q


def step_action_values(weights: jax.Array, fmap: Any, idx: jax.Array,
                       actions: jax.Array, t: Any) -> jax.Array:
    """:func:`~netmorl.algos.features.action_values` at one scalar step from that step's
    :func:`~netmorl.algos.features.batch_indices` ``idx: [..., F', n]`` and the actions
    taken ``[..., n]`` → ``[..., n, A, M]``."""
    stride = jnp.asarray(np.asarray(fmap.action_stride)[sparse_columns(fmap)], jnp.int32)
    rows = batch_rows(fmap, idx) - (stride[:, None] * actions[..., None, :]) * fmap.num_agents
    return action_values_rows(weights.reshape(-1, weights.shape[-1]), fmap, rows, t)


def agent_block(fmap: Any, start: Any, size: int) -> Any:
    """The feature map of agents ``start … start + size − 1`` (their rows of every array;
    ``source`` keeps global agent ids, which only
    :func:`~netmorl.algos.features.batch_indices` reads)."""
    def rows(x: Any) -> jax.Array:
        return jax.lax.dynamic_slice_in_dim(jnp.asarray(x), start, size, axis=0)

    return dataclasses.replace(fmap, offset=rows(fmap.offset), source=rows(fmap.source),
                               stride=rows(fmap.stride), mask=rows(fmap.mask))
