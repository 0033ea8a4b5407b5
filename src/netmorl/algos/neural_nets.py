"""The networks of the neural GT-MOAC (docs/neural.md eqs. (N.2), (N.3)) and the small maps
around them: the actor π(a_i | o_i), the κ-ball critic, the hop distances of the padded
κ-balls, the step code τ(t). Flax linen modules: their parameters are plain pytrees that
:mod:`netmorl.algos.neural` keeps in its state."""

from __future__ import annotations

from typing import Any

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax.linen.linear import default_kernel_init

__all__ = ["Actor", "Critic", "apply", "at_action", "distribution", "hop_distances",
           "table_logits", "time_code"]


class Actor(nn.Module):
    """π(a_i | o_i): ``obs [..., d]``, ``agent [...]`` → logits ``[..., A]`` (discrete) or
    ``(mean [..., k], log_std [..., k])`` (box). The output layer starts at zero, so the
    initial policy is uniform (discrete) or centred with scale ``exp(init_log_std)`` (box;
    unit scale by default), like θ = 0."""

    hidden: int
    num_agents: int
    embedding: int
    discrete: bool
    action_size: int
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array, agent: jax.Array) -> Any:
        x = _with_embedding(obs, agent, self.num_agents, self.embedding)
        x = nn.tanh(nn.Dense(self.hidden)(x))
        x = nn.tanh(nn.Dense(self.hidden)(x))
        out = nn.Dense(self.action_size, kernel_init=nn.initializers.zeros)(x)
        if self.discrete:
            return out
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std),
                             (self.action_size,))
        return out, jnp.broadcast_to(log_std, out.shape)


class Critic(nn.Module):
    """``Q̂_i^m``: ``h_i = ψ(o_i) ⊕ ρ(Σ_{j ≠ i} mask_ij ϕ(o_j, hop(i, j))) ⊕ τ(t)`` (N.2),
    then a head per objective (N.3).

    Inputs: ``own [..., d]``, ``others [..., K−1, d]``, ``hops [..., K−1]`` int and
    ``mask [..., K−1]`` bool (broadcast against ``others``), ``time [..., T]``,
    ``agent [...]`` and, for box actions, ``action [..., k]``. Output ``[..., M, A]`` (a
    value per own action) or ``[..., M]``. With ``zero_head`` the head's weights start at
    zero (its bias always does), so the first critic is Q̂ ≡ 0, like the tabular critic.
    """

    hidden: int
    num_agents: int
    embedding: int
    kappa: int
    num_objectives: int
    discrete: bool
    num_actions: int
    zero_head: bool = False

    @nn.compact
    def __call__(self, own: jax.Array, others: jax.Array, hops: jax.Array, mask: jax.Array,
                 time: jax.Array, agent: jax.Array, action: jax.Array | None = None
                 ) -> jax.Array:
        psi = nn.relu(nn.Dense(self.hidden)(_with_embedding(own, agent, self.num_agents,
                                                            self.embedding)))
        hop_code = jnp.broadcast_to(jax.nn.one_hot(hops, self.kappa + 1, dtype=others.dtype),
                                    (*others.shape[:-1], self.kappa + 1))
        phi = nn.relu(nn.Dense(self.hidden)(jnp.concatenate([others, hop_code], axis=-1)))
        pooled = jnp.sum(phi * jnp.broadcast_to(mask, others.shape[:-1])[..., None], axis=-2)
        rho = nn.relu(nn.Dense(self.hidden)(pooled))
        parts = [psi, rho, time] + ([] if action is None else [action])
        x = nn.relu(nn.Dense(self.hidden)(jnp.concatenate(parts, axis=-1)))
        head = nn.initializers.zeros if self.zero_head else default_kernel_init
        if not self.discrete:
            return nn.Dense(self.num_objectives, kernel_init=head)(x)
        out = nn.Dense(self.num_objectives * self.num_actions, kernel_init=head)(x)
        return out.reshape(*out.shape[:-1], self.num_objectives, self.num_actions)


def _with_embedding(x: jax.Array, agent: jax.Array, num_agents: int, width: int) -> jax.Array:
    if width == 0:
        return x
    code = nn.Embed(num_agents, width, name="agent_embedding")(agent)
    return jnp.concatenate([x, jnp.broadcast_to(code, (*x.shape[:-1], width))], axis=-1)


def hop_distances(graph: Any, kappa: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(others [n, K−1], mask [n, K−1], hops [n, K−1])`` of the padded κ-balls of ``graph``
    without slot 0 (the agent itself): ``hops[i, s]`` is the hop distance from i to
    ``others[i, s]`` (κ on padding, which the mask hides)."""
    ball = graph.neighbourhoods(kappa)
    others, mask = ball.index[:, 1:], ball.mask[:, 1:]
    n = graph.n
    pairs = np.arange(n, dtype=np.int64)[:, None] * n + others
    hops = np.full(others.shape, kappa, np.int32)
    for radius in range(kappa - 1, 0, -1):  # the smallest radius whose ball holds j wins
        inner = graph.neighbourhoods(radius)
        inner_pairs = (np.arange(n, dtype=np.int64)[:, None] * n + inner.index)[inner.mask]
        hops = np.where(np.isin(pairs, inner_pairs), radius, hops)
    return others.astype(np.int32), mask, hops


def time_code(t: jax.Array, horizon: int, mode: str) -> jax.Array:
    """``τ(t)``: ``t [...]`` int → ``[..., T]`` (T = H, 1 or 0)."""
    if mode == "one-hot":
        return jax.nn.one_hot(t, horizon, dtype=jnp.float32)
    if mode == "fraction":
        return (t.astype(jnp.float32) / horizon)[..., None]
    return jnp.zeros((*t.shape, 0), jnp.float32)


def apply(module: nn.Module, params: Any, *args: Any) -> Any:
    return module.apply(params, *args)


def distribution(out: Any, discrete: bool) -> Any:
    if discrete:
        return distrax.Categorical(logits=out)
    mean, log_std = out
    return distrax.MultivariateNormalDiag(mean, jnp.exp(log_std))


def at_action(q: jax.Array, actions: jax.Array) -> jax.Array:
    """``q [..., n, M, A]`` at ``actions [..., n]`` → ``[..., n, M]``."""
    return jnp.einsum("...nma,...na->...nm", q, jax.nn.one_hot(actions, q.shape[-1],
                                                               dtype=q.dtype))


def table_logits(params: Any, env: Any) -> jax.Array:
    """The actor of ``params`` at every local state of a finite NetworkedEnv ``env``:
    ``[n, S, A]`` logits, row ``[i, s]`` those of π(· | one-hot of ``env.observation(s)``,
    agent i) (the actor's widths read from ``params``)."""
    spec = env.spec
    n, num_states = spec.n, spec.num_states
    grid = jnp.broadcast_to(jnp.arange(num_states)[:, None], (num_states, n))
    obs = jax.nn.one_hot(env.observation(grid), env.num_observations, dtype=jnp.float32)
    table = params["params"].get("agent_embedding")
    embed = 0 if table is None else int(table["embedding"].shape[1])
    width = int(params["params"]["Dense_0"]["kernel"].shape[1])
    logits = apply(Actor(width, n, embed, True, spec.num_actions), params, obs,
                   jnp.arange(n))  # [S, n, A]
    return jnp.transpose(logits, (1, 0, 2))
