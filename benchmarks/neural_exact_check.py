"""The neural GT-MOAC checked against the exact laboratory on robot paths (docs/neural.md).

For each network and each κ = 0 … diameter, train the neural learner and, beside it, the
tabular GT-MOAC (its ``plain`` preset at the same κ) over the same seeds, tabulate the
neural policy over local states (``neural.tabulate``), evaluate both exactly and report per
seed the exact J, its gap to the shipped exact reference front
(``netmorl.experiments.fronts.measures.front_gap``) and whether every objective beats θ = 0; per
row the median gap, how many seeds are within gap ≤ 0.02 and how many beat θ = 0 on every
objective. The seeds of one row train in one compiled program (vmapped).

    python -m benchmarks.neural_exact_check                        # 3-3-2 and 5-5-5-3, 10 seeds
    python -m benchmarks.neural_exact_check --networks 3-3-2 --seeds 3 --iterations 100

Results are merged, by network and (algorithm, κ), into ``--json`` (default
``benchmarks/results/neural-exact-check.json``), and the table is printed, with the tables
of the runs of other settings (``VARIANT_JSONS``, ``CRITIC_JSONS``, ``REGULARISER_JSONS``)
beside the preset's; ``--merge A.json B.json`` merges the rows of runs written elsewhere (runs in
parallel) and runs nothing (``--merge`` alone prints the tables).
"""

from __future__ import annotations

import argparse
import ast
import json
import platform
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl.algos import gtmoac, neural, runner
from netmorl.experiments.fronts.measures import front_gap
from netmorl.experiments.fronts.reference import find_reference

#: A run is "within" the front at this gap (the check's threshold).
GAP_TOLERANCE = 0.02
DEFAULT_JSON = Path(__file__).parent / "results" / "neural-exact-check.json"


def train_seeds(algorithm: Any, env: Any, cfg: Any, iterations: int, seeds: int) -> Any:
    """Final states of ``seeds`` runs (keys ``split(key(0), seeds)``), one program."""
    run = jax.vmap(runner.make_train(algorithm, env, cfg, iterations))
    program = jax.jit(run, compiler_options=runner.compiler_options(env, cfg))
    states, _ = program(jax.random.split(jax.random.key(0), seeds))
    return jax.block_until_ready(states)


def score(thetas: np.ndarray, evaluator: Any, zero: np.ndarray, front: Any) -> dict[str, Any]:
    """Per-seed exact J, gap and better-than-zero of ``thetas [seeds, n, S, A]``."""
    rows = []
    for theta in thetas:
        objectives = np.asarray(evaluator.objectives(np.asarray(theta, np.float64)))
        rows.append({"J": objectives.tolist(), "gap": front_gap(objectives, front.points),
                     "better_than_zero": bool(np.all(objectives > zero))})
    gaps = np.array([r["gap"] for r in rows])
    return {"seeds": rows, "gap_median": float(np.median(gaps)),
            "within": int(np.sum(gaps <= GAP_TOLERANCE)),
            "better": int(sum(r["better_than_zero"] for r in rows)), "runs": len(rows)}


def check_network(network: str, args: argparse.Namespace, overrides: dict[str, Any]
                  ) -> dict[str, Any]:
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    zero = np.asarray(evaluator.objectives(np.zeros(evaluator.shape)))
    front = find_reference("robot-paths-v0", env.kwargs)
    if front is None:
        raise SystemExit(f"no shipped reference front for robot-paths-v0 {network}")
    kappas = range(env.spec.graph.diameter() + 1) if args.kappas is None else args.kappas
    rows = []
    for kappa in kappas:
        for name in args.algorithms:
            started = time.perf_counter()
            if name == "neural":
                cfg = neural.preset(args.preset, kappa=kappa, **overrides)
                states = train_seeds(neural.ALGORITHM, env, cfg, args.iterations, args.seeds)
                thetas = np.stack([np.asarray(neural.tabulate(
                    jax.tree_util.tree_map(lambda x, k=k: x[k], states), env))
                    for k in range(args.seeds)])
                iterations = args.iterations
            else:
                cfg = gtmoac.preset("plain", kappa=kappa)
                iterations = args.tabular_iterations
                states = train_seeds(gtmoac.ALGORITHM, env, cfg, iterations, args.seeds)
                thetas = np.asarray(states.theta)
            preset = args.preset if name == "neural" else "plain"
            row = {"algorithm": name, "kappa": kappa, "iterations": iterations,
                   "preset": preset, "overrides": overrides if name == "neural" else {},
                   "wall_s": round(time.perf_counter() - started, 1),
                   **score(thetas, evaluator, zero, front)}
            print(f"{network} {name:7s} κ={kappa}: gap median {row['gap_median']:+.4f}, "
                  f"within {row['within']}/{row['runs']}, better {row['better']}/{row['runs']}"
                  f" ({row['wall_s']} s)", flush=True)
            rows.append(row)
    return {"J_zero": zero.tolist(), "objectives": list(env.spec.objectives),
            "diameter": env.spec.graph.diameter(), "rows": rows}


