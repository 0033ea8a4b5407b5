"""GT-MOAC's actor gradient (docs/method.md, eqs. (G.9)–(G.10)).

Given the fitted critic ``Q̂_i^m`` of every agent and objective, each agent's per-objective
policy gradient is the score-function sum ``g_i^m = (1/B) Σ_b Σ_t γ_m^t (Q̂_i^m − b_i^m)
∇_{θ_i} log π_i(a_i | s_i)``. :func:`actor_gradients` is the general form for any critic
feature map; :func:`_own_action_gradients` the closed form for maps whose only
action-dependent block is the agent's own ``(s_i, a_i)``, where no critic gather is needed.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos import features, td
from netmorl.algos.policy import action_probs

__all__ = ["OWN_ACTION_MAPS", "actor_coefficients", "actor_gradients"]


def actor_coefficients(
    q_taken: jax.Array, q_mean: jax.Array | None, discount: jax.Array
) -> jax.Array:
    """``γ_m^t (Q̂_i^m − b_i^m)``, the weight of each score ``∇ log π_i`` in (G.9).

    Args:
        q_taken: ``[..., n, M]`` critic value of the action taken, ``Q̂_i(s_N, a_i)``.
        q_mean: ``[..., n, M]`` state baseline ``Σ_a π_i(a|s_i) Q̂_i(s_N, a)``, or None.
        discount: ``γ_m^t`` broadcastable to ``q_taken`` (``[M]`` at one step).
    """
    advantage = q_taken if q_mean is None else q_taken - q_mean
    return discount * advantage


def actor_gradients(
    theta: jax.Array,
    critic: jax.Array,
    fmap: features.FeatureMap,
    states: jax.Array,
    actions: jax.Array,
    gamma: jax.Array,
    baseline: bool,
    idx: jax.Array | None = None,
) -> jax.Array:
    """``g_i^m = (1/B) Σ_b Σ_t γ_m^t (Q̂_i^m − b_i^m) ∇_{θ_i} log π_i(a_i | s_i)`` (G.9).

    The score-function sum uses the identity of :func:`netmorl.algos.policy.policy_gradient`:
    with ``∇_{θ_i[s,·]} log π_i(a|s) = e_a − π_i(·|s)``,
    ``g_i[s, a] = N_i[s, a] − π_i(a|s) Σ_{a'} N_i[s, a']`` where
    ``N_i[s, a] = (1/B) Σ_{b,t: s_i=s, a_i=a} γ^t (Q̂ − b)``. Here ``N`` is accumulated by
    scatter-adds one step and a few episodes at a time (the coefficients never form an
    ``[H, B, n, M]`` array, the critic is read for every own action only per chunk, and
    there is no ``[H, B, n, A, M]`` array), which keeps the actor's memory at the size of θ
    times M at any n.

    Args:
        theta: ``[n, S, A]``; critic: ``[D, n, M]``.
        states: ``[H (+ 1), B, n]`` (``s_H`` unused); actions: ``[H, B, n]``; gamma: ``[M]``.
        baseline: subtract the state baseline.
        idx: the batch's :func:`~netmorl.algos.features.batch_indices`, if computed.

    Returns:
        ``[M, n, S, A]`` gradient estimates.
    """
    horizon, batch, n = actions.shape
    _, num_states, num_actions = theta.shape
    if baseline and fmap.name in OWN_ACTION_MAPS:
        return _own_action_gradients(theta, critic, fmap, states, actions, gamma)
    chunk = features.batch_chunk(batch, n * num_actions * fmap.num_slots)
    agent_row = jnp.arange(n, dtype=jnp.int32) * num_states
    if idx is None:
        idx = features.batch_indices(fmap, states, actions)

    def body(counts: jax.Array, t: jax.Array, j: jax.Array) -> tuple[jax.Array, None]:
        s = features.batch_slice(states, t, j, chunk).astype(jnp.int32)
        a = features.batch_slice(actions, t, j, chunk).astype(jnp.int32)
        idx_t = features.batch_slice(idx, t, j, chunk)
        q_all = features.step_action_values(critic, fmap, idx_t, a, t)  # [c, n, A, M]
        q_taken = jnp.take_along_axis(q_all, a[..., None, None], axis=-2)[..., 0, :]
        q_mean = None
        if baseline:
            q_mean = jnp.einsum("cna,cnam->cnm", action_probs(theta, s), q_all)
        coef = actor_coefficients(q_taken, q_mean, gamma ** t.astype(gamma.dtype))
        rows = ((agent_row + s) * num_actions + a).reshape(-1)  # 1-D: the fast scatter form
        return counts.at[rows].add(coef.reshape(rows.shape[0], -1)), None

    init = jnp.zeros((n * num_states * num_actions, gamma.shape[0]), jnp.float32)
    counts, _ = features.scan_batch(body, init, horizon, batch, chunk)
    counts = counts.reshape(n, num_states, num_actions, -1) / batch  # N_i[s, a, m]
    probs = jax.nn.softmax(theta, axis=-1)[..., None]
    grad = counts - probs * counts.sum(axis=2, keepdims=True)
    return jnp.moveaxis(grad, -1, 0)


#: Feature maps whose only action-dependent block is agent i's own ``(s_i, a_i)`` (``local``)
#: or ``a_i`` (``additive``): with the baseline, the advantage is a table over (i, s_i, a_i).
OWN_ACTION_MAPS: tuple[str, ...] = ("local", "additive")


def _own_action_gradients(
    theta: jax.Array,
    critic: jax.Array,
    fmap: features.FeatureMap,
    states: jax.Array,
    actions: jax.Array,
    gamma: jax.Array,
) -> jax.Array:
    """(G.9) with the baseline for a map in :data:`OWN_ACTION_MAPS`, in closed form.

    Blocks without ``a_i`` add the same value to ``Q̂_i(s_N, a)`` for every a, so they cancel
    in ``Q̂ − Σ_a π Q̂``: the advantage is ``Adv_i[s, a] = u_i[s, a] − Σ_{a'} π_i(a'|s)
    u_i[s, a']`` with ``u_i[s, a]`` the own block's weight, whatever the neighbours' states.
    Then ``N_i[s, a, m] = Adv_i[s, a, m] · C_i[s, a, m]`` with the discounted visit counts
    ``C_i[s, a, m] = (1/B) Σ_{b,t: s_i=s, a_i=a} γ_m^t``: one scatter per agent-step and no
    critic gathers at all. The general path gives the same numbers
    (``tests/test_gtmoac.py``).

    Agents are taken :data:`~netmorl.algos.td.CRITIC_BLOCK` at a time (each one's
    gradient reads only its own states, actions, θ and weights): the visit sums and the
    advantage are a block's, a few MB, and only the ``[M, n, S, A]`` gradients are whole.
    """
    horizon, batch, n = actions.shape
    _, num_states, num_actions = theta.shape
    column = int(np.flatnonzero(fmap.action_stride)[0])  # the own block
    start = jnp.asarray(fmap.offset)[0, column]  # the same for every agent
    state_stride = jnp.asarray(fmap.stride)[0, column, 0]  # A (local) or 0 (additive)
    rows = (start + state_stride * jnp.arange(num_states)[:, None]
            + jnp.arange(num_actions)[None, :])  # [S, A]
    discounts = gamma[None, :] ** jnp.arange(horizon, dtype=gamma.dtype)[:, None]  # [H, M]

    def block_gradients(first: Any, count: int) -> jax.Array:
        """``[M, count, S, A]`` gradients of agents ``first … first + count − 1``."""
        def agents(x: jax.Array, axis: int) -> jax.Array:
            return jax.lax.dynamic_slice_in_dim(x, first, count, axis=axis)

        own = jnp.moveaxis(agents(critic, 1)[rows], 2, 0)  # [count, S, A, M]
        probs = jax.nn.softmax(agents(theta, 0), axis=-1)  # [count, S, A]
        advantage = own - jnp.sum(probs[..., None] * own, axis=2, keepdims=True)
        agent_row = jnp.arange(count, dtype=jnp.int32) * num_states
        s_all, a_all = agents(states[:horizon], 2), agents(actions, 2)  # [H, B, count]

        def body(visits: jax.Array, t: jax.Array) -> tuple[jax.Array, None]:
            s_t, a_t = s_all[t].astype(jnp.int32), a_all[t].astype(jnp.int32)
            flat = ((agent_row + s_t) * num_actions + a_t).reshape(-1)  # [B·count]
            weight = jnp.broadcast_to(discounts[t], (flat.shape[0], gamma.shape[0]))
            return visits.at[flat].add(weight), None

        init = jnp.zeros((count * num_states * num_actions, gamma.shape[0]), jnp.float32)
        visits, _ = jax.lax.scan(body, init, jnp.arange(horizon))
        visits = visits.reshape(count, num_states, num_actions, -1) / batch  # C_i[s, a, m]
        counts = advantage * visits  # N_i[s, a, m]
        grad = counts - probs[..., None] * counts.sum(axis=2, keepdims=True)
        return jnp.moveaxis(grad, -1, 0)

    block = max(1, min(td.CRITIC_BLOCK, n))
    full, rest = divmod(n, block)
    if full == 1 and rest == 0:
        return block_gradients(0, n)

    def one_block(k: jax.Array, grads: jax.Array) -> jax.Array:
        return jax.lax.dynamic_update_slice_in_dim(grads, block_gradients(k * block, block),
                                                   k * block, axis=1)

    grads = jnp.zeros((gamma.shape[0],) + theta.shape, jnp.float32)
    grads = jax.lax.fori_loop(0, full, one_block, grads)
    if rest:
        grads = grads.at[:, full * block:].set(block_gradients(full * block, rest))
    return grads
