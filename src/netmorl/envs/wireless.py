"""``wireless-access-v0``: users on a grid share access points and send packets with deadlines.

The wireless-access benchmark of scalable networked actor-critic, with its single reward split
into three objectives.

**Layout.** A grid of ``height × width`` cells with ``users_per_cell`` users in every cell and
an access point (AP) at every cell corner: ``(height + 1)·(width + 1)`` APs. User ``u`` of cell
``(r, c)`` has id ``(r·width + c)·users_per_cell + u``; the AP at corner ``(r, c)`` has id
``r·(width + 1) + c``. A user reaches the four APs at the corners of its cell, in the order
top-left ``(r, c)``, top-right ``(r, c+1)``, bottom-left ``(r+1, c)``, bottom-right
``(r+1, c+1)``.

**Interaction graph.** Users ``i ≠ j`` are adjacent iff they reach a common AP, i.e. their
cells differ by at most one row and one column (the same cell included).

**Local state.** The packet buffer and the outcome of the last step, encoded as
``s = Σ_{k=1..d} b_k·2^{k−1} + o·2^d`` with ``d = deadline``: ``b_k = 1`` when the buffer holds
a packet with ``k`` steps left, ``o = 1`` when the user delivered a packet in the step that
led to ``s``. ``S = 2^{d+1}``. Every user starts with an empty buffer (``s = 0``). The
outcome bit makes the rewards a function of ``(s, a, s')``: without it, a packet with one step
left that is sent and lost leaves the same buffer as one that is delivered.

**Actions.** ``0`` idles; ``1..4`` send the earliest packet (the smallest ``k`` with
``b_k = 1``) to the AP at the corresponding corner. Sending from an empty buffer, or any action
outside ``0..4``, idles.

**Transitions** (stochastic; user ``i``'s next state depends on the states and actions of its
neighbours only, and users are independent given the joint state and action):

1. a user *attempts* when it sends from a non-empty buffer;
2. an attempt at AP ``k`` *succeeds* with probability ``p_k`` if no other user attempts at
   ``k`` in the same step (two attempts at one AP collide and both fail);
3. a success removes the earliest packet; then the packet with one step left, if still in the
   buffer, is dropped, every other packet moves one slot down (``b'_k = b_{k+1}``), and a new
   packet with ``d`` steps left arrives with probability ``arrival_prob``;
4. the outcome bit ``o'`` is 1 iff the attempt succeeded.

The AP success probabilities ``p_k`` are drawn uniformly from ``[0, 1]`` by
``numpy.random.default_rng(ap_seed)``, or given as ``ap_success``.

**Rewards** of user ``i``, in this order:

1. ``throughput``: +1 when it delivers a packet (``o' = 1``);
2. ``energy``: −1 per attempt;
3. ``latency``: −1 when a packet is dropped at its deadline (``b_1 = 1`` and no success).

**Termination.** None: episodes run for the horizon.

**Arguments.** Declared once in :class:`WirelessAccessArguments` (type, default and meaning of each;
``netmorl envs wireless-access-v0`` lists them).

**Exact evaluation.** ``netmorl.exact`` enumerates the global MDP when ``S^{2n}·5^n`` is at
most ``2^22``: two users with ``deadline ≤ 3``, three with ``deadline = 1``.

**Version.** ``v0``: first release.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import graphs
from netmorl.config import documented
from netmorl.envs import arguments
from netmorl.envs.base import EnvSpec, EnvState, NetworkedEnv, broadcast_gamma

__all__ = ["OBJECTIVES", "WirelessAccess", "WirelessAccessArguments"]

OBJECTIVES: tuple[str, ...] = ("throughput", "energy", "latency")
#: idle plus one action per corner of the user's cell.
NUM_ACTIONS = 5


def _positive_int(name: str, value: Any) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _probability(name: str, value: Any) -> float:
    try:
        p = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}") from None
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return p


@dataclass(frozen=True)
class WirelessAccessArguments:
    """The arguments of ``wireless-access-v0``."""

    height: int = documented(2, "Rows of cells.")
    width: int = documented(2, "Columns of cells.")
    users_per_cell: int = documented(1, "Users in every cell.")
    deadline: int = documented(2, "d, steps a new packet has before it is dropped (at most 12).")
    arrival_prob: float = documented(0.5, "Probability that a packet arrives in a slot.")
    ap_seed: int = documented(0, "Seed of the access points' success probabilities.")
    ap_success: tuple[float, ...] | None = documented(
        None, "(height+1)·(width+1) success probabilities (None: drawn with ap_seed).")
    horizon: int = documented(10, "Steps per episode.")
    gamma: float | tuple[float, ...] = documented(
        0.9, "Discount: a scalar or one per objective.")


class WirelessAccess(NetworkedEnv):
    __doc__ = __doc__

    env_id = "wireless-access-v0"

    Arguments = WirelessAccessArguments

    def __init__(self, **kwargs: Any) -> None:
        """Build the environment from keyword arguments (:class:`WirelessAccessArguments`)."""
        args = arguments.check(WirelessAccessArguments, kwargs, self.env_id)
        height, width, users_per_cell = args.height, args.width, args.users_per_cell
        deadline, arrival_prob, ap_seed = args.deadline, args.arrival_prob, args.ap_seed
        ap_success, horizon, gamma = args.ap_success, args.horizon, args.gamma
        height = _positive_int("height", height)
        width = _positive_int("width", width)
        users_per_cell = _positive_int("users_per_cell", users_per_cell)
        deadline = _positive_int("deadline", deadline)
        if deadline > 12:
            raise ValueError(f"deadline must be at most 12 (S = 2^(deadline+1)), got {deadline}")
        arrival_prob = _probability("arrival_prob", arrival_prob)
        horizon = _positive_int("horizon", horizon)
        num_aps = (height + 1) * (width + 1)
        if ap_success is None:
            probs = np.random.default_rng(int(ap_seed)).uniform(0.0, 1.0, num_aps)
        else:
            probs = np.asarray(ap_success, dtype=np.float64).reshape(-1)
            if probs.shape != (num_aps,):
                raise ValueError(
                    f"ap_success needs one probability per access point ({num_aps} for a "
                    f"{height}x{width} grid), got {len(probs)}"
                )
            if not np.all((probs >= 0) & (probs <= 1)):
                raise ValueError(f"ap_success must hold probabilities in [0, 1], got {probs}")

        self.height, self.width, self.users_per_cell = height, width, users_per_cell
        self.deadline, self.arrival_prob = deadline, arrival_prob
        n = height * width * users_per_cell
        #: ``[n, 2]`` cell ``(row, col)`` of each user.
        self.cell_of = np.stack(
            np.unravel_index(np.arange(n) // users_per_cell, (height, width)), axis=1
        ).astype(np.int64)
        r, c = self.cell_of[:, 0], self.cell_of[:, 1]
        corners = np.stack([r * (width + 1) + c, r * (width + 1) + c + 1,
                            (r + 1) * (width + 1) + c, (r + 1) * (width + 1) + c + 1], axis=1)
        #: ``[num_aps]`` float64 success probability of each AP.
        self.ap_probs = probs
        self.num_aps = num_aps
        # The functional core's tables: [n, 4] AP id of each user's corners, [num_aps] p_k.
        self._corner = jnp.asarray(corners, jnp.int32)
        self._ap_success = jnp.asarray(probs, jnp.float32)
        spec = EnvSpec(
            n=n,
            graph=graphs.from_edges(n, _sharing_pairs(self.cell_of)),
            num_states=2 ** (deadline + 1),
            num_actions=NUM_ACTIONS,
            objectives=OBJECTIVES,
            horizon=horizon,
            gamma=broadcast_gamma(gamma, len(OBJECTIVES)),
            state_counts=np.full(n, 2 ** (deadline + 1)),
        )
        super().__init__(
            spec, height=height, width=width, users_per_cell=users_per_cell, deadline=deadline,
            arrival_prob=arrival_prob, ap_seed=int(ap_seed),
            ap_success=None if ap_success is None else probs.tolist(), horizon=horizon,
            gamma=spec.gamma.tolist(),
        )

    # ---- the model -----------------------------------------------------------------------
    def initial_distribution(self) -> np.ndarray:
        rho = np.zeros((self.spec.n, self.spec.num_states))
        rho[:, 0] = 1.0
        return rho

    def reward_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low [M], high [M])``: every reward lies in ``[0, 1]`` or ``[−1, 0]``."""
        return np.array([0.0, -1.0, -1.0]), np.array([1.0, 0.0, 0.0])

    def success_probability(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        """``[..., n]`` float32 probability that each user delivers a packet this step.

        ``p_k`` of the AP a user attempts at, times 1 when no other user attempts there.
        """
        attempt, ap = self._attempts(states, actions)
        alone = _attempts_at_same_ap(ap, attempt, self.num_aps) == 1
        return jnp.where(attempt & alone, self._ap_success[ap], 0.0)

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        p_success = self.success_probability(states, actions)
        q = self.arrival_prob
        probs = jnp.zeros((*states.shape, self.spec.num_states), jnp.float32)
        for success, p_s in ((True, p_success), (False, 1.0 - p_success)):
            for arrival, p_a in ((True, q), (False, 1.0 - q)):
                nxt = self._next_state(states, jnp.asarray(success), jnp.asarray(arrival))
                probs = probs + jax.nn.one_hot(nxt, self.spec.num_states) * (p_s * p_a)[..., None]
        return probs

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        attempt, _ = self._attempts(states, actions)
        delivered = (next_states >> self.deadline) & 1
        return self._rewards(states, attempt, delivered == 1)

    # ---- functional core -------------------------------------------------------------------
    def reset(self, key: jax.Array, batch_size: int) -> EnvState:
        del key  # every buffer starts empty
        shape = (batch_size, self.spec.n)
        return EnvState(jnp.zeros(shape, jnp.int32), jnp.zeros(batch_size, jnp.int32))

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        uniforms = jax.random.uniform(key, (2, *state.states.shape))
        nxt, rewards = self.advance(state.states, actions, uniforms[0], uniforms[1])
        return EnvState(nxt, state.t + 1), rewards, jnp.zeros(nxt.shape, bool)

    def advance(
        self, states: jax.Array, actions: jax.Array, u_success: jax.Array, u_arrival: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """The step given its uniform draws: an attempt succeeds when ``u_success`` is below
        its success probability, a packet arrives when ``u_arrival < arrival_prob``.

        Args:
            states, actions: ``[..., n]`` ints.
            u_success, u_arrival: ``[..., n]`` floats in ``[0, 1)``.

        Returns:
            ``(next_states [..., n] int32, rewards [..., n, M] float32)``.
        """
        attempt, ap = self._attempts(states, actions)
        alone = _attempts_at_same_ap(ap, attempt, self.num_aps) == 1
        success = attempt & alone & (u_success < self._ap_success[ap])
        arrival = u_arrival < self.arrival_prob
        nxt = self._next_state(states, success, arrival)
        return nxt, self._rewards(states, attempt, success)

    # ---- pieces ------------------------------------------------------------------------------
    def _attempts(self, states: jax.Array, actions: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(attempt [..., n] bool, ap [..., n] int32)``: the AP id of the chosen corner (the
        first corner where the user idles; ``attempt`` masks it out)."""
        buffer = states & ((1 << self.deadline) - 1)
        sends = (actions >= 1) & (actions < NUM_ACTIONS)
        corner = jnp.clip(actions - 1, 0, NUM_ACTIONS - 2)
        ap = jnp.take_along_axis(
            jnp.broadcast_to(self._corner, (*states.shape, NUM_ACTIONS - 1)),
            corner[..., None].astype(jnp.int32), axis=-1,
        )[..., 0]
        return sends & (buffer != 0), ap

    def _next_state(self, states: jax.Array, success: jax.Array, arrival: jax.Array) -> jax.Array:
        """Transition step 3-4 of the module docstring: ``[..., n]`` next states (int32)."""
        d = self.deadline
        buffer = states & ((1 << d) - 1)
        kept = jnp.where(success, buffer & (buffer - 1), buffer)  # clears the earliest packet
        arrived = arrival.astype(jnp.int32) << (d - 1)
        return ((kept >> 1) | arrived | (success.astype(jnp.int32) << d)).astype(jnp.int32)

    def _rewards(self, states: jax.Array, attempt: jax.Array, success: jax.Array) -> jax.Array:
        """``[..., n, 3]`` float32 (throughput, energy, latency) of the module docstring."""
        dropped = ((states & 1) == 1) & ~success
        return jnp.stack([success, -1.0 * attempt, -1.0 * dropped], axis=-1).astype(jnp.float32)

    # ---- rendering -----------------------------------------------------------------------
    def render_rgb(self, states: np.ndarray | None = None) -> np.ndarray:
        """``[H, W, 3]`` uint8: the cells, each AP a square shaded by its success probability,
        each user a disc labelled with its buffered packets (a ring when it just delivered);
        ``states: [n]`` (default: the start). Needs the ``plot`` extra."""
        return render_wireless(self, states)

    def describe(self) -> dict[str, Any]:
        """A short summary for listings."""
        return {"cells": (self.height, self.width), "users": self.spec.n,
                "access_points": self.num_aps, "local_states": self.spec.num_states,
                "actions": NUM_ACTIONS}


def _attempts_at_same_ap(ap: jax.Array, attempt: jax.Array, num_aps: int) -> jax.Array:
    """``[..., n]`` int32: attempts at the AP each user chose, its own included (one
    scatter-add of the attempts into flat ``[rows · num_aps]`` counts and a gather back)."""
    n = ap.shape[-1]
    rows = ap.reshape(-1, n)
    keys = (rows + num_aps * jnp.arange(rows.shape[0], dtype=jnp.int32)[:, None]).reshape(-1)
    counts = jnp.zeros(rows.shape[0] * num_aps, jnp.int32).at[keys].add(
        attempt.reshape(-1).astype(jnp.int32)
    )
    return counts[keys].reshape(ap.shape)


def _sharing_pairs(cell_of: np.ndarray) -> np.ndarray:
    """``[E, 2]`` user pairs whose cells differ by at most one row and one column."""
    users_by_cell: dict[tuple[int, int], list[int]] = {}
    for i, (r, c) in enumerate(cell_of.tolist()):
        users_by_cell.setdefault((r, c), []).append(i)
    pairs = [
        (i, j)
        for (r, c), users in users_by_cell.items()
        for dr in (-1, 0, 1)
        for dc in (-1, 0, 1)
        for i in users
        for j in users_by_cell.get((r + dr, c + dc), [])
        if i < j
    ]
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def render_wireless(env: WirelessAccess, states: Any = None, dpi: int = 80) -> np.ndarray:
    """Picture of ``env`` at one global state ``states: [n]`` (module docstring of
    :meth:`WirelessAccess.render_rgb`)."""
    from netmorl.envs.render import _matplotlib, _one_state, _to_rgb

    figure_cls, canvas_cls = _matplotlib()
    local = _one_state(env, states)
    h, w, u = env.height, env.width, env.users_per_cell
    fig = figure_cls(figsize=(1.0 + 1.4 * w, 0.8 + 1.4 * h), dpi=dpi)
    canvas = canvas_cls(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.86))
    ax.set_axis_off()
    ax.set_aspect("equal")
    for r in range(h + 1):
        ax.plot([0, w], [-r, -r], color="#9a9a9a", lw=1, zorder=1)
    for c in range(w + 1):
        ax.plot([c, c], [0, -h], color="#9a9a9a", lw=1, zorder=1)
    ar, ac = np.divmod(np.arange(env.num_aps), w + 1)
    ax.scatter(ac, -ar, marker="s", s=160, c=env.ap_probs, cmap="Greens", vmin=0, vmax=1,
               edgecolors="black", zorder=2)
    for k in range(env.num_aps):
        ax.annotate(f"{env.ap_probs[k]:.2f}", (ac[k], -ar[k]), xytext=(0, 9),
                    textcoords="offset points", ha="center", fontsize=6)
    d = env.deadline
    buffered = np.array([bin(int(s) & ((1 << d) - 1)).count("1") for s in local])
    delivered = (local >> d) & 1
    slot = np.arange(env.spec.n) % u
    x = env.cell_of[:, 1] + (slot + 1) / (u + 1)
    y = -env.cell_of[:, 0] - 0.5
    ax.scatter(x, y, s=200, c=buffered, cmap="Oranges", vmin=0, vmax=d, edgecolors="black",
               linewidths=np.where(delivered == 1, 2.5, 0.8), zorder=3)
    for i in range(env.spec.n):
        ax.annotate(str(buffered[i]), (x[i], y[i]), ha="center", va="center", fontsize=7,
                    color="white" if 2 * buffered[i] > d else "black", zorder=4)
    ax.set_xlim(-0.3, w + 0.3)
    ax.set_ylim(-h - 0.3, 0.35)
    ax.set_title(f"wireless-access {h}x{w}: {env.spec.n} users, packets buffered", fontsize=8)
    return _to_rgb(fig, canvas)
