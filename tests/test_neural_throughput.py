"""benchmarks/neural_throughput.py: its batch rule and its arithmetic on a tiny platoon."""

from __future__ import annotations

import statistics

import pytest

from benchmarks import neural_throughput as bench


def test_the_batch_keeps_an_iteration_near_its_agent_step_target():
    assert bench.batch_for(8) == 16 and bench.batch_for(100) == 1
    assert bench.horizon_for(8) == bench.HORIZON and bench.horizon_for(10_000) == bench.MIN_HORIZON
    for n in (8, 20, 100, 1000):
        steps = bench.batch_for(n, bench.horizon_for(n)) * bench.horizon_for(n) * n
        assert steps <= bench.STEPS_PER_ITERATION


@pytest.mark.slow
def test_a_tiny_measurement_reports_its_own_seconds():
    row = bench.neural_rate(3, repeats=3, horizon=5, preset="fast")
    assert (row["preset"], row["hidden"], row["critic_passes"]) == ("fast", 32, 2)
    steps = bench.CHUNK * row["batch_size"] * 5 * 3
    assert row["agent_steps_per_chunk"] == steps and len(row["seconds"]) == 3
    assert row["agent_steps_per_s"] == pytest.approx(steps / statistics.median(row["seconds"]))
    assert row["ns_per_agent_step"] == pytest.approx(1e9 / row["agent_steps_per_s"])
    assert len(row["cpu_seconds"]) == 3 and row["fusion_emitters"] == "mlir"
    assert row["agent_steps_per_cpu_s"] == pytest.approx(
        steps / statistics.median(row["cpu_seconds"]))


def test_targets_say_met_or_not_against_both_thresholds():
    rows = [{"preset": p, "n": n, "devices": d, "agent_steps_per_s": s}
            for p, n, d, s in (("default", 8, 1, 300.0), ("default", 100, 1, 1.5e5),
                               ("fast", 100, 1, 2e5), ("fast", 100, 2, 9e5))]
    goals = bench.targets(rows, {"default": 99.0, "fast": 100.0})
    assert goals["default"]["speedup_vs_momappo_n8"] == {"value": 99.0, "target": 100.0,
                                                         "met": False}
    assert goals["default"]["agent_steps_per_s_n100"]["met"] is False
    assert goals["fast"]["speedup_vs_momappo_n8"]["met"] is True
    assert goals["fast"]["agent_steps_per_s_n100"] == {"value": 2e5, "target": 2e5, "met": True}
    assert bench.targets(rows[:1], {}) == {"default": {}}


def test_split_counts_are_the_doubling_counts_that_divide_n():
    assert bench.split_counts(100, 1) == []
    assert bench.split_counts(100, 2) == [2]
    assert bench.split_counts(100, 8) == [2, 4]  # 8 does not divide 100
    assert bench.split_counts(10_000, 6) == [2, 4]
    assert bench.split_counts(12, 6) == [2, 4, 6]


def test_presets_are_checked_and_each_gets_its_ratio_to_momappo():
    assert bench.check_presets("default, fast") == ("default", "fast")
    for bad, needle in (("default,quick", "'quick'"), ("fast,fast", "twice")):
        with pytest.raises(ValueError, match=needle):
            bench.check_presets(bad)
    rows = [{"preset": p, "n": n, "devices": d, "agent_steps_per_s": s}
            for p, n, d, s in (("default", 8, 1, 300.0), ("default", 100, 1, 900.0),
                               ("fast", 8, 1, 1200.0), ("fast", 8, 2, 5000.0))]
    assert bench.speedups(rows, {"agent_steps_per_s": 3.0}) == {"default": 100.0,
                                                               "fast": 400.0}
    assert bench.speedups(rows, {"error": "no peers"}) == {}


