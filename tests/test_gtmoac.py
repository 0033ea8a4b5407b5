"""GT-MOAC (docs/method.md, section 2) against slow references, closed forms and exact gradients."""

from __future__ import annotations

import dataclasses
import itertools
import platform
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import netmorl
from netmorl import exact, graphs
from netmorl.algos import features, gtmoac, td, weighting
from netmorl.algos.policy import policy_gradient
from netmorl.mo import min_norm_weights, min_norm_weights_np
from netmorl.rollout import rollout


@pytest.fixture(scope="module")
def line4():
    """epidemic-v0 on a line of 4 agents: diameter 3, 16 global states, 2 objectives."""
    return netmorl.make("epidemic-v0", n=4, topology="line", horizon=5)


def random_theta(env, seed, scale=0.7):
    spec = env.spec
    rng = np.random.default_rng(seed)
    return (scale * rng.normal(size=(spec.n, spec.num_states, spec.num_actions))).astype(
        np.float32
    )


# ---- config ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("kappa", -1),
        ("kappa", 1.5),
        ("reward_hop", -2),
        ("batch_size", 0),
        ("critic_passes", 0),
        ("critic_lr", 0.0),
        ("critic_lr", 1.5),
        ("actor_lr", -1.0),
        ("actor_lr", float("nan")),
        ("lambda_momentum", 0.0),
        ("features", "tabular"),
        ("lambda_mode", "vote"),
        ("consensus_rounds", -1),
        ("baseline", 1),
        ("step_features", "yes"),
        ("preference", (1.0, -1.0)),
        ("preference", (0.0, 0.0)),
        ("preference", ()),
        ("critic_init_scale", -0.1),
    ],
)
def test_config_rejects_bad_values_naming_them(field, value):
    with pytest.raises(ValueError, match=field):
        gtmoac.Config(**{field: value})


def test_presets_are_as_documented():
    plain, p = gtmoac.PRESETS["plain"], gtmoac.PRESETS["paper"]
    assert plain == gtmoac.Config()
    assert (plain.kappa, plain.features, plain.baseline, plain.lambda_mode, plain.gram,
            plain.shrink) == (1, "local", True, "central", "batch", "off")
    assert plain.lambda_momentum < 1.0
    assert p == gtmoac.Config(**{**plain.__dict__, "baseline": False})
    d = gtmoac.PRESETS["default"]  # plain with the contrast critic (docs/gtmoac.md (C.2c))
    assert d == gtmoac.Config(**{**plain.__dict__, "features": "pairwise-t",
                                 "shrink": "contrast", "shrink_prior": 64.0, "gram": "split"})
    assert gtmoac.PRESETS["contrast"] == gtmoac.Config(**{**d.__dict__, "batch_size": 64})
    ind = gtmoac.PRESETS["independent"]
    assert (ind.kappa, ind.reward_radius) == (0, 0)
    assert gtmoac.PRESETS["scalarized"].lambda_mode == "fixed"
    cfg = gtmoac.preset("scalarized", preference=[1, 0, 3])
    assert cfg.preference == (1, 0, 3) and cfg.lambda_mode == "fixed"
    with pytest.raises(ValueError, match="'greedy'"):
        gtmoac.preset("greedy")
    with pytest.raises(ValueError, match="kapa"):
        gtmoac.preset("default", kapa=2)


def test_preference_length_is_checked_against_the_env(line4):
    cfg = gtmoac.preset("scalarized", preference=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match=r"preference \[1.0, 2.0, 3.0\] has 3 entries.*M=2"):
        gtmoac.init(jax.random.key(0), line4, cfg)
    state = gtmoac.init(jax.random.key(0), line4, gtmoac.preset("scalarized", preference=(1, 3)))
    np.testing.assert_allclose(state.lam, [[0.25, 0.75]] * 4)


# ---- critic maths --------------------------------------------------------------------------
def test_truncated_rewards_match_loop():
    graph = graphs.ring(7)
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(3, 2, 7, 2)).astype(np.float32)
    for kappa in (0, 1, 2, 3):
        nbh = graph.neighbourhoods(kappa)
        ours = np.asarray(gtmoac.truncated_rewards(jnp.asarray(rewards), nbh.index, nbh.mask))
        ref = np.zeros_like(rewards)
        for i in range(7):
            members = [j for j in range(7) if min(abs(i - j), 7 - abs(i - j)) <= kappa]
            ref[:, :, i] = rewards[:, :, members].sum(axis=2) / 7
        np.testing.assert_allclose(ours, ref, atol=1e-6)


