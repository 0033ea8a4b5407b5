"""Neural GT-MOAC's split-batch Gram (N.7s) and entropy bonus (N.8e), each against its
formula written out here (docs/neural.md)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from test_neural import random_rollout as neural_rollout

from netmorl import graphs
from netmorl.algos import neural
from netmorl.algos import neural_nets as nets
from netmorl.envs.observed import ActionSpace, ObservedSpec, Rollout
from netmorl.mo import min_norm_weights


def spec_of(n: int = 4) -> ObservedSpec:
    return ObservedSpec(n=n, graph=graphs.line(n), objectives=("a", "b"), horizon=4,
                        gamma=np.array([0.9, 1.0]), obs_dim=3,
                        action_space=ActionSpace.discrete(2))


def random_rollout(spec: ObservedSpec, batch: int, key: jax.Array) -> Rollout:
    """test_neural's random rollout with agents alive at 80 % of the steps."""
    return neural_rollout(spec, batch, key, alive=0.8)


def log_policy(pieces, flat, unravel, obs, n):
    return jnp.log(jax.nn.softmax(nets.apply(pieces.actor, unravel(flat), obs, jnp.arange(n))))


def objective_gradients(pieces, state, after, batch, spec, episodes):
    """``[M, P]`` (N.6) over the episodes ``episodes`` of the batch (their mean), under the
    refitted critic, one objective at a time."""
    horizon, n = spec.horizon, spec.n
    obs = batch.obs[:-1]
    t = jnp.broadcast_to(jnp.arange(horizon)[:, None, None], obs.shape[:-1])
    own, others, hops, mask = neural.critic_inputs(pieces.tables, obs)
    q = nets.apply(pieces.critic, after.critic, own, others, hops, mask,
                   nets.time_code(t, horizon, "one-hot"), jnp.arange(n))
    probs = jax.nn.softmax(nets.apply(pieces.actor, state.actor, obs, jnp.arange(n)), -1)
    advantage = nets.at_action(q, batch.actions) - jnp.einsum("...nma,...na->...nm", q, probs)
    flat, unravel = ravel_pytree(state.actor)
    taken = jax.nn.one_hot(batch.actions, spec.action_space.size)
    rows = []
    for m, gamma in enumerate(spec.gamma):
        coef = advantage[..., m] * gamma ** jnp.arange(horizon)[:, None, None] * batch.alive
        rows.append(jax.grad(lambda f, c=coef: jnp.sum(
            (log_policy(pieces, f, unravel, obs, n) * taken * c[..., None])[:, episodes])
            / len(episodes))(flat))
    return np.stack(rows)


