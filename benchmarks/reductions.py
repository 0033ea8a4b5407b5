"""The sums of the Pareto-weight step, each written the ways XLA:CPU can run it.

The Pareto step (:func:`netmorl.algos.gtmoac.pareto_weights`) sums products of the
per-objective gradients ``[M, n, S, A]``: each agent's Gram block (consensus mode, and the
central Gram at large n) and the central Gram. This script times, side by side in one
process on the benchmark's robot-paths gradients (``S = 16``, ``A = 4``, M = 3):

* ``local_grams``: the ``[n, M, M]`` blocks by ``jnp.sum(a * b, axis=-1)`` (a reduction fused
  with its product) against the tree of adds of :func:`netmorl.algos.reduce.sum_last`, and
  against six separate ``[n]`` tree sums stacked (each streams the gradients once);
* ``central_gram``: ``[M, ·] @ [·, M]``, the ``M(M+1)/2`` whole-array ``jnp.sum`` of
  products, and the sum of the tree-built local blocks;
* ``min_norm``: the M = 3 closed form vmapped over the n local blocks;
* ``consensus_rounds``: 10 Metropolis rounds of the ``M(M+1)/2`` distinct entries.

    python -m benchmarks.reductions                          # n = 10^3, 10^4, 10^5
    python -m benchmarks.reductions --agents 100000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from benchmarks.throughput import machine_info, robot_network

__all__ = ["main", "measure"]


def _median_ms(fn: Callable[..., Any], args: Sequence[Any], repeats: int) -> float:
    """Median milliseconds per call over ``repeats`` samples of calls filling 0.2 s."""
    import jax

    jitted = jax.jit(fn)
    jax.block_until_ready(jitted(*args))
    samples = []
    for _ in range(repeats):
        calls, started = 0, time.perf_counter()
        while time.perf_counter() - started < 0.2:
            jax.block_until_ready(jitted(*args))
            calls += 1
        samples.append((time.perf_counter() - started) / calls)
    return 1e3 * statistics.median(samples)


def measure(n: int, repeats: int = 7, seed: int = 0) -> dict[str, Any]:
    """Median milliseconds of each formulation at n agents (module docstring), and the
    largest difference of each result from the first formulation of its quantity."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from netmorl.algos import gtmoac, weighting
    from netmorl.algos.reduce import sum_last
    from netmorl.envs import RobotPaths
    from netmorl.mo import min_norm_weights

    env = RobotPaths(network=robot_network(n))
    spec = env.spec
    num_obj = 3
    grads = 1e-3 * jax.random.normal(jax.random.key(seed),
                                     (num_obj, n, spec.num_states, spec.num_actions))
    rows, cols = ([int(v) for v in side] for side in np.triu_indices(num_obj))

    def blocks_from(pair: Callable[[Any, Any], Any]) -> Callable[[Any], Any]:
        def local(g: Any) -> Any:
            flat = g.reshape(num_obj, n, -1)
            return weighting._symmetric({(m, k): pair(flat[m], flat[k])
                                      for m, k in zip(rows, cols, strict=True)}, num_obj)
        return local

    def separate_trees(g: Any) -> Any:
        flat = g.reshape(num_obj, n, -1)
        return jnp.stack([sum_last(flat[m] * flat[k]) for m, k in zip(rows, cols, strict=True)])

    def product(g: Any) -> Any:
        flat = g.reshape(num_obj, -1)
        return flat @ flat.T

    def whole_sums(g: Any) -> Any:
        flat = g.reshape(num_obj, -1)
        return weighting._symmetric({(m, k): jnp.sum(flat[m] * flat[k])
                                  for m, k in zip(rows, cols, strict=True)}, num_obj)

    fused_sum = blocks_from(lambda a, b: jnp.sum(a * b, axis=-1))
    quantities: dict[str, dict[str, Callable[[Any], Any]]] = {
        "local_grams": {"fused_jnp_sum": fused_sum, "tree": gtmoac.local_grams},
        "central_gram": {"product": product, "whole_jnp_sums": whole_sums,
                         "local_tree_blocks_summed": lambda g: gtmoac.local_grams(g).sum(0)},
    }
    out: dict[str, Any] = {"n": n}
    for quantity, variants in quantities.items():
        reference = None
        out[quantity] = {}
        for name, fn in variants.items():
            value = np.asarray(jax.jit(fn)(grads), np.float64)
            reference = value if reference is None else reference
            out[quantity][name] = {"ms": _median_ms(fn, (grads,), repeats),
                                   "max_abs_diff": float(np.abs(value - reference).max())}
    out["local_grams"]["six_separate_tree_sums"] = {
        "ms": _median_ms(separate_trees, (grads,), repeats)}
    local = jax.jit(gtmoac.local_grams)(grads)
    out["min_norm_ms"] = _median_ms(jax.vmap(min_norm_weights), (local,), repeats)
    neighbours, weights = gtmoac.metropolis_weights(spec.graph)
    packed = jnp.stack([local[:, m, k] for m, k in zip(rows, cols, strict=True)], axis=-1)
    out["consensus_rounds_ms"] = _median_ms(
        lambda x: gtmoac.consensus_average(x, neighbours, weights, 10), (packed,), repeats)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="1000,10000,100000",
                        help="comma-separated numbers of agents")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args(argv)
    report: dict[str, Any] = {"machine": machine_info(),
              "results": [measure(int(v), args.repeats) for v in args.agents.split(",")]}
    for row in report["results"]:
        cells = [f"n={row['n']}"]
        for quantity in ("local_grams", "central_gram"):
            cells += [f"{quantity}.{name} {v['ms']:.2f} ms" for name, v in row[quantity].items()]
        cells += [f"min_norm {row['min_norm_ms']:.2f} ms",
                  f"consensus_rounds {row['consensus_rounds_ms']:.2f} ms"]
        print("  ".join(cells))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
