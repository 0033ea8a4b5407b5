"""The truncation error of GT-MOAC's critic, measured exactly (``docs/truncation.md``).

GT-MOAC's agent ``i`` estimates its policy gradient with a critic that sees its κ-hop
neighbourhood and learns from the truncated reward ``r̄_i = (1/n) Σ_{j ∈ N_i^{κ_r}} r_j``.
Its error against the exact gradient ``∇_{θ_i} J^m`` has three parts:

1. **reward truncation**: ``r̄_i`` drops the rewards of the agents beyond ``κ_r`` hops. A critic
   that represents the truncated Q exactly gives :func:`truncated_gradients`,
   ``g_i^m = (1/n) Σ_{j ∈ N_i^{κ_r}} ∇_{θ_i} J^{(j),m}`` (``J^{(j)}`` agent j's own return),
   which is ``∇_{θ_i} J^m`` once ``κ_r`` reaches every agent whose return θ_i moves;
2. **the feature class**: the critic converges to the TD fixed point of its linear features,
   ``A w = b`` with the exact on-policy expectations (:func:`critic_fixed_point`); the
   gradient under that critic is :func:`projected_gradients`. This is the bias of a fully
   fitted critic, with no sampling;
3. **sampling**: :func:`netmorl.algos.gtmoac.estimate_gradients` fits the critic on sampled
   episodes; its error tends to part 2 as the episodes grow.

Part 1 works for every environment with an exact evaluator (factorised for robot paths,
linear in the robots). Parts 2 and the exact action-averaged Q-functions
(:func:`action_averaged_q`) need the global state space: they enumerate it
(:func:`enumerate_model`), within :data:`netmorl.exact.MAX_ENUMERATION_SIZE`.

All float64, under ``jax.enable_x64(True)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from netmorl import exact
from netmorl.envs.base import NetworkedEnv

__all__ = [
    "EnumeratedModel",
    "action_averaged_q",
    "advantage_error",
    "agent_jacobian",
    "agent_objectives",
    "critic_fixed_point",
    "enumerate_model",
    "projected_gradients",
    "relative_error",
    "state_distributions",
    "truncated_ascent",
    "truncated_gradients",
]


# ---- per-agent returns and the reward-truncated gradient --------------------------------------
def _per_agent_fn(env: NetworkedEnv, model: EnumeratedModel | None = None) -> tuple[Any, Any]:
    """``(fn(theta, tables) -> [n, M], tables)``: every agent's own discounted return (the
    factorised evaluator's, else by enumeration of ``model``, built if not given)."""
    try:
        ev: exact.Evaluator | None = exact.evaluator(env, "factorised")
    except ValueError:  # no factorised evaluator: enumerate
        ev = None
    if ev is not None and hasattr(ev.objective_fn, "per_agent"):
        return ev.objective_fn.per_agent, ev.tables  # type: ignore[attr-defined]
    model = enumerate_model(env) if model is None else model
    with jax.enable_x64(True):
        tables = {name: jnp.asarray(value) for name, value in model._asdict().items()
                  if name != "horizon"}
    horizon = model.horizon

    def per_agent(theta: jax.Array, tab: Any) -> jax.Array:
        joint = _joint_policy(theta, tab["states"], tab["actions"])  # [G, GA]
        moves = jnp.einsum("sa,sat->st", joint, tab["transition"])
        reward = jnp.einsum("sa,sanm->snm", joint, tab["rewards"])  # [G, n, M]

        def one_step(dist: jax.Array, _: None) -> tuple[jax.Array, jax.Array]:
            return dist @ moves, jnp.einsum("s,snm->nm", dist, reward)

        _, per_step = jax.lax.scan(one_step, tab["initial"], None, length=horizon)
        powers = tab["gamma"] ** jnp.arange(horizon, dtype=tab["gamma"].dtype)[:, None]
        return jnp.sum(per_step * powers[:, None, :], axis=0)

    return per_agent, tables


def agent_objectives(env: NetworkedEnv, theta: Any,
                     model: EnumeratedModel | None = None) -> np.ndarray:
    """``[n, M]`` every agent's own return ``J^{(i),m} = E[Σ_t γ_m^t r_i^m(t)]``; their mean
    over agents is :func:`netmorl.exact.objectives`. ``model``: the enumerated model, if
    already built (environments without a factorised evaluator)."""
    fn, tables = _per_agent_fn(env, model)
    with jax.enable_x64(True):
        value = jax.jit(fn)(jnp.asarray(_theta(env, theta)), tables)
    return np.asarray(value, np.float64)


