"""How far a seed trained alone drifts from the same seed trained beside others.

``gtmoac.make_train_seeds`` (the seeds batched by ``vmap``) and ``gtmoac.make_train`` (one
seed, unbatched) compute the same iteration with float32 sums in another order. For each
preset, seed 0 of ``--seeds`` seeds from ``key(0)`` is trained both ways on robot paths; the
largest |Δθ| after each of ``--iterations`` and the largest |ΔJ| (exact) at the last:

    python -m benchmarks.batch_drift --network 3-3-2 --presets plain default --iterations 30 300
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl.algos import gtmoac


def drift(network: str, preset: str, iterations: int, seeds: int) -> tuple[float, float]:
    """``(max |Δθ|, max |ΔJ|)`` of seed 0, batched against alone, after ``iterations``."""
    env = netmorl.make("robot-paths-v0", network=network)
    cfg = gtmoac.preset(preset)
    keys = jax.random.split(jax.random.key(0), seeds)
    batched, _ = gtmoac.make_train_seeds(env, cfg, iterations, seeds)(keys)
    alone, _ = jax.jit(gtmoac.make_train(env, cfg, iterations))(keys[0])
    a, b = (np.asarray(t, np.float64) for t in (batched.theta[0], alone.theta))
    evaluator = exact.evaluator(env)
    return (float(np.abs(a - b).max()),
            float(np.abs(np.asarray(evaluator.objectives(a))
                         - np.asarray(evaluator.objectives(b))).max()))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--network", default="3-3-2")
    parser.add_argument("--presets", nargs="+", default=["plain", "default"])
    parser.add_argument("--iterations", nargs="+", type=int, default=[30, 300])
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args(argv)
    print("| preset | iterations | max |Δθ| | max |ΔJ| |\n|---|---|---|---|")
    for preset in args.presets:
        for iterations in args.iterations:
            theta, objectives = drift(args.network, preset, iterations, args.seeds)
            print(f"| {preset} | {iterations} | {theta:.1e} | {objectives:.1e} |", flush=True)


if __name__ == "__main__":
    main()