def test_netmorl_bench_neural_runs_this_benchmark(monkeypatch, tmp_path):
    from typer.testing import CliRunner

    from netmorl.cli import app

    calls = []

    def run_benchmark(agents, repeats, momappo_repeats, extra_updates, devices, presets):  # type: ignore[no-untyped-def]
        calls.append((agents, repeats, momappo_repeats, extra_updates, devices, presets))
        return {"cpu_model": "x", "cpu_count": 2, "load_average": [0.0, 0.0, 0.0],
                "jax_backend": "cpu", "jax_version": "0", "neural": [],
                "momappo": {"n": 8, "error": "not run"}}

    monkeypatch.setattr(bench, "run_benchmark", run_benchmark)
    runner = CliRunner()
    out = tmp_path / "n.json"
    result = runner.invoke(app, ["bench", "--neural", "--agents", "8,100", "--repeats", "2",
                                 "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert calls == [((8, 100), 2, 3, 4, 1, ("default",))] and out.is_file()
    assert "MOMAPPO: not measured (not run)" in result.output
    result = runner.invoke(app, ["bench", "--neural", "--agents", "8", "--preset",
                                 "default,fast"])
    assert result.exit_code == 0 and calls[-1] == ((8,), 5, 3, 4, 1, ("default", "fast"))
    for bad, needle in ((["--agents", "0"], "0"), (["--repeats", "0"], "0"),
                        (["--devices", "2"], "--devices 2"), (["--preset", "slow"], "'slow'")):
        result = runner.invoke(app, ["bench", "--neural", *bad])
        lines = result.stderr.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and needle in lines[0], result.stderr
    result = runner.invoke(app, ["bench", "--preset", "fast"])
    assert result.exit_code == 2 and "--neural only" in result.stderr


@pytest.mark.parametrize("preset", ["default", "fast"])
def test_the_flop_count_is_what_xla_counts_for_the_critic_and_the_actor(preset):
    """The closed-form counts against XLA's cost analysis of the compiled critic forward, its
    gradient (one pass) and the actor's Jacobian of (N.6), on a catch-up platoon of 6: within
    10 % (XLA also counts the element-wise operations, the count only the weight products)."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    import netmorl
    from netmorl.algos import neural
    from netmorl.algos import neural_nets as nets

    def xla_flops(fn, *args):
        cost = jax.jit(fn).lower(*args).compile().cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"]

    env = netmorl.make("cacc-v0", n=6, horizon=10)
    spec = env.observed_spec
    cfg = neural.preset(preset, batch_size=1, time_input="fraction")
    pieces = neural.learner(spec, cfg)
    state = pieces.init(jax.random.key(0))
    rows, n, d, m, a = 10, spec.n, spec.obs_dim, spec.num_objectives, spec.action_space.size
    own = jnp.zeros((rows, n, d))
    tab = pieces.tables
    others = jnp.take(own, tab.others, axis=-2)

    def q(params):
        return nets.apply(pieces.critic, params, own, others, tab.hops, tab.others_mask,
                          jnp.zeros((rows, n, 1)), jnp.arange(n), None)

    c = bench.critic_macs(cfg.hidden, d, tab.others.shape[1], cfg.kappa, 1, m, a)
    assert xla_flops(q, state.critic) / (rows * n) == pytest.approx(2 * c, rel=0.1)
    grad = jax.grad(lambda p: jnp.sum(q(p) ** 2))
    assert xla_flops(grad, state.critic) / (rows * n) == pytest.approx(3 * 2 * c, rel=0.1)
    flat, unravel = ravel_pytree(state.actor)

    def surrogate(x):
        return neural.policy_surrogate(pieces.actor, True, unravel(x), own[:, None],
                                       jnp.zeros((rows, 1, n), jnp.int32),
                                       jnp.ones((rows, 1, n, m)))

    actor = bench.actor_macs(cfg.hidden, d, a)
    assert xla_flops(jax.jacrev(surrogate), flat) / (rows * n) == pytest.approx(
        2 * (1 + 2 * m) * actor, rel=0.1)
