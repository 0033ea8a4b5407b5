"""MOMAland problems as networked environments: ``momaland:mobeach_v0`` and
``momaland:mogem_mining_v0``.

``netmorl.make("momaland:<env_id>", ...)`` builds a MOMAland problem as a netmorl
:class:`~netmorl.envs.NetworkedEnv`: the same model (arguments, dynamics, rewards, seeds),
re-expressed as a pure JAX functional core on finite local states, with an interaction graph
derived from the problem's structure, so that the exact evaluator, GT-MOAC and every other
netmorl tool apply. The mapping and what it loses are documented per environment below. The
tests check each model against MOMAland's own implementation (``momaland`` extra).

``momaland:mobeach_v0`` (the beach problem domain)
---------------------------------------------------

**Agents.** ``num_agents`` beach-goers (default 10; MOMAland's default is 100), each of a type
``0..T−1`` (``T = len(type_distribution)``) on a line of ``sections`` beach sections of
``capacity`` each.

**Local state.** ``(type, section, t)`` encoded as ``s = (type·sections + section)·(H + 1) + t``,
``S = T·sections·(H + 1)`` with ``H = num_timesteps``. Initially the type is drawn from
``type_distribution``, the section from ``position_distribution`` (default uniform), ``t = 0``:
MOMAland's start, agent by agent.

**Actions.** ``0`` left, ``1`` stay, ``2`` right (MOMAland's order), clipped at both ends; any
other action stays. Moves are deterministic.

**Interaction graph.** Complete by default (any two agents may end in the same section), or
``graph`` (any ``networkx.Graph`` / edge list), in which case an agent counts only itself and
its neighbours in a section: an approximation of MOMAland's model, exact for the complete graph.

**Rewards** (only at the last step, ``t' = H``, as in MOMAland; zero before), in this order:

1. ``capacity``: ``c·exp(−c/capacity)`` with ``c`` the number of agents in the agent's
   section (``reward_mode="individual"``), or the sum of it over all sections (``"team"``);
2. ``mixture``: ``min_k c_k / c`` over the type counts ``c_k`` of the agent's section
   (``"individual"``), or its mean over the occupied-or-not sections (``"team"``; an empty
   section counts 0).

**Termination.** None (episodes run ``H = num_timesteps`` steps; MOMAland terminates them
there). ``gamma`` default 1.0.

**Exact evaluation** by enumeration for two agents (e.g. ``sections=3``, one step).

**What the mapping loses.** MOMAland observes the 5-vector (type, section, capacity,
section consumption, fraction of own type); the local state keeps type and section (the
capacity is a constant) and adds the time step, but not the consumption and type fraction of
the section, which depend on the other agents: a policy over local states cannot react to
how crowded its section is. MOMAland draws types and sections with Python's global
``random`` module; netmorl draws the same distributions with JAX keys, so episodes differ
sample by sample but not in distribution.

``momaland:mogem_mining_v0`` (gem mining)
----------------------------------------

**Agents and mines.** ``num_agents`` villages (default 5; MOMAland's 20) and
``num_agents + max_connectivity − 1`` mines. Village ``i`` has ``w_i`` workers and reaches
the mines ``i .. i + c_i − 1``; ``w_i``, ``c_i`` and the base probability ``b_{k,m}`` of gem
type ``m`` at mine ``k`` are drawn exactly as MOMAland draws them from
``random.Random(seed)`` (the tests compare ``w`` and ``c`` with MOMAland's instance).

**Actions.** ``a`` sends the village's workers to mine ``i + a`` (``0..c_i − 1``; MOMAland
numbers this action ``i + a``, its ``Discrete(c_i, start=i)``); any other
action (up to the padded ``A = max_connectivity``, or beyond) keeps them home.

**Transitions and local state.** Mine ``k`` is *attributed* to village ``k`` (the extra mines
``num_agents..`` to the last village). With ``W_k`` workers at mine ``k``, it yields a gem of
type ``m`` with probability ``min(trunc_probability, w_bonus^{W_k}·b_{k,m})`` (0 when
``W_k = 0``), independently. The local state of village ``i`` is the number of gems of each
type found at its attributed mines in the last step, in base ``C + 1`` with ``C`` the largest
number of attributed mines: ``S = (C + 1)^M``. Every village starts at 0 gems.

**Interaction graph.** Villages ``i`` and ``j`` are adjacent iff one reaches a mine
attributed to the other.

**Rewards.** ``gem_m``: the gems of type ``m`` found at the village's attributed mines. The
mean over villages (netmorl's J) is MOMAland's team reward (every village gets the total)
divided by ``num_agents``: the same objective up to a constant factor.

**Termination.** None; ``horizon`` (default 1: MOMAland's one-step bandit) repeated steps.
``gamma`` default 1.0.

**Exact evaluation** by enumeration for two villages (``max_connectivity ≤ 3``).

**What the mapping loses, and two MOMAland bugs it does not copy.** MOMAland observes a
constant 0; here the local state is the gems found, so a policy may condition on the last
outcome when ``horizon > 1``. Rewards are split by mine instead of the team total (a factor
``n`` on J, no change to the Pareto front). MOMAland 0.2.0 stores the base probabilities in
an integer array, which truncates every one of them to 0 (no gem is ever found), and keeps
each village's workers as a one-element list, which makes its ``step`` raise; netmorl keeps
the drawn probabilities and worker counts.

**Version.** ``v0`` of each wrapper follows MOMAland's ``v0``.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Any, Literal, cast

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import graphs
from netmorl.config import documented
from netmorl.envs import arguments
from netmorl.envs.base import EnvSpec, EnvState, NetworkedEnv, broadcast_gamma

__all__ = [
    "MOBeach",
    "MOBeachArguments",
    "MOGemMining",
    "MOGemMiningArguments",
    "gem_mining_instance",
]


def _positive_int(name: str, value: Any) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _distribution(name: str, value: Any, size: int | None) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64).reshape(-1)
    if (size is not None and p.shape != (size,)) or p.size == 0:
        want = f"{size} entries" if size is not None else "at least one entry"
        raise ValueError(f"{name} needs {want}, got {list(np.asarray(value).reshape(-1))}")
    if np.any(p < 0) or not p.sum() > 0:
        raise ValueError(f"{name} must be nonnegative weights with a positive sum, got {value!r}")
    return p / p.sum()


def _user_graph(graph: Any, n: int) -> graphs.InteractionGraph:
    from netmorl.envs.epidemic import contact_graph

    return contact_graph(graph, n)


# ---- the beach problem -------------------------------------------------------------------------
@dataclass(frozen=True)
class MOBeachArguments:
    """The arguments of ``momaland:mobeach_v0`` (MOMAland's names)."""

    num_agents: int = documented(10, "Beach-goers (MOMAland's default is 100).")
    sections: int = documented(6, "Beach sections on a line.")
    capacity: int = documented(7, "Capacity of every section.")
    num_timesteps: int = documented(1, "H, steps per episode.")
    reward_mode: Literal["individual", "team"] = documented(
        "individual", "Rewards of the agent's section, or of the whole beach.")
    type_distribution: tuple[float, ...] = documented(
        (0.3, 0.7), "Weights of the agents' types.")
    position_distribution: tuple[float, ...] | None = documented(
        None, "Weights of the start sections (None: uniform).")
    graph: Any = documented(
        None, "Interaction graph: a networkx.Graph or an edge list (None: complete).")
    gamma: float | tuple[float, ...] = documented(
        1.0, "Discount: a scalar or one per objective.")


class MOBeach(NetworkedEnv):
    """MOMAland's beach problem as a networked environment: ``momaland:mobeach_v0``.

    Local states, actions, graph, rewards and what the mapping loses: the module docstring.
    """

    env_id = "momaland:mobeach_v0"

    Arguments = MOBeachArguments

    def __init__(self, **kwargs: Any) -> None:
        """Build the environment from keyword arguments (:class:`MOBeachArguments`)."""
        args = arguments.check(MOBeachArguments, kwargs, self.env_id)
        num_agents, sections, capacity = args.num_agents, args.sections, args.capacity
        num_timesteps, reward_mode = args.num_timesteps, args.reward_mode
        type_distribution, graph = args.type_distribution, args.graph
        position_distribution, gamma = args.position_distribution, args.gamma
        n = _positive_int("num_agents", num_agents)
        sections = _positive_int("sections", sections)
        capacity = _positive_int("capacity", capacity)
        horizon = _positive_int("num_timesteps", num_timesteps)
        types = _distribution("type_distribution", type_distribution, None)
        positions = _distribution(
            "position_distribution",
            np.ones(sections) if position_distribution is None else position_distribution,
            sections,
        )
        self.sections, self.capacity, self.reward_mode = sections, capacity, reward_mode
        self.num_types = types.size
        contacts = (graphs.from_edges(n, [(i, j) for i in range(n) for j in range(i + 1, n)])
                    if graph is None else _user_graph(graph, n))
        num_states = self.num_types * sections * (horizon + 1)
        spec = EnvSpec(
            n=n, graph=contacts, num_states=num_states, num_actions=3,
            objectives=("capacity", "mixture"), horizon=horizon,
            gamma=broadcast_gamma(gamma, 2), state_counts=np.full(n, num_states),
        )
        super().__init__(
            spec, num_agents=n, sections=sections, capacity=capacity, num_timesteps=horizon,
            reward_mode=reward_mode, type_distribution=types.tolist(),
            position_distribution=None if position_distribution is None else positions.tolist(),
            graph=None if graph is None else contacts.edges().tolist(), gamma=spec.gamma.tolist(),
        )
        rho = np.zeros(num_states)
        for k in range(self.num_types):
            for p in range(sections):
                rho[self.encode(k, p, 0)] = types[k] * positions[p]
        self._rho = np.broadcast_to(rho, (n, num_states)).copy()
        self._logits = jnp.log(jnp.maximum(jnp.asarray(self._rho, jnp.float32), 1e-30))
        nbh = contacts.neighbourhoods(1)
        #: ``[n, K]`` the agent itself (slot 0) and its neighbours; ``[n, K]`` mask.
        self._nbr_index = jnp.asarray(nbh.index, jnp.int32)
        self._nbr_mask = jnp.asarray(nbh.mask)

    def encode(self, agent_type: Any, section: Any, t: Any) -> Any:
        """Local state of ``(type, section, t)`` (works on ints and arrays)."""
        return (agent_type * self.sections + section) * (self.spec.horizon + 1) + t

    def decode(self, states: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``[...]`` local states → ``(type, section, t)``."""
        steps = self.spec.horizon + 1
        t = states % steps
        rest = states // steps
        return rest // self.sections, rest % self.sections, t

    def initial_distribution(self) -> np.ndarray:
        return self._rho

    def initial_logits(self) -> jax.Array:
        return self._logits

    def next_states(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        """Deterministic moves: ``[..., n]`` → ``[..., n]``."""
        kind, section, t = self.decode(states)
        move = jnp.where((actions >= 0) & (actions <= 2), actions - 1, 0)
        section = jnp.clip(section + move, 0, self.sections - 1)
        return self.encode(kind, section, jnp.minimum(t + 1, self.spec.horizon)).astype(jnp.int32)

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        return jax.nn.one_hot(self.next_states(states, actions), self.spec.num_states)

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        del actions
        _, _, t = self.decode(states)
        kind, section, _ = self.decode(next_states)
        last = (t + 1) == self.spec.horizon
        # [..., n, K] sections and types of each agent's neighbourhood (itself in slot 0)
        nbr_section = section[..., self._nbr_index]
        nbr_kind = kind[..., self._nbr_index]
        here = jnp.arange(self.sections)
        present = (nbr_section[..., None] == here) & self._nbr_mask[..., None]  # [..., n, K, P]
        counts = present.sum(axis=-2).astype(jnp.float32)  # [..., n, P]
        by_type = jnp.stack([(present & (nbr_kind[..., None] == k)).sum(axis=-2)
                             for k in range(self.num_types)], axis=-1).astype(jnp.float32)
        capacity = counts * jnp.exp(-counts / self.capacity)  # [..., n, P]
        mixture = jnp.where(counts > 0, by_type.min(axis=-1) / jnp.maximum(counts, 1), 0.0)
        if self.reward_mode == "individual":
            own = jax.nn.one_hot(section, self.sections, dtype=jnp.float32)
            values = jnp.stack([(capacity * own).sum(-1), (mixture * own).sum(-1)], axis=-1)
        else:
            values = jnp.stack([capacity.sum(-1), mixture.mean(-1)], axis=-1)
        return jnp.where(last[..., None], values, 0.0).astype(jnp.float32)

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        del key  # deterministic moves
        nxt = self.next_states(state.states, actions)
        rewards = self.reward(state.states, actions, nxt)
        return EnvState(nxt, state.t + 1), rewards, jnp.zeros(nxt.shape, bool)

    def reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low [2], high [2])``: ``c·exp(−c/cap)`` peaks at ``c = cap``."""
        peak = self.capacity * np.exp(-1.0)
        high_capacity = peak * (self.sections if self.reward_mode == "team" else 1)
        return np.zeros(2), np.array([high_capacity, 1.0 / self.num_types])

    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8: the agents on the interaction graph coloured by section."""
        from netmorl.envs.render import _one_state, render_graph_states

        local = _one_state(self, states)
        _, section, _ = self.decode(jnp.asarray(local))
        names = [f"section {p}" for p in range(self.sections)]
        # render_graph_states colours by value: pass the section as the "state"
        return render_graph_states(cast(Any, _Relabelled(self, self.sections)), np.asarray(section),
                                   state_names=names)


class _Relabelled:
    """A stand-in env for :func:`render_graph_states` whose local state is a derived label."""

    def __init__(self, env: NetworkedEnv, labels: int) -> None:
        self.env_id = env.env_id
        self._labels = labels
        self.spec = _LabelSpec(env.spec, labels)

    def initial_distribution(self) -> np.ndarray:
        rho = np.zeros((self.spec.n, self._labels))
        rho[:, 0] = 1.0
        return rho


class _LabelSpec:
    """The spec fields the renderer reads, with ``labels`` states per agent."""

    def __init__(self, spec: EnvSpec, labels: int) -> None:
        self.n, self.graph = spec.n, spec.graph
        self.state_counts = np.full(spec.n, labels)


# ---- gem mining ----------------------------------------------------------------------------------
def gem_mining_instance(
    num_agents: int, num_objectives: int, min_connectivity: int, max_connectivity: int,
    min_workers: int, max_workers: int, min_prob: float, max_prob: float,
    correlated_objectives: bool, seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The random instance MOMAland's gem mining draws from ``random.Random(seed)``, in its
    order: workers per village, base probabilities per mine (then shuffled), connectivity.

    Returns:
        ``(workers [n] int, base [num_mines, M] float64, connectivity [n] int)``.
    """
    rng = random.Random(seed)
    choices = list(range(min_workers, max_workers + 1))
    workers = np.array([rng.choices(choices)[0] for _ in range(num_agents)], dtype=np.int64)
    num_mines = num_agents + max_connectivity - 1
    base = np.zeros((num_mines, num_objectives))
    for k in range(num_mines):
        left = max_prob - num_objectives * min_prob
        row = np.zeros(num_objectives)
        for m in range(num_objectives):
            if correlated_objectives:
                pj = rng.uniform(min_prob, left)
                left -= pj
            else:
                pj = rng.uniform(min_prob, max_prob)
            row[m] = pj
        rng.shuffle(row)  # type: ignore[arg-type]  # swaps in place, as MOMAland's shuffle
        base[k] = row
    connectivity = np.array([rng.randint(min_connectivity, max_connectivity)
                             for _ in range(num_agents)], dtype=np.int64)
    return workers, base, connectivity


@dataclass(frozen=True)
class MOGemMiningArguments:
    """The arguments of ``momaland:mogem_mining_v0`` (MOMAland's names)."""

    num_agents: int = documented(5, "Villages (MOMAland's default is 20).")
    num_objectives: int = documented(2, "M, gem types (at most 4).")
    min_connectivity: int = documented(2, "Fewest mines a village reaches (>= 2).")
    max_connectivity: int = documented(4, "Most mines a village reaches.")
    min_workers: int = documented(1, "Fewest workers of a village.")
    max_workers: int = documented(5, "Most workers of a village.")
    min_prob: float = documented(0.01, "Smallest base probability of a gem.")
    max_prob: float = documented(0.5, "Largest base probability of a gem.")
    trunc_probability: float = documented(0.9, "Cap on a mine's probability of a gem.")
    w_bonus: float = documented(1.03, "Factor per worker on a mine's probability (> 0).")
    correlated_objectives: bool = documented(
        True, "A mine's gem types share one budget of probability (else drawn apart).")
    seed: int = documented(42, "Seed of the instance (workers, reach, probabilities).")
    horizon: int = documented(1, "Steps per episode (1: MOMAland's one-step bandit).")
    gamma: float | tuple[float, ...] = documented(
        1.0, "Discount: a scalar or one per objective.")


class MOGemMining(NetworkedEnv):
    """MOMAland's gem mining as a networked environment: ``momaland:mogem_mining_v0``.

    Mines, local states, graph, rewards and what the mapping loses: the module docstring.
    """

    env_id = "momaland:mogem_mining_v0"

    Arguments = MOGemMiningArguments

    def __init__(self, **kwargs: Any) -> None:
        """Build the environment from keyword arguments (:class:`MOGemMiningArguments`)."""
        args = arguments.check(MOGemMiningArguments, kwargs, self.env_id)
        num_agents, num_objectives = args.num_agents, args.num_objectives
        min_connectivity, max_connectivity = args.min_connectivity, args.max_connectivity
        min_workers, max_workers = args.min_workers, args.max_workers
        min_prob, max_prob = args.min_prob, args.max_prob
        trunc_probability, w_bonus = args.trunc_probability, args.w_bonus
        correlated_objectives, seed = args.correlated_objectives, args.seed
        horizon, gamma = args.horizon, args.gamma
        n = _positive_int("num_agents", num_agents)
        m = _positive_int("num_objectives", num_objectives)
        if m > 4:
            raise ValueError(f"num_objectives must be at most 4, got {m}")
        lo_c, hi_c = (_positive_int("min_connectivity", min_connectivity),
                      _positive_int("max_connectivity", max_connectivity))
        if not 2 <= lo_c <= hi_c:
            raise ValueError(f"connectivity needs 2 <= min_connectivity <= max_connectivity, "
                             f"got {lo_c} and {hi_c}")
        lo_w, hi_w = (_positive_int("min_workers", min_workers),
                      _positive_int("max_workers", max_workers))
        if lo_w > hi_w:
            raise ValueError(f"min_workers {lo_w} exceeds max_workers {hi_w}")
        for name, value in (("min_prob", min_prob), ("max_prob", max_prob),
                            ("trunc_probability", trunc_probability)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if correlated_objectives and max_prob - m * min_prob < min_prob:
            raise ValueError(f"max_prob {max_prob} leaves no room for {m} correlated objectives "
                             f"of at least min_prob {min_prob}")
        if not float(w_bonus) > 0:
            raise ValueError(f"w_bonus must be > 0, got {w_bonus!r}")
        horizon = _positive_int("horizon", horizon)
        workers, base, connectivity = gem_mining_instance(
            n, m, lo_c, hi_c, lo_w, hi_w, float(min_prob), float(max_prob),
            bool(correlated_objectives), int(seed))
        self.workers, self.base_probabilities, self.connectivity = workers, base, connectivity
        self.num_mines = num_mines = n + hi_c - 1
        self.trunc_probability, self.w_bonus = float(trunc_probability), float(w_bonus)
        # mines attributed to each village: k for k < n-1; n-1 .. num_mines-1 for the last
        owner = np.minimum(np.arange(num_mines), n - 1)
        most = int(np.bincount(owner).max())  # C
        attributed = np.full((n, most), num_mines, dtype=np.int64)  # num_mines: a dummy mine
        for i in range(n):
            mines = np.flatnonzero(owner == i)
            attributed[i, : mines.size] = mines
        self.attributed = attributed
        self.max_gems = most
        # village i's next gems depend on every village j that reaches one of i's mines
        edges = [(int(i), j) for j in range(n) for i in np.unique(owner[j:j + connectivity[j]])
                 if i != j]
        num_states = (most + 1) ** m
        spec = EnvSpec(
            n=n, graph=graphs.from_edges(n, edges), num_states=num_states,
            num_actions=hi_c, objectives=tuple(f"gem_{k}" for k in range(m)), horizon=horizon,
            gamma=broadcast_gamma(gamma, m), state_counts=np.full(n, num_states),
        )
        super().__init__(
            spec, num_agents=n, num_objectives=m, min_connectivity=lo_c, max_connectivity=hi_c,
            min_workers=lo_w, max_workers=hi_w, min_prob=float(min_prob),
            max_prob=float(max_prob), trunc_probability=self.trunc_probability,
            w_bonus=self.w_bonus, correlated_objectives=bool(correlated_objectives),
            seed=int(seed), horizon=horizon, gamma=spec.gamma.tolist(),
        )
        # [num_mines + 1, W + 1, M]: gem probability by mine and total workers there (row
        # num_mines is the dummy mine, never productive).
        total = int(workers.sum())
        bonus = self.w_bonus ** np.arange(total + 1, dtype=np.float64)
        table = np.minimum(self.trunc_probability, bonus[None, :, None] * base[:, None, :])
        table[:, 0, :] = 0.0
        table = np.concatenate([table, np.zeros((1, total + 1, m))], axis=0)
        self._mine_prob_table = jnp.asarray(table, jnp.float32)
        self._attributed = jnp.asarray(attributed, jnp.int32)
        self._workers = jnp.asarray(workers, jnp.int32)
        self._first_mine = jnp.arange(n, dtype=jnp.int32)
        self._reach = jnp.asarray(connectivity, jnp.int32)

    def initial_distribution(self) -> np.ndarray:
        rho = np.zeros((self.spec.n, self.spec.num_states))
        rho[:, 0] = 1.0
        return rho

    def reset(self, key: jax.Array, batch_size: int) -> EnvState:
        del key  # no gems yet
        shape = (batch_size, self.spec.n)
        return EnvState(jnp.zeros(shape, jnp.int32), jnp.zeros(batch_size, jnp.int32))

    def mine_of(self, actions: jax.Array) -> jax.Array:
        """``[..., n]`` mine each village sends its workers to (``num_mines``: home)."""
        valid = (actions >= 0) & (actions < self._reach)
        return jnp.where(valid, self._first_mine + actions, self.num_mines)

    def gem_probabilities(self, actions: jax.Array) -> jax.Array:
        """``[..., n, C, M]`` probability of a gem of each type at each attributed mine."""
        mine = self.mine_of(actions)  # [..., n]
        lead = mine.shape[:-1]
        flat = mine.reshape(-1, self.spec.n)
        per_mine = jax.vmap(lambda row: jnp.zeros(self.num_mines + 1, jnp.int32)
                            .at[row].add(self._workers))(flat)  # [rows, mines + 1]
        at_mine = per_mine[:, self._attributed]  # [rows, n, C] workers at attributed mines
        probs = self._mine_prob_table[self._attributed[None], at_mine]  # [rows, n, C, M]
        return probs.reshape(*lead, *probs.shape[1:])

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        del states  # stateless: the next gems depend on the actions only
        probs = self.gem_probabilities(actions)  # [..., n, C, M]
        count = self.max_gems + 1
        # distribution of the number of gems of each type: the Bernoullis convolved
        dist = jax.nn.one_hot(jnp.zeros(probs.shape[:-2] + probs.shape[-1:], jnp.int32), count)
        for c in range(probs.shape[-2]):
            p = probs[..., c, :, None]  # [..., n, M, 1]
            shifted = jnp.concatenate([jnp.zeros_like(dist[..., :1]), dist[..., :-1]], axis=-1)
            dist = dist * (1.0 - p) + shifted * p
        # joint over types: outer product, type 0 the least significant digit
        joint = dist[..., 0, :]
        for k in range(1, self.spec.num_objectives):
            joint = (dist[..., k, :, None] * joint[..., None, :]).reshape(*joint.shape[:-1], -1)
        return joint

    def gems(self, states: jax.Array) -> jax.Array:
        """``[..., n]`` states → ``[..., n, M]`` gems of each type they record."""
        count = self.max_gems + 1
        digits = [(states // count**k) % count for k in range(self.spec.num_objectives)]
        return jnp.stack(digits, axis=-1)

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        return self.gems(next_states).astype(jnp.float32)

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        probs = self.gem_probabilities(actions)  # [B, n, C, M]
        found = (jax.random.uniform(key, probs.shape) < probs).sum(axis=-2)  # [B, n, M]
        count = self.max_gems + 1
        weights = count ** jnp.arange(self.spec.num_objectives)
        nxt = (found * weights).sum(axis=-1).astype(jnp.int32)
        return EnvState(nxt, state.t + 1), found.astype(jnp.float32), jnp.zeros(nxt.shape, bool)

    def reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low [M], high [M])``: at most one gem per type per attributed mine."""
        m = self.spec.num_objectives
        return np.zeros(m), np.full(m, float(self.max_gems))

    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8: the villages on the interaction graph coloured by the gems
        they found in the last step (all types together)."""
        from netmorl.envs.render import _one_state, render_graph_states

        local = _one_state(self, states)
        total = np.asarray(self.gems(jnp.asarray(local))).sum(axis=-1)
        labels = int(self.max_gems * self.spec.num_objectives) + 1
        return render_graph_states(cast(Any, _Relabelled(self, labels)), total,
                                   state_names=[f"{g} gems" for g in range(labels)])
