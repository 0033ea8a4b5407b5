"""Gathers from and scatter-adds into a row table, one feature column at a time.

A *row table* is ``table: [N, M]``: the critic's feature-major weights ``[D, n, M]`` seen as
``D·n`` rows, row ``d·n + i`` holding ``w_i[d]``. The critic's products reduce to four
operations on it, each given ``rows: [..., F, n]``, the row that column ``f`` of agent ``i``
reads (column-major: a column's rows are contiguous over agents), and ``mask: [F, n]``
(0 on padding columns):

* :func:`gather_columns`: ``Σ_f mask[f, i] · table[rows[..., f, i]]`` → ``[..., n, M]``;
* :func:`gather_action_columns`: the same for every action ``a``, the rows moved by
  ``a · stride`` → ``[..., n, A, M]``;
* :func:`scatter_columns`: ``table[rows[..., f, i]] += mask[f, i] · values[..., i]``
  (repeated rows accumulate);
* :func:`read_rows` / :func:`add_rows`: a contiguous block of rows.

Each has two kernels. ``"fast"`` is tuned for XLA:CPU: a 1-D gather or scatter per column
(several times faster than one ``[..., n, F]`` gather, and the temporaries stay at
``[..., n, M]``), unrolled for up to :data:`UNROLL_COLUMNS` columns and a ``fori_loop`` beyond
(large κ), dynamic slices for contiguous blocks (benchmarks/README.md has the measurements).
``"reference"`` is the slow, obvious form beside it: one-hot matrices and an einsum for the
gathers, ``jax.ops.segment_sum`` for the scatters. Both give the same numbers up to float
rounding (``tests/test_kernels.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "KERNELS",
    "UNROLL_COLUMNS",
    "add_rows",
    "add_rows_reference",
    "check_kernel",
    "for_columns",
    "gather_action_columns",
    "gather_action_columns_reference",
    "gather_columns",
    "gather_columns_reference",
    "gather_rows",
    "read_rows",
    "read_rows_reference",
    "scatter_columns",
    "scatter_columns_reference",
    "scatter_rows",
]

#: The kernel names: ``"fast"`` (tuned for XLA:CPU) and ``"reference"`` (one-hot / segment_sum).
KERNELS: tuple[str, ...] = ("fast", "reference")

#: Columns up to which the fast kernels unroll their loop over columns (a ``fori_loop`` above).
UNROLL_COLUMNS = 16


def check_kernel(kernel: str) -> str:
    """``kernel`` if it is one of :data:`KERNELS`, else a ``ValueError`` naming it."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown kernel {kernel!r}; choose one of {list(KERNELS)}")
    return kernel


def gather_rows(table: jax.Array, rows: jax.Array) -> jax.Array:
    """``table[rows]`` for ``table: [N, M]`` and any integer ``rows`` → ``[*rows.shape, M]``
    (one 1-D gather)."""
    return table[rows.reshape(-1)].reshape(*rows.shape, table.shape[-1])


def scatter_rows(table: jax.Array, rows: jax.Array, values: jax.Array) -> jax.Array:
    """``table[rows] += values`` (repeated rows accumulate); values ``[*rows.shape, M]``
    (one 1-D scatter-add)."""
    flat = values.reshape(rows.size, values.shape[-1])  # (not -1: rows may be empty)
    return table.at[rows.reshape(-1)].add(flat.astype(table.dtype))


def for_columns(columns: np.ndarray, body: Callable[[Any, Any], Any], init: Any) -> Any:
    """``carry = body(column, carry)`` over the given static columns: unrolled for up to
    :data:`UNROLL_COLUMNS` of them, else a ``fori_loop`` (then ``column`` is traced)."""
    if len(columns) <= UNROLL_COLUMNS:
        carry = init
        for column in columns:
            carry = body(int(column), carry)
        return carry
    cols = jnp.asarray(columns, jnp.int32)
    return jax.lax.fori_loop(0, len(columns), lambda k, c: body(cols[k], c), init)


def _column(x: jax.Array, k: Any, axis: int) -> jax.Array:
    return jax.lax.dynamic_index_in_dim(x, k, axis=axis, keepdims=False)


# ---- gather ---------------------------------------------------------------------------------
def gather_columns(table: jax.Array, rows: jax.Array, mask: jax.Array, columns: np.ndarray,
                   kernel: str = "fast") -> jax.Array:
    """``Σ_{f ∈ columns} mask[f, i] · table[rows[..., f, i]]``.

    Args:
        table: ``[N, M]``; rows: ``[..., F, n]`` int; mask: ``[F, n]``.
        columns: static indices into ``F`` of the columns to sum.
        kernel: one of :data:`KERNELS`.

    Returns:
        ``[..., n, M]`` in ``table``'s dtype.
    """
    if check_kernel(kernel) == "reference":
        return gather_columns_reference(table, rows, mask, columns)

    def add_column(k: Any, total: jax.Array) -> jax.Array:
        return total + gather_rows(table, _column(rows, k, -2)) * _column(mask, k, 0)[:, None]

    init = jnp.zeros((*rows.shape[:-2], rows.shape[-1], table.shape[-1]), table.dtype)
    return for_columns(np.asarray(columns), add_column, init)


def gather_columns_reference(table: jax.Array, rows: jax.Array, mask: jax.Array,
                             columns: np.ndarray) -> jax.Array:
    """:func:`gather_columns` as a one-hot matrix times the table."""
    cols = np.asarray(columns, np.int64)
    one_hot = jax.nn.one_hot(rows[..., cols, :], table.shape[0], dtype=table.dtype)
    weighted = one_hot * jnp.asarray(mask, table.dtype)[cols][..., None]  # [..., F', n, N]
    return jnp.einsum("...fnr,rm->...nm", weighted, table)