# ---- κ ≥ diameter + joint features = centralized actor-critic on the global state ---------
def slow_central_update(env, cfg, theta, tables, lam, traj):
    """One centralized actor-critic update written slowly: per agent a tabular critic on
    (global state, own action), TD(0) toward the global average reward with each entry moved
    a fraction α_w of the way to its batch-average target, the baselined score-function
    gradient, min-norm λ (by DAQP) with momentum, and the actor step actor_lr · n."""
    spec = env.spec
    n, horizon, m = spec.n, spec.horizon, spec.num_objectives
    gamma = spec.gamma
    states, actions = np.asarray(traj.states), np.asarray(traj.actions)
    rewards = np.asarray(traj.rewards, np.float64)
    batch = actions.shape[1]
    probs = np.exp(theta) / np.exp(theta).sum(axis=-1, keepdims=True)

    def key(t, b, i, a=None):
        return (tuple(states[t, b]), int(actions[t, b, i]) if a is None else a)

    counts = [defaultdict(int) for _ in range(n)]
    for t, b, i in itertools.product(range(horizon), range(batch), range(n)):
        counts[i][key(t, b, i)] += 1
    for _ in range(cfg.critic_passes):
        total = [defaultdict(lambda: np.zeros(m)) for _ in range(n)]
        for t, b, i in itertools.product(range(horizon), range(batch), range(n)):
            q = tables[i].get(key(t, b, i), np.zeros(m))
            q_next = tables[i].get(key(t + 1, b, i), np.zeros(m)) if t + 1 < horizon else 0.0
            r_bar = rewards[t, b].mean(axis=0)  # κ_r ≥ diameter: (1/n) Σ_j r_j
            total[i][key(t, b, i)] += r_bar + gamma * q_next - q
        for i in range(n):
            for k, delta_sum in total[i].items():
                tables[i][k] = tables[i].get(k, np.zeros(m)) + cfg.critic_lr * delta_sum / counts[
                    i
                ][k]
    grads = np.zeros((m, *theta.shape))
    for t, b, i in itertools.product(range(horizon), range(batch), range(n)):
        s_i, a_i = int(states[t, b, i]), int(actions[t, b, i])
        q_all = np.stack([tables[i].get(key(t, b, i, a), np.zeros(m))
                          for a in range(spec.num_actions)])
        advantage = q_all[a_i] - probs[i, s_i] @ q_all
        score = -probs[i, s_i]
        score[a_i] += 1.0
        grads[:, i, s_i, :] += (gamma**t * advantage)[:, None] * score[None] / batch
    flat = grads.reshape(m, -1)
    lam_hat = min_norm_weights_np(flat @ flat.T)
    lam = (1 - cfg.lambda_momentum) * lam + cfg.lambda_momentum * lam_hat
    theta = theta + cfg.actor_lr * n * np.einsum("m,mnsa->nsa", lam, grads)
    return theta, tables, lam


def test_full_neighbourhood_joint_critic_is_the_centralized_actor_critic(line4):
    env = line4
    kappa = env.spec.graph.diameter()
    cfg = gtmoac.Config(kappa=kappa, features="joint", step_features=False, batch_size=6,
                        critic_passes=3, critic_lr=0.8, lambda_momentum=0.5, actor_lr=3.0)
    update = gtmoac.make_update(env, cfg)
    state = gtmoac.init(jax.random.key(0), env, cfg)
    state = state._replace(theta=jnp.asarray(random_theta(env, 0)))
    theta = np.asarray(state.theta, np.float64)
    lam = np.full(2, 0.5)
    tables = [dict() for _ in range(env.spec.n)]
    fmap = features.make_feature_map(env.spec, kappa, "joint")
    sample = jax.jit(lambda th, k: rollout(env, th, k, cfg.batch_size))
    for it in range(2):  # the second update starts from a trained critic and momentum λ
        key = jax.random.key(10 + it)
        traj = sample(jnp.asarray(theta, jnp.float32), key)
        theta, tables, lam = slow_central_update(env, cfg, theta, tables, lam, traj)
        state, _ = update(state, key)
        np.testing.assert_allclose(np.asarray(state.theta), theta, atol=1e-5)
        np.testing.assert_allclose(np.asarray(state.lam), np.broadcast_to(lam, (4, 2)), atol=1e-5)
        # Critic values at every (global state, own action) the reference has visited.
        for i, table in enumerate(tables):
            visited = np.array([s for s, _ in table]), np.array([a for _, a in table])
            acts = np.broadcast_to(visited[1][:, None], visited[0].shape)
            idx = features.feature_indices(fmap, jnp.asarray(visited[0]), 0, jnp.asarray(acts))
            ours = np.asarray(state.critic[idx[:, i, 0], i])
            np.testing.assert_allclose(ours, np.stack(list(table.values())), atol=1e-6)


