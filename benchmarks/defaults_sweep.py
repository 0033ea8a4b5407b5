"""Are GT-MOAC's defaults good choices? Each field moved alone, measured on the exact front.

For each network and setting (the ``plain`` preset, it with one field changed: the fields
and values of :data:`SETTINGS`, or with several changed together: :data:`CANDIDATES`, whose
``contrast`` is the ``default`` preset): train ``--seeds`` seeds from θ = 0 for
``--iterations`` iterations, evaluate every final policy exactly, and record per seed the
exact ``J``, the gap to the shipped reference front and the Pareto-improvement margin
(docs/measures.md (S.1), (S.2)), the hypervolume against ``J(θ = 0)``, whether ``J`` beats
``J(θ = 0)`` on every objective, and the fall of the exact Pareto-stationarity from θ = 0
(the measure the defaults were first chosen on). Writes one JSON file and prints a markdown
table of medians; docs/gtmoac.md, "How the defaults were chosen", holds it.

    python -m benchmarks.defaults_sweep --networks 3-3-2 5-5-5-3 --seeds 10 --iterations 300 \
        --json benchmarks/results/defaults-sweep.json
    python -m benchmarks.defaults_sweep --settings plain actor_lr=4.0 --seeds 3
    python -m benchmarks.defaults_sweep --settings batch_size=32 --seeds 10 --iterations 150 \
        --json benchmarks/results/defaults-sweep-equal-episodes.json
    python -m benchmarks.defaults_sweep --table-from benchmarks/results/defaults-sweep.json \
        benchmarks/results/defaults-sweep-equal-episodes.json
    python -m benchmarks.defaults_sweep --networks 3-3-2 5-5-5-3 4-3-1 --settings gram=split \
        contrast --seeds 10 --json benchmarks/results/defaults-sweep-contrast.json
    python -m benchmarks.defaults_sweep --refresh benchmarks/results/defaults-sweep.json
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
from benchmarks.kappa_samples import merged, refresh
from netmorl import exact
from netmorl.algos import gtmoac
from netmorl.experiments.fronts.measures import (
    better_than,
    front_gap,
    front_margin,
    point_hypervolume,
)
from netmorl.experiments.fronts.reference import find_reference

#: The swept fields, each with values on either side of its ``plain`` value (``critic_lr`` and
#: ``lambda_momentum`` cannot exceed 1; ``step_features`` is a bool).
SETTINGS: dict[str, tuple[Any, ...]] = {
    "actor_lr": (1.0, 4.0),
    "batch_size": (8, 32),
    "critic_lr": (0.5,),
    "critic_passes": (1, 8),
    "step_features": (False,),
    "lambda_momentum": (0.03, 1.0),
}

#: Candidate defaults that move several fields together: name → overrides of ``plain``.
#: ``contrast`` is the ``contrast`` preset's critic (``pairwise-t`` features, the contrast
#: prior, the split Gram) at 16 episodes per iteration, the ``default`` preset; ``contrast-b64``
#: is the ``contrast`` preset (64 episodes).
CANDIDATES: dict[str, dict[str, Any]] = {
    "gram=split": {"gram": "split"},
    "contrast": {"features": "pairwise-t", "shrink": "contrast", "shrink_prior": 64.0,
                 "gram": "split"},
    "contrast-b64": {"features": "pairwise-t", "shrink": "contrast", "shrink_prior": 64.0,
                     "gram": "split", "batch_size": 64},
}

#: The iterations of every run of the sweep (``--iterations``' default).
ITERATIONS = 300

#: The measures a setting is compared with ``plain`` on: name → +1 where larger is better,
#: −1 where smaller is.
COMPARED: dict[str, int] = {"gap": -1, "margin": -1, "hypervolume": 1}


def setting_names() -> list[str]:
    """``plain``, every ``FIELD=VALUE`` of :data:`SETTINGS` and every name of
    :data:`CANDIDATES`, in order."""
    return ["plain"] + [f"{field}={value}" for field, values in SETTINGS.items()
                          for value in values] + list(CANDIDATES)


def overrides(setting: str) -> dict[str, Any]:
    """The ``gtmoac.preset("plain", ...)`` overrides of a setting name: ``{}`` for
    ``plain``, ``{FIELD: VALUE}`` for ``FIELD=VALUE``, the fields of a candidate.

    Raises:
        ValueError: a name that :func:`setting_names` does not list.
    """
    if setting not in setting_names():
        raise ValueError(f"unknown setting {setting!r}; choose from {setting_names()}")
    if setting == "plain":
        return {}
    if setting in CANDIDATES:
        return dict(CANDIDATES[setting])
    field, _, _ = setting.partition("=")
    value = next(v for v in SETTINGS[field] if f"{field}={v}" == setting)
    return {field: value}


def measure(network: str, setting: str, seeds: int, iterations: int) -> dict[str, Any]:
    """One row: ``seeds`` runs of one (network, setting) from θ = 0, each final policy
    exactly evaluated (module docstring); per-seed lists have ``seeds`` entries."""
    env = netmorl.make("robot-paths-v0", network=network)
    evaluator = exact.evaluator(env)
    front = find_reference("robot-paths-v0", env.kwargs)
    zero_theta = np.zeros(evaluator.shape)
    zero = np.asarray(evaluator.objectives(zero_theta), np.float64)
    ps_zero = evaluator.pareto_stationarity(zero_theta)
    cfg = gtmoac.preset("plain", **overrides(setting))
    start = time.perf_counter()
    keys = jax.random.split(jax.random.key(0), seeds)
    states, _ = gtmoac.make_train_seeds(env, cfg, iterations, seeds)(keys)
    thetas = np.asarray(states.theta, np.float64)
    wall = time.perf_counter() - start
    results = [evaluator.evaluate(thetas[k]) for k in range(seeds)]
    finals = [np.asarray(r.objectives, np.float64) for r in results]
    ps = [r.pareto_stationarity for r in results]
    return {
        "network": network, "setting": setting, "overrides": overrides(setting),
        "batch_size": cfg.batch_size, "kappa": cfg.kappa, "iterations": iterations,
        "seeds": seeds, "J_zero": zero.tolist(), "ps_zero": ps_zero,
        "J": [j.tolist() for j in finals],
        "gap": None if front is None else [front_gap(j, front.points) for j in finals],
        "margin": None if front is None else [front_margin(j, front.points) for j in finals],
        "hypervolume": [point_hypervolume(j, zero) for j in finals],
        "better_than_zero": [all(better_than(j, zero)) for j in finals],
        "ps": ps,
        "ps_fall": [ps_zero / max(p, 1e-300) for p in ps],
        "wall_s": wall,
    }


def better_on(row: dict[str, Any], base: dict[str, Any]) -> list[str]:
    """The measures of :data:`COMPARED` on which ``row``'s median over seeds is strictly
    better than ``base``'s (unrounded; a measure either row lacks is never better)."""
    out = []
    for name, sign in COMPARED.items():
        if row[name] is None or base[name] is None:
            continue
        if sign * (np.median(row[name]) - np.median(base[name])) > 0:
            out.append(name)
    return out


