"""The exact TD(0) fixed point of a time-crossed critic, step by step (docs/truncation.md).

In a ``-t`` feature map every block is one-hot in the step ``t`` too, so the features active
at step t are never active at another step. The batch TD(0) fixed point of (G.8),
``Σ_{b,t} φ_t (r̄_t + γ φ_{t+1}ᵀ w − φ_tᵀ w) = 0`` with ``φ_H = 0``, then splits by step
(docs/truncation.md eq. (T.1)): for t = H − 1, …, 0, ``w_t`` is the least-squares fit of the
targets ``y_t = r̄_t + γ Q̂_{t+1}`` (``Q̂_H = 0``, the next own action the one taken) on the
step-t features alone. Among the least-squares solutions, the one batch TD reaches from zero
weights is the one of least ``Σ_d max(1, N[d]) w[d]²`` (``N`` the visit counts: the
preconditioner's metric, eq. (T.2)), which is what :func:`fixed_point` returns.

The step-t problem splits further into independent **cells**, sets of features that no sample
activates together with a feature outside them:

* ``joint-t``, ``hashed-t``: one feature per cell, so ``w[d]`` is the mean target of the
  samples that visit d (0 if none): one segment sum per step;
* ``pairwise-t``: every block holds ``(s_i, a_i)``, so a cell is one ``(s_i, a_i)``; its
  ``1 + (K − 1)·S`` features (the own entry, and ``s_j`` for each neighbour slot) are solved
  from their dense normal equations;
* ``local-t``, ``additive-t``: one cell per agent and step, of ``D / H`` features.

The Gram matrices and right-hand sides are sums over samples, accumulated over chunks of
episodes (memory follows the cells, not the episodes); the cells' solves are float64 NumPy.
:func:`fixed_point_reference` is the slow, obvious version: the whole coupled system
``A w = b`` of all steps at once, dense.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos import features

__all__ = [
    "TIME_CROSSED",
    "Cells",
    "cell_layout",
    "fixed_point",
    "fixed_point_reference",
    "min_norm_solve",
    "solvable",
]

#: The maps whose fixed point :func:`fixed_point` solves (every block crossed with t).
TIME_CROSSED: tuple[str, ...] = tuple(m for m in features.FEATURE_MAPS if m.endswith("-t"))

#: Episodes per chunk when sums over samples are accumulated.
CHUNK_EPISODES = 8192

#: Largest number of Gram entries of one step (``n · C · d²``) :func:`fixed_point` stores:
#: 128 MB in float32, 256 MB in float64 (``5-5-5-3``'s ``pairwise-t`` at κ = 4: 5.7·10⁶).
MAX_GRAM_ENTRIES = 2**25


@dataclass(frozen=True)
class Cells:
    """How the step-t features of a time-crossed map split into cells (module docstring).

    A sample's active feature ``idx`` in column ``f`` at step t has entry
    ``e = idx − base[f] − t · time_stride[f]`` inside its slot; its cell is ``e mod modulus``
    and its position inside the cell ``local[f] + e // modulus``.

    Attributes:
        cells: ``C``, cells per agent and step.
        dim: ``d``, features per cell.
        modulus: the entry modulus that names the cell (1: one cell per agent and step).
        base: ``[F]`` each column's slot start at t = 0 (the same for every agent).
        time_stride: ``[F]`` each column's shift per step.
        local: ``[F]`` each column's first position inside a cell.
    """

    cells: int
    dim: int
    modulus: int
    base: tuple[int, ...]
    time_stride: tuple[int, ...]
    local: tuple[int, ...]


def cell_layout(fmap: features.FeatureMap, num_states: int, horizon: int) -> Cells:
    """The :class:`Cells` of a time-crossed map (``fmap.name`` in :data:`TIME_CROSSED`).

    Raises:
        ValueError: a map that is not time-crossed.
    """
    if fmap.name not in TIME_CROSSED:
        raise ValueError(
            f"the step-by-step critic solve needs a time-crossed map {list(TIME_CROSSED)}, "
            f"got {fmap.name!r}")
    base_name = fmap.name[:-2]
    offset = np.asarray(fmap.offset)
    assert np.all(offset == offset[0]), "column layout differs between agents"
    columns = fmap.num_slots
    s, a = num_states, fmap.num_actions
    if base_name in ("joint", "hashed"):
        width = np.array([fmap.num_features // horizon])  # the whole step copy is one slot
        modulus = int(width[0])
    else:
        slot, own, modulus = {"pairwise": (s * s * a, s * a, s * a), "local": (s, s * a, 1),
                              "additive": (s, a, 1)}[base_name]
        width = np.array([slot] * (columns - 1) + [own])
    span = width // modulus  # positions each column takes inside a cell
    local = np.concatenate([[0], np.cumsum(span)[:-1]])
    assert int(width.sum()) * horizon == fmap.num_features, "unexpected block widths"
    return Cells(cells=modulus, dim=int(span.sum()), modulus=modulus,
                 base=tuple(int(v) for v in offset[0]),
                 time_stride=tuple(int(v) for v in fmap.step_stride),
                 local=tuple(int(v) for v in local))


def _gram_entries(layout: Cells, num_agents: int) -> int:
    return num_agents * layout.cells * layout.dim**2 if layout.dim > 1 else 0


def solvable(fmap: features.FeatureMap, num_states: int, horizon: int) -> bool:
    """Whether :func:`fixed_point` takes this map: time-crossed, with one step's Gram
    matrices within :data:`MAX_GRAM_ENTRIES`."""
    if fmap.name not in TIME_CROSSED:
        return False
    layout = cell_layout(fmap, num_states, horizon)
    return _gram_entries(layout, fmap.num_agents) <= MAX_GRAM_ENTRIES


def _positions(fmap: features.FeatureMap, layout: Cells, states: jax.Array,
               actions: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(cell [B, n], position [B, n, F])`` of every sample of one step.

    states, actions: ``[B, n]`` at step t. The cell is read from the last column, which is
    never padding (the own block, or the only one).
    """
    idx = features.feature_indices(fmap, states.astype(jnp.int32), t, actions.astype(jnp.int32))
    entry = (idx - jnp.asarray(layout.base, jnp.int32)
             - t * jnp.asarray(layout.time_stride, jnp.int32))
    position = jnp.asarray(layout.local, jnp.int32) + entry // layout.modulus
    return entry[..., -1] % layout.modulus, position