# ---- actor maths: a perfect action-averaged critic gives the exact gradient ----------------
def enumerate_model(env, theta):
    """Global MDP of a small env: states [NS, n], actions [NA, n], P [NS, NA, NS], rewards
    [NS, NA, NS, n, M], local π [NS, n, A], joint π [NS, NA], ρ [NS]."""
    spec = env.spec
    n, S, A = spec.n, spec.num_states, spec.num_actions
    g_states = np.array(list(itertools.product(range(S), repeat=n)))
    g_actions = np.array(list(itertools.product(range(A), repeat=n)))
    ns, na = len(g_states), len(g_actions)
    ss = np.repeat(g_states, na, axis=0)
    aa = np.tile(g_actions, (ns, 1))
    p_local = np.asarray(env.transition_probs(jnp.asarray(ss), jnp.asarray(aa)), np.float64)
    trans = np.ones((ns * na, ns))
    for i in range(n):
        trans *= p_local[:, i, g_states[:, i]]
    trans = trans.reshape(ns, na, ns)
    s3 = np.repeat(ss, ns, axis=0)
    a3 = np.repeat(aa, ns, axis=0)
    n3 = np.tile(g_states, (ns * na, 1))
    rewards = np.asarray(env.reward(jnp.asarray(s3), jnp.asarray(a3), jnp.asarray(n3)), np.float64)
    rewards = rewards.reshape(ns, na, ns, n, -1)
    probs = np.exp(theta) / np.exp(theta).sum(axis=-1, keepdims=True)
    pi_local = probs[np.arange(n), g_states]  # [NS, n, A]
    pi_joint = np.prod(pi_local[:, np.arange(n)[None, :], g_actions], axis=-1)  # [NS, NA]
    rho0 = env.initial_distribution()
    rho = np.prod(rho0[np.arange(n), g_states], axis=1)
    return g_states, g_actions, trans, rewards, pi_local, pi_joint, rho


def perfect_critic(env, theta, kappa):
    """The truncated action-averaged critic of docs/method.md eqs. (G.2)–(G.3), exactly:
    ``Q̂_i(s_{N_i^κ}, a_i, t) = E[Σ_{t'≥t} γ^{t'-t} r̄_i(t') | s_{N_i^κ}(t), a_i(t)]`` under
    the on-policy distribution, expanded back to global states: ``[H, NS, n, A, M]``; and
    ``d_t(s)``: ``[H, NS]``."""
    spec = env.spec
    n, A, H = spec.n, spec.num_actions, spec.horizon
    g_states, g_actions, trans, rewards, pi_local, pi_joint, rho = enumerate_model(env, theta)
    ns, m = len(g_states), rewards.shape[-1]
    d = np.zeros((H, ns))
    d[0] = rho
    for t in range(H - 1):
        d[t + 1] = np.einsum("s,sa,sap->p", d[t], pi_joint, trans)
    nbh = spec.graph.neighbourhoods(kappa)
    q_hat = np.zeros((H, ns, n, A, m))
    for i in range(n):
        members = nbh.index[i][nbh.mask[i]]
        r_bar = rewards[..., members, :].sum(axis=-2) / n  # [NS, NA, NS, M]
        value_next = np.zeros((ns, m))
        own = g_actions[:, i]
        contexts = [tuple(s) for s in g_states[:, members]]
        for t in reversed(range(H)):
            q = np.einsum("sap,sapm->sam", trans, r_bar + spec.gamma * value_next[None, None])
            value_next = np.einsum("sa,sam->sm", pi_joint, q)
            # Average over the others' actions given s: Σ_{a: a_i} π(a|s)/π_i(a_i|s_i) Q(s, a).
            q_i = np.zeros((ns, A, m))
            for a_i in range(A):
                sel = own == a_i
                q_i[:, a_i] = np.einsum("sa,sam->sm", pi_joint[:, sel], q[:, sel]) / pi_local[
                    :, i, a_i
                ][:, None]
            # Condition on the neighbourhood's states under d_t.
            for ctx in set(contexts):
                rows = [k for k, c in enumerate(contexts) if c == ctx]
                weight = d[t, rows]
                if weight.sum() > 0:
                    q_hat[t, rows, i] = np.einsum("k,kam->am", weight, q_i[rows]) / weight.sum()
    return q_hat, d, g_states, pi_local


