"""The κ-ball critic shrunk towards the κ = 0 one (docs/gtmoac.md, eqs. (C.1)–(C.3)).

A larger κ makes GT-MOAC's truncated reward (G.1) carry the neighbours' rewards and its
critic fit them from more weights: a smaller bias bought with more noise. Two critics are fitted
on each batch, side by side in the κ-ball map's layout:

* the **κ = 0 critic** ``w⁰``: the agent's own share ``r_i / n`` of the reward on the blocks
  of ``φ_i`` that read no other agent's state (:func:`own_map`), what GT-MOAC at κ = 0 fits;
* the **κ-ball critic** ``w``: the κ-hop ``r̄_i`` (G.1) on every block, by TD steps with a
  ridge prior of ``ρ`` visits pulling each visited weight of a block that reads ``a_i``
  towards ``w⁰`` (C.1)–(C.2): a weight seen ``N`` times alone keeps about ``N / (N + ρ)`` of
  its own fit and takes the rest from ``w⁰``. The blocks that read states only are free:
  the state baseline (G.10) removes them from the advantage.

  With ``contrast`` the prior is on the κ-ball critic's *action contrasts* (C.2c): in each
  context of a block that reads ``a_i`` (the block's cell without ``a_i``, e.g.
  ``(s_j, s_i, t)`` of a ``pairwise-t`` block) that the batch visits, the differences
  ``w − w⁰`` of its ``A`` actions are pulled towards their mean, not towards 0. A contrast
  seen ``N`` times keeps about ``N / (N + ρ)`` of its own fit; the context's mean, like the
  blocks that read states only, is free: the state baseline removes whatever does not depend
  on ``a_i``. (The ``ridge`` pull towards ``w⁰`` shrinks the neighbours' values, which a
  ``-t`` or ``pairwise`` map keeps in blocks that read ``a_i``, by a factor that depends on
  each action's visits: a spurious advantage, docs/gtmoac.md.)

The actor (G.9) reads ``w⁰ + β (w − w⁰)``: ``β = 1`` (``ridge``) or, per objective, the share
of the squared norm of the gradient difference that the two halves of the batch agree on
(C.3, ``blend``): the κ = 0 gradient used as a control variate for the κ-ball one;
``contrast`` takes ``β = 1``.

``ρ = 0`` with ``β = 1`` is the plain κ-ball critic, the same numbers; ``ρ → ∞`` (or
``β = 0``) gives the κ = 0 learner's gradient. The critic array holds both, ``[D, n, 2M]``:
``[..., :M]`` is ``w⁰`` (zero off the own blocks), ``[..., M:]`` is ``w``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from netmorl.algos import features, td
from netmorl.algos.actor import actor_gradients
from netmorl.algos.registry import is_real
from netmorl.kernels.feature_rows import step_columns

__all__ = ["SHRINK_MAPS", "action_weights", "blend_coefficients", "check_config", "context_spread",
           "context_starts", "context_sums", "contrast_td_update", "learn_step", "own_map",
           "own_slots", "ridge_td_update", "split_rewards"]

#: Base maps with blocks that read the agent's own state only (``joint`` and ``hashed`` have
#: one block over the whole neighbourhood: no κ = 0 critic inside them).
SHRINK_MAPS: tuple[str, ...] = ("additive", "local", "pairwise")

#: ``learn(fmap, critic, theta, states, actions, rewards) -> (critic, td_rms, grads)``: the
#: plain steps 3 and 4 (``gtmoac.learn_step``), run when ``ρ = 0``.
Plain = Callable[..., tuple[jax.Array, jax.Array, jax.Array]]


def check_config(cfg: Any) -> None:
    """The ``shrink`` fields of a GT-MOAC config: ρ finite ≥ 0; a shrunk critic needs a map
    of :data:`SHRINK_MAPS` (or its ``-t``) and two halves of a batch (``batch_size ≥ 2``)."""
    prior = cfg.shrink_prior
    if not is_real(prior) or not (math.isfinite(prior) and prior >= 0):
        raise ValueError(f"shrink_prior must be a finite number >= 0, got {prior!r}")
    if cfg.shrink != "off" and (cfg.features.removesuffix("-t") not in SHRINK_MAPS
                                or cfg.batch_size < 2):
        raise ValueError(f"shrink {cfg.shrink!r} needs features in {list(SHRINK_MAPS)} (or "
                         f"their -t) and batch_size >= 2, got {cfg.features!r} and "
                         f"{cfg.batch_size}")


def own_slots(fmap: features.FeatureMap) -> jax.Array:
    """``[n, F]`` bool: the real slots of ``φ_i`` whose index reads no other agent's state
    (the own ``(s_i, a_i)`` block, the action and step blocks)."""
    n = fmap.num_agents
    me = jnp.arange(n)[:, None, None]
    alone = jnp.all((jnp.asarray(fmap.source) == me) | (jnp.asarray(fmap.stride) == 0), axis=2)
    return jnp.asarray(fmap.mask) & alone


def own_map(fmap: features.FeatureMap) -> features.FeatureMap:
    """``fmap`` with every slot that reads a neighbour masked out: the κ = 0 critic in the
    κ-ball map's layout (a TD fit on it never writes a neighbour weight)."""
    return dataclasses.replace(fmap, mask=own_slots(fmap))