def _bases(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """network → its ``plain`` row."""
    return {r["network"]: r for r in rows if r["setting"] == "plain"}


def winners(rows: list[dict[str, Any]]) -> list[str]:
    """The :func:`label` of each setting whose median beats ``plain``'s on every measure
    of :data:`COMPARED` on every network that has both rows, in row order."""
    bases = _bases(rows)
    by_setting: dict[str, list[bool]] = {}
    for r in rows:
        if r["setting"] == "plain" or r["network"] not in bases:
            continue
        won = len(better_on(r, bases[r["network"]])) == len(COMPARED)
        by_setting.setdefault(label(r), []).append(won)
    return [s for s, won in by_setting.items() if all(won)]


def label(row: dict[str, Any]) -> str:
    """The row's setting, with its iterations where they are not :data:`ITERATIONS`."""
    if row["iterations"] == ITERATIONS:
        return str(row["setting"])
    return f"{row['setting']} at {row['iterations']} iterations"


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per row, medians [min–max] over seeds, the count of seeds better
    than θ = 0 on every objective, the median PS fall and the measures on which the row's
    median beats its network's ``plain`` row (whatever their episodes per iteration B and
    iterations); then, where there are ``plain`` rows, a line naming :func:`winners`."""
    def cell(values: list[float] | None, digits: int) -> str:
        if values is None:
            return "—"
        return f"{np.median(values):.{digits}f} [{min(values):.{digits}f}–{max(values):.{digits}f}]"

    bases = _bases(rows)
    lines = ["| network | setting | B × iterations | gap to front | margin | hypervolume "
             "| all better than θ = 0 | PS fall | median better than `plain` on |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["setting"] == "plain" or r["network"] not in bases:
            versus = ""
        else:
            versus = ", ".join(better_on(r, bases[r["network"]])) or "none"
        lines.append(f"| {r['network']} | `{r['setting']}` | {r['batch_size']} × "
                     f"{r['iterations']} | {cell(r['gap'], 4)} | "
                     f"{cell(r['margin'], 4)} | {cell(r['hypervolume'], 3)} | "
                     f"{sum(r['better_than_zero'])}/{r['seeds']} | "
                     f"{np.median(r['ps_fall']):.1e} | {versus} |")
    if bases:
        won = ", ".join(f"`{s}`" for s in winners(rows)) or "none"
        networks = ", ".join(f"`{n}`" for n in bases)
        lines += ["", f"Better than `plain` on the median gap, margin and hypervolume on "
                      f"{networks}: {won}."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--networks", nargs="+", default=["3-3-2", "5-5-5-3"])
    parser.add_argument("--settings", nargs="+", default=setting_names(),
                        choices=setting_names())
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=ITERATIONS)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table-from", type=Path, nargs="+", default=None,
                        help="print the table of these JSON files' rows (merged) and run "
                             "nothing")
    parser.add_argument("--refresh", type=Path, default=None,
                        help="recompute this JSON's gaps and margins against the fronts found "
                             "now, rewrite it, and run nothing")
    args = parser.parse_args(argv)
    if args.refresh is not None:
        rows = refresh(json.loads(args.refresh.read_text())["rows"])
        args.refresh.write_text(json.dumps({"rows": rows}, indent=1))
        print(table(rows))
        return
    if args.table_from is not None:
        print(table(merged(args.table_from)))
        return
    rows = []
    for network in args.networks:
        for setting in args.settings:
            rows.append(measure(network, setting, args.seeds, args.iterations))
            print(table(rows).splitlines()[-3], f"({rows[-1]['wall_s']:.0f} s)", flush=True)
            if args.json is not None:  # rewritten after each row: a stopped run keeps them
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps({"rows": rows}, indent=1))
    print(table(rows))


if __name__ == "__main__":
    main()