def truncated_gradient(env, theta, q_hat, d, g_states, pi_local, baseline=True):
    """``Σ_t γ^t E_{d_t, π}[Q̂_i (∇ log π_i)]`` by enumeration: ``[M, n, S, A]``."""
    spec = env.spec
    grads = np.zeros((q_hat.shape[-1], *theta.shape))
    for t, s, i in itertools.product(range(spec.horizon), range(len(g_states)), range(spec.n)):
        s_i, pi = g_states[s, i], pi_local[s, i]
        q = q_hat[t, s, i]  # [A, M]
        advantage = q - pi @ q if baseline else q
        # Σ_a π(a) adv(a) (e_a − π) = π ⊙ adv − π (Σ_a π adv)
        row = pi[:, None] * advantage - pi[:, None] * (pi @ advantage)[None]
        grads[:, i, s_i, :] += d[t, s] * (spec.gamma**t)[:, None] * row.T
    return grads


@pytest.fixture(scope="module")
def perfect(line4):
    """θ and the perfect truncated critic of every κ = 0 … diameter on ``line4``."""
    theta = random_theta(line4, 1).astype(np.float64)
    kappas = range(line4.spec.graph.diameter() + 1)
    return theta, {kappa: perfect_critic(line4, theta, kappa) for kappa in kappas}


def test_truncated_gradient_error_shrinks_with_kappa_and_vanishes_at_the_diameter(line4, perfect):
    theta, critics = perfect
    true = exact.gradients(line4, theta)
    errors = []
    for q_hat, d, g_states, pi_local in critics.values():
        grad = truncated_gradient(line4, theta, q_hat, d, g_states, pi_local)
        errors.append(np.linalg.norm(grad - true) / np.linalg.norm(true))
    assert all(a > b for a, b in itertools.pairwise(errors)), errors
    assert errors[0] > 0.05
    assert errors[-1] < 1e-6


@pytest.mark.parametrize("baseline", [True, False])
def test_sampled_actor_gradient_with_perfect_critic_matches_exact_gradient(
    line4, perfect, baseline
):
    """GT-MOAC's actor (coefficients γ^t (Q̂ − b) and the scatter-add score sum) fed the
    exact truncated critic: averaged over 24 000 episodes it matches, within Monte Carlo
    error, the exact gradient for κ = diameter and the enumerated truncated gradient for
    every κ."""
    env = line4
    spec = env.spec
    theta64, critics = perfect
    theta = theta64.astype(np.float32)
    true = exact.gradients(env, theta64)
    batch, batches = 400, 60
    sample = jax.jit(lambda k: rollout(env, jnp.asarray(theta), k, batch))
    trajs = [sample(jax.random.key(100 + k)) for k in range(batches)]
    discount = jnp.asarray(spec.gamma[None, :] ** np.arange(spec.horizon)[:, None], jnp.float32)

    @jax.jit
    def batch_gradient(table, states, actions):
        # table: [H, NS, n, A, M] perfect critic on global states.
        place = spec.num_states ** jnp.arange(spec.n - 1, -1, -1)  # first agent most significant
        flat = jnp.sum(states[:-1] * place, axis=-1)  # [H, B] global state index
        q_all = table[jnp.arange(spec.horizon)[:, None], flat]  # [H, B, n, A, M]
        q_taken = jnp.take_along_axis(q_all, actions[..., None, None], axis=-2)[..., 0, :]
        probs = jax.nn.softmax(jnp.asarray(theta), axis=-1)[jnp.arange(spec.n), states[:-1]]
        q_mean = jnp.einsum("hbna,hbnam->hbnm", probs, q_all) if baseline else None
        coef = gtmoac.actor_coefficients(q_taken, q_mean, discount[:, None, None, :])
        return policy_gradient(jnp.asarray(theta), states[:-1], actions, coef)

    for kappa, (q_hat, d, g_states, pi_local) in critics.items():
        target = truncated_gradient(env, theta64, q_hat, d, g_states, pi_local, baseline)
        table = jnp.asarray(q_hat, jnp.float32)
        samples = np.stack([np.asarray(batch_gradient(table, tr.states, tr.actions))
                            for tr in trajs])
        mean = samples.mean(axis=0)
        stderr = samples.std(axis=0, ddof=1) / np.sqrt(batches)
        assert np.all(np.abs(mean - target) <= 5 * stderr + 1e-6), kappa
        if kappa == spec.graph.diameter():
            np.testing.assert_allclose(target, true, atol=1e-6)
            assert np.all(np.abs(mean - true) <= 5 * stderr + 1e-6)
            assert np.linalg.norm(mean - true) < 0.05 * np.linalg.norm(true)