def agent_jacobian(env: NetworkedEnv, theta: Any,
                   model: EnumeratedModel | None = None) -> np.ndarray:
    """``[n, M, n, S, A]``: ``∂J^{(j),m} / ∂θ_i`` at θ, agent j first (``model`` as for
    :func:`agent_objectives`)."""
    fn, tables = _per_agent_fn(env, model)
    with jax.enable_x64(True):
        jac = jax.jit(jax.jacrev(fn))(jnp.asarray(_theta(env, theta)), tables)
    return np.asarray(jac, np.float64)


def truncated_gradients(env: NetworkedEnv, theta: Any, reward_hop: int,
                        jacobian: np.ndarray | None = None) -> np.ndarray:
    """``[M, n, S, A]`` the gradient GT-MOAC would follow with a critic exact for its
    truncated reward: ``g_i^m = (1/n) Σ_{j ∈ N_i^{κ_r}} ∂J^{(j),m}/∂θ_i``.

    With ``reward_hop`` at least the graph's diameter it is :func:`netmorl.exact.gradients`.
    ``jacobian``: :func:`agent_jacobian` at this θ, if already computed (it is the cost).
    """
    jac = agent_jacobian(env, theta) if jacobian is None else jacobian  # [j, M, i, S, A]
    n = env.spec.n
    return np.einsum("ij,jmisa->misa", _within(env, reward_hop), jac) / n


def truncated_ascent(env: NetworkedEnv, reward_hop: int, iterations: int, *,
                     actor_lr: float = 2.0, lambda_momentum: float = 0.1) -> np.ndarray:
    """``[n, S, A]`` θ after ``iterations`` exact ascent steps from θ = 0 along the
    reward-truncated gradient (:func:`truncated_gradients`) with GT-MOAC's central-λ rule:
    GT-MOAC with a critic exact for its truncated reward, no sampling. Per step, with
    ``g^m`` the truncated gradients ``[M, n, S, A]``:

        λ̂ = argmin_{λ∈Δ_M} λᵀ G λ,  G_{mm'} = ⟨g^m, g^{m'}⟩,
        λ ← (1 − η_λ) λ + η_λ λ̂,   θ ← θ + actor_lr · n · Σ_m λ_m g^m,

    from uniform λ. With ``reward_hop`` at least the diameter and ``lambda_momentum = 1``
    it is exact central MGDA (:mod:`netmorl.algos.central`). One compiled float64 scan.
    """
    from netmorl.mo import min_norm_weights

    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an int >= 1, got {iterations!r}")
    if not 0.0 < lambda_momentum <= 1.0:
        raise ValueError(f"lambda_momentum must lie in (0, 1], got {lambda_momentum!r}")
    fn, tables = _per_agent_fn(env)
    spec = env.spec
    step = actor_lr * spec.n
    with jax.enable_x64(True):
        within = jnp.asarray(_within(env, reward_hop)) / spec.n
        jacobian = jax.jacrev(fn)

        def one_step(carry: tuple[jax.Array, jax.Array], _: None
                     ) -> tuple[tuple[jax.Array, jax.Array], None]:
            theta, lam = carry
            grads = jnp.einsum("ij,jmisa->misa", within, jacobian(theta, tables))
            flat = grads.reshape(grads.shape[0], -1)
            lam = (1.0 - lambda_momentum) * lam + lambda_momentum * min_norm_weights(
                flat @ flat.T)
            return (theta + step * jnp.einsum("m,misa->isa", lam, grads), lam), None

        @jax.jit
        def run(theta: jax.Array, lam: jax.Array) -> jax.Array:
            (theta, _), _ = jax.lax.scan(one_step, (theta, lam), None, length=iterations)
            return theta

        num_obj = spec.num_objectives
        theta = run(jnp.zeros((spec.n, spec.num_states, spec.num_actions)),
                    jnp.full(num_obj, 1.0 / num_obj))
    return np.asarray(theta, np.float64)


