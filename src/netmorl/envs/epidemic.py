"""``epidemic-v0``: controlling an SIS epidemic on a contact network.

Networked control with two conflicting objectives, built with :class:`~netmorl.envs.LocalEnv`.

**Graph.** Any interaction graph; the registry builds ``ring`` (default), ``grid``, ``line``,
``star`` or ``geometric`` graphs of ``n`` agents (``topology``, ``n``, ``seed``).

**Local state.** ``0`` susceptible, ``1`` infected. Every agent starts susceptible except agent
0 and every ``seed_every``-th agent, which start infected.

**Actions.** ``0`` do nothing, ``1`` treat (protects a susceptible agent, speeds recovery).

**Transitions** (stochastic, 1-hop): a susceptible agent with ``k`` infected neighbours becomes
infected with probability ``1 − (1 − β)^k``, with β multiplied by ``protection`` when treated;
an infected agent recovers with probability δ (``δ_treated`` when treated).

**Rewards**, in this order: ``health``: −1 if the agent is infected after the step;
``cost``: −1 if the agent treated.

**Termination.** None: episodes run for the horizon (default 10). ``gamma`` default 0.95.

**Version.** ``v0``: first release.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import graphs
from netmorl.envs.local import LocalEnv

__all__ = ["Epidemic", "make_graph"]

TOPOLOGIES = ("ring", "grid", "line", "star", "geometric")


def make_graph(topology: str, n: int, seed: int = 0) -> graphs.InteractionGraph:
    """Interaction graph of ``n`` agents for a topology name (``grid`` wants a square ``n``)."""
    if topology == "ring":
        return graphs.ring(n)
    if topology == "line":
        return graphs.line(n)
    if topology == "star":
        return graphs.star(n)
    if topology == "grid":
        side = int(round(np.sqrt(n)))
        if side * side != n:
            raise ValueError(f"topology 'grid' needs a square number of agents, got n={n}")
        return graphs.grid(side, side)
    if topology == "geometric":
        return graphs.random_geometric(n, radius=min(1.0, 2.0 / np.sqrt(n)), seed=seed)
    raise ValueError(f"unknown topology {topology!r}; choose one of {list(TOPOLOGIES)}")


class Epidemic(LocalEnv):
    __doc__ = __doc__

    env_id = "epidemic-v0"

    def __init__(
        self,
        n: int = 8,
        topology: str = "ring",
        beta: float = 0.3,
        delta: float = 0.2,
        delta_treated: float = 0.6,
        protection: float = 0.3,
        seed_every: int = 4,
        horizon: int = 10,
        gamma: float = 0.95,
        seed: int = 0,
    ) -> None:
        for name, value in [("beta", beta), ("delta", delta), ("delta_treated", delta_treated),
                            ("protection", protection)]:
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if seed_every < 1:
            raise ValueError(f"seed_every must be >= 1, got {seed_every!r}")
        graph = make_graph(topology, n, seed)

        def transition(nbr: jax.Array, mask: jax.Array, a: jax.Array) -> jax.Array:
            infected_nbrs = jnp.sum((nbr[1:] == 1) & mask[1:])
            b = jnp.where(a == 1, beta * protection, beta)
            p_infect = 1.0 - (1.0 - b) ** infected_nbrs
            p_recover = jnp.where(a == 1, delta_treated, delta)
            p1 = jnp.where(nbr[0] == 1, 1.0 - p_recover, p_infect)
            return jnp.stack([1.0 - p1, p1])

        def reward(nbr: jax.Array, mask: jax.Array, a: jax.Array, nxt: jax.Array) -> jax.Array:
            return -jnp.stack([nxt == 1, a == 1]).astype(jnp.float32)

        initial = np.zeros((n, 2))
        infected = np.arange(n) % seed_every == 0
        initial[infected, 1] = 1.0
        initial[~infected, 0] = 1.0
        super().__init__(
            graph, 2, 2, ("health", "cost"), horizon, transition, reward,
            initial=initial, gamma=gamma,
            n=n, topology=topology, beta=beta, delta=delta, delta_treated=delta_treated,
            protection=protection, seed_every=seed_every, horizon_=horizon, gamma_=gamma,
            seed=seed,
        )
        self.kwargs = dict(n=n, topology=topology, beta=beta, delta=delta,
                           delta_treated=delta_treated, protection=protection,
                           seed_every=seed_every, horizon=horizon, gamma=gamma, seed=seed)

    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8: the contact network (spring layout), susceptible agents blue,
        infected red; ``states: [n]`` (default: the start). Needs the ``plot`` extra."""
        from netmorl.envs.render import render_graph_states

        return render_graph_states(self, states, state_names=("susceptible", "infected"))
