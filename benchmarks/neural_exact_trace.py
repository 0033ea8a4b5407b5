"""Traces of the exact check along training (docs/neural.md, "Along training").

For chosen seeds of ``benchmarks.neural_exact_check`` (the same keys: seed k is
``split(key(0), 10)[k]``), train the neural learner and the tabular GT-MOAC in chunks and, at
the end of every chunk, tabulate the policy, evaluate it exactly and record per seed its
exact J, its gap to the shipped reference front, the mean entropy of its local policies
``(1/(nS)) Σ_{i,s} H(π_i(·|s))`` and the chunk's mean Pareto weights λ and TD error:

    python -m benchmarks.neural_exact_trace --network 5-5-5-3 --seeds 0 3 5 8 \\
        --iterations 240 --every 10 --json benchmarks/results/neural-exact-trace.json
    python -m benchmarks.neural_exact_trace --table benchmarks/results/neural-exact-trace.json

(the second prints docs/neural.md's table of the first's JSON and runs nothing).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import netmorl
from benchmarks.neural_exact_check import parse_overrides
from netmorl import exact
from netmorl.algos import gtmoac, neural, runner
from netmorl.experiments.fronts.measures import front_gap
from netmorl.experiments.fronts.reference import find_reference


def mean_entropy(theta: np.ndarray) -> float:
    """``(1/(nS)) Σ_{i,s} −Σ_a π log π`` of logits ``theta [n, S, A]`` (nats)."""
    shifted = theta - theta.max(axis=-1, keepdims=True)
    log_p = shifted - np.log(np.exp(shifted).sum(axis=-1, keepdims=True))
    return float(-(np.exp(log_p) * log_p).sum(-1).mean())


def trace(algorithm: Any, env: Any, cfg: Any, keys: jax.Array, iterations: int, every: int,
          table: Any, evaluator: Any, front: Any) -> list[list[dict[str, Any]]]:
    """Per seed of ``keys [k]``, one record per chunk of ``every`` iterations (the first at
    iteration 0), the iterations keyed as in :func:`netmorl.algos.runner.make_train`."""
    update = algorithm.bind(env, cfg)
    init_keys, loop_keys = jax.vmap(jax.random.split, out_axes=1)(keys)
    states = jax.vmap(lambda k: algorithm.init(k, env, cfg))(init_keys)

    def chunk(state: Any, loop_key: jax.Array, start: jax.Array) -> tuple[Any, Any]:
        return runner.iterate(update, update.tables, state, loop_key, start, every, every)

    program = jax.jit(jax.vmap(chunk, in_axes=(0, 0, None)))
    records: list[list[dict[str, Any]]] = [[] for _ in range(keys.shape[0])]

    def record(done: int, states: Any, metrics: Any) -> None:
        for k in range(keys.shape[0]):
            theta = np.asarray(table(jax.tree_util.tree_map(lambda x, k=k: x[k], states)),
                               np.float64)
            objectives = np.asarray(evaluator.objectives(theta))
            row = {"iteration": done, "J": objectives.tolist(),
                   "gap": front_gap(objectives, front.points), "entropy": mean_entropy(theta)}
            if metrics is not None:
                row["lambda"] = np.asarray(metrics["lambda"][k]).mean(0).tolist()
                row["td_error"] = np.asarray(metrics["td_error"][k]).mean(0).tolist()
            records[k].append(row)

    record(0, states, None)
    for start in range(0, iterations, every):
        states, metrics = program(states, loop_keys, jnp.asarray(start, jnp.int32))
        record(start + every, states, metrics)
        print(f"{algorithm.name} {start + every}: gaps "
              + " ".join(f"{r[-1]['gap']:+.3f}" for r in records), flush=True)
    return records


#: The iterations the docs' table shows.
TABLE_ITERATIONS = (0, 20, 50, 100, 150, 240)


def trace_table(results: dict[str, Any]) -> str:
    """The markdown table of docs/neural.md: per algorithm and seed, the exact gap and the
    mean entropy at :data:`TABLE_ITERATIONS`, and the final J."""
    lines = ["| learner | seed | " + " | ".join(f"gap, H at {t}" for t in TABLE_ITERATIONS)
             + " | final J |", "|---|---|" + "---|" * len(TABLE_ITERATIONS) + "---|"]
    for name, records in results["traces"].items():
        for seed, rows in zip(results["seeds"], records, strict=True):
            at = {row["iteration"]: row for row in rows}
            cells = [f"{at[t]['gap']:+.3f}, {at[t]['entropy']:.2f}" for t in TABLE_ITERATIONS]
            final = ", ".join(f"{x:.2f}" for x in rows[-1]["J"])
            lines.append(f"| {name} | {seed} | " + " | ".join(cells) + f" | ({final}) |")
    return "\n".join(lines)


def add_trace_arguments(parser: argparse.ArgumentParser, iterations: int, every: int) -> None:
    """The arguments of the runs along training of the exact check: the network, the check's
    seeds by index, κ, the iterations and their chunk, ``--json`` and ``--table``."""
    parser.add_argument("--network", default="5-5-5-3")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 3, 5, 8])
    parser.add_argument("--kappa", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=iterations)
    parser.add_argument("--every", type=int, default=every)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--table", type=Path, help="print the table of this JSON, run nothing")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_trace_arguments(parser, iterations=300, every=20)
    parser.add_argument("--preset", default="exact-check", help="the neural preset")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="a neural config override")
    parser.add_argument("--algorithms", nargs="+", default=["neural", "gtmoac"],
                        choices=["neural", "gtmoac"])
    args = parser.parse_args(argv)
    if args.table is not None:
        print(trace_table(json.loads(args.table.read_text())))
        return
    if args.json is None:
        parser.error("--json is required unless --table is given")
    env = netmorl.make("robot-paths-v0", network=args.network)
    evaluator = exact.evaluator(env)
    front = find_reference("robot-paths-v0", env.kwargs)
    keys = jax.random.split(jax.random.key(0), 10)[jnp.asarray(args.seeds)]
    overrides = parse_overrides(args.overrides)
    out: dict[str, Any] = {"network": args.network, "kappa": args.kappa, "seeds": args.seeds,
                           "overrides": overrides,
                           "J_zero": np.asarray(evaluator.objectives(
                               np.zeros(evaluator.shape))).tolist(), "traces": {}}
    for name in args.algorithms:
        if name == "neural":
            cfg = neural.preset(args.preset, kappa=args.kappa, **overrides)
            records = trace(neural.ALGORITHM, env, cfg, keys, args.iterations, args.every,
                            lambda s: neural.tabulate(s, env), evaluator, front)
        else:
            cfg = gtmoac.preset("plain", kappa=args.kappa)
            records = trace(gtmoac.ALGORITHM, env, cfg, keys, args.iterations, args.every,
                            lambda s: s.theta, evaluator, front)
        out["traces"][name] = records
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
