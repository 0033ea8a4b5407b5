"""Pure array operations of neural GT-MOAC (docs/neural.md): the automatic reward factors
(N.0a), the λ-return targets (N.4), the target critic's Polyak step (N.5a), the actor's
surrogate (N.6), the batch's mean policy entropy (N.8e), merging the step and episode axes
for the networks, and the per-objective preference and reward factors."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos import neural_nets as nets
from netmorl.algos.registry import is_real
from netmorl.envs.observed import ObservedSpec

__all__ = ["actor_outputs", "auto_reward_scale", "batch_entropy", "check_reward_scale",
           "lambda_returns", "merge_steps", "objective_preference", "objective_scale",
           "policy_surrogate", "polyak"]


def auto_reward_scale(rewards: jax.Array, alive: jax.Array) -> jax.Array:
    """``reward_scale="auto"``'s factors (N.0a): ``c_m = 1 / σ_m``, ``σ_m`` the standard
    deviation of ``r_i^m(t)`` over the batch's steps at which agent i acted,

        σ_m² = Σ_{t,b,i} alive (r − μ_m)² / Σ alive,  μ_m = Σ alive r / Σ alive,

    and ``c_m = 1`` where ``σ_m = 0`` (an objective constant over the batch) or no agent acted.

    Args:
        rewards: ``[H, B, n, M]``; alive: ``[H, B, n]`` bool.

    Returns:
        ``[M]`` float32 factors.
    """
    weight = jnp.asarray(alive, jnp.float32)[..., None]
    count = jnp.maximum(weight.sum(axis=(0, 1, 2)), 1.0)
    mean = (weight * rewards).sum(axis=(0, 1, 2)) / count
    sigma = jnp.sqrt((weight * (rewards - mean) ** 2).sum(axis=(0, 1, 2)) / count)
    return jnp.where(sigma > 0, 1.0 / jnp.where(sigma > 0, sigma, 1.0), 1.0).astype(jnp.float32)


def lambda_returns(rewards_bar: jax.Array, values: jax.Array, gamma: jax.Array,
                   td_lambda: float) -> jax.Array:
    """λ-returns (N.4): ``G_t = r̄_t + γ ((1 − λ) V_{t+1} + λ G_{t+1})``, ``G_H = V_H = 0``.

    Args:
        rewards_bar: ``[H, ..., M]``; values: ``[H + 1, ..., M]`` the expected-SARSA values
            ``V_t = Σ_a π(a|o_i(t)) Q̂_i(o_{N_i^κ}(t), a, t)`` (N.5), whose last row is
            ignored (the episode ends at H); gamma: ``[M]``.

    Returns:
        ``[H, ..., M]`` targets.
    """
    def back(carry: jax.Array, step: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, Any]:
        reward, next_value = step
        target = reward + gamma * ((1.0 - td_lambda) * next_value + td_lambda * carry)
        return target, target

    next_values = values[1:].at[-1].set(0.0)
    _, targets = jax.lax.scan(back, jnp.zeros_like(rewards_bar[0]),
                              (rewards_bar, next_values), reverse=True)
    return targets


def merge_steps(x: jax.Array, trailing: int) -> jax.Array:
    """``x [..., *tail]`` with its leading axes merged into one: ``[R, *tail]``, ``tail`` its
    last ``trailing`` axes (``[H, B, n, d]`` → ``[H·B, n, d]``). The networks see every step
    of every episode as one axis: the same numbers, and XLA's CPU backend computes a weight
    gradient (a sum over every leading axis) faster over one axis than over two
    (docs/neural.md, Speed)."""
    return x.reshape(-1, *x.shape[x.ndim - trailing:])


def polyak(target: Any, online: Any, tau: float) -> Any:
    """The target critic's step (N.5a): ``w̄ ← (1 − τ) w̄ + τ w``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda old, new: (1.0 - tau) * old + tau * new,
                                  target, online)


