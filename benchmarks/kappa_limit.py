"""Where does κ land without sampling? The exact end points beside the sampled κ curve.

The hypervolume of ``benchmarks/kappa_samples.py`` is that of ONE end point against
``J(θ = 0)``: it measures where on the front a run lands as well as how close it gets. This
script computes, exactly and from θ = 0 for as many iterations as the sampled runs, the end
point of exact central MGDA (:mod:`netmorl.algos.central`) and of the exact ascent of the
κ-truncated gradient for κ = 0 … diameter (:func:`netmorl.truncation.truncated_ascent`,
GT-MOAC with a critic exact for its truncated reward and its λ momentum), with the gap (S.1),
the margin (S.2) and the hypervolume of each (docs/measures.md). Beside the sampled rows of a
``kappa_samples`` JSON it prints the position-free measure ``HV(run) / HV(limit of the same κ)``.

    python -m benchmarks.kappa_limit --json benchmarks/results/kappa-limit.json
    python -m benchmarks.kappa_limit --table-from benchmarks/results/kappa-limit.json \
        --samples benchmarks/results/kappa-samples.json --variant local-split
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import central
from netmorl.experiments.fronts.measures import front_gap, front_margin, point_hypervolume
from netmorl.experiments.fronts.reference import find_reference


def _measured(network: str, method: str, kappa: int | None, momentum: float, iterations: int,
              theta: np.ndarray) -> dict[str, Any]:
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    front = find_reference("robot-paths-v0", env.kwargs)
    zero = np.asarray(evaluator.objectives(np.zeros(evaluator.shape)), np.float64)
    j = np.asarray(evaluator.objectives(theta), np.float64)
    return {"network": network, "method": method, "kappa": kappa,
            "lambda_momentum": momentum, "iterations": iterations, "J": j.tolist(),
            "gap": None if front is None else front_gap(j, front.points),
            "margin": None if front is None else front_margin(j, front.points),
            "hypervolume": point_hypervolume(j, zero)}


def limit_rows(network: str, iterations: int, momenta: list[float]) -> list[dict[str, Any]]:
    """Central MGDA's end point, then one truncated ascent per (η_λ, κ = 0 … diameter)."""
    env = netmorl.make("robot-paths-v0", network=network)
    state, _ = central.train(jax.random.key(0), env, central.PRESETS["default"], iterations)
    rows = [_measured(network, "central MGDA", None, 1.0, iterations,
                      np.asarray(state.theta, np.float64))]
    for momentum in momenta:
        for kappa in range(env.spec.graph.diameter() + 1):
            theta = tr.truncated_ascent(env, kappa, iterations, lambda_momentum=momentum)
            rows.append(_measured(network, "truncated ascent", kappa, momentum, iterations,
                                  theta))
    return rows


def _num(value: float | None) -> str:
    return "—" if value is None else f"{value:.3f}"


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per exact end point."""
    lines = ["| network | method | iterations | η_λ | κ | gap to front | margin | hypervolume |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        kappa = "—" if r["kappa"] is None else str(r["kappa"])
        lines.append(f"| {r['network']} | {r['method']} | {r['iterations']} | "
                     f"{r['lambda_momentum']:g} | {kappa} | "
                     f"{_num(r['gap'])} | {_num(r['margin'])} | {_num(r['hypervolume'])} |")
    return "\n".join(lines)


def relative_table(limits: list[dict[str, Any]], samples: list[dict[str, Any]],
                   momentum: float = 0.1) -> str:
    """Markdown: per sampled row, the median hypervolume beside that of the exact ascent of
    the same network and κ for as many iterations (η_λ = ``momentum``), and the median of
    each seed's ratio ``HV(run) / HV(limit)`` [min–max]."""
    exact_hv = {(r["network"], r["kappa"], r["iterations"]): r["hypervolume"] for r in limits
                if r["method"] == "truncated ascent" and r["lambda_momentum"] == momentum}
    lines = ["| network | variant | B | κ | sampled HV | exact-ascent HV | HV / exact-ascent HV |",
             "|---|---|---|---|---|---|---|"]
    for r in samples:
        limit = exact_hv[(r["network"], r["kappa"], r["iterations"])]
        ratio = [h / limit for h in r["hypervolume"]]
        lines.append(f"| {r['network']} | {r['variant']} | {r['batch_size']} | {r['kappa']} | "
                     f"{np.median(r['hypervolume']):.3f} | {limit:.3f} | "
                     f"{np.median(ratio):.3f} [{min(ratio):.3f}–{max(ratio):.3f}] |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=["5-5-5-3", "4-3-1"])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--momenta", nargs="+", type=float, default=[0.1, 1.0],
                        help="η_λ of the truncated ascents (0.1: GT-MOAC's default)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table-from", type=Path, nargs="+", default=None,
                        help="print the table of these JSON files' rows and run nothing")
    parser.add_argument("--samples", type=Path, nargs="+", default=None,
                        help="with --table-from: kappa_samples JSON files whose rows get the "
                             "relative hypervolume table")
    parser.add_argument("--variant", nargs="+", default=None,
                        help="with --samples: only these variants' rows")
    args = parser.parse_args(argv)
    if args.table_from is not None:
        rows = [r for path in args.table_from for r in json.loads(path.read_text())["rows"]]
        print(table(rows))
        if args.samples is not None:
            samples = [r for path in args.samples for r in json.loads(path.read_text())["rows"]
                       if args.variant is None or r["variant"] in args.variant]
            print()
            print(relative_table(rows, samples))
        return
    rows = [r for network in args.networks
            for r in limit_rows(network, args.iterations, args.momenta)]
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows}, indent=1))
    print(table(rows))


if __name__ == "__main__":
    main()