def _within(env: NetworkedEnv, hops: int) -> np.ndarray:
    """``[n, n]`` ``within[i, j] = 1`` iff ``j ∈ N_i^{hops}`` (padding slots add nothing)."""
    nbh = env.spec.graph.neighbourhoods(hops)
    n = env.spec.n
    within = np.zeros((n, n))
    np.add.at(within, (np.repeat(np.arange(n), nbh.index.shape[1]), nbh.index.reshape(-1)),
              nbh.mask.reshape(-1).astype(np.float64))
    return within


def relative_error(estimate: Any, reference: Any) -> np.ndarray:
    """``[M]`` ``‖estimate^m − reference^m‖₂ / ‖reference^m‖₂`` over all of ``(n, S, A)``."""
    est, ref = np.asarray(estimate, np.float64), np.asarray(reference, np.float64)
    if est.shape != ref.shape:
        raise ValueError(f"estimate has shape {list(est.shape)}, reference {list(ref.shape)}")
    m = ref.shape[0]
    diff = np.linalg.norm((est - ref).reshape(m, -1), axis=1)
    norm = np.linalg.norm(ref.reshape(m, -1), axis=1)
    return diff / np.maximum(norm, 1e-300)


# ---- the enumerated global model --------------------------------------------------------------
class EnumeratedModel(NamedTuple):
    """The global MDP of a small environment (float64, NumPy).

    Attributes:
        states: ``[G, n]`` every valid global state; actions: ``[GA, n]`` every global action.
        initial: ``[G]`` ρ; transition: ``[G, GA, G]`` ``P(s'|s, a)``.
        rewards: ``[G, GA, n, M]`` each agent's expected reward ``R_i(s, a)``.
        gamma: ``[M]``; horizon: H.
    """

    states: np.ndarray
    actions: np.ndarray
    initial: np.ndarray
    transition: np.ndarray
    rewards: np.ndarray
    gamma: np.ndarray
    horizon: int


def enumerate_model(env: NetworkedEnv) -> EnumeratedModel:
    """The :class:`EnumeratedModel` of ``env``; a clear error above the enumeration limit."""
    spec = env.spec
    states, actions = exact.global_states_and_actions(env)
    initial = exact._global_initial(env, states)
    transition = exact._global_transitions(env, states, actions)
    rewards = exact._expected_rewards(env, states, actions, transition, per_agent=True)
    return EnumeratedModel(states, actions, initial, transition, rewards,
                           np.asarray(spec.gamma, np.float64), int(spec.horizon))


def _theta(env: NetworkedEnv, theta: Any) -> np.ndarray:
    spec = env.spec
    return exact._check_theta(theta, (spec.n, spec.num_states, spec.num_actions))


def _joint_policy(theta: Any, states: Any, actions: Any) -> Any:
    """``[G, GA]`` ``π(a|s) = Π_i π_i(a_i|s_i)`` (works on NumPy under x64 and in JAX)."""
    log_probs = jax.nn.log_softmax(jnp.asarray(theta), axis=-1)
    agents = jnp.arange(log_probs.shape[0])
    per_agent = log_probs[agents[None, None, :], states[:, None, :], actions[None, :, :]]
    return jnp.exp(jnp.sum(per_agent, axis=-1))


class _Policy(NamedTuple):
    """θ's policy on the enumerated model: ``joint [G, GA]``, ``local [n, G, A]`` (π_i at
    each global state's ``s_i``), ``dist [H, G]`` (``d_t``), ``own [n, GA, A]`` (one-hot of
    ``a_i`` in each global action)."""

    joint: np.ndarray
    local: np.ndarray
    dist: np.ndarray
    own: np.ndarray


def _policy(model: EnumeratedModel, theta: np.ndarray) -> _Policy:
    with jax.enable_x64(True):
        joint = np.asarray(_joint_policy(theta, model.states, model.actions), np.float64)
        probs = np.asarray(jax.nn.softmax(jnp.asarray(theta), axis=-1), np.float64)
    n = model.states.shape[1]
    local = probs[np.arange(n)[:, None], model.states.T]  # [n, G, A]
    moves = np.einsum("sa,sat->st", joint, model.transition)
    dist = np.zeros((model.horizon, len(model.initial)))
    dist[0] = model.initial
    for t in range(1, model.horizon):
        dist[t] = dist[t - 1] @ moves
    num_actions = theta.shape[2]
    own = (model.actions.T[:, :, None] == np.arange(num_actions)).astype(np.float64)
    return _Policy(joint, local, dist, own)


