"""Neural GT-MOAC (docs/neural.md) against finite differences of the exact objective, slow
references and properties."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import netmorl
from netmorl import exact, graphs
from netmorl.algos import gtmoac, neural, registry
from netmorl.algos import neural_nets as nets
from netmorl.algos.communication import communication
from netmorl.envs.observed import ActionSpace, ObservedSpec, Rollout


@pytest.fixture(scope="module")
def paths():
    """robot-paths-v0 on 3-3-2: 6 robots, 3 objectives, horizon 10, diameter 2."""
    return netmorl.make("robot-paths-v0", network="3-3-2")


def spec_of(n: int, obs_dim: int = 3, actions: int = 2) -> ObservedSpec:
    return ObservedSpec(n=n, graph=graphs.line(n), objectives=("a", "b"), horizon=4,
                        gamma=np.array([0.9, 1.0]), obs_dim=obs_dim,
                        action_space=ActionSpace.discrete(actions))


# ---- config ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [("kappa", -1), ("kappa", 1.5), ("reward_hop", -1), ("batch_size", 0), ("hidden", 0),
     ("agent_embedding", -2), ("critic_lr", 0.0), ("actor_lr", float("nan")),
     ("critic_passes", 0), ("td_lambda", 1.5), ("max_grad_norm", -1.0),
     ("lambda_momentum", 0.0), ("lambda_mode", "vote"), ("time_input", "clock"),
     ("baseline", 1), ("preference", (1.0, -1.0)), ("consensus_rounds", -1),
     ("actor_optimizer", "rmsprop"), ("target_update", 0.0), ("target_update", 1.5),
     ("reward_scale", (1.0, 0.0)), ("reward_scale", (float("inf"),)), ("reward_scale", ()),
     ("reward_scale", "mean")],
)
def test_bad_config_values_raise_one_line_errors_naming_them(field, value):
    with pytest.raises(ValueError) as err:
        neural.preset("default", **{field: value})
    message = str(err.value)
    assert field in message and "\n" not in message


def test_preference_of_the_wrong_length_is_refused(paths):
    with pytest.raises(ValueError, match=r"M=3"):
        neural.init(jax.random.key(0), paths, neural.preset("scalarized", preference=(1.0, 2.0)))


def test_registered_with_its_title():
    algorithm = registry.get("neural")
    assert algorithm.title == "neural GT-MOAC" and set(algorithm.PRESETS) >= {"default"}


def test_the_fast_preset_is_the_default_narrower_with_two_critic_passes():
    import dataclasses

    assert neural.PRESETS["default"] == neural.Config()
    fast = neural.PRESETS["fast"]
    assert fast == dataclasses.replace(neural.Config(), hidden=32, critic_passes=2,
                                       fusion_emitters="mlir")
    # the actor d → 32 → 32 → A with biases: d = 3, A = 2
    assert neural.parameter_count(spec_of(4), fast) == 3 * 32 + 32 + 32 * 32 + 32 + 32 * 2 + 2


# ---- graph inputs -------------------------------------------------------------------------------
def test_hop_distances_are_shortest_path_lengths():
    graph = graphs.random_geometric(12, 0.4, seed=3)
    lengths = dict(nx.all_pairs_shortest_path_length(graph.to_networkx()))
    others, mask, hops = nets.hop_distances(graph, 3)
    for i in range(graph.n):
        members = {int(j): int(h) for j, h, real in zip(others[i], hops[i], mask[i],
                                                        strict=True) if real}
        expected = {j: d for j, d in lengths[i].items() if 0 < d <= 3}
        assert members == expected


def critic_and_params(kappa: int, slots: int, obs_dim: int = 4, seed: int = 0
                      ) -> tuple[nets.Critic, Any]:
    critic = nets.Critic(hidden=8, num_agents=1, embedding=0, kappa=kappa, num_objectives=2,
                         discrete=True, num_actions=3)
    key = jax.random.key(seed)
    params = critic.init(key, jnp.zeros((obs_dim,)), jnp.zeros((slots, obs_dim)),
                         jnp.zeros((slots,), jnp.int32), jnp.ones((slots,), bool),
                         jnp.zeros((2,)), jnp.zeros((), jnp.int32))
    # Perturb every parameter so no output is trivially constant.
    flat, unravel = ravel_pytree(params)
    return critic, unravel(flat + 0.3 * jax.random.normal(jax.random.key(seed + 1),
                                                          flat.shape))


def test_critic_aggregation_is_permutation_invariant_and_respects_the_mask():
    critic, params = critic_and_params(kappa=2, slots=5)
    rng = np.random.default_rng(0)
    own = rng.normal(size=4).astype(np.float32)
    others = rng.normal(size=(5, 4)).astype(np.float32)
    hops = np.array([1, 2, 1, 2, 2])
    mask = np.array([True, True, True, True, False])
    time, agent = np.array([0.0, 1.0], np.float32), np.int32(0)

    apply = jax.jit(critic.apply)

    def q(o, h, m):
        return np.asarray(apply(params, own, o, h, m, time, agent))

    base = q(others, hops, mask)
    order = rng.permutation(5)
    np.testing.assert_allclose(q(others[order], hops[order], mask[order]), base, rtol=1e-5,
                               atol=1e-6)
    masked_changed = others.copy()
    masked_changed[4] += 10.0  # the padding slot: must not matter
    np.testing.assert_array_equal(q(masked_changed, hops, mask), base)
    real_changed = others.copy()
    real_changed[0] += 1.0
    assert np.max(np.abs(q(real_changed, hops, mask) - base)) > 1e-4
    # the hop distance is an input: the same observation one hop further changes Q
    assert np.max(np.abs(q(others, np.array([2, 2, 1, 2, 2]), mask) - base)) > 1e-4


def test_kappa_zero_critic_sees_only_its_own_observation(paths):
    spec = paths.observed_spec
    tables = neural.make_tables(spec, neural.preset("independent"))
    obs = jax.random.normal(jax.random.key(0), (2, spec.n, spec.obs_dim))
    _, others, _, _ = neural.critic_inputs(tables, obs)
    assert others.shape == (2, spec.n, 0, spec.obs_dim)
    critic, params = critic_and_params(kappa=0, slots=0, obs_dim=spec.obs_dim)
    time = jnp.zeros((2, spec.n, 2))
    agent = jnp.arange(spec.n)
    changed = obs.at[:, 1:].add(5.0)  # every agent but 0
    apply = jax.jit(lambda o: critic.apply(params, *neural.critic_inputs(tables, o), time,
                                           agent))
    a, b = apply(obs), apply(changed)
    np.testing.assert_array_equal(a[:, 0], b[:, 0])
    assert not np.allclose(a[:, 1:], b[:, 1:])


def test_shared_parameter_count_does_not_grow_with_n():
    cfg = neural.preset("default")
    assert neural.parameter_count(spec_of(4), cfg) == neural.parameter_count(spec_of(50), cfg)
    embedded = neural.preset("default", agent_embedding=3)
    grown = neural.parameter_count(spec_of(50), embedded) - neural.parameter_count(
        spec_of(4), embedded)
    assert grown == (50 - 4) * 3  # the actor's embedding table only


# ---- targets ----------------------------------------------------------------------------------
def test_lambda_returns_match_a_loop_and_their_limits():
    rng = np.random.default_rng(1)
    horizon, gamma, lam = 5, np.array([0.9, 0.5]), 0.7
    rewards = rng.normal(size=(horizon, 3, 2))
    values = rng.normal(size=(horizon + 1, 3, 2))
    got = np.asarray(neural.lambda_returns(jnp.asarray(rewards), jnp.asarray(values),
                                           jnp.asarray(gamma), lam))
    expected = np.zeros_like(rewards)
    later = np.zeros_like(rewards[0])
    for t in reversed(range(horizon)):
        nxt = values[t + 1] if t + 1 < horizon else 0.0
        later = rewards[t] + gamma * ((1 - lam) * nxt + lam * later)
        expected[t] = later
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
    sarsa = np.asarray(neural.lambda_returns(jnp.asarray(rewards), jnp.asarray(values),
                                             jnp.asarray(gamma), 0.0))
    np.testing.assert_allclose(sarsa[:-1], rewards[:-1] + gamma * values[1:-1],
                               rtol=1e-5, atol=1e-6)


# ---- the policy gradient against finite differences of the exact objective ------------------
@pytest.mark.slow
def test_policy_gradient_matches_finite_differences_of_the_exact_objective(paths):
    """(N.6) with the true reward-to-go in place of Q̂ (κ_r ≥ the diameter, so r̄ is the team
    reward) is an unbiased estimate of ∇J: along a random direction it must match a central
    difference of the exact J of the tabulated policy, to its sampling error."""
    cfg = neural.preset("exact-check", kappa=2, hidden=8)
    pieces = neural.learner(paths.observed_spec, cfg)
    state = pieces.init(jax.random.key(0))
    flat, unravel = ravel_pytree(state.actor)
    flat = flat + 0.5 * jax.random.normal(jax.random.key(1), flat.shape)
    direction = jax.random.normal(jax.random.key(2), flat.shape)
    direction = direction / jnp.linalg.norm(direction)
    evaluator = exact.evaluator(paths)

    def exact_j(params_flat):
        theta = neural.tabulate(state._replace(actor=unravel(params_flat)), paths)
        return evaluator.objectives(np.asarray(theta, np.float64))

    eps = 1e-2
    fd = (exact_j(flat + eps * direction) - exact_j(flat - eps * direction)) / (2 * eps)

    episodes = 20000
    batch = jax.jit(lambda key, p: neural.rollout(paths, pieces.act, unravel(p), key,
                                                  episodes))(jax.random.key(3), flat)
    bar = gtmoac.truncated_rewards(batch.rewards, pieces.tables.reward_index,
                                   pieces.tables.reward_mask)
    gamma = jnp.asarray(paths.spec.gamma, jnp.float32)
    discount = gamma ** jnp.arange(paths.spec.horizon)[:, None]  # [H, M]
    to_go = jnp.cumsum((bar * discount[:, None, None])[::-1], axis=0)[::-1]
    coef = to_go * batch.alive[..., None]
    def along(obs, actions, c):  # ⟨g^m, direction⟩ of one set of episodes, [M]
        return jax.jacrev(lambda p: neural.policy_surrogate(
            pieces.actor, True, unravel(p), obs, actions, c))(flat) @ direction

    estimate = np.asarray(jax.jit(along)(batch.obs[:-1], batch.actions, coef))
    # Its sampling error: the spread of the same estimate over 20 disjoint sub-batches.
    groups = 20

    def split(x):
        return jnp.moveaxis(x.reshape(x.shape[0], groups, -1, *x.shape[2:]), 1, 0)

    parts = np.asarray(jax.jit(jax.vmap(along))(split(batch.obs[:-1]), split(batch.actions),
                                                split(coef)))
    stderr = parts.std(axis=0) / np.sqrt(groups)
    assert np.all(np.abs(estimate - fd) < 4 * stderr + 1e-3), (estimate, fd, stderr)
    assert np.all(np.abs(fd) > 2 * stderr)  # the check is informative: ∇J ≠ 0 here


# ---- determinism, learning, consensus ----------------------------------------------------------
@pytest.mark.slow
def test_same_seed_same_numbers(paths):
    cfg = neural.preset("default", batch_size=4, critic_passes=2, hidden=16, target_update=0.5)
    step = neural.make_update(paths, cfg)
    runs = []
    for seed in (0, 0, 1):
        state = neural.init(jax.random.key(seed), paths, cfg)
        for t in range(2):
            state, metrics = step(state, jax.random.key(10 * seed + t))
        # Every final parameter (actor, critic, target critic, optimiser states) and λ.
        runs.append(np.concatenate([ravel_pytree(state)[0], metrics["J_sample"]]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_consensus_with_many_rounds_reaches_the_central_weights(paths):
    cfg = neural.preset("default", lambda_mode="consensus", consensus_rounds=300,
                        batch_size=4, critic_passes=2, hidden=8)
    state = neural.init(jax.random.key(0), paths, cfg)
    state, metrics = neural.make_update(paths, cfg)(state, jax.random.key(1))
    assert float(metrics["lambda_consensus_error"]) < 1e-3
    assert float(metrics["lambda_disagreement"]) < 1e-3


def test_communication_counts_d_numbers_per_neighbour_observation(paths):
    cfg = neural.preset("default")
    tabular = communication(paths, gtmoac.preset("default"))
    counts = neural.communication_counts(paths.observed_spec, cfg)
    d = paths.observed_spec.obs_dim
    assert counts["comm_states"] == d * tabular["comm_states"]
    assert counts["comm_rewards"] == tabular["comm_rewards"]
    extra = (d - 1) * tabular["comm_states"] * paths.spec.n
    assert counts["comm_total"] == pytest.approx(tabular["comm_total"] + extra)


@pytest.mark.slow
def test_tabulated_policy_beats_theta_zero_on_every_objective(paths):
    # The check's preset at its budget, where 10 of 10 seeds beat θ = 0 at every κ.
    cfg = neural.preset("exact-check")
    _, rows = neural.train(jax.random.key(0), paths, cfg, 150)
    start, final = np.array(rows[0]["J_exact"]), np.array(rows[-1]["J_exact"])
    assert np.all(final > start + 0.05), (final, start)


# ---- the actor step and the target critic --------------------------------------------------------
def test_polyak_matches_a_loop_over_the_leaves():
    key = jax.random.key(3)
    target = {"a": jax.random.normal(key, (3, 2)), "b": {"c": jnp.arange(4.0)}}
    online = jax.tree_util.tree_map(lambda x: 2.0 * x + 1.0, target)
    tau = 0.25
    got = neural.polyak(target, online, tau)
    for path, old in jax.tree_util.tree_leaves_with_path(target):
        new = np.asarray(_leaf(online, path))
        expected = np.array([(1 - tau) * o + tau * w
                             for o, w in zip(np.ravel(old), np.ravel(new), strict=True)])
        np.testing.assert_allclose(np.ravel(_leaf(got, path)), expected, rtol=1e-6)
    np.testing.assert_array_equal(ravel_pytree(neural.polyak(target, online, 1.0))[0],
                                  ravel_pytree(online)[0])


def _leaf(tree, path):
    for entry in path:
        tree = tree[entry.key]
    return tree


def random_rollout(spec: ObservedSpec, batch: int, key: jax.Array,
                   alive: float = 0.9) -> Rollout:
    """A Rollout of random one-hot observations, actions and rewards for ``spec``, each agent
    alive at a step with probability ``alive``."""
    keys = jax.random.split(key, 4)
    horizon, n, m = spec.horizon, spec.n, spec.num_objectives
    codes = jax.random.randint(keys[0], (horizon + 1, batch, n), 0, spec.obs_dim)
    return Rollout(obs=jax.nn.one_hot(codes, spec.obs_dim, dtype=jnp.float32),
                   actions=jax.random.randint(keys[1], (horizon, batch, n), 0,
                                              spec.action_space.size),
                   rewards=jax.random.normal(keys[2], (horizon, batch, n, m)),
                   alive=jax.random.uniform(keys[3], (horizon, batch, n)) < alive)


@pytest.mark.slow
def test_reward_scale_learns_from_scaled_rewards_and_reports_the_env_units():
    # (N.0): learning with reward_scale = c is learning from the rewards times c, and the
    # reported J_sample stays that of the rewards as the env gave them.
    spec = spec_of(4)
    scale = (1e3, 0.5)
    base = dict(batch_size=3, critic_passes=2, hidden=8)
    scaled = neural.learner(spec, neural.preset("default", reward_scale=scale, **base))
    plain = neural.learner(spec, neural.preset("default", **base))
    state = plain.init(jax.random.key(0))
    batch = random_rollout(spec, 3, jax.random.key(1))
    times_c = batch._replace(rewards=batch.rewards * jnp.asarray(scale, jnp.float32))
    after, metrics = jax.jit(scaled.learn)(state, batch, jax.random.key(2))
    expected, metrics_c = jax.jit(plain.learn)(state, times_c, jax.random.key(2))
    for ours, theirs in ((after.actor, expected.actor), (after.critic, expected.critic)):
        np.testing.assert_allclose(ravel_pytree(ours)[0], ravel_pytree(theirs)[0],
                                   rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(after.lam, expected.lam, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(metrics["J_sample"]) * np.asarray(scale),
                               metrics_c["J_sample"], rtol=1e-5)
    # A different scale changes what is learnt (the test above is not vacuous).
    other, _ = jax.jit(plain.learn)(state, batch, jax.random.key(2))
    assert not np.allclose(ravel_pytree(other.critic)[0], ravel_pytree(after.critic)[0])
    with pytest.raises(ValueError, match=r"reward_scale .* M=2"):
        neural.learner(spec, neural.preset("default", reward_scale=(1.0, 2.0, 3.0)))


def test_auto_reward_scale_against_its_formula():
    # (N.0a): c_m = 1/σ_m, σ_m the standard deviation over the steps at which an agent acted,
    # by a loop over those entries; 1 for an objective constant over the batch or no data.
    key = jax.random.key(5)
    rewards = 3.0 * jax.random.normal(key, (4, 2, 3, 3)) + 7.0
    rewards = rewards.at[..., 2].set(-4.0)  # constant: σ = 0
    alive = jax.random.uniform(jax.random.key(6), (4, 2, 3)) < 0.6
    got = np.asarray(neural.auto_reward_scale(rewards, alive))
    r, a = np.asarray(rewards, np.float64), np.asarray(alive)
    for m in range(2):
        values = [r[t, b, i, m] for t, b, i in np.ndindex(*a.shape) if a[t, b, i]]
        np.testing.assert_allclose(got[m], 1.0 / np.std(values), rtol=1e-5)
    assert got[2] == 1.0 and got.dtype == np.float32
    np.testing.assert_array_equal(neural.auto_reward_scale(rewards, alive & False), 1.0)


@pytest.mark.slow
def test_auto_reward_scale_is_fixed_by_the_first_batch_and_undoes_a_rescale():
    # "auto" learns as the explicit factors it computes from the first batch, holds them
    # afterwards, and so learns the same from rewards with one objective times k.
    spec = spec_of(4)
    base = dict(batch_size=3, critic_passes=2, hidden=8)
    auto = neural.learner(spec, neural.preset("default", reward_scale="auto", **base))
    state = auto.init(jax.random.key(0))
    first, second = (random_rollout(spec, 3, jax.random.key(k)) for k in (1, 2))
    second = second._replace(rewards=5.0 * second.rewards)  # other statistics
    learn = jax.jit(auto.learn)
    after, metrics = learn(state, first, jax.random.key(3))
    factors = np.asarray(neural.auto_reward_scale(first.rewards, first.alive))
    np.testing.assert_array_equal(after.reward_scale, factors)
    np.testing.assert_array_equal(metrics["reward_scale"], factors)
    explicit = neural.learner(spec, neural.preset("default", reward_scale=tuple(
        float(c) for c in factors), **base))
    expected, _ = jax.jit(explicit.learn)(state._replace(reward_scale=None), first,
                                          jax.random.key(3))
    np.testing.assert_allclose(ravel_pytree(after.actor)[0], ravel_pytree(expected.actor)[0],
                               rtol=1e-5, atol=1e-7)
    later, _ = learn(after, second, jax.random.key(4))
    np.testing.assert_array_equal(later.reward_scale, factors)  # held, not refitted

    k = jnp.asarray([1e3, 1.0], jnp.float32)
    times_k = [b._replace(rewards=b.rewards * k) for b in (first, second)]
    after_k, metrics_k = learn(state, times_k[0], jax.random.key(3))
    later_k, _ = learn(after_k, times_k[1], jax.random.key(4))
    np.testing.assert_allclose(np.asarray(after_k.reward_scale) * np.asarray(k), factors,
                               rtol=1e-5)
    for ours, theirs in ((later_k.actor, later.actor), (later_k.critic, later.critic)):
        np.testing.assert_allclose(ravel_pytree(ours)[0], ravel_pytree(theirs)[0],
                                   rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(later_k.lam, later.lam, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(metrics_k["J_sample"], np.asarray(metrics["J_sample"]) *
                               np.asarray(k), rtol=1e-5)  # reported in the env's units
    # Without "auto" the rescale changes what is learnt (the check above is not vacuous).
    plain = jax.jit(neural.learner(spec, neural.preset("default", **base)).learn)
    plain_state = state._replace(reward_scale=None)
    one, _ = plain(plain_state, first, jax.random.key(3))
    one_k, _ = plain(plain_state, times_k[0], jax.random.key(3))
    assert not np.allclose(ravel_pytree(one.critic)[0], ravel_pytree(one_k.critic)[0])


def test_plain_actor_step_and_target_critic_against_their_formulas():
    # actor_optimizer="sgd": θ' − θ = lr · Σ_m λ_m g^m (N.8), the Pareto direction itself;
    # target_update=τ: w̄' = (1 − τ) w̄ + τ w' (N.5a).
    spec = spec_of(4)
    cfg = neural.preset("default", batch_size=3, critic_passes=1, hidden=8,
                        actor_optimizer="sgd", actor_lr=0.5, max_grad_norm=1e6,
                        lambda_mode="fixed", preference=(1.0, 3.0), target_update=0.3)
    pieces = neural.learner(spec, cfg)
    state = pieces.init(jax.random.key(0))
    np.testing.assert_array_equal(ravel_pytree(state.target_critic)[0],
                                  ravel_pytree(state.critic)[0])
    batch = random_rollout(spec, cfg.batch_size, jax.random.key(1))
    after, _ = jax.jit(pieces.learn)(state, batch, jax.random.key(2))
    moved = ravel_pytree(after.actor)[0] - ravel_pytree(state.actor)[0]
    grads = _actor_gradients(pieces, state, after, batch, spec)
    assert float(jnp.linalg.norm(moved)) > 0
    np.testing.assert_allclose(moved, 0.5 * (np.array([0.25, 0.75]) @ grads), rtol=2e-4,
                               atol=1e-7)
    expected = 0.7 * ravel_pytree(state.critic)[0] + 0.3 * ravel_pytree(after.critic)[0]
    np.testing.assert_allclose(ravel_pytree(after.target_critic)[0], expected, rtol=1e-5,
                               atol=1e-7)
    # Without a target network the state carries none.
    assert neural.learner(spec, neural.preset("default")).init(
        jax.random.key(0)).target_critic is None


def _actor_gradients(pieces, state, after, batch, spec):
    """``[M, P]`` the per-objective actor gradients (N.6) under the refitted critic, one
    objective at a time."""
    horizon, n = spec.horizon, spec.n
    obs = batch.obs[:-1]
    t = jnp.broadcast_to(jnp.arange(horizon)[:, None, None], obs.shape[:-1])
    own, others, hops, mask = neural.critic_inputs(pieces.tables, obs)
    time = nets.time_code(t, horizon, "one-hot")
    q = nets.apply(pieces.critic, after.critic, own, others, hops, mask, time, jnp.arange(n))
    probs = jax.nn.softmax(nets.apply(pieces.actor, state.actor, obs, jnp.arange(n)), -1)
    advantage = nets.at_action(q, batch.actions) - jnp.einsum("...nma,...na->...nm", q, probs)
    flat, unravel = ravel_pytree(state.actor)
    rows = []
    for m, gamma in enumerate(spec.gamma):
        coef = (advantage[..., m] * gamma ** jnp.arange(horizon)[:, None, None]
                * batch.alive)
        rows.append(jax.grad(lambda f, c=coef: jnp.sum(
            jnp.log(jax.nn.softmax(nets.apply(pieces.actor, unravel(f), obs, jnp.arange(n))))
            * jax.nn.one_hot(batch.actions, spec.action_space.size)
            * c[..., None]) / batch.obs.shape[1])(flat))
    return np.stack(rows)


# ---- box actions on a tiny continuous problem ---------------------------------------------------
class PointState(NamedTuple):
    x: jax.Array  # [B, n] positions
    t: jax.Array  # [B]


class PointsOnALine:
    """Three agents on a line, each at a position x_i; an action a_i ∈ [−1, 1] moves it by
    0.5·a_i. Objectives: stay near 0 (−x_i²) and stay near the neighbours' mean."""

    observed_spec = ObservedSpec(n=3, graph=graphs.line(3), objectives=("centre", "together"),
                                 horizon=5, gamma=np.array([0.95, 0.95]), obs_dim=1,
                                 action_space=ActionSpace.box([-1.0], [1.0]))

    def reset(self, key, batch_size):
        return PointState(jax.random.uniform(key, (batch_size, 3), minval=-1.0, maxval=1.0),
                          jnp.zeros(batch_size, jnp.int32))

    def step(self, key, state, actions):
        assert actions.shape[-1] == 1
        x = state.x + 0.5 * actions[..., 0]
        mean = (jnp.roll(x, 1, axis=1) + jnp.roll(x, -1, axis=1)) / 2
        rewards = jnp.stack([-(x**2), -((x - mean) ** 2)], axis=-1)
        return PointState(x, state.t + 1), rewards, jnp.zeros_like(x, bool)

    def observe(self, state):
        return state.x[..., None]


