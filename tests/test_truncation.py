"""The exact truncation analysis (netmorl.truncation) against the exact evaluator, finite
differences and its own identities; GT-MOAC's sampled gradient estimate against both."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import features, gtmoac


@pytest.fixture(scope="module")
def tiny_robots():
    """3 robots on 3-3-2 (one per start): small enough to enumerate (|S|·|A|·|S| ≈ 1.4e6)."""
    return netmorl.make("robot-paths-v0", network="3-3-2", robots_per_start=1)


@pytest.fixture(scope="module")
def line_epidemic():
    """A sparse epidemic: 5 agents on a line (diameter 4), coupled transitions."""
    return netmorl.make("epidemic-v0", topology="line", n=5)


def _theta(env, seed):
    spec = env.spec
    if seed is None:
        return np.zeros((spec.n, spec.num_states, spec.num_actions))
    return np.random.default_rng(seed).normal(size=(spec.n, spec.num_states, spec.num_actions))


@pytest.mark.parametrize("name", ["robots", "epidemic"])
def test_agent_returns_average_to_the_exact_objectives(name, tiny_robots, line_epidemic):
    env = tiny_robots if name == "robots" else line_epidemic
    theta = _theta(env, 3)
    per_agent = tr.agent_objectives(env, theta)
    assert per_agent.shape == (env.spec.n, env.spec.num_objectives)
    np.testing.assert_allclose(per_agent.mean(axis=0), exact.objectives(env, theta), atol=1e-12)


def test_agent_jacobian_matches_finite_differences(line_epidemic):
    env = line_epidemic
    theta = _theta(env, 4)
    jac = tr.agent_jacobian(env, theta)  # [j, M, i, S, A]
    eps = 1e-6
    for i, s, a in [(0, 0, 1), (2, 1, 0), (4, 1, 1)]:
        up, down = theta.copy(), theta.copy()
        up[i, s, a] += eps
        down[i, s, a] -= eps
        fd = (tr.agent_objectives(env, up) - tr.agent_objectives(env, down)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, i, s, a], fd, atol=1e-7)


@pytest.mark.parametrize(("network", "seed"),
                         [("3-3-2", None), ("3-3-2", 0), ("4-3-1", 0), ("5-5-5-3", 0)])
def test_reward_truncation_error_falls_with_kappa_to_zero(network, seed):
    """The gradient of a critic exact for its truncated reward (the bias of the `-t` maps on
    robot paths): its error never grows with κ_r and vanishes at the diameter."""
    env = netmorl.make("robot-paths-v0", network=network)
    theta = _theta(env, seed)
    reference = exact.gradients(env, theta)
    diameter = env.spec.graph.diameter()
    errors = [tr.relative_error(tr.truncated_gradients(env, theta, k), reference).max()
              for k in range(diameter + 1)]
    assert errors[0] > 0.1  # independent learners miss the congestion they cause
    assert all(b <= a + 1e-12 for a, b in zip(errors, errors[1:], strict=False))
    assert errors[-1] < 1e-10


def test_action_averaged_q_gives_the_exact_gradient(line_epidemic):
    env = line_epidemic
    theta = _theta(env, 5)
    model = tr.enumerate_model(env)
    q = tr.action_averaged_q(env, theta, model=model)
    assert q.shape == (env.spec.horizon, env.spec.n, env.spec.num_objectives, 2**5, 2)
    grads = tr.projected_gradients(env, theta, q, model=model)
    np.testing.assert_allclose(grads, exact.gradients(env, theta), atol=1e-12)
    # At the last step Q̄ is the expected immediate team reward: check one entry by hand.
    pol = tr._policy(model, theta)
    g, a_i, i = 7, 1, 2
    rows = model.actions[:, i] == a_i
    team = model.rewards[g][rows].mean(axis=1)  # [GA', M]
    weights = pol.joint[g][rows] / pol.joint[g][rows].sum()
    np.testing.assert_allclose(q[-1, i, :, g, a_i], weights @ team, atol=1e-12)


@pytest.mark.parametrize("kappa", [0, 1, 2])
def test_pairwise_t_fixed_point_is_the_reward_truncated_gradient(tiny_robots, kappa):
    """Robots move independently, so the time-crossed pairwise critic's exact TD fixed point
    gives exactly the reward-truncated gradient (docs/truncation.md), at every κ."""
    env = tiny_robots
    theta = _theta(env, 1)
    values = tr.critic_fixed_point(env, theta, kappa, "pairwise-t")
    projected = tr.projected_gradients(env, theta, values)
    truncated = tr.truncated_gradients(env, theta, kappa)
    np.testing.assert_allclose(projected, truncated, atol=1e-9)


def test_feature_class_error_plateaus_but_joint_t_vanishes(line_epidemic):
    """On a coupled network the `local` map keeps a feature-class error at every κ, while the
    tabular `joint-t` critic's error falls with κ and is zero at the diameter."""
    env = line_epidemic
    theta = _theta(env, None)
    reference = exact.gradients(env, theta)
    model = tr.enumerate_model(env)

    def error(kappa, name):
        values = tr.critic_fixed_point(env, theta, kappa, name, model=model)
        return tr.relative_error(tr.projected_gradients(env, theta, values, model=model),
                                 reference).max()

    joint = [error(k, "joint-t") for k in range(5)]
    assert all(b < a for a, b in zip(joint, joint[1:], strict=False))
    assert joint[-1] < 1e-10
    assert error(4, "local") > 0.02
    # The feature-class part: at κ = 1 every map sees the same ball, joint-t is the best.
    assert joint[1] <= min(error(1, "local"), error(1, "pairwise")) + 1e-12