def state_distributions(env: NetworkedEnv, theta: Any) -> np.ndarray:
    """``[H, G]`` the exact distribution ``d_t`` over the enumerated global states."""
    return _policy(enumerate_model(env), _theta(env, theta)).dist


def _agent_rewards(model: EnumeratedModel, env: NetworkedEnv,
                   reward_hop: int | None) -> np.ndarray:
    """``[n, G, GA, M]``: agent i's reward, the team's ``(1/n) Σ_j R_j`` (``reward_hop`` None)
    or the truncated ``(1/n) Σ_{j ∈ N_i^{κ_r}} R_j``."""
    n = env.spec.n
    if reward_hop is None:
        team = model.rewards.mean(axis=2)
        return np.broadcast_to(team, (n, *team.shape))
    return np.einsum("ij,sajm->isam", _within(env, reward_hop), model.rewards) / n


def _own_action_average(pol: _Policy, i: int, values: np.ndarray) -> np.ndarray:
    """``Σ_{a: a_i = α} π(a|s) values[s, a, ...] / π_i(α|s_i)``: ``[G, GA, ...]`` →
    ``[G, A, ...]``, the average over the other agents' actions."""
    weighted = np.einsum("sa,ak,sa...->sk...", pol.joint, pol.own[i], values)
    scale = pol.local[i].reshape(*pol.local[i].shape, *([1] * (values.ndim - 2)))
    return weighted / scale


def action_averaged_q(
    env: NetworkedEnv, theta: Any, reward_hop: int | None = None,
    model: EnumeratedModel | None = None,
) -> np.ndarray:
    """The exact action-averaged Q-functions, ``[H, n, M, G, A]``.

    ``Q̄_i^m(s, a_i, t) = E_{a_{-i} ∼ π(·|s)} [Q^m(s, (a_i, a_{-i}), t)]`` with
    ``Q^m(s, a, t) = R^m(s, a) + γ_m Σ_{s'} P(s'|s, a) V^m_{t+1}(s')``, ``V_H = 0``, for the
    team reward ``(1/n) Σ_j r_j`` (``reward_hop`` None: then
    ``Σ_t γ^t E[Q̄_i ∇ log π_i] = ∇_{θ_i} J``) or agent i's truncated reward ``r̄_i``.
    """
    model = enumerate_model(env) if model is None else model
    theta = _theta(env, theta)
    pol = _policy(model, theta)
    rewards = _agent_rewards(model, env, reward_hop)  # [n, G, GA, M]
    n, num_states = env.spec.n, len(model.initial)
    out = np.zeros((model.horizon, n, model.gamma.shape[0], num_states, theta.shape[2]))
    for i in range(n):
        value = np.zeros((num_states, model.gamma.shape[0]))  # V_{t+1}
        for t in reversed(range(model.horizon)):
            q = rewards[i] + model.gamma * np.einsum("sat,tm->sam", model.transition, value)
            value = np.einsum("sa,sam->sm", pol.joint, q)
            out[t, i] = np.moveaxis(_own_action_average(pol, i, q), -1, 0)  # [M, G, A]
    return out


# ---- the critic's exact fixed point and the gradient under it ---------------------------------
def _feature_rows(fmap: Any, model: EnumeratedModel, t: int, i: int,
                  num_actions: int) -> np.ndarray:
    """``[G·A, D]`` dense φ_i(s, a_i, t) for every global state and own action (row s·A + a)."""
    from netmorl.algos import features

    num_states, n = model.states.shape
    with jax.enable_x64(False):
        acts = jnp.broadcast_to(jnp.arange(num_actions, dtype=jnp.int32)[None, :, None],
                                (num_states, num_actions, n))
        sts = jnp.broadcast_to(jnp.asarray(model.states, jnp.int32)[:, None, :], acts.shape)
        idx = np.asarray(features.feature_indices(fmap, sts, t, acts))[:, :, i, :]  # [G, A, F]
    rows = np.zeros((num_states * num_actions, fmap.num_features))
    mask = np.asarray(fmap.mask)[i].astype(np.float64)
    flat = idx.reshape(num_states * num_actions, -1)
    np.add.at(rows, (np.arange(len(flat))[:, None], flat), mask[None, :])
    return rows