def split_rewards(rewards: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(r_i / n, r̄_i)`` from the stacked ``[..., n, 2M]`` rewards (``[..., :M]`` the own
    share, ``[..., M:]`` the κ-hop ``r̄_i`` of (G.1)), each ``[..., n, M]``."""
    num_obj = rewards.shape[-1] // 2
    return rewards[..., :num_obj], rewards[..., num_obj:]


def action_weights(fmap: features.FeatureMap, states: jax.Array, actions: jax.Array,
                   idx: jax.Array) -> jax.Array:
    """``[D, n]`` float32, 1 on the weights of blocks that read ``a_i`` which the batch
    visits (the weights (C.2) pulls towards ``w⁰``), else 0. ``idx`` is the batch's
    :func:`~netmorl.algos.features.batch_indices` under ``fmap``."""
    reads_action = jnp.asarray(fmap.action_stride, bool)[None, :]
    acting = dataclasses.replace(fmap, mask=jnp.asarray(fmap.mask) & reads_action)
    marked = (td.visit_counts(acting, states, actions, idx) > 0).astype(jnp.float32)
    horizon, n = actions.shape[0], actions.shape[-1]
    for f in step_columns(fmap):  # the step block's counts ignore the mask: never an action
        start = jnp.asarray(fmap.offset)[0, int(f)]
        marked = jax.lax.dynamic_update_slice(marked, jnp.zeros((horizon, n)), (start, 0))
    return marked


def ridge_td_update(
    weights: jax.Array,
    anchor: jax.Array,
    fmap: features.FeatureMap,
    idx: jax.Array,
    counts: jax.Array,
    rewards: jax.Array,
    gamma: jax.Array,
    lr: float,
    passes: int,
    prior: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """``passes`` ridge TD(0) steps towards ``anchor`` (C.2), each a TD step then the exact
    proximal step of the prior:

        y = w + α_w P ⊙ Σ_{b,t} δ φ,    w ← (y + c ⊙ anchor) / (1 + c),    c = α_w P ρ,

    with ``P`` the plain preconditioner (:func:`netmorl.algos.td.preconditioner`). Its fixed
    point solves ``Σ_{b,t} δ φ = ρ ⊙ (w − anchor)``; ``ρ = 0`` is plain TD and ``ρ → ∞`` sets
    every penalised weight to ``anchor`` at every pass.

    Args:
        weights, anchor: ``[D, n, M]``; idx: ``[H, B, F', n]`` the batch's
            :func:`~netmorl.algos.features.batch_indices`; counts: ``[D, n]`` its
            :func:`~netmorl.algos.td.visit_counts`; rewards: ``[H, B, n, M]``; gamma ``[M]``.
        lr: α_w; passes: ≥ 1; prior: ρ ≥ 0 in visits, a number or per weight ``[D, n]``.

    Returns:
        ``(weights, Σ δ² [M])`` of the last pass, measured before its step.
    """
    scale = td.preconditioner(fmap, counts)
    pull = (lr * scale * jnp.broadcast_to(jnp.asarray(prior, jnp.float32), counts.shape))
    pull = pull[..., None]

    def one_pass(w: jax.Array, _: None) -> tuple[jax.Array, jax.Array]:
        direction, sq = td.td_direction(w, fmap, idx, rewards, gamma, scale)
        return (w + lr * direction + pull * anchor) / (1.0 + pull), sq

    weights, sq = jax.lax.scan(one_pass, weights, None, length=passes)
    return weights, sq[-1]


def context_starts(fmap: features.FeatureMap, states: jax.Array,
                   actions: jax.Array) -> jax.Array:
    """``[D, n]`` float32, 1 on the ``a_i = 0`` weight of every context the batch visits, else
    0. A context is a cell of a block that reads ``a_i`` with ``a_i`` left out: its ``A``
    weights are ``d … d + A − 1`` (``a_i`` is every such block's innermost index, and the
    blocks and their time copies are whole multiples of ``A`` wide), so it is visited when
    the batch's index at ``a_i = 0`` lands on ``d``. States ``[H (+ 1), B, n]``, actions
    ``[H, B, n]`` (only their shape is read)."""
    reads_action = jnp.asarray(fmap.action_stride, bool)[None, :]
    acting = dataclasses.replace(fmap, mask=jnp.asarray(fmap.mask) & reads_action)
    first = jnp.zeros_like(actions)
    idx = features.batch_indices(acting, states, first)
    marked = (td.visit_counts(acting, states, first, idx) > 0).astype(jnp.float32)
    horizon, n = actions.shape[0], actions.shape[-1]
    for f in step_columns(fmap):  # the step block's counts ignore the mask: never an action
        start = jnp.asarray(fmap.offset)[0, int(f)]
        marked = jax.lax.dynamic_update_slice(marked, jnp.zeros((horizon, n)), (start, 0))
    return marked


def context_sums(values: jax.Array, width: int) -> jax.Array:
    """``s[d] = Σ_{a < width} values[d + a]`` along the first axis (zero past its end): at a
    context's first weight, the sum over its ``width = A`` actions. ``[D, ...]`` → ``[D, ...]``."""
    size = values.shape[0]
    padded = jnp.concatenate([values, jnp.zeros((width - 1,) + values.shape[1:],
                                                values.dtype)])
    return sum((padded[a:a + size] for a in range(1, width)), padded[:size])


def context_spread(values: jax.Array, width: int) -> jax.Array:
    """``y[d] = Σ_{a < width} values[d − a]`` along the first axis: a value held at each
    context's first weight copied to its ``width = A`` weights (contexts do not overlap).
    ``[D, ...]`` → ``[D, ...]``."""
    size = values.shape[0]
    padded = jnp.concatenate([jnp.zeros((width - 1,) + values.shape[1:], values.dtype),
                              values])
    last = width - 1
    return sum((padded[last - a:last - a + size] for a in range(1, width)),
               padded[last:last + size])


def contrast_td_update(
    weights: jax.Array,
    anchor: jax.Array,
    fmap: features.FeatureMap,
    idx: jax.Array,
    counts: jax.Array,
    rewards: jax.Array,
    gamma: jax.Array,
    lr: float,
    passes: int,
    prior: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """``passes`` ridge TD(0) steps towards ``anchor`` on the action contrasts (C.2c), each a
    TD step then the exact proximal step of the prior. In a context ``k`` with prior ``ρ_k``
    and ``x = w − anchor``, the prior is ``½ ρ_k Σ_{a} (x_a − x̄_k)²`` (``x̄_k`` the mean over
    the context's ``A`` weights), and the step is

        y = w + α_w P ⊙ Σ_{b,t} δ φ,    c = α_w P ρ_k,    u = y − anchor,
        m_k = Σ_a u_a / (1 + c_a)  /  Σ_a 1 / (1 + c_a),
        w ← anchor + (u + c ⊙ m_k) / (1 + c),

    each difference pulled towards the context's weighted mean, which the step leaves where
    it is (``m_k`` is also the mean of the new differences). ``P`` is the plain
    preconditioner (:func:`netmorl.algos.td.preconditioner`); weights outside penalised
    contexts take the plain step. The fixed point solves ``Σ_{b,t} δ φ = ρ_k (x − x̄_k)`` on
    each penalised context; ``ρ = 0`` is plain TD, ``ρ → ∞`` sets every penalised context to
    ``anchor`` plus a constant at every pass.

    Args:
        weights, anchor: ``[D, n, M]``; idx: ``[H, B, F', n]`` the batch's
            :func:`~netmorl.algos.features.batch_indices`; counts: ``[D, n]`` its
            :func:`~netmorl.algos.td.visit_counts`; rewards: ``[H, B, n, M]``; gamma ``[M]``.
        lr: α_w; passes: ≥ 1; prior: ``[D, n]`` ρ_k ≥ 0 in visits at each context's first
            weight (:func:`context_starts` times ρ), 0 on every other weight.

    Returns:
        ``(weights, Σ δ² [M])`` of the last pass, measured before its step.
    """
    width = fmap.num_actions
    scale = td.preconditioner(fmap, counts)
    per_weight = context_spread(jnp.asarray(prior, jnp.float32), width)  # ρ_k of d's context
    pull = (lr * scale * per_weight)[..., None]  # c
    keep = 1.0 / (1.0 + pull)
    shares = context_sums(keep, width)  # Σ_a 1 / (1 + c_a), at the first weights
    penalised = per_weight[..., None] > 0
    starts = jnp.asarray(prior)[..., None] > 0

    def one_pass(w: jax.Array, _: None) -> tuple[jax.Array, jax.Array]:
        direction, sq = td.td_direction(w, fmap, idx, rewards, gamma, scale)
        y = w + lr * direction
        diff = y - anchor
        mean = jnp.where(starts, context_sums(diff * keep, width)
                         / jnp.where(starts, shares, 1.0), 0.0)
        shrunk = anchor + (diff + pull * context_spread(mean, width)) * keep
        return jnp.where(penalised, shrunk, y), sq

    weights, sq = jax.lax.scan(one_pass, weights, None, length=passes)
    return weights, sq[-1]


def blend_coefficients(half_a: jax.Array, half_b: jax.Array) -> jax.Array:
    """``β_m = clip(⟨d_A^m, d_B^m⟩ / ‖½ (d_A^m + d_B^m)‖², 0, 1)`` (C.3), 0 where the
    difference is 0: the two halves' gradient differences ``[M, ...]`` → ``[M]``."""
    num_obj = half_a.shape[0]
    a, b = half_a.reshape(num_obj, -1), half_b.reshape(num_obj, -1)
    whole = 0.5 * (a + b)
    power = jnp.sum(whole * whole, axis=1)
    signal = jnp.sum(a * b, axis=1)
    return jnp.where(power > 0, jnp.clip(signal / jnp.where(power > 0, power, 1.0), 0.0, 1.0),
                     0.0)


def learn_step(
    fmap: features.FeatureMap,
    critic: jax.Array,
    theta: jax.Array,
    states: jax.Array,
    actions: jax.Array,
    rewards: jax.Array,
    gamma: jax.Array,
    cfg: Any,
    plain: Plain,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """GT-MOAC's steps 3 and 4 with the shrunk critic (module docstring).

    Args:
        fmap: the κ-ball map; critic: ``[D, n, 2M]`` (``w⁰`` then ``w``); theta ``[n, S, A]``;
            states ``[H, B, n]``; actions ``[H, B, n]``; rewards ``[H, B, n, 2M]`` (the own
            share then r̄, :func:`split_rewards`); gamma ``[M]``; cfg: a
            :class:`~netmorl.algos.gtmoac.Config` (``shrink``, ``shrink_prior``,
            ``critic_lr``, ``critic_passes``, ``baseline``); plain: the unshrunk steps 3 and
            4, which fit ``w`` when ``ρ = 0``.

    Returns:
        ``(critic [D, n, 2M], td_rms [M], grads [M, n, S, A], actor_critic [D, n, M])``:
        the RMS TD error of the κ-ball fit, and ``w⁰ + β (w − w⁰)``, the critic the
        gradients are taken under.
    """
    num_obj = gamma.shape[0]
    own_rewards, bar = split_rewards(rewards)
    anchor, _ = td.td_update(critic[..., :num_obj], own_map(fmap), states, actions,
                             own_rewards, gamma, cfg.critic_lr, cfg.critic_passes)
    if cfg.shrink_prior == 0:
        ball, td_rms, grads = plain(fmap, critic[..., num_obj:], theta, states, actions, bar)
    else:
        idx = features.batch_indices(fmap, states, actions)
        counts = td.visit_counts(fmap, states, actions, idx)
        if cfg.shrink == "contrast":
            prior = cfg.shrink_prior * context_starts(fmap, states, actions)
            update = contrast_td_update
        else:
            prior = cfg.shrink_prior * action_weights(fmap, states, actions, idx)
            update = ridge_td_update
        ball, sq = update(critic[..., num_obj:], anchor, fmap, idx, counts, bar, gamma,
                          cfg.critic_lr, cfg.critic_passes, prior)
        td_rms = jnp.sqrt(sq / float(actions.size))
        grads = actor_gradients(theta, ball, fmap, states, actions, gamma, cfg.baseline, idx)
    actor_critic = ball
    if cfg.shrink == "blend":
        half = actions.shape[1] // 2
        diff = ball - anchor
        halves = [actor_gradients(theta, diff, fmap, states[:, part], actions[:, part], gamma,
                                  cfg.baseline)
                  for part in (slice(0, half), slice(half, 2 * half))]
        beta = blend_coefficients(*halves)
        actor_critic = anchor + beta * diff
        grads = actor_gradients(theta, actor_critic, fmap, states, actions, gamma,
                                cfg.baseline)
    return jnp.concatenate([anchor, ball], axis=-1), td_rms, grads, actor_critic