def test_crossed_maps_index_one_block_per_step():
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    spec = env.spec
    base = features.make_feature_map(spec, 1, "pairwise", False)
    crossed = features.make_feature_map(spec, 1, "pairwise-t", True)
    assert crossed.num_features == base.num_features * spec.horizon
    states = np.zeros((2, spec.n), np.int32)
    actions = np.ones((2, spec.n), np.int32)
    for t in (0, 3):
        idx_b = np.asarray(features.feature_indices(base, states, t, actions))
        idx_c = np.asarray(features.feature_indices(crossed, states, t, actions))
        # The own block (s_i, a_i) of the crossed map lies past H copies of the slot block.
        slot_width = base.num_features - spec.num_states * spec.num_actions
        shift = np.where(np.arange(base.num_slots) < base.num_slots - 1,
                         t * slot_width, slot_width * (spec.horizon - 1)
                         + t * spec.num_states * spec.num_actions)
        np.testing.assert_array_equal(idx_c, idx_b + shift)


def test_estimate_gradients_is_noise_around_the_fixed_point(tiny_robots):
    """With the exact-at-the-diameter map, the sampled estimate's error falls with episodes
    (it is noise, not bias) and is small with enough of them."""
    env = tiny_robots
    theta = _theta(env, None)
    reference = exact.gradients(env, theta)
    cfg = gtmoac.preset("plain", kappa=2, features="pairwise-t")
    few = tr.relative_error(
        gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 256), reference).max()
    many = tr.relative_error(
        gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 8192), reference).max()
    assert many < 0.6 * few
    assert many < 0.15
    again = gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 256)
    np.testing.assert_array_equal(
        again, gtmoac.estimate_gradients(jax.random.key(0), env, cfg, theta, 256))


def test_estimate_gradients_rejects_bad_input(tiny_robots):
    cfg = gtmoac.preset("plain")
    with pytest.raises(ValueError, match="episodes"):
        gtmoac.estimate_gradients(jax.random.key(0), tiny_robots, cfg, _theta(tiny_robots, 0), 0)
    with pytest.raises(ValueError, match="shape"):
        gtmoac.estimate_gradients(jax.random.key(0), tiny_robots, cfg, np.zeros((2, 2, 2)), 8)