def psd_cross_gram(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Π_PSD(½ (A Bᵀ + B Aᵀ))`` by an eigendecomposition in float64."""
    cross = a.astype(np.float64) @ b.astype(np.float64).T
    values, vectors = np.linalg.eigh(0.5 * (cross + cross.T))
    return (vectors * np.maximum(values, 0.0)) @ vectors.T


def test_split_gram_weights_the_halves_and_steps_along_the_whole_batch():
    # (N.7s): λ' = (1 − η) λ + η minnorm(Π_PSD(½(F_A F_Bᵀ + F_B F_Aᵀ))), F_A and F_B the
    # gradients of episodes 0…2 and 3…5; the plain step is lr · Σ_m λ'_m g^m of all 7.
    spec = spec_of()
    cfg = neural.preset("default", batch_size=7, critic_passes=8, critic_lr=0.05, hidden=8,
                        gram="split",
                        actor_optimizer="sgd", actor_lr=0.5, max_grad_norm=1e6,
                        lambda_momentum=0.6)
    pieces = neural.learner(spec, cfg)
    state = pieces.init(jax.random.key(0))
    state = state._replace(lam=jnp.broadcast_to(jnp.array([0.2, 0.8]), state.lam.shape))
    batch = random_rollout(spec, cfg.batch_size, jax.random.key(3))
    # Conflicting objectives (b ≈ −a), so that the min-norm weights are inside the simplex.
    rewards = batch.rewards
    batch = batch._replace(rewards=jnp.stack([rewards[..., 0],
                                              0.5 * rewards[..., 1] - rewards[..., 0]], -1))
    after, _ = jax.jit(pieces.learn)(state, batch, jax.random.key(2))
    half_a = objective_gradients(pieces, state, after, batch, spec, [0, 1, 2])
    half_b = objective_gradients(pieces, state, after, batch, spec, [3, 4, 5])
    whole = objective_gradients(pieces, state, after, batch, spec, list(range(7)))
    gram = psd_cross_gram(half_a, half_b)
    lam = 0.4 * np.array([0.2, 0.8]) + 0.6 * np.asarray(min_norm_weights(jnp.asarray(gram)))
    np.testing.assert_allclose(after.lam, np.broadcast_to(lam, (spec.n, 2)), rtol=1e-4,
                               atol=1e-6)
    moved = ravel_pytree(after.actor)[0] - ravel_pytree(state.actor)[0]
    np.testing.assert_allclose(moved, 0.5 * (lam @ whole), rtol=2e-4, atol=1e-7)
    # The batch Gram gives other weights on the same data (the check is informative).
    plain = neural.learner(spec, neural.preset("default", **{
        **{f: getattr(cfg, f) for f in ("batch_size", "critic_passes", "critic_lr", "hidden",
                                        "actor_optimizer", "actor_lr", "max_grad_norm",
                                        "lambda_momentum")}}))
    other, _ = jax.jit(plain.learn)(state, batch, jax.random.key(2))
    assert float(jnp.max(jnp.abs(other.lam - after.lam))) > 1e-3
    assert 0.01 < float(after.lam[0, 0]) - 0.4 * 0.2 < 0.59  # λ̂ inside the simplex


def test_entropy_bonus_adds_beta_times_the_gradient_of_the_batch_entropy():
    # (N.8e): θ' − θ = lr (Σ_m λ_m g^m + β ρ^t ∇_θ H̄), H̄ = (1/(Bn)) Σ alive · H(π), at the
    # iteration t = 3.
    spec = spec_of()
    beta, rho, lr = 0.3, 0.5, 0.5
    cfg = neural.preset("default", batch_size=3, critic_passes=1, hidden=8,
                        actor_optimizer="sgd", actor_lr=lr, max_grad_norm=1e6,
                        lambda_mode="fixed", preference=(1.0, 3.0), entropy_coef=beta,
                        entropy_decay=rho)
    pieces = neural.learner(spec, cfg)
    state = pieces.init(jax.random.key(0))._replace(step=jnp.asarray(3, jnp.int32))
    # A non-uniform first policy: at θ = 0's uniform policy ∇H̄ = 0 and the check says nothing.
    state = state._replace(actor=jax.tree_util.tree_map(
        lambda x: x + 0.5 * jax.random.normal(jax.random.key(7), x.shape), state.actor))
    batch = random_rollout(spec, cfg.batch_size, jax.random.key(1))
    after, _ = jax.jit(pieces.learn)(state, batch, jax.random.key(2))
    flat, unravel = ravel_pytree(state.actor)
    obs = batch.obs[:-1]

    def entropy(f):
        log_p = log_policy(pieces, f, unravel, obs, spec.n)
        per_agent = -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)  # [H, B, n]
        return jnp.sum(per_agent * batch.alive) / (cfg.batch_size * spec.n)

    bonus = np.asarray(jax.grad(entropy)(flat))
    assert np.linalg.norm(bonus) > 1e-3
    grads = objective_gradients(pieces, state, after, batch, spec, [0, 1, 2])
    moved = ravel_pytree(after.actor)[0] - flat
    np.testing.assert_allclose(moved, lr * (np.array([0.25, 0.75]) @ grads + beta * rho**3 * bonus),
                               rtol=2e-4, atol=1e-6)


@pytest.mark.parametrize(("field", "value"), [("entropy_coef", -0.1),
                                              ("entropy_coef", float("inf")),
                                              ("entropy_decay", 0.0), ("entropy_decay", 1.5),
                                              ("gram", "halves")])
def test_bad_option_values_raise_one_line_errors_naming_them(field, value):
    with pytest.raises(ValueError) as err:
        neural.preset("default", **{field: value})
    assert field in str(err.value) and "\n" not in str(err.value)


def test_split_gram_needs_central_weights_and_two_episodes():
    for bad in ({"lambda_mode": "consensus"}, {"batch_size": 1}):
        with pytest.raises(ValueError, match="gram 'split'"):
            neural.preset("default", gram="split", **bad)


def test_trace_mean_entropy_against_closed_forms():
    from benchmarks.neural_exact_trace import mean_entropy

    # Uniform rows have entropy log A; a row with logits (0, log 3) has π = (1/4, 3/4).
    uniform = np.zeros((2, 5, 4))
    assert mean_entropy(uniform) == pytest.approx(np.log(4))
    two = np.zeros((1, 2, 2))
    two[0, 1] = [0.0, np.log(3.0)]
    expected = 0.5 * (np.log(2) - (0.25 * np.log(0.25) + 0.75 * np.log(0.75)))
    assert mean_entropy(two) == pytest.approx(expected, rel=1e-12)
    assert mean_entropy(np.array([[[0.0, 800.0]]])) == pytest.approx(0.0, abs=1e-12)


def test_docs_trace_table_is_generated_from_the_trace_json():
    import json
    from pathlib import Path

    from benchmarks.neural_exact_trace import trace_table

    root = Path(__file__).resolve().parent.parent
    page = (root / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-trace -->\n", 1)[1].split(
        "<!-- /neural-exact-trace -->", 1)[0].strip()
    results = json.loads((root / "benchmarks/results/neural-exact-trace.json").read_text())
    assert block == trace_table(results)


@pytest.mark.parametrize("log_std", [0.0, -1.5])
def test_box_actor_starts_centred_with_scale_exp_init_log_std(log_std):
    # (N.0g): μ_θ ≡ 0 and ℓ = ℓ_0 at the start, so the draws are N(0, e^{2ℓ_0} I).
    spec = ObservedSpec(n=3, graph=graphs.line(3), objectives=("a", "b"), horizon=4,
                        gamma=np.array([0.9, 0.9]), obs_dim=5,
                        action_space=ActionSpace.box(np.full(2, -1.0), np.full(2, 1.0)))
    pieces = neural.learner(spec, neural.preset("default", hidden=8, init_log_std=log_std))
    state = pieces.init(jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(state.actor["params"]["log_std"]), [log_std] * 2)
    obs = jax.random.normal(jax.random.key(1), (4000, 3, 5))
    draws = np.asarray(jax.jit(pieces.act)(state.actor, obs, jax.random.key(2)))
    assert draws.shape == (4000, 3, 2)
    sigma = np.exp(log_std)
    # Mean and sd of the 12 000 draws of each entry, within 5 standard errors.
    np.testing.assert_allclose(draws.reshape(-1, 2).mean(0), 0.0,
                               atol=5 * sigma / np.sqrt(12000))
    np.testing.assert_allclose(draws.reshape(-1, 2).std(0), sigma, rtol=5 / np.sqrt(2 * 12000))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "low"])
def test_bad_init_log_std_raises_one_line_error_naming_it(value):
    with pytest.raises(ValueError) as err:
        neural.preset("default", init_log_std=value)
    assert "init_log_std" in str(err.value) and "\n" not in str(err.value)


def test_docs_regulariser_table_is_generated_from_the_benchmark_jsons():
    """docs/neural.md's table of the split Gram and entropy-bonus runs is the benchmark's
    ``variant_table`` of their committed JSONs, beside the preset's row."""
    import json
    from pathlib import Path

    from benchmarks.neural_exact_check import DEFAULT_JSON, REGULARISER_JSONS, variant_table

    page = (Path(__file__).resolve().parent.parent / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-check-regularisers -->\n", 1)[1].split(
        "<!-- /neural-exact-check-regularisers -->", 1)[0].strip()
    variants = [json.loads(path.read_text()) for path in REGULARISER_JSONS]
    for path, variant in zip(REGULARISER_JSONS, variants, strict=True):  # the check's budget
        (row,) = variant["networks"]["5-5-5-3"]["rows"]
        seeds = 20 if path.name.endswith("seeds-20.json") else 10
        assert row["kappa"] == 1 and row["iterations"] == 150 and row["runs"] == seeds
        assert row["within"] == sum(seed["gap"] <= 0.02 for seed in row["seeds"])
    assert block == variant_table(json.loads(DEFAULT_JSON.read_text()), variants)


def test_docs_entropy_trace_table_is_generated_from_its_json():
    import json
    from pathlib import Path

    from benchmarks.neural_exact_trace import trace_table

    root = Path(__file__).resolve().parent.parent
    page = (root / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-trace-entropy -->\n", 1)[1].split(
        "<!-- /neural-exact-trace-entropy -->", 1)[0].strip()
    results = json.loads(
        (root / "benchmarks/results/neural-exact-trace-entropy.json").read_text())
    assert results["overrides"] == {"entropy_coef": 0.03, "entropy_decay": 0.97}
    assert block == trace_table(results)


def test_fusion_emitters_choose_the_runners_compiler_options_and_keep_the_numbers():
    """``fusion_emitters="mlir"`` compiles with XLA's default emitters (no options), ``"auto"``
    with the runner's rule (the LLVM-IR ones on a small CPU program); two iterations under each
    give the same parameters to float32 rounding, from the same seed."""
    import netmorl
    from netmorl.algos import runner

    env = netmorl.make("cacc-v0", n=4, horizon=6)
    auto = neural.preset("default", hidden=8, critic_passes=2, batch_size=2)
    mlir = neural.preset("default", hidden=8, critic_passes=2, batch_size=2,
                         fusion_emitters="mlir")
    assert runner.compiler_options(env, mlir) is None
    if jax.default_backend() == "cpu":
        assert runner.compiler_options(env, auto) == {"xla_cpu_use_fusion_emitters": False}
    assert neural.PRESETS["fast"].fusion_emitters == "mlir"
    with pytest.raises(ValueError, match="fusion_emitters 'llvm'"):
        neural.Config(fusion_emitters="llvm")  # type: ignore[arg-type]
    finals = []
    for cfg in (auto, mlir):
        compiled = runner.Compiled(neural.ALGORITHM, env, cfg)
        state = compiled.init(jax.random.key(0))
        for i in range(2):
            state, _ = compiled.step(state, jax.random.key(i + 1))
        finals.append(ravel_pytree((state.actor, state.critic, state.lam))[0])
    scale = float(jnp.max(jnp.abs(finals[0])))
    assert float(jnp.max(jnp.abs(finals[0] - finals[1]))) <= 1e-5 * scale
    assert not np.array_equal(finals[0], np.zeros_like(finals[0]))


def test_docs_congestion_count_is_that_of_the_committed_runs():
    """docs/neural.md's count of the first form's 5-5-5-3 κ = 1 seeds that are not better than
    θ = 0, and how many of them lose on congestion, from the committed JSONs."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    seen, misses, congestion, energy = set(), 0, 0, 0
    for path in sorted((root / "benchmarks" / "results").glob("neural-exact-check*.json")):
        result = json.loads(path.read_text())["networks"].get("5-5-5-3")
        for row in [] if result is None else result["rows"]:
            key = (row["preset"], json.dumps(row["overrides"], sort_keys=True),
                   row["iterations"], row["runs"])
            if (row["algorithm"], row["kappa"], row["preset"]) != (
                    "neural", 1, "exact-check-slow-critic") or key in seen:
                continue
            seen.add(key)
            for seed in row["seeds"]:
                if not seed["better_than_zero"]:
                    worse = [j <= z for j, z in zip(seed["J"], result["J_zero"], strict=True)]
                    misses, congestion, energy = (misses + 1, congestion + worse[1],
                                                  energy + worse[2])
    page = (root / "docs" / "neural.md").read_text()
    assert (misses, congestion, energy) == (82, 80, 0)
    assert f"worse on congestion in {congestion} of {misses}" in " ".join(page.split())


def test_docs_preset_trace_and_gradient_tables_are_generated_from_their_jsons():
    import json
    from pathlib import Path

    from benchmarks.neural_exact_trace import trace_table
    from benchmarks.neural_gradient_check import table

    root = Path(__file__).resolve().parent.parent
    page = (root / "docs" / "neural.md").read_text()

    def block(name):
        return page.split(f"<!-- {name} -->\n", 1)[1].split(f"<!-- /{name} -->", 1)[0].strip()

    results = root / "benchmarks" / "results"
    trace = json.loads((results / "neural-exact-trace-fitted.json").read_text())
    assert block("neural-exact-trace-fitted") == trace_table(trace)
    gradients = json.loads((results / "neural-gradient-check.json").read_text())
    assert set(gradients["presets"]) == {"exact-check-slow-critic", "exact-check"}
    assert block("neural-gradient-check") == table(gradients)


def test_docs_critic_table_is_generated_from_the_benchmark_jsons():
    import json
    from pathlib import Path

    from benchmarks.neural_exact_check import CRITIC_JSONS, DEFAULT_JSON, variant_table

    page = (Path(__file__).resolve().parent.parent / "docs" / "neural.md").read_text()
    block = page.split("<!-- neural-exact-check-critic -->\n", 1)[1].split(
        "<!-- /neural-exact-check-critic -->", 1)[0].strip()
    variants = [json.loads(path.read_text()) for path in CRITIC_JSONS]
    assert block == variant_table(json.loads(DEFAULT_JSON.read_text()), variants)
