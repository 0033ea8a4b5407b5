"""The per-row cost of the two XLA primitives the GT-MOAC critic is made of.

A TD pass of the linear critic (:mod:`netmorl.algos.features`) is, per agent-step and per
sparse feature column, one gather of an ``M``-float row of the weight table and one
scatter-add of an ``M``-float row into the accumulator. This script times both alone, in the
critic's own layout (feature-major table ``[D·n, M]``, one column's rows contiguous over
agents, one scan step per time step over a few episodes), and turns them into the ceiling
they put on training:

    critic_s ≥ (passes · (gather + scatter) + scatter_counts) · F' · B·H·n

with ``F'`` the sparse columns of the ``default`` preset's feature map on the benchmark's
robot-paths network. Everything else in an iteration (sampling, the actor, the Pareto step)
only lowers the bound further.

    python benchmarks/primitives.py                     # n = 10^4
    python benchmarks/primitives.py --agents 100000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from benchmarks.throughput import BATCH_SIZE, machine_info, robot_network

__all__ = ["main", "measure"]


def _median_s(fn: Callable[..., Any], args: Sequence[Any], repeats: int) -> float:
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        samples.append(time.perf_counter() - started)
    return statistics.median(samples)


def measure(n: int, repeats: int = 7, seed: int = 0) -> dict[str, Any]:
    """Nanoseconds per row of the critic's gather and scatter-add at n agents, and the
    training ceiling they imply for the ``default`` preset with B = 8."""
    import jax
    import jax.numpy as jnp

    from netmorl.algos import features, gtmoac
    from netmorl.envs import RobotPaths

    env = RobotPaths(network=robot_network(n))
    spec = env.spec
    cfg = gtmoac.preset("default", batch_size=BATCH_SIZE)
    fmap = features.make_feature_map(spec, cfg.kappa, cfg.features, cfg.step_features)
    columns = len(features.sparse_columns(fmap))
    horizon, batch, m = spec.horizon, BATCH_SIZE, spec.num_objectives
    dim = fmap.num_features
    key = jax.random.key(seed)
    # Rows of real shape: column k's rows lie in its block of S bands of n rows.
    local = jax.random.randint(key, (horizon, batch, columns, n), 0, spec.num_states)
    rows = ((local + jnp.arange(columns)[:, None] * spec.num_states) * n
            + jnp.arange(n)).astype(jnp.int32)
    values = jax.random.normal(key, (horizon, batch, n, m), jnp.float32)
    table = jax.random.normal(key, (dim * n, m), jnp.float32)

    def gather(table: jax.Array, rows: jax.Array) -> jax.Array:
        def step(total: jax.Array, rows_t: jax.Array) -> tuple[jax.Array, None]:
            for k in range(columns):
                total = total + table[rows_t[:, k].reshape(-1)].reshape(batch, n, m)
            return total, None

        return jax.lax.scan(step, jnp.zeros((batch, n, m)), rows)[0]

    def scatter(rows: jax.Array, values: jax.Array) -> jax.Array:
        def step(acc: jax.Array, xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
            rows_t, values_t = xs
            for k in range(columns):
                acc = acc.at[rows_t[:, k].reshape(-1)].add(values_t.reshape(-1, m))
            return acc, None

        return jax.lax.scan(step, jnp.zeros((dim * n, m)), (rows, values))[0]

    updates = horizon * batch * n * columns
    gather_ns = _median_s(gather, (table, rows), repeats) / updates * 1e9
    scatter_ns = _median_s(scatter, (rows, values), repeats) / updates * 1e9
    agent_steps = horizon * batch * n
    # Counts scatter one float per row; bound it by the M-float scatter's cost.
    critic_floor_s = (cfg.critic_passes * (gather_ns + scatter_ns) + scatter_ns) \
        * columns * agent_steps * 1e-9
    return {
        "n": n,
        "sparse_columns": columns,
        "feature_dim": dim,
        "critic_passes": cfg.critic_passes,
        "gather_ns_per_row": gather_ns,
        "scatter_ns_per_row": scatter_ns,
        "critic_floor_s": critic_floor_s,
        "train_ceiling_agent_steps_per_s": agent_steps / critic_floor_s,
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    result = {"machine": machine_info(), **measure(args.agents, args.repeats)}
    print(f"n = {result['n']}: gather {result['gather_ns_per_row']:.2f} ns/row, "
          f"scatter-add {result['scatter_ns_per_row']:.2f} ns/row "
          f"({result['sparse_columns']} columns, {result['critic_passes']} passes): "
          f"critic >= {result['critic_floor_s']:.3f} s per iteration, training <= "
          f"{result['train_ceiling_agent_steps_per_s']:.3g} agent-steps/s")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