@partial(jax.jit, static_argnames=("layout", "gram"))
def _step_sums(fmap: features.FeatureMap, layout: Cells, states: jax.Array, actions: jax.Array,
               targets: jax.Array, t: jax.Array, gram: bool) -> tuple[jax.Array, jax.Array]:
    """Per cell, the sums of one chunk of samples at step t.

    Args:
        states, actions: ``[B, n]``; targets: ``[B, n, M]`` the step's ``y_t``.
        gram: also return the Gram matrices (``dim > 1``); else the visit counts.

    Returns:
        ``(gram [n, C, d, d] or counts [n, C, d], rhs [n, C, d, M])`` float32: ``Σ φ φᵀ``
        (or ``Σ φ``) and ``Σ φ y`` over the chunk, inside each cell.
    """
    batch, n = states.shape
    num_obj = targets.shape[-1]
    cell, pos = _positions(fmap, layout, states, actions, t)
    mask = jnp.asarray(fmap.mask, jnp.float32)  # [n, F]
    row = (jnp.arange(n, dtype=jnp.int32)[None, :] * layout.cells + cell) * layout.dim  # [B, n]
    flat = row[..., None] + pos  # [B, n, F]
    weight = jnp.broadcast_to(mask, flat.shape)
    rhs = jnp.zeros((n * layout.cells * layout.dim, num_obj), jnp.float32).at[flat.reshape(-1)].add(
        (weight[..., None] * targets[:, :, None, :]).reshape(-1, num_obj))
    rhs = rhs.reshape(n, layout.cells, layout.dim, num_obj)
    if not gram:
        counts = jnp.zeros(n * layout.cells * layout.dim, jnp.float32).at[flat.reshape(-1)].add(
            weight.reshape(-1))
        return counts.reshape(n, layout.cells, layout.dim), rhs
    pairs = flat[..., :, None] * layout.dim + pos[..., None, :]  # [B, n, F, F]
    both = (mask[:, :, None] * mask[:, None, :])[None]
    g = jnp.zeros(n * layout.cells * layout.dim**2, jnp.float32).at[pairs.reshape(-1)].add(
        jnp.broadcast_to(both, pairs.shape).reshape(-1))
    return g.reshape(n, layout.cells, layout.dim, layout.dim), rhs