def test_reproduce_truncation_on_a_tiny_case(tmp_path, monkeypatch):
    """The study end to end on a 3-agent line epidemic: one log line per counted unit, the
    JSON and report agree, and the recommendation is the cheapest map under 5 % bias."""
    import json

    from netmorl.experiments.studies import truncation as ts

    monkeypatch.setattr(ts, "CASES", (("line3", "epidemic-v0", {"topology": "line", "n": 3}),))
    budget = ts.TruncationBudget(random_thetas=1, episodes=64, sampled_maps=("pairwise-t",),
                                 sample_random=False, sampled_cases=("line3",), seeds=2,
                                 iterations=3, train_cases=("line3",), train_map="pairwise-t",
                                 train_batches=(8,))
    monkeypatch.setattr(ts, "truncation_budget", lambda quick: budget)
    lines: list[str] = []
    report = ts.reproduce_truncation(tmp_path, quick=True, log=lines.append)
    assert len(lines) == ts.count_units(budget)
    data = json.loads((tmp_path / "truncation.json").read_text())
    joint = [r for r in data["gradients"] if r["features"] == "joint-t" and r["theta"] == "θ=0"]
    assert [r["kappa"] for r in joint] == [0, 1, 2]
    assert joint[-1]["bias"] < 1e-10 and joint[0]["bias"] > 0.05  # exact at the diameter
    sampled = [r for r in data["gradients"] if r["sampled"] is not None]
    assert {r["features"] for r in sampled} == {"pairwise-t"} and sampled[0]["episodes"] == 64
    ok = {(r["features"], r["kappa"]): r for r in data["gradients"]}
    rec = data["recommended"]["line3"]
    chosen = ok[(rec["features"], rec["kappa"])]
    assert chosen["bias"] < 0.05
    cheaper = [r for r in data["gradients"] if r["bias"] is not None and r["bias"] < 0.05
               and r["num_features"] < chosen["num_features"]]
    assert all(any(o["bias"] >= 0.05 for o in data["gradients"]
                   if (o["features"], o["kappa"]) == (r["features"], r["kappa"]))
               for r in cheaper)
    # κ = 0 … 2 of local at B = 16, pairwise-t at 16 and at 8 with each Gram estimate, and
    # κ = 1, 2 at 8 with each critic shrink and the split Gram.
    assert len(data["training"]) == 3 * 4 + 2 * 3 and all(len(r["distance"]) == 2
                                                          for r in data["training"])
    assert {(r["batch_size"], r["gram"], r["shrink"]) for r in data["training"]} == {
        (16, "batch", "off"), (8, "batch", "off"), (8, "split", "off"), (8, "split", "ridge"),
        (8, "split", "contrast"), (8, "split", "blend")}
    assert {r["kappa"] for r in data["training"] if r["shrink"] != "off"} == {1, 2}
    for r in data["training"]:  # the line epidemic has no reference front: HV only
        assert r["front_gap"] is None and r["front_margin"] is None
        assert all(h >= 0 for h in r["hypervolume"])
    text = report.read_text()
    assert "## line3" in text and "quick mode: not converged" in text


# ---- the hashed joint table --------------------------------------------------------------
def _hashed_index_by_hand(env, fmap, states, t, actions):
    """Knuth's multiplicative hash of each neighbourhood's mixed-radix code, one agent and
    one sample at a time, with Python integers."""
    spec, bits = env.spec, fmap.hash_bits
    nbh = spec.graph.neighbourhoods(fmap.kappa)
    out = np.zeros(states.shape, np.int64)
    for b in range(states.shape[0]):
        for i in range(spec.n):
            members = [int(j) for j, m in zip(nbh.index[i], nbh.mask[i], strict=True) if m]
            code, radix = 0, 1
            for j in members:
                code += int(states[b, j]) * radix
                radix *= int(spec.state_counts[j])
            bucket = ((code % 2**32) * 2654435761 % 2**32) >> (32 - bits)
            width = 2**bits * spec.num_actions
            out[b, i] = bucket * spec.num_actions + int(actions[b, i]) + t * width
    return out


def test_hashed_index_is_the_hash_of_the_mixed_radix_code():
    import jax.numpy as jnp

    env = netmorl.make("epidemic-v0", n=30)  # κ = 15: 2^30 joint states per agent
    fmap = features.make_feature_map(env.spec, 15, "hashed-t", True, hash_bits=10)
    rng = np.random.default_rng(0)
    states = rng.integers(0, 2, size=(4, 30))
    actions = rng.integers(0, env.spec.num_actions, size=(4, 30))
    got = np.asarray(features.feature_indices(fmap, jnp.asarray(states, jnp.int32), 3,
                                              jnp.asarray(actions, jnp.int32)))[..., 0]
    np.testing.assert_array_equal(got, _hashed_index_by_hand(env, fmap, states, 3, actions))
    # Memory is 2^b · A · H per agent, where the joint table would need 2^30 · A · H.
    assert fmap.num_features == 2**10 * env.spec.num_actions * env.spec.horizon
    with pytest.raises(ValueError, match="joint features for kappa=15"):
        features.make_feature_map(env.spec, 15, "joint-t", True)
    with pytest.raises(ValueError, match="hash_bits must be an integer in 1 … 24, got 25"):
        features.make_feature_map(env.spec, 1, "hashed", hash_bits=25)