@pytest.mark.parametrize(
    "name", ["pairwise", "local", "additive", "joint", "local-t", "pairwise-t"]
)
def test_actor_gradient_is_the_policy_gradient_of_the_critic_coefficients(
    line4, monkeypatch, name
):
    """actor_gradients (chunked scatter-adds; for ``local`` and ``additive`` with the
    baseline, the closed form over (i, s_i, a_i)) = policy_gradient of γ^t (Q̂ − b) computed
    densely, with the critic read for every action; and neither chunking nor agent blocks
    change it."""
    spec = line4.spec
    fmap = features.make_feature_map(spec, 1, name, True)
    rng = np.random.default_rng(3)
    theta = jnp.asarray(random_theta(line4, 2))
    critic = jnp.asarray(rng.normal(size=(fmap.num_features, spec.n, 2)), jnp.float32)
    shape = (spec.horizon, 6, spec.n)
    states = jnp.asarray(rng.integers(0, spec.num_states, size=shape), jnp.int32)
    actions = jnp.asarray(rng.integers(0, spec.num_actions, size=shape), jnp.int32)
    gamma = jnp.asarray(spec.gamma, jnp.float32)

    @jax.jit
    def dense(theta, critic):
        q_all = jax.vmap(lambda s, t: features.action_values(critic, fmap, s, t))(
            states, jnp.arange(spec.horizon))  # [H, B, n, A, M]
        q_taken = jnp.take_along_axis(q_all, actions[..., None, None], axis=-2)[..., 0, :]
        probs = jax.nn.softmax(theta, axis=-1)[jnp.arange(spec.n), states]  # [H, B, n, A]
        q_mean = jnp.einsum("hbna,hbnam->hbnm", probs, q_all)
        discount = (gamma[None, :] ** jnp.arange(spec.horizon)[:, None])[:, None, None, :]
        return [policy_gradient(theta, states, actions,
                                gtmoac.actor_coefficients(q_taken, mean, discount))
                for mean in (q_mean, None)]

    def ours(baseline):
        return gtmoac.actor_gradients(theta, critic, fmap, states, actions, gamma, baseline)

    with_baseline, without = dense(theta, critic)
    np.testing.assert_allclose(ours(True), with_baseline, atol=1e-5)
    np.testing.assert_allclose(ours(False), without, atol=1e-5)
    monkeypatch.setattr("netmorl.kernels.batching.CHUNK_ELEMENTS", 1)  # one episode per scan step
    np.testing.assert_allclose(ours(True), with_baseline, atol=1e-5)
    for block in (2, 3):  # agents in blocks (the closed form): 2 + 2, and 3 + a rest of 1
        monkeypatch.setattr(td, "CRITIC_BLOCK", block)
        np.testing.assert_allclose(ours(True), with_baseline, atol=1e-5)


# ---- Pareto weights ------------------------------------------------------------------------
def test_metropolis_weights_are_symmetric_and_doubly_stochastic():
    graph = netmorl.make("robot-paths-v0", network="5-5-5-3").spec.graph
    nbrs, w = gtmoac.metropolis_weights(graph)
    n = graph.n
    dense = np.zeros((n, n))
    for i in range(n):
        for j, wij in zip(nbrs[i], w[i], strict=True):
            dense[i, j] += wij
    dense[np.arange(n), np.arange(n)] = 1.0 - dense.sum(axis=1)
    np.testing.assert_allclose(dense, dense.T)
    np.testing.assert_allclose(dense.sum(axis=0), 1.0)
    assert dense.min() >= 0
    adjacency = graph.adjacency().toarray()
    deg = adjacency.sum(axis=1)
    expected = adjacency / (1 + np.maximum(deg[:, None], deg[None, :]))
    np.testing.assert_allclose(dense - np.diag(np.diag(dense)), expected)