def refresh(results: dict[str, Any]) -> dict[str, Any]:
    """``results`` with every row's gaps, median gap and within count recomputed from its
    stored per-seed ``J`` against the reference fronts found now (a grown front changes
    them, never the runs)."""
    for network, result in results["networks"].items():
        env = netmorl.make("robot-paths-v0", network=network)
        front = find_reference("robot-paths-v0", env.kwargs)
        for row in result["rows"]:
            for seed in row["seeds"]:
                seed["gap"] = front_gap(np.asarray(seed["J"], np.float64), front.points)
            gaps = np.array([seed["gap"] for seed in row["seeds"]])
            row.update(gap_median=float(np.median(gaps)),
                       within=int(np.sum(gaps <= GAP_TOLERANCE)))
    results["table"] = table(results)
    return results


def table(results: dict[str, Any]) -> str:
    """The markdown table of docs/neural.md."""
    lines = ["| network | κ | neural: median gap | within ≤ 0.02 | better than θ = 0 | "
             "tabular: median gap | within ≤ 0.02 | better than θ = 0 |",
             "|---|---|---|---|---|---|---|---|"]
    for network, result in results["networks"].items():
        by_kappa: dict[int, dict[str, Any]] = {}
        for row in result["rows"]:
            by_kappa.setdefault(row["kappa"], {})[row["algorithm"]] = row
        for kappa, pair in sorted(by_kappa.items()):
            cells = []
            for name in ("neural", "gtmoac"):
                row = pair.get(name)
                cells += (["–"] * 3 if row is None else
                          [f"{row['gap_median']:+.4f}", f"{row['within']}/{row['runs']}",
                           f"{row['better']}/{row['runs']}"])
            lines.append(f"| {network} | {kappa} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: The runs of other settings (``--set``, ``--iterations``), each a ``--json`` of its own.
VARIANT_JSONS = tuple(DEFAULT_JSON.parent / f"neural-exact-check-{name}.json"
                      for name in ("slow-critic", "actor-lr", "sgd", "target", "td0", "td1",
                                   "iterations", "critic", "width", "width-critic"))

#: The runs that took the preset from its first form (``exact-check-slow-critic``) to the
#: check's: the critic's head, step and passes changed one or two at a time, on ``5-5-5-3``
#: (and ``3-3-2``) at κ = 1; docs/neural.md's table of the critic's fit.
CRITIC_JSONS = tuple(DEFAULT_JSON.parent / f"neural-exact-check-{name}.json"
                     for name in ("critic-zero", "critic-lr", "critic-passes-16",
                                  "critic-lr-passes", "width-critic-lr"))

#: The runs of the split Gram (N.7s) and the entropy bonus (N.8e) on ``5-5-5-3`` at κ = 1,
#: each a ``--json`` of its own, and over 20 seeds (the first 10 keys of ``split(key(0), 20)``
#: are the check's 10) the preset, its first form and that with ``hidden=64``: the seed noise
#: beside them; docs/neural.md's second table of other settings.
REGULARISER_JSONS = tuple(DEFAULT_JSON.parent / f"neural-exact-check-{name}.json"
                          for name in ("preset-seeds-20", "seeds-20", "width-seeds-20", "split",
                                       "entropy-1e-06", "entropy-0.001", "entropy-0.003",
                                       "entropy-0.01", "entropy-0.03", "entropy-0.1",
                                       "entropy-0.03-decay", "entropy-0.1-decay",
                                       "split-entropy", "width-split", "width-entropy",
                                       "batch-32", "split-batch-32"))


def variant_table(results: dict[str, Any], variants: list[dict[str, Any]]) -> str:
    """The markdown table of docs/neural.md's other settings: each neural row of
    ``variants`` beside the row of ``results`` (the preset) at the same network and κ."""
    lines = ["| network | κ | settings | iterations | median gap | within ≤ 0.02 | "
             "better than θ = 0 |", "|---|---|---|---|---|---|---|"]
    for network in results["networks"]:
        kappas = sorted({row["kappa"] for variant in variants
                         for row in variant["networks"].get(network, {}).get("rows", [])})
        for kappa in kappas:
            rows = [row for source in [results, *variants]
                    for row in source["networks"].get(network, {}).get("rows", [])
                    if row["algorithm"] == "neural" and row["kappa"] == kappa]
            for row in rows:
                settings = ", ".join(f"{k}={v}" for k, v in row["overrides"].items())
                lines.append(f"| {network} | {kappa} | {row['preset']}"
                             f"{', ' + settings if settings else ''} | {row['iterations']} | "
                             f"{row['gap_median']:+.4f} | {row['within']}/{row['runs']} | "
                             f"{row['better']}/{row['runs']} |")
    return "\n".join(lines)


def merge(results: dict[str, Any], network: str, fresh: dict[str, Any]) -> None:
    """Put ``fresh``'s rows of ``network`` into ``results``, replacing the rows of the same
    (algorithm, κ) and keeping the others (and the earlier run settings)."""
    done = {(r["algorithm"], r["kappa"]) for r in fresh["rows"]}
    earlier = results["networks"].get(network, {})
    rows = [r for r in earlier.get("rows", []) if (r["algorithm"], r["kappa"]) not in done]
    results["networks"][network] = {
        **earlier, **{k: v for k, v in fresh.items() if k != "settings"},
        "rows": sorted(rows + fresh["rows"], key=lambda r: (r["kappa"], r["algorithm"]))}


def parse_overrides(items: list[str]) -> dict[str, Any]:
    out = {}
    for item in items:
        field, _, text = item.partition("=")
        try:
            out[field] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[field] = text
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=["3-3-2", "5-5-5-3"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=150, help="neural iterations")
    parser.add_argument("--tabular-iterations", type=int, default=300)
    parser.add_argument("--preset", default="exact-check", help="the neural preset")
    parser.add_argument("--kappas", type=int, nargs="+", default=None,
                        help="κ values (default 0 … diameter)")
    parser.add_argument("--algorithms", nargs="+", default=["neural", "gtmoac"],
                        choices=["neural", "gtmoac"])
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="a neural config override")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--merge", type=Path, nargs="*", default=None, metavar="JSON",
                        help="merge the rows of these result files (none: only print the "
                             "tables) into --json and print the tables (runs nothing)")
    parser.add_argument("--refresh", action="store_true",
                        help="recompute the gaps of --json and of every variant file from "
                             "their stored J against the fronts found now, and run nothing")
    args = parser.parse_args(argv)
    if args.refresh:
        for path in (args.json, *VARIANT_JSONS, *CRITIC_JSONS, *REGULARISER_JSONS):
            if path.exists():
                path.write_text(json.dumps(refresh(json.loads(path.read_text())), indent=1)
                                + "\n")
        print(table(json.loads(args.json.read_text())))
        return
    overrides = parse_overrides(args.overrides)
    results: dict[str, Any] = {"networks": {}}
    if args.json.exists():
        results = json.loads(args.json.read_text())
    for other in args.merge or []:
        for network, result in json.loads(other.read_text())["networks"].items():
            merge(results, network, result)
    for network in [] if args.merge is not None else args.networks:
        fresh = check_network(network, args, overrides)
        merge(results, network, fresh)
        results["networks"][network]["settings"] = {
            "seeds": args.seeds, "neural_iterations": args.iterations,
            "tabular_iterations": args.tabular_iterations, "neural_preset": args.preset,
            "neural_overrides": overrides, "tabular_preset": "plain",
            "cpu": platform.processor() or platform.machine(),
        }
    results["gap_tolerance"] = GAP_TOLERANCE
    results["table"] = table(results)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(results["table"])
    if args.json == DEFAULT_JSON:
        for paths in (VARIANT_JSONS, CRITIC_JSONS, REGULARISER_JSONS):
            variants = [json.loads(path.read_text()) for path in paths if path.exists()]
            if variants:
                print(variant_table(results, variants))


if __name__ == "__main__":
    main()