def test_hashed_table_is_the_joint_table_without_collisions_and_exact_at_the_diameter():
    """On a line epidemic of 5 the joint-t bias falls with κ to 0 at the diameter; the hashed
    table with 2^8 buckets (more than the 32 joint states) gives the same numbers, with 2^4
    its collisions leave a bias that no κ removes."""
    env = netmorl.make("epidemic-v0", n=5, topology="line")
    spec = env.spec
    theta = 0.5 * np.random.default_rng(0).normal(size=(spec.n, spec.num_states,
                                                        spec.num_actions))
    model = tr.enumerate_model(env)
    reference = exact.gradients(env, theta)

    def bias(name, kappa, bits):
        values = tr.critic_fixed_point(env, theta, kappa, name, model=model, hash_bits=bits)
        return float(tr.relative_error(tr.projected_gradients(env, theta, values, model=model),
                                       reference).max())

    diameter = spec.graph.diameter()
    hashed = [bias("hashed-t", k, 8) for k in range(diameter + 1)]
    joint = [bias("joint-t", k, 8) for k in range(diameter + 1)]
    np.testing.assert_allclose(hashed, joint, rtol=1e-8, atol=1e-12)
    assert all(a > b for a, b in zip(hashed, hashed[1:], strict=False))  # falls with κ
    assert hashed[-1] < 1e-10 and hashed[0] > 0.2
    assert bias("hashed-t", diameter, 4) > 0.05  # 16 buckets for 32 states: collisions


@pytest.mark.slow
def test_sampled_hashed_gradient_is_within_five_percent_at_the_diameter():
    """With 32768 episodes the sampled GT-MOAC gradient of the hashed-t critic at κ = the
    diameter is within 5 % of the exact gradient (it has no bias there; the rest is noise)."""
    env = netmorl.make("epidemic-v0", n=5, topology="line")
    spec = env.spec
    theta = np.zeros((spec.n, spec.num_states, spec.num_actions))
    cfg = gtmoac.preset("plain", kappa=spec.graph.diameter(), features="hashed-t",
                        hash_bits=8)
    est = gtmoac.estimate_gradients(jax.random.key(1), env, cfg, theta, 32768)
    assert float(tr.relative_error(est, exact.gradients(env, theta)).max()) < 0.05


def _slow_truncated_ascent(env, reward_hop, iterations, momentum):
    """The loop of truncated_ascent written out: truncated_gradients and DAQP's weights."""
    from netmorl.mo import min_norm_weights_np

    spec = env.spec
    theta = np.zeros((spec.n, spec.num_states, spec.num_actions))
    lam = np.full(spec.num_objectives, 1.0 / spec.num_objectives)
    for _ in range(iterations):
        grads = tr.truncated_gradients(env, theta, reward_hop)
        flat = grads.reshape(grads.shape[0], -1)
        lam = (1.0 - momentum) * lam + momentum * min_norm_weights_np(flat @ flat.T)
        theta = theta + 2.0 * spec.n * np.einsum("m,misa->isa", lam, grads)
    return theta


@pytest.mark.parametrize("reward_hop,momentum", [(0, 0.1), (1, 1.0)])
def test_truncated_ascent_is_the_written_out_loop(tiny_robots, reward_hop, momentum):
    got = tr.truncated_ascent(tiny_robots, reward_hop, 4, lambda_momentum=momentum)
    want = _slow_truncated_ascent(tiny_robots, reward_hop, 4, momentum)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert np.abs(got).max() > 1e-3  # it moved


def test_truncated_ascent_at_the_diameter_is_exact_central_mgda(tiny_robots):
    from netmorl.algos import central

    env = tiny_robots
    state, _ = central.train(jax.random.key(0), env, central.PRESETS["default"], 5)
    got = tr.truncated_ascent(env, env.spec.graph.diameter(), 5, lambda_momentum=1.0)
    np.testing.assert_allclose(got, np.asarray(state.theta), atol=1e-10)


@pytest.mark.parametrize("kwargs,match", [({"iterations": 0}, "iterations"),
                                          ({"lambda_momentum": 0.0}, "lambda_momentum")])
def test_truncated_ascent_rejects_bad_input(tiny_robots, kwargs, match):
    args = {"iterations": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        tr.truncated_ascent(tiny_robots, 1, args.pop("iterations"), **args)