def batch_entropy(entropy: jax.Array, alive: jax.Array, batch_size: int) -> jax.Array:
    """``H̄ = (1/(Bn)) Σ_{t,b,i} alive_{t,b,i} H(π(·|o_i(t)))`` (N.8e): the policy's entropy
    summed over the steps an agent is alive, averaged over episodes and agents.

    Args:
        entropy: ``[R, n]`` the entropies of the rows' policies (any leading shape with
            ``n`` last); alive: the same shape, 0/1; batch_size: ``B``.
    """
    return jnp.sum(entropy * alive) / (batch_size * entropy.shape[-1])


def objective_preference(spec: ObservedSpec, preference: tuple[float, ...] | None
                         ) -> np.ndarray:
    """``[M]`` the fixed-mode λ: ``preference`` normalised, or uniform for None; a length
    other than M refused."""
    m = spec.num_objectives
    if preference is None:
        return np.full(m, 1.0 / m)
    if len(preference) != m:
        raise ValueError(f"preference {list(preference)} has {len(preference)} entries "
                         f"but the environment has M={m} objectives {list(spec.objectives)}")
    pref = np.asarray(preference, np.float64)
    return pref / pref.sum()


def check_reward_scale(scale: Any) -> None:
    """Refuse, in one line naming it, a ``reward_scale`` other than None, ``"auto"`` or a
    non-empty tuple of finite numbers > 0."""
    if scale is None or (isinstance(scale, str) and scale == "auto"):
        return
    if (not isinstance(scale, tuple) or not scale or not all(is_real(c) for c in scale)
            or not all(np.isfinite(c) and c > 0 for c in scale)):
        raise ValueError(f"reward_scale must be 'auto' or a non-empty tuple of finite "
                         f"numbers > 0, got {scale!r}")


def objective_scale(spec: ObservedSpec, reward_scale: tuple[float, ...] | str | None
                    ) -> np.ndarray | None:
    """``[M]`` fixed factors c_m of (N.0), or None (also for ``"auto"``, whose factors (N.0a)
    the state holds); a length other than M refused."""
    if reward_scale is None or reward_scale == "auto":
        return None
    m = spec.num_objectives
    if len(reward_scale) != m:
        raise ValueError(f"reward_scale {list(reward_scale)} has {len(reward_scale)} "
                         f"entries but the environment has M={m} objectives "
                         f"{list(spec.objectives)}")
    return np.asarray(reward_scale, np.float32)


def policy_surrogate(actor: nets.Actor, discrete: bool, params: Any, obs: jax.Array,
                     actions: jax.Array, coef: jax.Array, agent: jax.Array | None = None
                     ) -> jax.Array:
    """``L^m(θ) = (1/B) Σ_{t,b,i} coef[t,b,i,m] log π_θ(a_i | o_i)`` (N.6): ``[M]``, whose
    gradient in θ is the actor gradient when ``coef = γ_m^t alive (Q̂ − b)``.

    obs ``[H, B, n, d]``, actions ``[H, B, n(, k)]``, coef ``[H, B, n, M]``; agent: ``[n]``
    the agents' ids (default ``0 … n−1``).
    """
    agent = jnp.arange(obs.shape[-2]) if agent is None else agent
    dist = nets.distribution(actor_outputs(actor, params, obs, agent), discrete)
    log_prob = dist.log_prob(merge_steps(actions, 1 if discrete else 2))  # [R, n]
    return jnp.einsum("rn,rnm->m", log_prob, merge_steps(coef, 2)) / obs.shape[1]


def actor_outputs(actor: nets.Actor, params: Any, obs: jax.Array, agent: jax.Array) -> Any:
    """The actor on ``obs [..., n, d]`` with the leading axes merged (:func:`merge_steps`):
    logits ``[R, n, A]`` or ``(mean, log_std)`` each ``[R, n, k]``, ``R`` the product of the
    leading axes."""
    return nets.apply(actor, params, merge_steps(obs, 2), agent)