@pytest.mark.slow
def test_box_actions_train_on_a_tiny_continuous_env():
    env = PointsOnALine()
    cfg = neural.preset("default", batch_size=8, critic_passes=2, hidden=16)
    state = neural.init(jax.random.key(0), env, cfg)
    update = neural.bind(env, cfg)
    step = jax.jit(update.apply)
    for t in range(3):
        state, metrics = step(update.tables, state, jax.random.key(t))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in metrics.values())
    pieces = neural.learner(env.observed_spec, cfg)
    actions = pieces.act(state.actor, jnp.zeros((4, 3, 1)), jax.random.key(9))
    assert actions.shape == (4, 3, 1) and actions.dtype == jnp.float32
    batch = neural.rollout(env, pieces.act, state.actor, jax.random.key(5), 2)
    assert batch.obs.shape == (6, 2, 3, 1) and batch.actions.shape == (5, 2, 3, 1)


# ---- the check against the exact laboratory ----------------------------------------------------
def test_docs_exact_check_table_is_generated_from_the_benchmark_json():
    """docs/neural.md's table is ``benchmarks/neural_exact_check.py``'s table of its
    committed JSON: numbers the runs gave."""
    import json
    from pathlib import Path

    from benchmarks.neural_exact_check import DEFAULT_JSON, table

    page = (Path(__file__).resolve().parent.parent / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-check -->\n", 1)[1].split(
        "<!-- /neural-exact-check -->", 1)[0].strip()
    assert block == table(json.loads(DEFAULT_JSON.read_text()))



def test_docs_variant_table_is_generated_from_the_benchmark_jsons():
    """docs/neural.md's table of other settings is the benchmark's ``variant_table`` of its
    committed JSONs."""
    import json
    from pathlib import Path

    from benchmarks.neural_exact_check import DEFAULT_JSON, VARIANT_JSONS, variant_table

    page = (Path(__file__).resolve().parent.parent / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-check-variants -->\n", 1)[1].split(
        "<!-- /neural-exact-check-variants -->", 1)[0].strip()
    variants = [json.loads(path.read_text()) for path in VARIANT_JSONS if path.exists()]
    assert len(variants) == len(VARIANT_JSONS)
    assert block == variant_table(json.loads(DEFAULT_JSON.read_text()), variants)