def test_consensus_lambda_approaches_central_lambda_as_rounds_grow():
    graph = graphs.ring(12)
    rng = np.random.default_rng(0)
    grads = jnp.asarray(rng.normal(size=(3, 12, 4, 3)), jnp.float32)
    # Make the agents disagree: objective 0 dominates on half of the ring.
    grads = grads.at[0, :6].multiply(4.0)
    flat = np.asarray(grads, np.float64).reshape(3, -1)
    central = min_norm_weights_np(flat @ flat.T)
    consensus = gtmoac.metropolis_weights(graph)
    gram = flat @ flat.T

    @jax.jit
    def consensus_lambda(rounds):  # what every agent holds after K rounds, and its λ
        held = gtmoac.consensus_average(12 * gtmoac.local_grams(grads), *consensus, rounds)
        return held, jax.vmap(min_norm_weights)(held)

    gaps, spreads = [], []
    for rounds in (0, 2, 8, 32, 2000):
        held, lam = map(np.asarray, consensus_lambda(rounds))
        np.testing.assert_allclose(lam.sum(axis=1), 1.0, atol=1e-5)
        np.testing.assert_allclose(held.mean(axis=0), gram, rtol=1e-4)  # the mean is kept
        gaps.append(float(np.abs(lam - central).max()))
        spreads.append(float(np.abs(held - gram).max()))
    assert all(a >= b for a, b in itertools.pairwise(spreads)), spreads  # max deviation shrinks
    assert gaps[0] > 0.1 and gaps[1] > gaps[3] and gaps[2] > gaps[3], gaps
    assert gaps[-1] < 1e-4
    # pareto_weights in consensus mode is that computation, then momentum.
    cfg = gtmoac.Config(lambda_mode="consensus", consensus_rounds=8, lambda_momentum=0.5)
    lam0 = jnp.full((12, 3), 1 / 3)
    lam, _, lam_central = gtmoac.pareto_weights(grads, lam0, cfg, consensus)
    np.testing.assert_allclose(lam_central, central, atol=1e-4)
    np.testing.assert_allclose(lam, 0.5 * lam0 + 0.5 * consensus_lambda(8)[1], atol=1e-5)
    # The recorded error is the largest distance of an agent's λ̂ to the central one.
    error = gtmoac.consensus_error(lam, lam0, lam_central, cfg)
    np.testing.assert_allclose(error, np.abs(consensus_lambda(8)[1] - lam_central).max(),
                               atol=2e-5)
    assert float(error) > 1e-3  # 8 rounds on a ring of 12 do not agree yet
    many = dataclasses.replace(cfg, consensus_rounds=2000)
    lam, _, lam_central = gtmoac.pareto_weights(grads, lam0, many, consensus)
    assert float(gtmoac.consensus_error(lam, lam0, lam_central, many)) < 1e-4
    central_cfg = dataclasses.replace(cfg, lambda_mode="central")
    lam, _, lam_central = gtmoac.pareto_weights(grads, lam0, central_cfg)
    assert float(gtmoac.consensus_error(lam, lam0, lam_central, central_cfg)) == 0.0


def test_fixed_mode_keeps_the_preference_and_central_mode_uses_momentum():
    rng = np.random.default_rng(1)
    grads = jnp.asarray(rng.normal(size=(2, 5, 3, 2)), jnp.float32)
    lam0 = jnp.full((5, 2), 0.5)
    fixed = gtmoac.Config(lambda_mode="fixed")
    lam, _, _ = gtmoac.pareto_weights(grads, lam0, fixed, preference=jnp.array([0.2, 0.8]))
    np.testing.assert_allclose(lam, [[0.2, 0.8]] * 5)
    central = gtmoac.Config(lambda_momentum=0.25)
    lam, ps, lam_hat = gtmoac.pareto_weights(grads, lam0, central)
    np.testing.assert_allclose(lam, np.broadcast_to(0.75 * 0.5 + 0.25 * np.asarray(lam_hat),
                                                    (5, 2)), atol=1e-6)
    combined = np.einsum("m,md->d", np.asarray(lam_hat), np.asarray(grads).reshape(2, -1))
    np.testing.assert_allclose(ps, combined @ combined, rtol=1e-4)


@pytest.mark.parametrize("from_local", [False, True])
def test_central_gram_by_product_or_local_blocks_is_the_gram(monkeypatch, from_local):
    """Large gradients sum G from the local blocks, small ones take one product: both are
    g gᵀ. (S·A = 70 > 64: the local sums take two stages of the tree.)"""
    if from_local:
        monkeypatch.setattr(weighting, "_LOCAL_GRAM_SIZE", 0)
    rng = np.random.default_rng(2)
    grads = rng.normal(size=(3, 7, 10, 7))
    cfg = gtmoac.Config(lambda_momentum=1.0)
    lam, ps, lam_hat = jax.jit(lambda g: gtmoac.pareto_weights(g, jnp.full((7, 3), 1 / 3), cfg))(
        jnp.asarray(grads, jnp.float32))
    flat = grads.reshape(3, -1)
    gram = flat @ flat.T
    np.testing.assert_allclose(lam_hat, min_norm_weights_np(gram), atol=1e-4)
    weights = np.asarray(lam_hat, np.float64)
    np.testing.assert_allclose(ps, weights @ gram @ weights, rtol=1e-4)
    np.testing.assert_allclose(lam, np.broadcast_to(lam_hat, (7, 3)))


