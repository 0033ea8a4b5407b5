"""The machine-readable summary of the paper and scale studies (``summary.json``).

:func:`study_summary` turns a study's runs into plain JSON data: per network its objectives,
J(θ = 0), the exact reference front's presence and its exact MGDA point, per method and seed
the final exact J, the gap and Pareto-improvement margin to the front (docs/measures.md), the
hypervolume against J(θ = 0), whether exact central MGDA's point dominates it, which
objectives beat θ = 0, PS, the final λ, the numbers one agent sends and receives per
iteration, episodes per iteration, the seconds of the run and whether it converged, and per
pair of methods the set comparison of :func:`~netmorl.experiments.studies.tables.compare_methods`.
Every number is the one the report's tables format, so
:func:`netmorl.experiments.studies.findings.findings` can write the report's reading from it
alone.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from netmorl.experiments.studies.tables import (
    _communication_per_agent,
    _converged_runs,
    _episodes_per_iteration,
    _front_of,
    _zero_point,
    compare_methods,
    run_times,
)

__all__ = ["SUMMARY_FILE", "network_summary", "study_summary"]

SUMMARY_FILE = "summary.json"


def _seed_record(run: Any, front: Any, zero: np.ndarray | None,
                 converged: bool | None) -> dict[str, Any]:
    """One run's final numbers (module docstring); the front's and θ = 0's entries are None
    where the front or J(θ = 0) is missing or J is a sampled estimate."""
    from netmorl.experiments.fronts.measures import (
        better_than,
        front_gap,
        front_margin,
        point_hypervolume,
    )
    from netmorl.mo import dominates

    summary = run.summary
    J = np.asarray(summary["J"], dtype=np.float64)
    exact = bool(summary.get("J_exact"))
    on_front = front is not None and exact
    start = zero if exact else None
    total, compile_s, run_s = run_times(run)
    return {
        "seed": summary.get("seed"),
        "J": [float(v) for v in J],
        "J_exact": exact,
        "gap": float(front_gap(J, front.points)) if on_front else None,
        "margin": float(front_margin(J, front.points)) if on_front else None,
        "dominated_by_mgda": bool(dominates(front.mgda_point, J)) if on_front else None,
        "better_than_zero": None if start is None else better_than(J, start),
        "hypervolume": None if start is None else float(point_hypervolume(J, start)),
        "pareto_stationarity": float(summary["pareto_stationarity"]),
        "lambda": [float(v) for v in summary["lambda"]],
        "comm_per_agent_iteration": _communication_per_agent(run),
        "episodes_per_iteration": _episodes_per_iteration(summary),
        "agent_steps": int(summary["agent_steps"]),
        "total_s": total,
        "compile_s": compile_s,
        "run_s": run_s,
        "converged": converged,
    }


def network_summary(network: str, by_method: Mapping[str, Sequence[Any]]) -> dict[str, Any]:
    """The summary of one network: ``by_method`` maps a method label to its runs
    (:class:`~netmorl.experiments.run_store.run.RunResult`), in the report's order."""
    runs0 = next(iter(by_method.values()))
    front = _front_of(runs0)
    zero = _zero_point(runs0)
    methods = []
    for label, runs in by_method.items():
        converged = _converged_runs(runs)
        methods.append({
            "label": label,
            "algo": runs[0].summary.get("algo"),
            "preset": runs[0].summary.get("preset"),
            "seeds": [_seed_record(r, front, zero, c)
                      for r, c in zip(runs, converged, strict=True)],
        })
    comparisons = []
    labels = list(by_method)
    points = {k: np.asarray([r.summary["J"] for r in v], dtype=np.float64)
              for k, v in by_method.items()}
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            c = compare_methods(points[a], points[b])
            comparisons.append({
                "a": a, "b": b, "eps_ab": float(c["eps_ab"]), "eps_ba": float(c["eps_ba"]),
                "a_dominates": int(c["a_dominates"]), "b_dominates": int(c["b_dominates"]),
                "pairs": int(c["pairs"]), "verdict": c["verdict"]})
    return {
        "network": network,
        "n_agents": runs0[0].summary.get("n_agents"),
        "objectives": list(runs0[0].objectives),
        "J_zero": None if zero is None else [float(v) for v in zero],
        "pareto_stationarity_zero": runs0[0].summary.get("pareto_stationarity_initial"),
        "exact_front": front is not None,
        "mgda_point": None if front is None else [float(v) for v in front.mgda_point],
        "methods": methods,
        "comparisons": comparisons,
    }


def study_summary(study: str, command: str, mode: str, budget: Any,
                  results: Mapping[str, Mapping[str, Sequence[Any]]]) -> dict[str, Any]:
    """The whole study's summary: ``study`` (``paper`` / ``scale``), the ``command`` that
    reproduces it, its ``mode`` (``full`` / ``quick`` / ``custom-budget``), the
    :class:`~netmorl.experiments.studies.paper.Budget` and ``{network: {label: runs}}``."""
    return {
        "study": study,
        "command": command,
        "mode": mode,
        "budget": {"iterations": budget.iterations, "seeds": budget.seeds,
                   "eval_every": budget.eval_every},
        "networks": [network_summary(net, by_method) for net, by_method in results.items()],
    }