def gather_action_columns(table: jax.Array, rows: jax.Array, mask: jax.Array,
                          columns: np.ndarray, num_actions: int, stride: int, init: jax.Array,
                          kernel: str = "fast") -> jax.Array:
    """``init[..., i, a, :] + Σ_{f ∈ columns} mask[f, i] · table[rows[..., f, i] + a·stride]``
    for every action ``a < num_actions`` (blocks whose entry moves with the own action).

    Args:
        table: ``[N, M]``; rows: ``[..., F, n]`` int (the rows of action 0); mask: ``[F, n]``.
        columns: static column indices; stride: rows between consecutive actions.
        init: ``[..., n, A, M]`` (or broadcastable to it), what the sums are added to.
        kernel: one of :data:`KERNELS`.

    Returns:
        ``[..., n, A, M]``.
    """
    if check_kernel(kernel) == "reference":
        return gather_action_columns_reference(table, rows, mask, columns, num_actions,
                                               stride, init)
    moves = jnp.arange(num_actions, dtype=jnp.int32) * stride

    def add_column(k: Any, total: jax.Array) -> jax.Array:
        rows_k = _column(rows, k, -2)  # [..., n]
        return total + gather_rows(table, rows_k[..., None] + moves) * _column(mask, k, 0)[
            :, None, None]

    shape = (*rows.shape[:-2], rows.shape[-1], num_actions, table.shape[-1])
    return for_columns(np.asarray(columns), add_column, jnp.broadcast_to(init, shape))


def gather_action_columns_reference(table: jax.Array, rows: jax.Array, mask: jax.Array,
                                    columns: np.ndarray, num_actions: int, stride: int,
                                    init: jax.Array) -> jax.Array:
    """:func:`gather_action_columns` as one one-hot matrix per action times the table."""
    cols = np.asarray(columns, np.int64)
    moved = rows[..., cols, :, None] + jnp.arange(num_actions) * stride  # [..., F', n, A]
    one_hot = jax.nn.one_hot(moved, table.shape[0], dtype=table.dtype)
    weighted = one_hot * jnp.asarray(mask, table.dtype)[cols][:, :, None, None]
    return init + jnp.einsum("...fnar,rm->...nam", weighted, table)


# ---- scatter ---------------------------------------------------------------------------------
def scatter_columns(table: jax.Array, rows: jax.Array, mask: jax.Array, values: jax.Array,
                    columns: np.ndarray, kernel: str = "fast") -> jax.Array:
    """``table[rows[..., f, i]] += mask[f, i] · values[..., i, :]`` for every ``f ∈ columns``
    (repeated rows accumulate).

    Args:
        table: ``[N, M]``; rows: ``[..., F, n]`` int; mask: ``[F, n]``;
            values: ``[..., n, M]``; columns: static column indices.
        kernel: one of :data:`KERNELS`.

    Returns:
        ``[N, M]``.
    """
    if check_kernel(kernel) == "reference":
        return scatter_columns_reference(table, rows, mask, values, columns)
    mask = jnp.asarray(mask, table.dtype)

    def add_column(k: Any, acc: jax.Array) -> jax.Array:
        return scatter_rows(acc, _column(rows, k, -2), values * _column(mask, k, 0)[:, None])

    return for_columns(np.asarray(columns), add_column, table)


def scatter_columns_reference(table: jax.Array, rows: jax.Array, mask: jax.Array,
                              values: jax.Array, columns: np.ndarray) -> jax.Array:
    """:func:`scatter_columns` as one ``segment_sum`` over every (sample, column, agent)."""
    cols = np.asarray(columns, np.int64)
    weighted = (values[..., None, :, :].astype(table.dtype)
                * jnp.asarray(mask, table.dtype)[cols][..., None])  # [..., F', n, M]
    weighted = jnp.broadcast_to(weighted, (*rows[..., cols, :].shape, table.shape[-1]))
    sums = jax.ops.segment_sum(weighted.reshape(-1, table.shape[-1]),
                               rows[..., cols, :].reshape(-1), num_segments=table.shape[0])
    return table + sums


# ---- contiguous rows -------------------------------------------------------------------------
def read_rows(table: jax.Array, start: Any, count: int, kernel: str = "fast") -> jax.Array:
    """``table[start : start + count]`` (``start`` may be traced) → ``[count, M]``."""
    if check_kernel(kernel) == "reference":
        return read_rows_reference(table, start, count)
    return jax.lax.dynamic_slice_in_dim(table, start, count, axis=0)


def read_rows_reference(table: jax.Array, start: Any, count: int) -> jax.Array:
    """:func:`read_rows` as a gather of the row numbers."""
    return table[start + jnp.arange(count)]


def add_rows(table: jax.Array, start: Any, values: jax.Array, kernel: str = "fast") -> jax.Array:
    """``table[start : start + len(values)] += values`` (``start`` may be traced)."""
    if check_kernel(kernel) == "reference":
        return add_rows_reference(table, start, values)
    block = jax.lax.dynamic_slice_in_dim(table, start, values.shape[0], axis=0)
    return jax.lax.dynamic_update_slice_in_dim(table, block + values.astype(table.dtype), start,
                                               axis=0)


def add_rows_reference(table: jax.Array, start: Any, values: jax.Array) -> jax.Array:
    """:func:`add_rows` as a scatter-add at the row numbers."""
    return table.at[start + jnp.arange(values.shape[0])].add(values.astype(table.dtype))
