"""Does a larger κ pay at finite samples? GT-MOAC's κ curve on robot paths, exactly measured.

For each network, critic variant and κ: train ``--seeds`` seeds from θ = 0 at ``--batch``
episodes per iteration, evaluate every final policy exactly, and record per seed the exact
``J``, the gap to the shipped reference front, the Pareto-improvement margin and the
hypervolume against ``J(θ = 0)`` (docs/measures.md). Writes one JSON file and prints a
markdown table of medians (docs/truncation.md, "κ at finite samples", reads it).

    python -m benchmarks.kappa_samples --networks 5-5-5-3 4-3-1 --seeds 10 --iterations 300 \
        --batch 64 --json benchmarks/results/kappa-samples.json
    python -m benchmarks.kappa_samples --variants pairwise-t pairwise-t-avg --seeds 3
    python -m benchmarks.kappa_samples --table-from benchmarks/results/kappa-samples.json
    python -m benchmarks.kappa_samples --table-from benchmarks/results/kappa-samples.json \
        benchmarks/results/kappa-samples-shrink.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl.algos import features, gtmoac
from netmorl.experiments.fronts.measures import front_gap, front_margin, point_hypervolume
from netmorl.experiments.fronts.reference import find_reference

#: Critic variants: name → ``gtmoac.preset("plain", ...)`` overrides (κ is added per row).
VARIANTS: dict[str, dict[str, Any]] = {
    "local": {"features": "local"},
    "pairwise-t": {"features": "pairwise-t"},
    # The critic averaged across iterations: each iteration moves it a tenth of the way to
    # the batch's fit instead of refitting it, so old episodes keep a geometric weight.
    "pairwise-t-avg": {"features": "pairwise-t", "critic_lr": 0.1, "critic_passes": 1},
    "local-avg": {"features": "local", "critic_lr": 0.1, "critic_passes": 1},
    # A smaller actor step: a trust region on the logits.
    "pairwise-t-slow": {"features": "pairwise-t", "actor_lr": 0.5},
    # The κ-hop reward with the κ = 0 critic: the limit of shrinking every neighbour term of
    # the κ-ball critic to zero (its own-state block then carries the neighbours' mean
    # reward given the own state and action).
    "local-reward-only": {"features": "local", "critic_kappa": 0},
    "pairwise-t-reward-only": {"features": "pairwise-t", "critic_kappa": 0},
    # λ fixed to the uniform preference: no min-norm weights to bias.
    "pairwise-t-fixed": {"features": "pairwise-t", "lambda_mode": "fixed"},
    "local-fixed": {"features": "local", "lambda_mode": "fixed"},
    # The min-norm weights from the split-batch Gram (docs/gtmoac.md (G.12s)).
    "pairwise-t-split": {"features": "pairwise-t", "gram": "split"},
    "local-split": {"features": "local", "gram": "split"},
    # The κ-ball critic shrunk towards the κ = 0 one (docs/gtmoac.md (C.1)–(C.3)): its
    # weights that read a_i pulled towards the κ = 0 critic's by a ridge prior of ρ visits
    # (``ridge``), or the gradient's difference from the κ = 0 one scaled per objective by the
    # agreement of the batch's halves (``blend``); all with the split-batch Gram.
    "local-ridge-16-split": {"features": "local", "shrink": "ridge", "shrink_prior": 16.0,
                             "gram": "split"},
    "local-ridge-64-split": {"features": "local", "shrink": "ridge", "shrink_prior": 64.0,
                             "gram": "split"},
    "local-ridge-128-split": {"features": "local", "shrink": "ridge", "shrink_prior": 128.0,
                              "gram": "split"},
    "local-ridge-256-split": {"features": "local", "shrink": "ridge", "shrink_prior": 256.0,
                              "gram": "split"},
    "local-blend-split": {"features": "local", "shrink": "blend", "gram": "split"},
    # The prior on the action contrasts only (docs/gtmoac.md (C.2c)): each state context's
    # mean left free.
    "local-contrast-64-split": {"features": "local", "shrink": "contrast",
                                "shrink_prior": 64.0, "gram": "split"},
    "pairwise-t-contrast-64-split": {"features": "pairwise-t", "shrink": "contrast",
                                     "shrink_prior": 64.0, "gram": "split"},
    "pairwise-t-contrast-256-split": {"features": "pairwise-t", "shrink": "contrast",
                                      "shrink_prior": 256.0, "gram": "split"},
    # A faster λ momentum η_λ (the default's is 0.1; 1 is plain MGDA's weights).
    "local-split-eta-0.3": {"features": "local", "gram": "split", "lambda_momentum": 0.3},
    "pairwise-t-split-eta-0.3": {"features": "pairwise-t", "gram": "split",
                                 "lambda_momentum": 0.3},
    "pairwise-t-contrast-64-split-eta-0.3": {"features": "pairwise-t", "shrink": "contrast",
                                             "shrink_prior": 64.0, "gram": "split",
                                             "lambda_momentum": 0.3},
    "pairwise-t-contrast-64-split-eta-1": {"features": "pairwise-t", "shrink": "contrast",
                                           "shrink_prior": 64.0, "gram": "split",
                                           "lambda_momentum": 1.0},
}


def config(variant: str, kappa: int, batch: int) -> gtmoac.Config:
    """The variant's configuration at κ: ``critic_kappa`` fixes the critic's radius and
    makes κ the reward's (``reward_hop``)."""
    overrides = dict(VARIANTS[variant])
    critic_kappa = overrides.pop("critic_kappa", None)
    if critic_kappa is None:
        return gtmoac.preset("plain", kappa=kappa, batch_size=batch, **overrides)
    return gtmoac.preset("plain", kappa=critic_kappa, reward_hop=kappa, batch_size=batch,
                         **overrides)


