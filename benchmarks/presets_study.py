"""GT-MOAC presets on robot paths, measured with the exact evaluator.

For each network and preset: train from θ = 0, then report the exact Pareto-stationarity at
θ = 0 and at the end (and their ratio, the "fall"), the exact objectives at both ends, the λ
the run settled on (mean over agents, last iteration), the iterations and the wall time.

    python benchmarks/presets_study.py                       # default and paper, 3-3-2 and 5-5-5-3
    python benchmarks/presets_study.py --networks 3-3-2 --presets default --seeds 0 1 2
    python benchmarks/presets_study.py --set batch_size=32 --set actor_lr=1.0   # overrides

``--scale NETWORK`` instead times GT-MOAC iterations on a large network (no exact evaluation:
it is O(n²) there) and reports the peak resident memory of the process, e.g. 100 000 robots:

    python benchmarks/presets_study.py --scale 50000-50000-50000-25000 --iterations 3 \
        --set batch_size=8
"""

from __future__ import annotations

import argparse
import ast
import resource
import time
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl.algos import gtmoac


def run(network: str, preset: str, seed: int, iterations: int, overrides: dict[str, Any],
        eval_every: int) -> dict[str, Any]:
    """One training run; the exact numbers at θ = 0 and at the end."""
    env = netmorl.make("robot-paths-v0", network=network)
    cfg = gtmoac.preset(preset, **overrides)
    started = time.perf_counter()
    _, rows = gtmoac.train(jax.random.key(seed), env, cfg, iterations, eval_every=eval_every)
    wall = time.perf_counter() - started
    first, last = rows[0], rows[-1]
    trace = [(r["iteration"], r["ps_exact"]) for r in rows if "ps_exact" in r]
    return {
        "network": network,
        "preset": preset,
        "seed": seed,
        "iterations": iterations,
        "ps0": first["ps_exact"],
        "ps": last["ps_exact"],
        "fall": first["ps_exact"] / max(last["ps_exact"], 1e-300),
        "J0": np.asarray(first["J_exact"]),
        "J": np.asarray(last["J_exact"]),
        "lambda": np.asarray(last["lambda"]),
        "wall_s": wall,
        "trace": trace,
        "objectives": env.spec.objectives,
    }


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scale(network: str, preset: str, iterations: int, overrides: dict[str, Any]) -> None:
    """Time ``iterations`` updates (after a first, compiling one) and report peak RSS."""
    started = time.perf_counter()
    env = netmorl.make("robot-paths-v0", network=network)
    cfg = gtmoac.preset(preset, **overrides)
    print(f"robot-paths-v0 {network}: n={env.spec.n} robots, S={env.spec.num_states}, "
          f"H={env.spec.horizon}, M={env.spec.num_objectives}; built in "
          f"{time.perf_counter() - started:.1f}s; peak RSS {peak_rss_mb():.0f} MB")
    print(f"config: {cfg}")
    state = gtmoac.init(jax.random.key(0), env, cfg)
    print(f"critic weights {tuple(state.critic.shape)}: {state.critic.nbytes / 1e6:.0f} MB; "
          f"peak RSS {peak_rss_mb():.0f} MB")
    update = gtmoac.make_update(env, cfg, donate=True)
    started = time.perf_counter()
    state, metrics = update(state, jax.random.key(1))
    jax.block_until_ready(state)
    print(f"first iteration (compiles): {time.perf_counter() - started:.1f}s; "
          f"peak RSS {peak_rss_mb():.0f} MB")
    times = []
    for it in range(iterations):
        started = time.perf_counter()
        state, metrics = update(state, jax.random.key(2 + it))
        jax.block_until_ready(state)
        times.append(time.perf_counter() - started)
    print(f"iterations: {', '.join(f'{t:.2f}s' for t in times)}; median {np.median(times):.2f}s; "
          f"{metrics['agent_steps'] / np.median(times):.3g} agent-steps/s")
    print(f"peak RSS {peak_rss_mb():.0f} MB; J_sample {fmt(np.asarray(metrics['J_sample']))}")


def fmt(vec: np.ndarray, digits: int = 3) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in vec) + "]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=["3-3-2", "5-5-5-3"])
    parser.add_argument("--presets", nargs="+", default=["default", "paper"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=0,
                        help="also print the exact PS every this many iterations")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a Config field (Python literal), e.g. batch_size=32")
    parser.add_argument("--scale", metavar="NETWORK",
                        help="time iterations and peak memory on this (large) network instead")
    args = parser.parse_args()
    overrides: dict[str, Any] = {}
    for item in args.set:
        name, _, value = item.partition("=")
        try:
            overrides[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[name] = value
    if args.scale:
        scale(args.scale, args.presets[0], args.iterations, overrides)
        return
    results = [
        run(net, name, seed, args.iterations, overrides, args.eval_every)
        for net in args.networks
        for name in args.presets
        for seed in args.seeds
    ]
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; overrides {overrides or 'none'}")
    header = (f"{'network':8} {'preset':8} {'seed':>4} {'iters':>5} {'PS(θ0)':>9} {'PS(end)':>9} "
              f"{'fall':>9}  {'J(θ0)':24} {'J(end)':24} {'λ(end)':21} {'wall s':>7}")
    print(header)
    print("-" * len(header))
    for r in results:
        print(f"{r['network']:8} {r['preset']:8} {r['seed']:>4} {r['iterations']:>5} "
              f"{r['ps0']:9.2e} {r['ps']:9.2e} {r['fall']:9.1f}  {fmt(r['J0']):24} "
              f"{fmt(r['J']):24} {fmt(r['lambda'], 2):21} {r['wall_s']:7.1f}")
    print(f"objectives: {', '.join(results[0]['objectives'])} (maximised; rewards are costs < 0)")
    if args.eval_every:
        for r in results:
            points = " ".join(f"{it + 1}:{ps:.1e}" for it, ps in r["trace"][1:])
            print(f"{r['network']} {r['preset']} seed {r['seed']} PS: {points}")


if __name__ == "__main__":
    main()