# ---- communication -------------------------------------------------------------------------
def test_communication_counts_by_hand():
    """Line 0-1-2-3-4 (degrees 1,2,2,2,1). States, κ = 1: each agent sends its own state to
    each neighbour. Rewards, κ_r = 2: agent 0's reward reaches 1 from 0 and 2 from 1; agent
    1's reaches 0 and 2 from 1 and 3 from 2; … so agents relay 1, 4, 4, 4, 1 numbers per
    objective and step while each receives |N_i^2| − 1 = 2, 3, 4, 3, 2."""
    env = netmorl.make("epidemic-v0", n=5, topology="line", horizon=4)
    cfg = gtmoac.Config(kappa=1, reward_hop=2, batch_size=3, lambda_mode="consensus",
                        consensus_rounds=7)
    comm = gtmoac.communication(env, cfg)
    steps, m = 3 * 4, 2
    degree = np.array([1, 2, 2, 2, 1])
    block = 3  # distinct entries of a symmetric 2×2 Gram block
    sent = steps * degree + steps * m * np.array([1, 4, 4, 4, 1]) + 7 * degree * block
    received = steps * degree + steps * m * np.array([2, 3, 4, 3, 2]) + 7 * degree * block
    assert comm["comm_sent_mean"] == sent.mean() and comm["comm_sent_max"] == sent.max()
    assert comm["comm_received_mean"] == received.mean()
    assert comm["comm_received_max"] == received.max()
    assert comm["comm_total"] == received.sum() == sent.sum()
    assert comm["comm_states"] == (steps * degree).mean()
    central = gtmoac.communication(env, gtmoac.Config(kappa=0, batch_size=3))
    assert central["comm_sent_mean"] == block and central["comm_received_mean"] == m
    assert central["comm_total"] == 5 * (block + m)


# ---- update, determinism, make_train -------------------------------------------------------
@pytest.fixture(scope="module")
def consensus_runs(line4):
    """Two seeds of 6 iterations in consensus mode with pairwise features, by ``train``."""
    cfg = gtmoac.Config(kappa=1, features="pairwise", lambda_mode="consensus",
                        consensus_rounds=1, batch_size=8, critic_passes=2)
    runs = {seed: gtmoac.train(jax.random.key(seed), line4, cfg, 6) for seed in (0, 1)}
    return cfg, runs


def test_same_seed_same_parameters(line4, consensus_runs):
    cfg, runs = consensus_runs
    again, rows = gtmoac.train(jax.random.key(0), line4, cfg, 6)
    for a, b in zip(again, runs[0][0], strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(runs[0][0].theta, runs[1][0].theta)
    for row, first in zip(rows, runs[0][1], strict=True):
        assert {k: v for k, v in row.items() if k != "wall_time_s"} == {
            k: v for k, v in first.items() if k != "wall_time_s"
        }


def test_update_metrics(line4, consensus_runs):
    cfg, runs = consensus_runs
    rows = runs[0][1]
    assert rows[0]["iteration"] == -1 and "ps_exact" in rows[0] and "ps_exact" in rows[-1]
    comm = gtmoac.communication(line4, cfg)
    for row in rows[1:]:
        assert len(row["J_sample"]) == 2 and len(row["lambda"]) == 2 and len(row["td_error"]) == 2
        np.testing.assert_allclose(sum(row["lambda"]), 1.0, atol=1e-5)
        assert row["lambda_disagreement"] > 0  # one consensus round cannot agree
        assert row["ps_sample"] >= 0
        assert row["agent_steps"] == 8 * 5 * 4
        assert all(row[name] == value for name, value in comm.items())
    assert all(r["J_sample"][0] <= 0 and r["J_sample"][1] <= 0 for r in rows[1:])


@pytest.mark.slow
def test_make_train_scans_the_same_updates_and_vmaps_over_seeds(line4, consensus_runs):
    cfg, runs = consensus_runs
    train = jax.jit(jax.vmap(gtmoac.make_train(line4, cfg, 6)))
    states, metrics = train(jnp.stack([jax.random.key(0), jax.random.key(1)]))
    for seed in (0, 1):
        np.testing.assert_allclose(states.theta[seed], runs[seed][0].theta, atol=1e-5)
        np.testing.assert_allclose(states.critic[seed], runs[seed][0].critic, atol=1e-5)
        np.testing.assert_allclose(
            metrics["lambda"][seed], [r["lambda"] for r in runs[seed][1][1:]], atol=1e-5
        )
    assert metrics["J_sample"].shape == (2, 6, 2)


# ---- learning (slow tier) ------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(("name", "factor", "all_better"), [("default", 100, True),
                                                             ("paper", 10, False)])