def _fits(env: Any, kappa: int, name: str) -> bool:
    try:
        features.make_feature_map(env.spec, kappa, name, True)
    except ValueError:
        return False
    return True


def measure(network: str, variant: str, kappa: int, seeds: int, iterations: int,
            batch: int) -> tuple[dict[str, Any], np.ndarray]:
    """One row, ``seeds`` runs of one (network, variant, κ), each final policy exactly
    measured, and the final policies ``[seeds, n, S, A]``."""
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    front = find_reference("robot-paths-v0", env.kwargs)
    zero = np.asarray(evaluator.objectives(np.zeros(evaluator.shape)), np.float64)
    cfg = config(variant, kappa, batch)
    start = time.perf_counter()
    keys = jax.random.split(jax.random.key(0), seeds)
    states, _ = gtmoac.make_train_seeds(env, cfg, iterations, seeds)(keys)
    thetas = np.asarray(states.theta, np.float64)
    finals = [np.asarray(evaluator.objectives(thetas[k])) for k in range(seeds)]
    return {
        "network": network, "variant": variant, "kappa": kappa, "batch_size": batch,
        "iterations": iterations, "seeds": seeds, "overrides": VARIANTS[variant],
        "J": [j.tolist() for j in finals],
        "gap": None if front is None else [front_gap(j, front.points) for j in finals],
        "margin": None if front is None else [front_margin(j, front.points) for j in finals],
        "hypervolume": [point_hypervolume(j, zero) for j in finals],
        "wall_s": time.perf_counter() - start,
    }, thetas


