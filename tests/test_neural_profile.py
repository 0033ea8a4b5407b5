"""benchmarks/neural_profile.py: its pieces compose to the learner's step, its fused
per-objective gradient equals ``jax.jacrev``'s, and the docs tables of the profile and the
throughput benchmark are generated from their committed JSON."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import netmorl
from benchmarks import neural_profile as prof
from netmorl.algos import neural

ROOT = Path(__file__).resolve().parents[1]


def _start(preset: str, **overrides):
    env = netmorl.make("cacc-v0", n=5, horizon=7)
    cfg = neural.preset(preset, batch_size=3, time_input="fraction", **overrides)
    fns = prof.make_pieces(env, cfg)
    pieces = neural.learner(env.observed_spec, cfg)
    state = pieces.init(jax.random.key(0))
    bound = neural.bind(env, cfg)
    for i in range(2):  # a trained actor and critic, not the zero-output start
        state = bound.apply(bound.tables, state, jax.random.key(10 + i))[0]
    batch = fns["rollout"](state, jax.random.key(1))
    return fns, pieces, state, batch


@pytest.mark.parametrize(("preset", "overrides"), [("fast", {}),
                                                   ("default", {"hidden": 16, "td_lambda": 0.3}),
                                                   ("scalarized", {"hidden": 8})])
def test_the_pieces_compose_to_the_learners_step(preset, overrides):
    fns, pieces, state, batch = _start(preset, **overrides)
    new, args = prof.compose(fns, state, batch)
    ref, _ = pieces.learn(state, batch, jax.random.key(2))
    for got, want in ((new.actor, ref.actor), (new.critic, ref.critic), (new.lam, ref.lam),
                      (new.critic_opt, ref.critic_opt), (new.actor_opt, ref.actor_opt)):
        got_flat, want_flat = ravel_pytree(got)[0], ravel_pytree(want)[0]
        np.testing.assert_allclose(got_flat, want_flat, rtol=1e-5, atol=1e-6)
    assert not np.allclose(ravel_pytree(new.actor)[0], ravel_pytree(state.actor)[0])
    assert set(args) == {*prof.PIECES, "actor_jacobian_fused"} - {"rollout"}


def test_the_fused_objective_gradients_equal_jacrevs_and_finite_differences():
    fns, _, state, batch = _start("fast")
    _, args = prof.compose(fns, state, batch)
    state, obs, actions, coef = args["actor_jacobian"]
    reference = fns["actor_jacobian"](*args["actor_jacobian"])  # [M, P]
    fused = prof.fused_objective_gradients(state.actor, obs, actions, coef)
    assert fused.shape == reference.shape == (coef.shape[-1], reference.shape[1])
    np.testing.assert_allclose(fused, reference, rtol=1e-4,
                               atol=1e-5 * float(jnp.max(jnp.abs(reference))))
    # one coordinate against a central difference of the surrogate, in float64
    with jax.enable_x64(True):
        flat, unravel = ravel_pytree(jax.tree_util.tree_map(
            lambda x: x.astype(jnp.float64), state.actor))
        actor = neural.learner(netmorl.make("cacc-v0", n=5, horizon=7).observed_spec,
                               neural.preset("fast", batch_size=3)).actor
        coord = int(jnp.argmax(jnp.abs(reference[0])))
        step = jnp.zeros_like(flat).at[coord].set(1e-6)

        def surrogate(x):
            return neural.policy_surrogate(actor, True, unravel(x), obs.astype(jnp.float64),
                                           actions, coef.astype(jnp.float64))

        diff = np.asarray((surrogate(flat + step) - surrogate(flat - step)) / 2e-6)
    np.testing.assert_allclose(fused[:, coord], diff, rtol=1e-3,
                               atol=1e-4 * float(np.max(np.abs(diff))))


def test_the_fused_gradient_and_the_pieces_refuse_what_they_do_not_cover():
    env = netmorl.make("cacc-v0", n=4, horizon=5)
    with pytest.raises(ValueError, match="discrete actions"):
        prof.make_pieces(env, neural.preset("default", lambda_mode="consensus"))
    cfg = neural.preset("default", agent_embedding=2, hidden=4)
    params = neural.learner(env.observed_spec, cfg).init(jax.random.key(0)).actor
    with pytest.raises(ValueError, match="agent_embedding"):
        prof.fused_objective_gradients(params, jnp.zeros((2, 1, 4, 5)),
                                       jnp.zeros((2, 1, 4), jnp.int32), jnp.ones((2, 1, 4, 4)))


def _page_block(name: str) -> str:
    text = (ROOT / "docs" / "neural.md").read_text()
    return text.split(f"<!-- {name} -->\n", 1)[1].split(f"<!-- /{name} -->", 1)[0].strip()


def test_docs_profile_table_is_generated_from_the_profile_json():
    report = json.loads((ROOT / "benchmarks/results/neural-profile.json").read_text())
    assert _page_block("neural-profile") == prof.table(report)
    for run in report["runs"]:
        assert sum(run["shares"].values()) == pytest.approx(1.0)
        assert run["pieces_sum_s"] == pytest.approx(
            sum(run["pieces"][p]["median_s"] for p in prof.PIECES))


def test_docs_throughput_table_is_generated_from_the_throughput_json():
    from benchmarks import neural_throughput as bench

    report = json.loads((ROOT / "benchmarks/results/neural-throughput.json").read_text())
    assert _page_block("neural-throughput") == bench.table(report)