def test_presets_reduce_ps_but_only_default_improves_every_objective(name, factor, all_better):
    """Both presets lower the exact PS; PS alone does not tell them apart. The objectives
    do: ``default`` beats θ = 0 on every objective and ends near the exact front, ``paper``
    (no baseline) ends worse than θ = 0 on at least one (docs/measures.md)."""
    from netmorl.experiments.fronts.measures import front_gap
    from netmorl.experiments.fronts.reference import find_reference

    env = netmorl.make("robot-paths-v0", network="3-3-2")
    state, rows = gtmoac.train(jax.random.key(0), env, gtmoac.preset(name), 1000)
    start, end = rows[0], rows[-1]
    assert end["ps_exact"] * factor <= start["ps_exact"], (start["ps_exact"], end["ps_exact"])
    better = [e > s for e, s in zip(end["J_exact"], start["J_exact"], strict=True)]
    if all_better:
        assert all(better), (end["J_exact"], start["J_exact"])
        front = find_reference("robot-paths-v0", env.kwargs)
        assert front_gap(end["J_exact"], front.points) < 0.02
    else:
        assert not all(better), (end["J_exact"], start["J_exact"])


@pytest.mark.slow
def test_train_seeds_split_over_host_devices_gives_each_seed_its_own_numbers(tmp_path):
    """With two host devices (a fresh process: the XLA flag must precede JAX),
    make_train_seeds pmaps the seeds and every seed gets the parameters of a one-device run."""
    import os
    import subprocess
    import sys

    script = tmp_path / "seeds.py"
    script.write_text(
        "import sys, jax, numpy as np\n"
        "import netmorl\n"
        "from netmorl.algos import gtmoac\n"
        "env = netmorl.make('robot-paths-v0', network='3-3-2')\n"
        "cfg = gtmoac.preset('default', batch_size=4, critic_passes=1)\n"
        "keys = jax.random.split(jax.random.key(0), 2)\n"
        "states, _ = gtmoac.make_train_seeds(env, cfg, 2, 2)(keys)\n"
        "np.save(sys.argv[1], np.asarray(states.theta))\n"
        "print(jax.local_device_count())\n"
    )
    outs = []
    for devices in (1, 2):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
                   JAX_PLATFORMS="cpu")
        target = tmp_path / f"theta{devices}.npy"
        proc = subprocess.run([sys.executable, str(script), str(target)], env=env,
                              capture_output=True, text=True, check=True)
        assert proc.stdout.strip().splitlines()[-1] == str(devices)
        outs.append(np.load(target))
    assert outs[0].shape[0] == 2 and np.abs(outs[0]).max() > 0
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-5, atol=1e-7)


# ---- compiling ahead -----------------------------------------------------------------------
def test_compile_first_traces_once_and_gives_the_numbers_of_jit():
    """runner.compile_first (what make_update wraps its jitted core in): the first call
    compiles ahead, releases the freed heap, then runs through the same jit cache, so the
    function is traced once and every call returns what plain jit returns."""
    from netmorl.algos import runner

    traces = []

    def f(x, y):
        traces.append(1)
        return jnp.sin(x) * y, x.sum()

    wrapped = runner.compile_first(jax.jit(f))
    x, y = jnp.arange(5.0), jnp.float32(3.0)
    for _ in range(3):
        out = wrapped(x, y)
        expected = (jnp.sin(x) * y, x.sum())
        for a, b in zip(out, expected, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6)
    assert len(traces) == 1
    # glibc has malloc_trim: there the heap is really trimmed; elsewhere it is a no-op.
    assert runner.release_freed_heap() is (platform.libc_ver()[0] == "glibc")


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["robot-paths-v0", "epidemic-v0"])
def test_make_update_matches_the_pure_update_and_donates(env_id):
    """make_update(donate=True) (compiled ahead, tables as arguments) gives the numbers of
    the un-jitted _update_fn, and consumes the state passed in."""
    small_env = netmorl.make(env_id)
    cfg = gtmoac.preset("default", batch_size=4)
    state = gtmoac.init(jax.random.key(0), small_env, cfg)
    key = jax.random.key(1)
    expected, expected_metrics = gtmoac._update_fn(small_env, cfg)(
        gtmoac.make_tables(small_env, cfg), state, key)
    copy = jax.tree_util.tree_map(jnp.copy, state)
    got, metrics = gtmoac.make_update(small_env, cfg, donate=True)(copy, key)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["J_sample"], expected_metrics["J_sample"], rtol=1e-6)
    assert copy.critic.is_deleted()


def test_contrast_preset_is_the_measured_kappa_setting():
    """The ``contrast`` preset at κ = 1 is the ``pairwise-t-contrast-64-split`` row of the
    κ curves at B = 64 that docs/gtmoac.md recommends (benchmarks/kappa_samples.py)."""
    from benchmarks.kappa_samples import VARIANTS

    measured = gtmoac.preset("default", kappa=1, batch_size=64,
                             **VARIANTS["pairwise-t-contrast-64-split"])
    assert gtmoac.preset("contrast") == measured
    assert gtmoac.preset("contrast").kappa == 1