@partial(jax.jit, static_argnames=("layout",))
def _step_values(fmap: features.FeatureMap, layout: Cells, states: jax.Array,
                 actions: jax.Array, cell_weights: jax.Array, t: jax.Array) -> jax.Array:
    """``Q̂_t = φ_tᵀ w_t`` of one chunk of samples: ``[B, n]`` states and actions, cell
    weights ``[n, C, d, M]`` → ``[B, n, M]``."""
    n = states.shape[1]
    cell, pos = _positions(fmap, layout, states, actions, t)
    picked = cell_weights[jnp.arange(n)[None, :, None], cell[..., None], pos]  # [B, n, F, M]
    return jnp.sum(picked * jnp.asarray(fmap.mask, picked.dtype)[None, :, :, None], axis=2)


def min_norm_solve(gram: np.ndarray, rhs: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """The least-squares solution of least ``Σ_d max(1, G_dd) w_d²`` (eq. (T.2)).

    With ``S = diag(max(1, G_dd))^{-1/2}`` it is ``w = S (S G S)^+ S rhs``; eigenvalues of
    ``S G S`` below ``rcond`` times the largest are treated as 0 (G is a Gram matrix of
    one-hot rows, so its diagonal is the visit counts).

    Args:
        gram: ``[..., d, d]`` Gram matrices ``Σ φ φᵀ``; rhs: ``[..., d, M]`` ``Σ φ y``.

    Returns:
        ``[..., d, M]`` float64.
    """
    gram = np.asarray(gram, np.float64)
    scale = 1.0 / np.sqrt(np.maximum(np.diagonal(gram, axis1=-2, axis2=-1), 1.0))  # [..., d]
    scaled = gram * scale[..., :, None] * scale[..., None, :]
    vals, vecs = np.linalg.eigh(scaled)
    top = np.maximum(vals.max(axis=-1, keepdims=True), 1.0)
    inverse = np.where(vals > rcond * top, 1.0 / np.where(vals > 0, vals, 1.0), 0.0)
    proj = np.swapaxes(vecs, -1, -2) @ (scale[..., None] * np.asarray(rhs, np.float64))
    return scale[..., None] * (vecs @ (inverse[..., None] * proj))


def _chunks(batch: int, size: int) -> list[slice]:
    return [slice(lo, min(lo + size, batch)) for lo in range(0, batch, size)]


def fixed_point(
    fmap: features.FeatureMap,
    num_states: int,
    states: jax.Array,
    actions: jax.Array,
    rewards: jax.Array,
    gamma: Any,
    chunk: int = CHUNK_EPISODES,
) -> jax.Array:
    """The batch TD(0) fixed point of a time-crossed critic, step by step (eq. (T.1)).

    The weights batch TD (:func:`netmorl.algos.td.td_update`) converges to from zero,
    computed directly: the targets ``y_t`` backwards from t = H − 1, each step's cells solved
    by :func:`min_norm_solve` (a per-feature mean where a cell has one feature).

    Args:
        fmap: a map in :data:`TIME_CROSSED`; num_states: ``S``.
        states: ``[H (+ 1), B, n]`` (``s_H`` unused); actions: ``[H, B, n]``;
        rewards: ``[H, B, n, M]`` the critic's rewards (r̄ of (G.1)); gamma: ``[M]``.
        chunk: episodes per chunk of the sums (memory, not numbers: float32 sums aside).

    Returns:
        ``[D, n, M]`` float32 critic weights (feature-major, as the critic stores them).

    Raises:
        ValueError: a map that is not time-crossed, or Gram matrices of one step with more
            than :data:`MAX_GRAM_ENTRIES` entries.
    """
    horizon, batch, n = actions.shape
    num_obj = rewards.shape[-1]
    layout = cell_layout(fmap, num_states, horizon)
    if _gram_entries(layout, n) > MAX_GRAM_ENTRIES:
        raise ValueError(
            f"{fmap.name} at kappa={fmap.kappa} needs {_gram_entries(layout, n)} Gram entries "
            f"per step (> {MAX_GRAM_ENTRIES}) for the step-by-step solve; use the TD passes")
    fmap = fmap.on_device()
    gamma = jnp.asarray(gamma, jnp.float32)
    dense = layout.dim > 1
    weights = np.zeros((fmap.num_features, n, num_obj), np.float32)
    parts = _chunks(batch, chunk)
    q_next = [jnp.zeros((p.stop - p.start, n, num_obj), jnp.float32) for p in parts]
    cell_index = np.arange(layout.cells)[:, None]
    for t in reversed(range(horizon)):
        step = jnp.asarray(t, jnp.int32)
        targets = [rewards[t, p] + gamma * q for p, q in zip(parts, q_next, strict=True)]
        first = np.zeros((n, layout.cells, layout.dim) + ((layout.dim,) if dense else ()))
        rhs = np.zeros((n, layout.cells, layout.dim, num_obj))
        for p, y in zip(parts, targets, strict=True):
            g, r = _step_sums(fmap, layout, states[t, p], actions[t, p], y, step, dense)
            first += np.asarray(g, np.float64)
            rhs += np.asarray(r, np.float64)
        if dense:
            solved = np.zeros_like(rhs)
            seen = np.diagonal(first, axis1=-2, axis2=-1).sum(axis=-1) > 0  # [n, C]
            solved[seen] = min_norm_solve(first[seen], rhs[seen])
        else:
            solved = rhs / np.maximum(first, 1.0)[..., None]
        cell_weights = jnp.asarray(solved, jnp.float32)
        q_next = [_step_values(fmap, layout, states[t, p], actions[t, p], cell_weights, step)
                  for p in parts]
        # Position u of cell c is feature base + t·stride + (u − local)·modulus + c of the
        # column that holds u.
        local = np.asarray(layout.local)
        column = np.searchsorted(local, np.arange(layout.dim), side="right") - 1
        rows = (np.asarray(layout.base)[column] + t * np.asarray(layout.time_stride)[column]
                + (np.arange(layout.dim) - local[column]) * layout.modulus)
        rows = rows[None, :] + cell_index  # [C, d]
        weights[rows.reshape(-1)] = np.moveaxis(solved, 0, 2).reshape(-1, n, num_obj)
    return jnp.asarray(weights)


def fixed_point_reference(
    fmap: features.FeatureMap, states: Any, actions: Any, rewards: Any, gamma: Any
) -> np.ndarray:
    """:func:`fixed_point` the slow, obvious way (tiny instances only).

    Builds each agent's dense one-hot rows ``φ_i(b, t)`` ``[H, B, D]``, the whole TD system
    ``A = Σ_{b,t} φ_t (φ_t − γ φ_{t+1})ᵀ``, ``b = Σ_{b,t} φ_t r̄_t`` (``φ_H = 0``) of every
    step at once, and returns its solution of least ``Σ_d max(1, N[d]) w[d]²``
    (``np.linalg.lstsq`` on ``A·S``, ``S = diag(max(1, N))^{-1/2}``).

    Returns:
        ``[D, n, M]`` float64.
    """
    states, actions = np.asarray(states), np.asarray(actions)
    rewards, gamma = np.asarray(rewards, np.float64), np.asarray(gamma, np.float64)
    horizon, batch, n = actions.shape
    num_obj = rewards.shape[-1]
    dim = fmap.num_features
    idx = np.stack([np.asarray(features.feature_indices(fmap, states[t].astype(np.int32), t,
                                                        actions[t].astype(np.int32)))
                    for t in range(horizon)])  # [H, B, n, F]
    mask = np.asarray(fmap.mask)
    out = np.zeros((dim, n, num_obj))
    for i in range(n):
        phi = np.zeros((horizon + 1, batch, dim))
        for f in np.flatnonzero(mask[i]):
            for t in range(horizon):
                phi[t, np.arange(batch), idx[t, :, i, f]] += 1.0
        now = phi[:horizon].reshape(-1, dim)
        nxt = phi[1:].reshape(-1, dim)
        scale = 1.0 / np.sqrt(np.maximum(now.sum(axis=0), 1.0))
        for m in range(num_obj):
            a = now.T @ (now - gamma[m] * nxt)
            b = now.T @ rewards[:, :, i, m].reshape(-1)
            u = np.linalg.lstsq(a * scale[None, :], b, rcond=None)[0]
            out[:, i, m] = scale * u
    return out