def critic_fixed_point(
    env: NetworkedEnv,
    theta: Any,
    kappa: int,
    features: str = "local",
    step_features: bool = True,
    reward_hop: int | None = None,
    model: EnumeratedModel | None = None,
    hash_bits: int = 12,
) -> np.ndarray:
    """The values of GT-MOAC's critic at its exact TD(0) fixed point, ``[H, n, M, G, A]``.

    Agent i's linear critic ``Q̂_i^m(s, a_i, t) = φ_i(s_{N_i^κ}, a_i, t)ᵀ w_i^m`` (the map
    ``features`` of :mod:`netmorl.algos.features`) converges, on-policy, to the solution of
    ``A_i^m w = b_i^m`` with

        A_i^m = Σ_t E[φ_t (φ_t − γ_m φ_{t+1})ᵀ],   b_i^m = Σ_t E[φ_t r̄_i^m(t)],   φ_H = 0,

    the expectations over the exact ``d_t(s) π_i(a_i|s_i)`` with the neighbours' actions
    averaged out and ``a_i(t+1) ∼ π_i`` (SARSA on the agent's own action). Features never
    active under θ are dropped and the system is solved by least squares (minimum norm),
    which leaves the values on the visited (state, action, step) triples unique.
    ``reward_hop`` is κ_r (None: κ_r = κ, as in GT-MOAC); ``hash_bits`` the ``hashed`` maps'
    b (GT-MOAC's default).
    """
    from netmorl.algos import features as feature_maps

    model = enumerate_model(env) if model is None else model
    theta = _theta(env, theta)
    spec = env.spec
    kappa_r = kappa if reward_hop is None else reward_hop
    fmap = feature_maps.make_feature_map(spec, kappa, features, step_features,
                                         hash_bits=hash_bits)
    pol = _policy(model, theta)
    rewards = _agent_rewards(model, env, kappa_r)  # [n, G, GA, M]
    n, num_actions, horizon = spec.n, spec.num_actions, model.horizon
    num_states, num_obj = len(model.initial), model.gamma.shape[0]
    out = np.zeros((horizon, n, num_obj, num_states, num_actions))
    for i in range(n):
        # P̄_i(s'|s, a_i) and R̄_i(s, a_i): the neighbours' actions averaged out.
        move = _own_action_average(pol, i, model.transition)  # [G, A, G]
        reward = _own_action_average(pol, i, rewards[i]).reshape(-1, num_obj)  # [G·A, M]
        # Next state and own next action: [G·A, G·A] weights of φ_{t+1}(s', a').
        nxt = np.einsum("skt,tb->sktb", move, pol.local[i]).reshape(num_states * num_actions, -1)
        phi = [_feature_rows(fmap, model, t, i, num_actions) for t in range(horizon)]
        rhos = [(pol.dist[t][:, None] * pol.local[i]).reshape(-1) for t in range(horizon)]
        if features.endswith("-t"):
            values = _crossed_fixed_point(phi, rhos, nxt, reward, model.gamma)
        else:
            values = _shared_fixed_point(phi, rhos, nxt, reward, model.gamma)
        out[:, i] = np.moveaxis(values.reshape(horizon, num_states, num_actions, num_obj), -1, 1)
    return out


