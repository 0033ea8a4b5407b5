"""Build an environment from local functions: the way to define your own.

A :class:`LocalEnv` is specified agent by agent, as docs/method.md eq. (M.2) writes the model: agent
``i`` sees its 1-hop neighbourhood ``s_{N_i}`` in padded form (``[K]`` states, slot 0 is ``i``
itself, and a ``[K]`` mask), its own action ``a_i`` and, for the reward, its next state::

    transition(nbr_states[K], nbr_mask[K], action) -> probs[S]        # P_i(· | s_{N_i}, a_i)
    reward(nbr_states[K], nbr_mask[K], action, next_state) -> r[M]    # r_i(s, a, s')

Both are plain JAX functions of one agent; :class:`LocalEnv` vmaps them over agents and over
the batch, so ``reset`` / ``step`` are jit-able and the exact enumeration evaluator works on
the result. Example (a two-state, two-objective toy on a ring)::

    import jax.numpy as jnp
    import netmorl
    from netmorl.envs import LocalEnv

    def transition(nbr, mask, a):          # action 1 moves to state 1 with probability 0.9
        p1 = jnp.where(a == 1, 0.9, 0.1)
        return jnp.array([1.0 - p1, p1])

    def reward(nbr, mask, a, nxt):         # objective 0 wants state 1, objective 1 saves effort
        return jnp.stack([nxt == 1, -1.0 * (a == 1)]).astype(jnp.float32)

    env = LocalEnv(netmorl.graphs.ring(4), num_states=2, num_actions=2,
                   objectives=("reach", "effort"), horizon=3,
                   transition=transition, reward=reward)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.envs.base import EnvSpec, NetworkedEnv, broadcast_gamma
from netmorl.graphs import InteractionGraph

__all__ = ["LocalEnv"]

TransitionFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
RewardFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
TerminalFn = Callable[[jax.Array], jax.Array]


class LocalEnv(NetworkedEnv):
    """A networked multi-objective environment from per-agent functions (module docstring).

    Args:
        graph: interaction graph (transitions depend on 1-hop neighbourhoods of it).
        num_states: ``S``, local states per agent.
        num_actions: ``A``, local actions per agent.
        objectives: names of the ``M`` objectives.
        horizon: episode length ``H``.
        transition: ``(nbr_states[K], nbr_mask[K], action) -> probs[S]``.
        reward: ``(nbr_states[K], nbr_mask[K], action, next_state) -> r[M]``.
        initial: ``[S]`` or ``[n, S]`` initial distribution (default: state 0).
        gamma: scalar or ``[M]`` discount.
        terminal: optional ``state -> bool`` for absorbing states.
    """

    env_id = "local"

    def __init__(
        self,
        graph: InteractionGraph,
        num_states: int,
        num_actions: int,
        objectives: Sequence[str],
        horizon: int,
        transition: TransitionFn,
        reward: RewardFn,
        initial: Any = None,
        gamma: float | Sequence[float] = 0.9,
        terminal: TerminalFn | None = None,
        **kwargs: Any,
    ) -> None:
        if num_states < 1 or num_actions < 1:
            raise ValueError(
                f"num_states and num_actions must be >= 1, got {num_states}, {num_actions}"
            )
        spec = EnvSpec(
            n=graph.n,
            graph=graph,
            num_states=int(num_states),
            num_actions=int(num_actions),
            objectives=tuple(objectives),
            horizon=int(horizon),
            gamma=broadcast_gamma(gamma, len(tuple(objectives))),
            state_counts=np.full(graph.n, int(num_states)),
        )
        super().__init__(spec, **kwargs)
        rho = np.zeros(num_states) if initial is None else np.asarray(initial, dtype=np.float64)
        if initial is None:
            rho[0] = 1.0
        rho = np.broadcast_to(rho, (graph.n, num_states)).copy()
        if np.any(rho < 0) or not np.allclose(rho.sum(axis=1), 1.0):
            raise ValueError("initial distribution must be nonnegative and sum to 1 per agent")
        self._rho = rho
        self._logits = super().initial_logits()
        self._transition = transition
        self._reward = reward
        self._terminal = terminal
        nbh = graph.neighbourhoods(1)
        self._nbr_index = jnp.asarray(nbh.index)
        self._nbr_mask = jnp.asarray(nbh.mask)

    def initial_distribution(self) -> np.ndarray:
        return self._rho

    def initial_logits(self) -> jax.Array:
        return self._logits

    def _per_agent(self, fn: Callable[..., jax.Array], states: jax.Array, *rest: jax.Array):
        """Apply a one-agent function to every agent of ``states: [..., n]``."""
        lead = states.shape[:-1]
        flat = states.reshape(-1, self.spec.n)
        rest_flat = [r.reshape(-1, self.spec.n) for r in rest]

        def one_global(s: jax.Array, *others: jax.Array) -> jax.Array:
            nbr = s[self._nbr_index]  # [n, K]
            return jax.vmap(fn)(nbr, self._nbr_mask, *others)

        out = jax.vmap(one_global)(flat, *rest_flat)
        return out.reshape(*lead, self.spec.n, *out.shape[2:])

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        return self._per_agent(self._transition, states, actions)

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        r = self._per_agent(self._reward, states, actions, next_states)
        return r.astype(jnp.float32)

    def terminal(self, states: jax.Array) -> jax.Array:
        if self._terminal is None:
            return super().terminal(states)
        return jax.vmap(self._terminal)(states.reshape(-1)).reshape(states.shape)