def refresh(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with their gaps and margins recomputed from the stored ``J`` against the
    reference fronts found now (a grown front changes them, never the runs)."""
    out = []
    for r in rows:
        env = netmorl.make("robot-paths-v0", network=r["network"])
        front = find_reference("robot-paths-v0", env.kwargs)
        if front is not None:
            r = {**r, "gap": [front_gap(j, front.points) for j in r["J"]],
                 "margin": [front_margin(j, front.points) for j in r["J"]]}
        out.append(r)
    return out


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per row, medians [min–max] over seeds."""
    def cell(values: list[float] | None) -> str:
        if values is None:
            return "—"
        return f"{np.median(values):.3f} [{min(values):.3f}–{max(values):.3f}]"

    lines = ["| network | variant | B | κ | gap to front | margin | hypervolume |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['network']} | {r['variant']} | {r['batch_size']} | {r['kappa']} | "
                     f"{cell(r['gap'])} | {cell(r['margin'])} | {cell(r['hypervolume'])} |")
    return "\n".join(lines)


def seed_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per row and seed (seeds in run order), its gap, margin and
    hypervolume; "—" where the network has no reference front."""
    lines = ["| network | variant | B | κ | seed | gap to front | margin | hypervolume |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for k, hv in enumerate(r["hypervolume"]):
            gap = "—" if r["gap"] is None else f"{r['gap'][k]:.3f}"
            margin = "—" if r["margin"] is None else f"{r['margin'][k]:.3f}"
            lines.append(f"| {r['network']} | {r['variant']} | {r['batch_size']} | {r['kappa']} "
                         f"| {k} | {gap} | {margin} | {hv:.3f} |")
    return "\n".join(lines)


def merged(paths: list[Path]) -> list[dict[str, Any]]:
    """The rows of several JSON files, grouped by network in the order networks first appear
    (within a network, in file order)."""
    rows = [r for path in paths for r in json.loads(path.read_text())["rows"]]
    order = list(dict.fromkeys(r["network"] for r in rows))
    return sorted(rows, key=lambda r: order.index(r["network"]))


def hypervolume_ceiling(network: str) -> float:
    """The largest hypervolume against ``J(θ = 0)`` of one point of the network's reference
    front: what no single run's hypervolume can exceed by more than the front's shortfall."""
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    front = find_reference("robot-paths-v0", env.kwargs)
    if front is None:
        raise ValueError(f"no reference front for network {network!r}")
    zero = np.asarray(evaluator.objectives(np.zeros(evaluator.shape)), np.float64)
    return max(point_hypervolume(p, zero) for p in front.points)


def ceiling_line(networks: list[str]) -> str:
    """One markdown line: :func:`hypervolume_ceiling` of each network."""
    return "Largest hypervolume of one front point: " + ", ".join(
        f"`{network}` {hypervolume_ceiling(network):.3f}" for network in networks) + "."


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=["5-5-5-3", "4-3-1"])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--kappas", nargs="+", type=int, default=None,
                        help="κ values (default: 0 … diameter)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--thetas", type=Path, default=None,
                        help="an .npz of every run's final θ, one array per row (to polish "
                             "into the reference fronts: benchmarks/rebuild_fronts.py)")
    parser.add_argument("--table-from", type=Path, nargs="+", default=None,
                        help="print the table of these JSON files' rows (merged) and run "
                             "nothing")
    parser.add_argument("--per-seed", action="store_true",
                        help="with --table-from: one line per seed instead of medians")
    parser.add_argument("--refresh", type=Path, default=None,
                        help="recompute this JSON's gaps and margins against the fronts found "
                             "now, rewrite it, and run nothing")
    parser.add_argument("--ceiling", action="store_true",
                        help="print each network's largest hypervolume of one front point and "
                             "run nothing")
    args = parser.parse_args(argv)
    if args.ceiling:
        print(ceiling_line(args.networks))
        return
    if args.refresh is not None:
        rows = refresh(json.loads(args.refresh.read_text())["rows"])
        args.refresh.write_text(json.dumps({"rows": rows}, indent=1))
        print(table(rows))
        return
    if args.table_from is not None:
        print((seed_table if args.per_seed else table)(merged(args.table_from)))
        return
    rows = []
    thetas: dict[str, np.ndarray] = {}
    for network in args.networks:
        env = netmorl.make("robot-paths-v0", network=network)
        kappas = args.kappas or list(range(env.spec.graph.diameter() + 1))
        for variant in args.variants:
            for kappa in kappas:
                if not _fits(env, kappa, VARIANTS[variant]["features"]):
                    continue
                row, final = measure(network, variant, kappa, args.seeds, args.iterations,
                                     args.batch)
                rows.append(row)
                thetas[f"{network}|{variant}|{kappa}|{args.batch}"] = final
                if args.thetas is not None:
                    np.savez_compressed(args.thetas, **thetas)
                print(table(rows[-1:]).splitlines()[-1], f"({rows[-1]['wall_s']:.0f} s)",
                      flush=True)
                if args.json is not None:  # rewritten after each row: a stopped run keeps them
                    args.json.parent.mkdir(parents=True, exist_ok=True)
                    args.json.write_text(json.dumps({"rows": rows}, indent=1))
    print(table(rows))


if __name__ == "__main__":
    main()