def _crossed_fixed_point(phi: list[np.ndarray], rhos: list[np.ndarray], nxt: np.ndarray,
                         reward: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """TD fixed point of a map crossed with t (the steps' features are disjoint, so ``A`` is
    block-triangular in t): backward, ``Q̂_t = Π_t (R̄ + γ P̄ Q̂_{t+1})`` with ``Π_t`` the
    ρ_t-weighted least-squares projection on step t's features. ``[H, G·A, M]``."""
    horizon = len(phi)
    values = np.zeros((horizon, *reward.shape))
    following = np.zeros_like(reward)
    for t in reversed(range(horizon)):
        target = reward + gamma * (nxt @ following)  # [G·A, M]
        values[t] = _weighted_projection(phi[t], rhos[t], target)
        following = values[t]
    return values


def _weighted_projection(phi: np.ndarray, rho: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``φ w`` with ``w = argmin Σ_r ρ_r (φ_r w − target_r)²`` (minimum norm), ``[R, M]``."""
    cols = np.flatnonzero((rho[:, None] * phi).any(axis=0))
    root = np.sqrt(rho)[:, None]
    w = np.linalg.lstsq(root * phi[:, cols], root * target, rcond=None)[0]
    return phi[:, cols] @ w


def _shared_fixed_point(phi: list[np.ndarray], rhos: list[np.ndarray], nxt: np.ndarray,
                        reward: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """TD fixed point of a map whose features are shared across steps: one system
    ``A^m w = b^m`` per objective (visited features only, least squares). ``[H, G·A, M]``."""
    horizon, num_features = len(phi), phi[0].shape[1]
    gram = np.zeros((num_features, num_features))
    cross = np.zeros_like(gram)
    target = np.zeros((num_features, reward.shape[1]))
    for t in range(horizon):
        weighted = phi[t] * rhos[t][:, None]
        gram += weighted.T @ phi[t]
        if t + 1 < horizon:
            cross += weighted.T @ (nxt @ phi[t + 1])
        target += weighted.T @ reward
    used = np.flatnonzero(np.diag(gram) > 0)
    weights = np.zeros((num_features, reward.shape[1]))
    for m in range(reward.shape[1]):
        a_mat = (gram - gamma[m] * cross)[np.ix_(used, used)]
        weights[used, m] = np.linalg.lstsq(a_mat, target[used, m], rcond=None)[0]
    return np.stack([p @ weights for p in phi])


def advantage_error(env: NetworkedEnv, theta: Any, values: np.ndarray, reference: np.ndarray,
                    model: EnumeratedModel | None = None) -> np.ndarray:
    """``[M]`` relative error of a critic's advantages against a reference Q (both
    ``[H, n, M, G, A]``), weighted by the on-policy ``d_t(s) π_i(a|s_i)`` over agents and steps:

        ‖Â − A‖ / ‖A‖,   A(s, a, t) = Q(s, a, t) − Σ_{a'} π_i(a'|s_i) Q(s, a', t).

    Only the advantage enters the policy gradient, so a critic off by a function of the state
    alone has error 0 here.
    """
    model = enumerate_model(env) if model is None else model
    pol = _policy(model, _theta(env, theta))
    probs = pol.local  # [n, G, A]

    def advantage(q: np.ndarray) -> np.ndarray:
        return q - np.einsum("nga,tnmga->tnmg", probs, q)[..., None]

    weight = np.einsum("tg,nga->tnga", pol.dist, probs)[:, :, None]  # [H, n, 1, G, A]
    diff = np.sqrt(np.sum(weight * (advantage(values) - advantage(reference)) ** 2,
                          axis=(0, 1, 3, 4)))
    norm = np.sqrt(np.sum(weight * advantage(reference) ** 2, axis=(0, 1, 3, 4)))
    return diff / np.maximum(norm, 1e-300)


def projected_gradients(
    env: NetworkedEnv, theta: Any, values: np.ndarray, model: EnumeratedModel | None = None
) -> np.ndarray:
    """``[M, n, S, A]`` the policy gradient with critic ``values`` ``[H, n, M, G, A]`` in
    place of the action-averaged Q, with no sampling:

        g_i^m[s_i, a] = Σ_t γ_m^t Σ_{s ∋ s_i} d_t(s) π_i(a|s_i) (Q̂(s, a, t) − V̂(s, t)),
        V̂(s, t) = Σ_{a'} π_i(a'|s_i) Q̂(s, a', t).

    With :func:`action_averaged_q` (team reward) it is :func:`netmorl.exact.gradients`; with
    :func:`critic_fixed_point` it is the bias of a fully fitted GT-MOAC critic.
    """
    model = enumerate_model(env) if model is None else model
    theta = _theta(env, theta)
    pol = _policy(model, theta)
    n, num_states, num_actions = theta.shape
    num_obj = model.gamma.shape[0]
    discount = model.gamma[None, :] ** np.arange(model.horizon)[:, None]  # [H, M]
    grads = np.zeros((num_obj, n, num_states, num_actions))
    for i in range(n):
        probs = pol.local[i]  # [G, A]
        q = values[:, i]  # [H, M, G, A]
        advantage = q - np.einsum("ga,tmga->tmg", probs, q)[..., None]
        per_state = np.einsum("tm,tg,ga,tmga->mga", discount, pol.dist, probs, advantage)
        onehot = (model.states[:, i][:, None] == np.arange(num_states)).astype(np.float64)
        grads[:, i] = np.einsum("mga,gs->msa", per_state, onehot)  # sum over s ∋ s_i
    return grads
