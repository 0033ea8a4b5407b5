"""``epidemic-v0``: controlling an SIS epidemic on a contact network.

Networked control of an epidemic whose objectives conflict: infections against the economic
cost of the interventions that prevent them, and optionally the equity of the outcome.

**Graph.** Any contact network: ``graph`` takes a ``networkx.Graph`` (nodes relabelled
``0..n−1`` in its node order), a :class:`~netmorl.graphs.InteractionGraph` or an edge list
``[[u, v], …]`` on ``n`` agents. Without ``graph``, ``topology`` builds a ``ring`` (default),
``grid`` (square ``n``), ``line``, ``star`` or ``geometric`` graph (random geometric, radius
``min(1, 2/√n)``, drawn with ``seed``) of ``n`` agents (default 8). The interaction graph is
the contact network.

**Local state.** ``0`` susceptible, ``1`` infected. Every agent starts susceptible except the
``initial_infected`` agents (default: agent 0 and every ``seed_every``-th agent).

**Actions.** ``0`` does nothing; then one action per chosen intervention, in the order
``distancing``, ``testing`` (``interventions``: ``"none"``, one name, or a list; default
``"testing"``, so ``A = 2``). An action outside ``0..A−1`` does nothing.

* ``distancing``: the agent cuts its contacts; every transmission to or from it has its
  probability multiplied by ``distancing_factor``;
* ``testing`` (test and treat): an infected agent recovers with probability ``delta_treated``
  instead of ``delta``; a susceptible one receives prophylaxis, which multiplies its
  probability of infection per infected contact by ``protection``.

**Transitions** (stochastic, 1-hop; agents are independent given the joint state and action).
A susceptible agent ``i`` becomes infected with probability
``1 − Π_{j ∈ N(i), j infected} (1 − β·c_i·c_j·p_i)``, where ``c_k = distancing_factor`` if
agent ``k`` distances (else 1) and ``p_i = protection`` if ``i`` is tested (else 1); an infected
agent recovers with probability δ (``delta_treated`` when tested).

**Rewards** of agent ``i``, in this order (``objectives`` picks ``health`` and ``economy``,
the default, or all three):

1. ``health``: −1 if the agent is infected after the step;
2. ``economy``: −(cost of its action: ``distancing_cost`` or ``testing_cost``) −
   ``sickness_cost`` if it is infected after the step (lost work);
3. ``equity``: −|x'_i − x̄'_i|, where ``x'`` is 1 for an agent infected after the step and
   ``x̄'_i`` is its mean over the neighbours of ``i``: the disparity of health outcomes
   between an agent and its contacts (0 for an agent without contacts). This reward depends
   on the neighbours' next states.

**Termination.** None: episodes run for the horizon (default 10). ``gamma`` default 0.95.

**Exact evaluation.** ``netmorl.exact`` enumerates the global MDP when ``4^n·A^n ≤ 2^22``:
``n ≤ 7`` agents with one intervention, ``n ≤ 6`` with both.

**Version.** ``v0``: first release; the graph, the interventions, the costs and ``equity``
are arguments whose defaults give the first release's model.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import graphs
from netmorl.config import documented
from netmorl.envs import arguments
from netmorl.envs.base import EnvSpec, EnvState, NetworkedEnv, broadcast_gamma

__all__ = [
    "INTERVENTIONS",
    "OBJECTIVES",
    "TOPOLOGIES",
    "Epidemic",
    "EpidemicArguments",
    "make_graph",
]

Topology = Literal["ring", "grid", "line", "star", "geometric"]
Intervention = Literal["distancing", "testing"]
Objective = Literal["health", "economy", "equity"]
TOPOLOGIES: tuple[str, ...] = typing.get_args(Topology)
INTERVENTIONS: tuple[str, ...] = typing.get_args(Intervention)
OBJECTIVES: tuple[str, ...] = typing.get_args(Objective)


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


def contact_graph(graph: Any, n: int | None) -> graphs.InteractionGraph:
    """The contact network from a ``networkx.Graph``, an ``InteractionGraph`` or an edge list
    on ``n`` agents (``n`` inferred from the largest endpoint when ``None``)."""
    import networkx as nx  # here, not at the top: it costs 0.2 s at start-up

    if isinstance(graph, nx.Graph):
        built = graphs.from_networkx(graph)
    elif isinstance(graph, graphs.InteractionGraph):
        built = graph
    else:
        try:
            edges = np.asarray(graph, dtype=np.int64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise ValueError(
                "graph must be a networkx.Graph, an InteractionGraph or an edge list "
                f"[[u, v], ...], got {graph!r}"
            ) from None
        size = n if n is not None else (int(edges.max()) + 1 if edges.size else 0)
        built = graphs.from_edges(size, edges)
    if n is not None and built.n != n:
        raise ValueError(f"graph has {built.n} agents but n={n}")
    return built


def _interventions(value: Any) -> tuple[str, ...]:
    names = [value] if isinstance(value, str) else list(value)
    if names in (["none"], []):
        return ()
    unknown = [v for v in names if v not in INTERVENTIONS]
    if unknown or len(set(names)) != len(names):
        raise ValueError(
            f"bad interventions {value!r}: choose 'none' or distinct names from "
            f"{list(INTERVENTIONS)}"
        )
    return tuple(v for v in INTERVENTIONS if v in names)


def _objectives(value: Any) -> tuple[str, ...]:
    names = tuple(OBJECTIVES[:2] if value is None else
                  ([value] if isinstance(value, str) else value))
    unknown = [v for v in names if v not in OBJECTIVES]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(
            f"bad objectives {value!r}: choose distinct names from {list(OBJECTIVES)}"
        )
    return tuple(v for v in OBJECTIVES if v in names)


def _nonnegative(name: str, value: Any, at_most_one: bool) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not (0.0 <= x <= 1.0 if at_most_one else 0.0 <= x < float("inf")):
        kind = "a probability in [0, 1]" if at_most_one else "a finite number >= 0"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return x


def _chose(actions: jax.Array, action_id: int) -> jax.Array:
    """``[..., n]`` bool: the agent took the intervention ``action_id`` (never, for -1: the
    intervention is not offered)."""
    if action_id < 0:
        return jnp.zeros(actions.shape, bool)
    return actions == action_id


@dataclass(frozen=True)
class EpidemicArguments:
    """The arguments of ``epidemic-v0``."""

    n: int | None = documented(None, "Number of agents (None: 8, or the graph's size).")
    topology: Topology = documented("ring", "Contact network built when graph is None.")
    beta: float = documented(0.3, "β, infection probability per infected contact.")
    delta: float = documented(0.2, "δ, recovery probability.")
    delta_treated: float = documented(0.6, "Recovery probability when tested.")
    protection: float = documented(0.3, "Factor on a tested susceptible agent's infection.")
    seed_every: int = documented(4, "Agent 0 and every seed_every-th agent start infected.")
    horizon: int = documented(10, "Steps per episode.")
    gamma: float | tuple[float, ...] = documented(
        0.95, "Discount: a scalar or one per objective.")
    seed: int = documented(0, "Seed of the geometric topology.")
    graph: Any = documented(
        None, "Contact network: a networkx.Graph, an InteractionGraph or an edge list.")
    interventions: Literal["none"] | Intervention | tuple[Intervention, ...] = documented(
        "testing", "Interventions offered: 'none', one name or a list.")
    distancing_factor: float = documented(0.3, "Factor on a distancing agent's contacts.")
    testing_cost: float = documented(1.0, "Economic cost of testing.")
    distancing_cost: float = documented(1.0, "Economic cost of distancing.")
    sickness_cost: float = documented(0.0, "Economic cost of being infected.")
    objectives: Objective | tuple[Objective, ...] | None = documented(
        None, "The objectives kept (None: health and economy).")
    initial_infected: tuple[int, ...] | None = documented(
        None, "Agents infected at the start (None: by seed_every).")


class Epidemic(NetworkedEnv):
    __doc__ = __doc__

    env_id = "epidemic-v0"

    Arguments = EpidemicArguments

    def __init__(self, **kwargs: Any) -> None:
        """Build the environment from keyword arguments (:class:`EpidemicArguments`)."""
        args = arguments.check(EpidemicArguments, kwargs, self.env_id)
        n, topology, seed, graph = args.n, args.topology, args.seed, args.graph
        beta, delta, delta_treated = args.beta, args.delta, args.delta_treated
        protection, distancing_factor = args.protection, args.distancing_factor
        testing_cost, distancing_cost = args.testing_cost, args.distancing_cost
        sickness_cost, seed_every, horizon = args.sickness_cost, args.seed_every, args.horizon
        interventions, objectives = args.interventions, args.objectives
        initial_infected, gamma = args.initial_infected, args.gamma
        rates = {name: _nonnegative(name, value, at_most_one=True) for name, value in
                 [("beta", beta), ("delta", delta), ("delta_treated", delta_treated),
                  ("protection", protection), ("distancing_factor", distancing_factor)]}
        costs = {name: _nonnegative(name, value, at_most_one=False) for name, value in
                 [("testing_cost", testing_cost), ("distancing_cost", distancing_cost),
                  ("sickness_cost", sickness_cost)]}
        if not isinstance(seed_every, int | np.integer) or seed_every < 1:
            raise ValueError(f"seed_every must be a positive integer, got {seed_every!r}")
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if graph is None:
            contacts = make_graph(topology, 8 if n is None else n, seed)
        else:
            contacts = contact_graph(graph, n)
        n = contacts.n
        chosen = _interventions(interventions)
        objective_names = _objectives(objectives)
        if initial_infected is None:
            infected = np.arange(n) % seed_every == 0
        else:
            ids = np.asarray(initial_infected, dtype=np.int64).reshape(-1)
            if ids.size and (ids.min() < 0 or ids.max() >= n):
                raise ValueError(f"initial_infected {list(initial_infected)} names an agent "
                                 f"outside 0..{n - 1}")
            infected = np.zeros(n, bool)
            infected[ids] = True
        self.rates, self.costs = rates, costs
        self.interventions = chosen
        self.initially_infected = infected
        spec = EnvSpec(
            n=n,
            graph=contacts,
            num_states=2,
            num_actions=1 + len(chosen),
            objectives=objective_names,
            horizon=int(horizon),
            gamma=broadcast_gamma(gamma, len(objective_names)),
            state_counts=np.full(n, 2),
        )
        super().__init__(
            spec, n=n, topology=topology, **rates, seed_every=int(seed_every),
            horizon=int(horizon), gamma=spec.gamma.tolist(), seed=seed,
            graph=None if graph is None else contacts.edges().tolist(),
            interventions=list(chosen) or "none", **costs,
            objectives=list(objective_names),
            initial_infected=None if initial_infected is None else np.flatnonzero(
                infected).tolist(),
        )
        rho = np.stack([~infected, infected], axis=1).astype(np.float64)
        self._rho = rho
        nbh = contacts.neighbourhoods(1)
        #: ``[n, K]`` slot 0 is the agent itself, then its neighbours; ``[n, K]`` mask.
        self._nbr_index = jnp.asarray(nbh.index, jnp.int32)
        self._nbr_mask = jnp.asarray(nbh.mask)
        self._logits = jnp.log(jnp.maximum(jnp.asarray(rho, jnp.float32), 1e-30))
        # Action ids of the interventions (-1: not offered).
        self._distancing = 1 + chosen.index("distancing") if "distancing" in chosen else -1
        self._testing = 1 + chosen.index("testing") if "testing" in chosen else -1

    # ---- the model -----------------------------------------------------------------------
    def initial_distribution(self) -> np.ndarray:
        return self._rho

    def initial_logits(self) -> jax.Array:
        return self._logits

    def infection_probability(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        """``[..., n]`` float32 probability that each agent is infected after the step
        (transitions of the module docstring)."""
        r = self.rates
        distancing = _chose(actions, self._distancing)
        tested = _chose(actions, self._testing)
        contact = jnp.where(distancing, r["distancing_factor"], 1.0)  # c_k
        nbr_infected = (states[..., self._nbr_index[:, 1:]] == 1) & self._nbr_mask[:, 1:]
        per_contact = (r["beta"] * contact[..., None] * contact[..., self._nbr_index[:, 1:]]
                       * jnp.where(tested, r["protection"], 1.0)[..., None])
        escape = jnp.prod(jnp.where(nbr_infected, 1.0 - per_contact, 1.0), axis=-1)
        stays_infected = 1.0 - jnp.where(tested, r["delta_treated"], r["delta"])
        return jnp.where(states == 1, stays_infected, 1.0 - escape).astype(jnp.float32)

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        p1 = self.infection_probability(states, actions)
        return jnp.stack([1.0 - p1, p1], axis=-1)

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        del states
        infected = (next_states == 1).astype(jnp.float32)
        columns = []
        for name in self.spec.objectives:
            if name == "health":
                columns.append(-infected)
            elif name == "economy":
                action_cost = (self.costs["distancing_cost"] * _chose(actions, self._distancing)
                               + self.costs["testing_cost"] * _chose(actions, self._testing))
                columns.append(-(action_cost + self.costs["sickness_cost"] * infected))
            else:
                mask = self._nbr_mask[:, 1:]
                degree = mask.sum(axis=-1)
                nbr_sum = jnp.sum(jnp.where(mask, infected[..., self._nbr_index[:, 1:]], 0.0),
                                  axis=-1)
                mean = nbr_sum / jnp.maximum(degree, 1)
                columns.append(-jnp.where(degree > 0, jnp.abs(infected - mean), 0.0))
        return jnp.stack(columns, axis=-1).astype(jnp.float32)

    def reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low [M], high [M])`` of every agent's reward."""
        worst = {"health": -1.0, "equity": -1.0,
                 "economy": -(max([0.0] + [self.costs[f"{v}_cost"] for v in self.interventions])
                              + self.costs["sickness_cost"])}
        low = np.array([worst[o] for o in self.spec.objectives])
        return low, np.zeros_like(low)

    # ---- functional core -------------------------------------------------------------------
    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        p1 = self.infection_probability(state.states, actions)
        nxt = (jax.random.uniform(key, p1.shape) < p1).astype(jnp.int32)
        rewards = self.reward(state.states, actions, nxt)
        return EnvState(nxt, state.t + 1), rewards, jnp.zeros(nxt.shape, bool)

    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8: the contact network (spring layout), susceptible agents blue,
        infected red; ``states: [n]`` (default: the start). Needs the ``plot`` extra."""
        from netmorl.envs.render import render_graph_states

        return render_graph_states(self, states, state_names=("susceptible", "infected"))
