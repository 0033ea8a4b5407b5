"""Agent-steps per second of one neural GT-MOAC training iteration on ``cacc-v0``, and of
MOMAland's MOMAPPO on the same environment's PettingZoo view, in the same run.

Neural GT-MOAC (each preset of ``--preset``, by default ``default``: κ = 1, central λ, 8
critic passes, hidden width 64; ``fast``: 2 critic passes, width 32; the time step as
``t/H``) trains on catch-up platoons of ``n`` vehicles, ``H`` steps, ``B``
episodes per iteration (:func:`batch_for`: ``B·H·n`` stays near :data:`STEPS_PER_ITERATION`
at large n, the horizon shortened where one episode alone would pass it:
:func:`horizon_for`); an iteration is rollout + critic passes + actor step, compiled as one loop of
``CHUNK`` iterations (:meth:`netmorl.algos.runner.Compiled.chunk`, what ``netmorl train``
runs). The median over repeats of a chunk's seconds, divided by its agent-steps, is reported
(compilation excluded: the first chunk is not timed), and beside it the median of its process
CPU seconds (``time.process_time``, every thread's work): on a machine shared with other
programs the wall time grows with their load, the CPU time much less; on 2 idle cores the
agent-steps/s would lie between the agent-steps per CPU-second and twice that.

MOMAPPO is MOMAland's own ``train`` (``discrete_momappo``, the ``peers`` extra, netmorl's
defaults of :class:`netmorl.algos.momappo.Config`, linear scalarization with the paper's
weights) on ``env.parallel_env()`` of the 8-vehicle platoon: its rollout steps the view in
Python, one jitted call per step. A run of ``2 + k`` updates is timed update by update (its
critic calls mark where each starts); the first two updates (compilation) are left out and the
median of the other ``k`` update times over ``steps_per_update · n`` agent-steps is its cost
per agent-step (over every repeat's updates), its CPU time likewise. ``targets`` in the JSON
says, per preset, whether the speed targets are met (:func:`targets`).

    python -m benchmarks.neural_throughput --json benchmarks/results/neural-throughput.json
    python -m benchmarks.neural_throughput --quick          # n = 8, 100 only, fewer repeats
    python -m benchmarks.neural_throughput --devices 2      # and the largest n on 2 devices
    python -m benchmarks.neural_throughput --preset default,fast  # rows of both presets
    python -m benchmarks.neural_throughput --table benchmarks/results/neural-throughput.json

``--devices N`` also trains the largest n with its agents split over 2, 4, … up to N devices
(``netmorl train --devices``: :func:`netmorl.algos.sharding.compile_sharded`), the counts
that divide n; each row says its device count.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl.algos import neural
from netmorl.algos.sharding import check_devices, compile_sharded

AGENTS = (8, 100, 10_000)
QUICK_AGENTS = (8, 100)
HORIZON = 100
#: Agent-steps per iteration the sizes aim at (an iteration costs ~8·10^5 floating-point
#: operations per agent-step: 8 critic passes of a 64-wide critic, 4 objectives; counted in
#: docs/neural.md, Speed).
STEPS_PER_ITERATION = 2**14
MIN_HORIZON = 5
CHUNK = 2
PAPER_WEIGHTS = (1.0, 1.0, 0.1, 5.0)


def critic_macs(hidden: int, obs_dim: int, others: int, kappa: int, time_width: int,
                objectives: int, actions: int) -> int:
    """Multiply-adds of one critic evaluation for one agent (the weight products of (N.2),
    (N.3)): ``ψ`` d·h, ``ϕ`` over the K−1 padded others (K−1)(d+κ+1)·h, ``ρ`` h², the joint
    layer (2h+T)·h, the heads h·M·A."""
    h = hidden
    return (obs_dim * h + others * (obs_dim + kappa + 1) * h + h * h
            + (2 * h + time_width) * h + h * objectives * actions)


def actor_macs(hidden: int, obs_dim: int, actions: int) -> int:
    """Multiply-adds of one actor evaluation for one agent: d·h + h² + h·A."""
    return obs_dim * hidden + hidden * hidden + hidden * actions


def flops_per_agent_step(cfg: neural.Config, obs_dim: int, others: int, objectives: int,
                         actions: int) -> int:
    """Floating-point operations (2 per multiply-add) of one agent-step of an iteration
    (discrete actions, τ(t) = t/H): ``critic_passes`` passes of 3 critic evaluations each
    (forward and backward), 2 evaluations outside them (the targets' values, the
    advantages); the actor's forward in the rollout and for π, and the Jacobian of (N.6):
    a forward and M backward passes of 2 evaluations each."""
    c = critic_macs(cfg.hidden, obs_dim, others, cfg.kappa, 1, objectives, actions)
    a = actor_macs(cfg.hidden, obs_dim, actions)
    return 2 * ((3 * cfg.critic_passes + 2) * c + (3 + 2 * objectives) * a)


def batch_for(n: int, horizon: int = HORIZON) -> int:
    """Episodes per iteration: 16, fewer where ``16·H·n`` would pass
    :data:`STEPS_PER_ITERATION` (at least 1)."""
    return int(max(1, min(16, STEPS_PER_ITERATION // (horizon * n))))


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def horizon_for(n: int) -> int:
    """:data:`HORIZON`, shortened (to no less than :data:`MIN_HORIZON`) where one episode of
    ``n`` vehicles would pass :data:`STEPS_PER_ITERATION`."""
    return int(max(MIN_HORIZON, min(HORIZON, STEPS_PER_ITERATION // n)))


def neural_rate(n: int, repeats: int, horizon: int | None = None,
                devices: int = 1, preset: str = "default") -> dict[str, Any]:
    """Neural GT-MOAC (``preset``) at ``n`` vehicles, the agents split over ``devices``
    devices: median agent-steps/s over ``repeats`` chunks."""
    horizon = horizon_for(n) if horizon is None else horizon
    env = netmorl.make("cacc-v0", n=n, horizon=horizon)
    batch = batch_for(n, horizon)
    cfg = neural.preset(preset, batch_size=batch, time_input="fraction")
    spec = env.observed_spec
    flops = flops_per_agent_step(cfg, spec.obs_dim, neural.make_tables(spec, cfg).others.shape[1],
                                 spec.num_objectives, spec.action_space.size)
    compiled = compile_sharded(neural.ALGORITHM, env, cfg, devices)
    init_key, loop_key = jax.random.split(jax.random.key(0))
    state = compiled.own(compiled.init(init_key))
    started = time.perf_counter()
    state, _ = compiled.chunk(state, loop_key, 0, CHUNK, CHUNK)
    jax.block_until_ready(state)
    first_s = time.perf_counter() - started
    seconds, cpu_seconds = [], []
    for r in range(repeats):
        started, cpu_started = time.perf_counter(), time.process_time()
        state, _ = compiled.chunk(state, loop_key, CHUNK * (r + 1), CHUNK, CHUNK)
        jax.block_until_ready(state)
        seconds.append(time.perf_counter() - started)
        cpu_seconds.append(time.process_time() - cpu_started)
    steps = CHUNK * batch * horizon * n
    median = statistics.median(seconds)
    return {"preset": preset, "hidden": cfg.hidden, "critic_passes": cfg.critic_passes,
            "fusion_emitters": cfg.fusion_emitters, "n": n, "devices": devices,
            "horizon": horizon, "batch_size": batch, "agent_steps_per_chunk": steps,
            "chunk_iterations": CHUNK, "seconds": seconds, "cpu_seconds": cpu_seconds,
            "first_chunk_s": first_s, "agent_steps_per_s": steps / median,
            "agent_steps_per_cpu_s": steps / statistics.median(cpu_seconds),
            "ns_per_agent_step": 1e9 * median / steps,
            "flops_per_agent_step": flops, "gflops_per_s": flops * steps / median / 1e9}


def momappo_rate(repeats: int, extra_updates: int, n: int = 8,
                 horizon: int = HORIZON) -> dict[str, Any]:
    """MOMAland's MOMAPPO on the PettingZoo view of ``cacc-v0``: median seconds per
    agent-step of ``extra_updates`` updates (module docstring); an ``error`` field instead
    where the ``peers`` extra is missing or MOMAPPO fails on the view."""
    try:
        from netmorl.algos import momappo as adapter
        from netmorl.algos.momappo_bridge import load_momappo, momappo_globals
        momappo = load_momappo()
    except (ImportError, ValueError) as err:
        return {"n": n, "error": " ".join(str(err).split())}
    env = netmorl.make("cacc-v0", n=n, horizon=horizon)
    cfg = adapter.Config()
    weights = np.asarray(PAPER_WEIGHTS) / np.sum(PAPER_WEIGHTS)

    def run(updates: int, seed: int) -> list[float]:
        """Seconds of each update after the first (which compiles)."""
        actor = momappo.Actor(4, net_arch=list(cfg.actor_net_arch), activation=cfg.activation)
        critic = momappo.Critic(net_arch=list(cfg.critic_net_arch), activation=cfg.activation)
        args = adapter.momappo_arguments(env, cfg, updates, seed)
        view = env.parallel_env()
        # MOMAland's loop calls the critic once per step and once more per update: every
        # (steps_per_update + 1)-th call starts an update (momappo.train_loop reads it so).
        boundaries: list[float] = []
        calls = [0]

        def on_value_call(params: Any) -> None:
            if calls[0] % (cfg.steps_per_update + 1) == 0:
                boundaries.append(time.perf_counter())
                cpu_boundaries.append(time.process_time())
            calls[0] += 1

        with momappo_globals(momappo, args, view, actor, critic, lambda p: None,
                             on_value_call):
            out = momappo.train(args, view, weights, jax.random.key(seed))
        jax.block_until_ready(out["runner_state"][0])
        cpu_diffs.extend(np.diff(cpu_boundaries[1:]) / (cfg.steps_per_update * n))
        return list(np.diff(boundaries[1:]))

    cpu_boundaries: list[float] = []
    cpu_diffs: list[float] = []
    try:
        diffs = []
        for r in range(repeats):
            cpu_boundaries.clear()
            diffs += [float(s) / (cfg.steps_per_update * n) for s in run(2 + extra_updates, r)]
    except Exception as err:  # noqa: BLE001 - a peer library's failure is a result here
        return {"n": n, "error": f"{type(err).__name__}: {' '.join(str(err).split())}"}
    median = statistics.median(diffs)
    return {"n": n, "horizon": horizon, "steps_per_update": cfg.steps_per_update,
            "extra_updates": extra_updates, "seconds_per_agent_step": diffs,
            "cpu_seconds_per_agent_step": [float(v) for v in cpu_diffs],
            "agent_steps_per_s": float(1.0 / median), "ns_per_agent_step": float(1e9 * median),
            "agent_steps_per_cpu_s": float(1.0 / statistics.median(cpu_diffs))}


def split_counts(n: int, devices: int) -> list[int]:
    """The device counts above 1 that the largest n is also measured on: 2, 4, … below
    ``devices``, and ``devices``, those that divide ``n``."""
    counts = [2]
    while counts[-1] * 2 < devices:
        counts.append(counts[-1] * 2)
    return [c for c in sorted({*counts, devices}) if 1 < c <= devices and n % c == 0]


def check_presets(text: str) -> tuple[str, ...]:
    """``"default,fast"`` → ``("default", "fast")``; a name that is not a key of
    :data:`netmorl.algos.neural.PRESETS`, or one given twice, refused."""
    names = tuple(part.strip() for part in text.split(","))
    for name in names:
        if name not in neural.PRESETS:
            raise ValueError(f"--preset {name!r} is not a neural GT-MOAC preset; choose from "
                             f"{', '.join(sorted(neural.PRESETS))}")
    if len(set(names)) != len(names):
        raise ValueError(f"--preset {text!r} names a preset twice")
    return names


def speedups(rows: list[dict[str, Any]], peer: dict[str, Any]) -> dict[str, float]:
    """``{preset: agent-steps/s at n = 8 on one device / MOMAPPO's}`` (empty where MOMAPPO
    was not measured)."""
    if "agent_steps_per_s" not in peer:
        return {}
    return {r["preset"]: float(r["agent_steps_per_s"] / peer["agent_steps_per_s"])
            for r in rows if r["n"] == 8 and r["devices"] == 1}


def run_benchmark(agents: tuple[int, ...], repeats: int, momappo_repeats: int,
                  extra_updates: int, devices: int = 1,
                  presets: tuple[str, ...] = ("default",)) -> dict[str, Any]:
    """Every measurement, with the machine's description: each preset at each n (with
    ``devices`` > 1 also the largest n split over :func:`split_counts` devices), then
    MOMAPPO."""
    import os

    load_before = list(os.getloadavg())
    rows = []
    for name in presets:
        rows += [neural_rate(n, repeats, preset=name) for n in agents]
        rows += [neural_rate(max(agents), repeats, devices=c, preset=name)
                 for c in split_counts(max(agents), devices)]
    peer = momappo_rate(momappo_repeats, extra_updates)
    report: dict[str, Any] = {
        "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
        "load_average": load_before, "load_average_after": list(os.getloadavg()),
        "jax_backend": jax.default_backend(), "jax_version": jax.__version__,
        "neural": rows, "momappo": peer,
    }
    ratios = speedups(rows, peer)
    if ratios:
        report["speedups_vs_momappo_n8"] = ratios
    if "default" in ratios:
        report["speedup_vs_momappo_n8"] = ratios["default"]
    report["targets"] = targets(rows, ratios)
    return report


#: The speed targets (docs/neural.md, Speed): agent-steps/s per MOMAPPO's at n = 8, and
#: agent-steps/s at n = 100 on one device.
SPEEDUP_TARGET = 100.0
RATE_TARGET_N100 = 2e5


def targets(rows: list[dict[str, Any]], ratios: dict[str, float]) -> dict[str, Any]:
    """``{preset: {"speedup_vs_momappo_n8": {value, target, met}, "agent_steps_per_s_n100":
    ...}}`` for each preset with the measurement (a target whose row is missing left out)."""
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r["preset"] for r in rows):
        entry: dict[str, Any] = {}
        if name in ratios:
            entry["speedup_vs_momappo_n8"] = {"value": ratios[name], "target": SPEEDUP_TARGET,
                                              "met": bool(ratios[name] >= SPEEDUP_TARGET)}
        at_100 = [r for r in rows if r["preset"] == name and r["n"] == 100
                  and r["devices"] == 1]
        if at_100:
            rate = float(at_100[0]["agent_steps_per_s"])
            entry["agent_steps_per_s_n100"] = {"value": rate, "target": RATE_TARGET_N100,
                                               "met": bool(rate >= RATE_TARGET_N100)}
        out[name] = entry
    return out


def print_report(report: dict[str, Any]) -> None:
    print(f"CPU: {report['cpu_model']} ({report['cpu_count']} cores seen, load average "
          f"{', '.join(f'{v:.1f}' for v in report['load_average'])} before, "
          f"{', '.join(f'{v:.1f}' for v in report.get('load_average_after', []))} after), JAX "
          f"{report['jax_version']} on {report['jax_backend']}")
    print(f"{'learner':<16}{'preset':<9}{'n':>7}{'dev':>4}{'B':>4}{'H':>5}"
          f"{'agent-steps/s':>16}{'ns/agent-step':>15}")
    for r in report["neural"]:
        print(f"{'neural GT-MOAC':<16}{r.get('preset', 'default'):<9}{r['n']:>7}"
              f"{r.get('devices', 1):>4}{r['batch_size']:>4}{r['horizon']:>5}"
              f"{r['agent_steps_per_s']:>16.4g}{r['ns_per_agent_step']:>15.4g}")
    peer = report["momappo"]
    if "error" in peer:
        print(f"MOMAPPO: not measured ({peer['error']})")
    else:
        print(f"{'MOMAPPO':<16}{'-':<9}{peer['n']:>7}{'1':>4}{'1':>4}{peer['horizon']:>5}"
              f"{peer['agent_steps_per_s']:>16.4g}{peer['ns_per_agent_step']:>15.4g}")
    for name, ratio in report.get("speedups_vs_momappo_n8", {}).items():
        print(f"neural GT-MOAC ({name}) / MOMAPPO per agent-step at n = 8: {ratio:.3g}x")


def _cpu_rate(row: dict[str, Any]) -> str:
    rate = row.get("agent_steps_per_cpu_s")
    return "-" if rate is None else f"{rate:.3g}"


def table(report: dict[str, Any]) -> str:
    """The markdown table of docs/neural.md (Speed) of a written report: a row per
    measurement, each one-device n = 8 row with its ratio to MOMAPPO's agent-steps/s."""
    ratios = report.get("speedups_vs_momappo_n8", {})
    lines = ["| learner | preset | n | devices | B | H | agent-steps/s | µs per agent-step "
             "| agent-steps per CPU-second | flops per agent-step | GFlop/s "
             "| × MOMAPPO per agent-step |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in report["neural"]:
        name = r.get("preset", "default")
        ratio = ratios.get(name) if r["n"] == 8 and r.get("devices", 1) == 1 else None
        lines.append(f"| neural GT-MOAC | {name} | {r['n']:,} | {r.get('devices', 1)} | "
                     f"{r['batch_size']} | {r['horizon']} | {r['agent_steps_per_s']:.3g} | "
                     f"{r['ns_per_agent_step'] / 1e3:.3g} | {_cpu_rate(r)} | "
                     f"{r['flops_per_agent_step']:.3g} | "
                     f"{r['gflops_per_s']:.3g} | {'' if ratio is None else f'{ratio:.3g}'} |")
    peer = report["momappo"]
    if "agent_steps_per_s" in peer:
        lines.append(f"| MOMAPPO | - | {peer['n']} | 1 | 1 | {peer['horizon']} | "
                     f"{peer['agent_steps_per_s']:.3g} | {peer['ns_per_agent_step'] / 1e3:.3g}"
                     f" | {_cpu_rate(peer)} | - | - | 1 |")
    goals = report.get("targets", {})
    if goals:
        lines += ["", "| preset | × MOMAPPO per agent-step at n = 8 (target ≥ 100) "
                  "| agent-steps/s at n = 100 (target ≥ 2·10⁵) |", "|---|---:|---:|"]
        for name, entry in goals.items():
            cells = []
            for key, digits in (("speedup_vs_momappo_n8", ".3g"),
                                ("agent_steps_per_s_n100", ".3g")):
                goal = entry.get(key)
                cells.append("-" if goal is None else
                             f"{goal['value']:{digits}} ({'met' if goal['met'] else 'not met'}:"
                             f" {goal['value'] / goal['target']:.2f} of the target)")
            lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="n = 8, 100; 3 repeats")
    parser.add_argument("--agents", default=None, help="comma-separated n (default 8,100,10000)")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--devices", type=int, default=1,
                        help="also the largest n split over 2, 4, ... up to N devices")
    parser.add_argument("--preset", default="default",
                        help="comma-separated neural GT-MOAC presets, each measured at every "
                             "n (default: default)")
    parser.add_argument("--table", type=Path, default=None,
                        help="instead: print the docs table of this written JSON")
    args = parser.parse_args(argv)
    if args.table is not None:
        print(table(json.loads(args.table.read_text())))
        return
    agents = tuple(int(a) for a in args.agents.split(",")) if args.agents else (
        QUICK_AGENTS if args.quick else AGENTS)
    if any(a < 1 for a in agents):
        parser.error(f"--agents must be positive, got {args.agents}")
    repeats = args.repeats or (3 if args.quick else 5)
    try:
        devices = check_devices(args.devices)
        presets = check_presets(args.preset)
    except ValueError as err:
        parser.error(str(err))
    report = run_benchmark(agents, repeats, 1 if args.quick else 3, 2 if args.quick else 4,
                           devices=devices, presets=presets)
    print_report(report)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
