"""The ``cacc-v0`` study: neural GT-MOAC's κ sweep and its baselines on the CACC platoon.

``netmorl reproduce cacc [--quick] --out DIR`` trains, on ``cacc-v0`` (``n = 8`` vehicles,
both scenarios: catch-up and slow-down), every method of :data:`METHODS` from the same
initial parameters of each seed and with the same budget of **agent-steps** (same batch
``B``, horizon ``H``, ``n`` and iterations, so ``B·H·n`` per iteration for all):

* neural GT-MOAC with ``κ = κ_r = 0`` (independent learners), ``1``, ``2`` and ``7``
  (``κ = n − 1`` covers the platoon: the centralized, MAPPO-like critic), central λ;
* a scalarized learner: λ fixed to the paper's reward weights ``(1, 1, 0.1, 5)``
  (:data:`netmorl.envs.cacc.PAPER_WEIGHTS`), κ = 1;
* MOMAland's MOMAPPO (:data:`MOMAPPO`) on the environment's PettingZoo view, scalarized with
  the same weights, for the same agent-steps (:mod:`netmorl.experiments.studies.cacc_momappo`).

Each run's final policy is measured by Monte Carlo J on held-out evaluation seeds with a
bootstrap interval (docs/measures.md, eqs. (MC.1)-(MC.2); the run summary's ``sampled``
block), its hypervolume to the fixed reference point (MC.3) and its additive ε (MC.4) to the
shipped reference front of its environment's arguments
(:func:`netmorl.experiments.fronts.sampled.shipped_front`: for the quick study's ``H = 100``
the long run of ``benchmarks/cacc_reference_front.py``, for the paper's ``H = 600`` the
action mixtures; none, and no ε, for other arguments); a method's front is the non-dominated
set of its seeds' J. The costs per iteration
are its compute seconds (the run's loop time over its iterations, compilation excluded;
MOMAPPO's, whose steps compile as they run, included) and its communication (the
``comm_total`` numbers of the runs' rows: docs/neural.md; MOMAPPO's centralised critic reads
every vehicle's ``d`` observations at every step, ``n·d·B·H`` numbers per iteration).

Writes ``DIR/cacc.json`` (every run's numbers, the method summaries), ``DIR/report.md``
(its tables are formatted from that JSON) and ``DIR/plots/`` (κ curves, a front).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from netmorl.experiments.run_store import store
from netmorl.experiments.run_store.spec import RunSpec

__all__ = ["METHODS", "MOMAPPO", "SCENARIOS", "CaccBudget", "CaccMethod", "cacc_budget",
           "paper_score", "report_text", "reproduce_cacc", "tiny_budget", "with_preset"]

#: The paper's reward weights (headway, speed, comfort, safety): ``w · J`` is its reward.
PAPER_WEIGHTS = (1.0, 1.0, 0.1, 5.0)
OBJECTIVES = ("headway", "speed", "comfort", "safety")
#: A run whose J speed and J comfort are both above minus this is at the coasting corner.
COASTING_TOLERANCE = 0.5
#: The scenarios of the study, in the report's order.
SCENARIOS = ("catchup", "slowdown")
#: The label of MOMAland's MOMAPPO in the study.
MOMAPPO = "MOMAPPO (MOMAland, paper weights)"


@dataclass(frozen=True)
class CaccMethod:
    """One learner of the study: a label and neural GT-MOAC config overrides."""

    label: str
    overrides: dict[str, Any] = field(default_factory=dict)
    kappa: int | None = None  # on the κ curve where set


#: The methods, in the report's order.
METHODS: tuple[CaccMethod, ...] = (
    CaccMethod("independent (κ = 0)", {"kappa": 0, "reward_hop": 0}, 0),
    CaccMethod("GT-MOAC κ = 1", {"kappa": 1}, 1),
    CaccMethod("GT-MOAC κ = 2", {"kappa": 2}, 2),
    CaccMethod("centralized (κ = 7)", {"kappa": 7}, 7),
    CaccMethod("scalarized (paper weights)",
               {"kappa": 1, "lambda_mode": "fixed", "preference": list(PAPER_WEIGHTS)}),
)


@dataclass(frozen=True)
class CaccBudget:
    """What a study run costs: seeds, iterations, and the episode and network sizes."""

    seeds: int
    iterations: int
    horizon: int
    batch_size: int
    hidden: int
    critic_passes: int
    n: int = 8
    scenarios: tuple[str, ...] = SCENARIOS
    #: Joint steps per MOMAPPO update (None: netmorl's default of its Config, 128).
    momappo_steps_per_update: int | None = None
    momappo: bool = True
    #: The neural GT-MOAC preset the runs start from (:func:`with_preset` sets its hidden
    #: width and critic passes as the budget's).
    preset: str = "default"

    def env_kwargs(self, scenario: str) -> dict[str, Any]:
        return {"n": self.n, "scenario": scenario, "horizon": self.horizon}

    def config(self) -> dict[str, Any]:
        return {"batch_size": self.batch_size, "hidden": self.hidden,
                "critic_passes": self.critic_passes, "time_input": "fraction"}


def cacc_budget(quick: bool) -> CaccBudget:
    """The full study (5 seeds, 200 iterations of 16 episodes of the paper's 600 steps) or
    ``--quick`` (2 seeds, 20 iterations of 8 episodes of 100 steps, a smaller network), each
    on both scenarios."""
    if quick:
        return CaccBudget(seeds=2, iterations=20, horizon=100, batch_size=8, hidden=32,
                          critic_passes=4)
    return CaccBudget(seeds=5, iterations=200, horizon=600, batch_size=16, hidden=64,
                      critic_passes=8)


def with_preset(budget: CaccBudget, name: str) -> CaccBudget:
    """``budget`` whose neural runs are those of the neural GT-MOAC preset ``name``: its
    hidden width and critic passes replace the budget's (the other budget fields, the same
    agent-steps, stay); an unknown name refused."""
    from dataclasses import replace

    from netmorl.algos.neural import PRESETS

    if name not in PRESETS:
        raise ValueError(f"unknown neural GT-MOAC preset {name!r}; choose one of "
                         f"{sorted(PRESETS)}")
    cfg = PRESETS[name]
    return replace(budget, preset=name, hidden=cfg.hidden, critic_passes=cfg.critic_passes)


def tiny_budget() -> CaccBudget:
    """Two iterations on short episodes of 2 vehicles (MOMAPPO: two updates of 20 steps):
    what the tests run."""
    return CaccBudget(seeds=2, iterations=2, horizon=10, batch_size=2, hidden=8,
                      critic_passes=1, n=2, momappo_steps_per_update=20)


def study_methods(budget: CaccBudget) -> tuple[CaccMethod, ...]:
    """:data:`METHODS` with the centralized κ set to ``n − 1`` (the platoon's diameter)."""
    out = []
    for method in METHODS:
        if method.kappa is not None and method.kappa >= 7:
            kappa = budget.n - 1
            method = CaccMethod(f"centralized (κ = {kappa})", {"kappa": kappa}, kappa)
        elif method.kappa is not None and method.kappa >= budget.n - 1:
            continue  # a short platoon: this κ already covers it
        out.append(method)
    return tuple(out)


def paper_score(j: Sequence[float]) -> float:
    """``w · J`` with the paper's weights (its scalarized return; higher is better)."""
    return float(np.dot(PAPER_WEIGHTS, np.asarray(j, np.float64)))


def _spec(budget: CaccBudget, method: CaccMethod, seed: int, scenario: str) -> RunSpec:
    return RunSpec(env_id="cacc-v0", env_kwargs=budget.env_kwargs(scenario), algo="neural",
                   preset=budget.preset, overrides={**budget.config(), **method.overrides},
                   iterations=budget.iterations, seed=seed, eval_every=0)


def _run_record(method: str, scenario: str, seed: int, run_name: str,
                sampled: dict[str, Any], run_s: float, iterations: int, compile_s: float | None,
                comm: float, agent_steps: int, read_back: bool) -> dict[str, Any]:
    return {
        "method": method, "scenario": scenario, "seed": seed, "run_name": run_name,
        "J": sampled["J_mean"], "J_low": sampled["J_low"], "J_high": sampled["J_high"],
        "paper_score": paper_score(sampled["J_mean"]),
        "hypervolume": sampled.get("hypervolume"),
        "epsilon": sampled.get("epsilon_to_front"),
        "seconds_per_iteration": run_s / iterations, "compile_s": compile_s,
        "comm_per_iteration": comm, "agent_steps": int(agent_steps),
        "read_back": bool(read_back),
    }


def _column_mean(path: Path, column: str) -> float:
    import csv

    with open(path, newline="") as handle:
        values = [float(r[column]) for r in csv.DictReader(handle)
                  if int(r["iteration"]) >= 0 and r.get(column)]
    return float(np.mean(values)) if values else float("nan")


def _mean_or_none(values: Sequence[float | None]) -> float | None:
    kept = [float(v) for v in values if v is not None]
    return float(np.mean(kept)) if len(kept) == len(values) and kept else None


def summarize_method(label: str, runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean J over seeds, the front of the seeds' J, the mean hypervolume and ε (None where a
    run has none), the mean costs."""
    from netmorl.mo import pareto_front

    points = np.asarray([r["J"] for r in runs], np.float64)
    return {
        "method": label, "scenario": runs[0]["scenario"], "seeds": len(runs),
        "J_mean": points.mean(axis=0).tolist(),
        "paper_score_mean": float(np.mean([r["paper_score"] for r in runs])),
        "paper_score_min": float(np.min([r["paper_score"] for r in runs])),
        "paper_score_max": float(np.max([r["paper_score"] for r in runs])),
        "hypervolume_mean": _mean_or_none([r["hypervolume"] for r in runs]),
        "epsilon_mean": _mean_or_none([r["epsilon"] for r in runs]),
        "front": pareto_front(points).tolist(),
        "seconds_per_iteration": float(np.mean([r["seconds_per_iteration"] for r in runs])),
        "comm_per_iteration": float(np.mean([r["comm_per_iteration"] for r in runs])),
        "agent_steps": int(runs[0]["agent_steps"]),
    }


def _with_epsilon(measures: dict[str, Any], front: np.ndarray | None) -> dict[str, Any]:
    """``measures`` with ``epsilon_to_front`` (eq. (MC.4)) of its ``J_mean`` to the front
    shipped now (None where none is of the run's arguments): a run read back is measured
    against the front of the latest long run, not the one of its training time."""
    from netmorl.experiments.fronts import sampled

    eps = None if front is None else sampled.epsilon_to_front(measures["J_mean"], front)
    return {**measures, "epsilon_to_front": eps}


def _neural_runs(root: Path, budget: CaccBudget, scenario: str,
                 log: Callable[[str], None] | None) -> list[dict[str, Any]]:
    from netmorl.experiments.fronts import sampled
    from netmorl.experiments.run_store.run import compile_spec, is_finished, load_summary, run

    records = []
    for method in study_methods(budget):
        compiled = None
        for seed in range(budget.seeds):
            spec = _spec(budget, method, seed, scenario)
            run_dir = root / "runs" / spec.run_name()
            read_back = is_finished(run_dir, spec)
            if read_back:
                summary = load_summary(run_dir)
            else:
                compiled = compile_spec(spec) if compiled is None else compiled
                summary = run(spec, run_dir, resume=run_dir.exists(), progress=False,
                              compiled=compiled)
            measures = _with_epsilon(summary["sampled"], sampled.shipped_front(spec.make_env()))
            records.append(_run_record(
                method.label, scenario, seed, spec.run_name(), measures, summary["run_s"],
                spec.iterations, summary["compile_s"],
                _column_mean(run_dir / "metrics.csv", "comm_total"), summary["agent_steps"],
                read_back))
            if log is not None:
                log(f"{scenario} {method.label} seed {seed}: paper score "
                    f"{records[-1]['paper_score']:.1f}")
    return records


def _momappo_runs(root: Path, budget: CaccBudget, scenario: str,
                  log: Callable[[str], None] | None) -> list[dict[str, Any]]:
    from netmorl.envs import make
    from netmorl.experiments.fronts import sampled
    from netmorl.experiments.run_store.run import SAMPLED_EPISODES_PER_SEED, SAMPLED_SEEDS
    from netmorl.experiments.studies.cacc_momappo import run_momappo

    env = make("cacc-v0", **budget.env_kwargs(scenario))
    front = sampled.shipped_front(env)
    joint_steps = budget.iterations * budget.batch_size * budget.horizon
    comm = float(budget.n * env.observed_spec.obs_dim * budget.batch_size * budget.horizon)
    records = []
    for seed in range(budget.seeds):
        name = f"momappo-{scenario}-seed{seed}"
        result = run_momappo(
            env, root / "runs" / name, joint_steps=joint_steps, iterations=budget.iterations,
            seed=seed, weights=PAPER_WEIGHTS, front=front,
            steps_per_update=budget.momappo_steps_per_update,
            evaluation={"seeds": sampled.evaluation_seeds(SAMPLED_SEEDS),
                        "episodes_per_seed": SAMPLED_EPISODES_PER_SEED})
        records.append(_run_record(MOMAPPO, scenario, seed, name,
                                   _with_epsilon(result["sampled"], front),
                                   result["run_s"], budget.iterations, None, comm,
                                   result["agent_steps"], result["read_back"]))
        if log is not None:
            log(f"{scenario} {MOMAPPO} seed {seed}: paper score "
                f"{records[-1]['paper_score']:.1f}")
    return records


def reproduce_cacc(out_dir: str | Path, *, quick: bool = False, budget: CaccBudget | None = None,
                   log: Callable[[str], None] | None = None, fmt: str = "png") -> Path:
    """Run the study into ``out_dir`` (module docstring); returns the report's path. A
    finished run of an earlier call is read back, not trained again."""
    budget = cacc_budget(quick) if budget is None else budget
    root = Path(out_dir)
    started = time.perf_counter()
    records: list[dict[str, Any]] = []
    labels = [m.label for m in study_methods(budget)] + ([MOMAPPO] if budget.momappo else [])
    for scenario in budget.scenarios:
        records += _neural_runs(root, budget, scenario, log)
        if budget.momappo:
            records += _momappo_runs(root, budget, scenario, log)
    summaries = [summarize_method(label, [r for r in records if r["method"] == label
                                          and r["scenario"] == scenario])
                 for scenario in budget.scenarios for label in labels]
    payload = {
        "budget": asdict(budget), "quick": quick, "objectives": list(OBJECTIVES),
        "paper_weights": list(PAPER_WEIGHTS),
        "kappa_of": {m.label: m.kappa for m in study_methods(budget) if m.kappa is not None},
        "runs": records, "methods": summaries,
        "wall_time_s": time.perf_counter() - started,
    }
    store.atomic_write_json(root / "cacc.json", payload)
    plot_names = _plots(root / "plots", payload, fmt)
    report = root / "report.md"
    report.write_text(report_text(payload, plot_names))
    return report


def _plots(folder: Path, payload: dict[str, Any], fmt: str) -> list[str]:
    """Per scenario: κ curves (each objective and the paper score against κ) and the
    headway-speed front; the files' names (none where matplotlib is not installed)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    kappas = sorted(payload["kappa_of"].items(), key=lambda kv: kv[1])
    names = []
    for scenario in payload["budget"]["scenarios"]:
        by_label = {m["method"]: m for m in payload["methods"] if m["scenario"] == scenario}
        runs = [r for r in payload["runs"] if r["scenario"] == scenario]
        fig, axes = plt.subplots(1, 5, figsize=(16, 3.2))
        x = [k for _, k in kappas]
        for index, name in enumerate([*payload["objectives"], "paper score w·J"]):
            ax = axes[index]
            for label, kappa in kappas:
                ys = [r["paper_score"] if index == 4 else r["J"][index]
                      for r in runs if r["method"] == label]
                ax.scatter([kappa] * len(ys), ys, s=10, color="0.6")
            means = [by_label[label]["paper_score_mean"] if index == 4
                     else by_label[label]["J_mean"][index] for label, _ in kappas]
            ax.plot(x, means, marker="o")
            ax.set_xlabel("κ")
            ax.set_title(f"{name} ({scenario})" if index == 0 else name)
        fig.tight_layout()
        names.append(f"kappa-{scenario}.{fmt}")
        fig.savefig(folder / names[-1])
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(4.5, 3.5))
        for summary in by_label.values():
            front = np.asarray(summary["front"])
            ax.scatter(front[:, 0], front[:, 1], label=summary["method"], s=14)
        ax.set_xlabel("J headway (−m²)")
        ax.set_ylabel("J speed (−(m/s)²)")
        ax.set_title(scenario)
        ax.legend(fontsize=6)
        fig.tight_layout()
        names.append(f"front-{scenario}.{fmt}")
        fig.savefig(folder / names[-1])
        plt.close(fig)
    return names


def _f(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _g(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"


def _read_back_note(runs: Sequence[dict[str, Any]]) -> str:
    count = sum(bool(r.get("read_back")) for r in runs)
    return f" ({count} of {len(runs)} runs read back from an earlier call)" if count else ""


def report_text(payload: dict[str, Any], plot_names: Sequence[str] = ()) -> str:
    """``report.md`` from the study's JSON (every number in it comes from ``payload``)."""
    budget = payload["budget"]
    steps = budget["batch_size"] * budget["horizon"] * budget["n"]
    preset = budget.get("preset", "default")
    objectives = payload["objectives"]
    lines = [
        "# cacc-v0: neural GT-MOAC, its κ sweep and its baselines", "",
        f"{'Quick' if payload['quick'] else 'Full'} study: scenarios "
        f"{', '.join(budget['scenarios'])}; n = {budget['n']} vehicles, H = "
        f"{budget['horizon']} steps, B = {budget['batch_size']} episodes, "
        f"{budget['iterations']} iterations ({steps} agent-steps each, the same for every "
        f"method), {budget['seeds']} seeds; hidden width {budget['hidden']}, "
        f"{budget['critic_passes']} critic passes"
        f"{'' if preset == 'default' else f' (neural GT-MOAC preset {preset})'}. Wall time "
        f"of the call that wrote this report {_f(payload['wall_time_s'] / 60)} min"
        f"{_read_back_note(payload['runs'])}.", "",
        "J is the Monte Carlo J of each run's final policy on held-out evaluation seeds "
        "(docs/measures.md); the paper score is w·J with the paper's weights "
        f"w = {tuple(payload['paper_weights'])} (higher is better); HV the hypervolume of "
        "a run's J to the environment's fixed reference point (mean over seeds); ε the "
        "additive ε of a run's J to the shipped sampled reference front of its "
        "environment's arguments (mean over seeds; '-' where none was built for them). "
        "Costs are per "
        "iteration: compute seconds (compilation excluded, except for MOMAPPO) and numbers "
        "communicated.", "",
    ]
    for scenario in budget["scenarios"]:
        lines += [f"## {scenario}: methods", "",
                  "| method | " + " | ".join(f"J {o}" for o in objectives)
                  + " | paper score mean [min, max] | HV | ε | front points | s / iteration "
                    "| comm / iteration |",
                  "|---" * (len(objectives) + 7) + "|"]
        for m in (m for m in payload["methods"] if m["scenario"] == scenario):
            lines.append(
                f"| {m['method']} | " + " | ".join(_f(v) for v in m["J_mean"])
                + f" | {_f(m['paper_score_mean'])} [{_f(m['paper_score_min'])}, "
                f"{_f(m['paper_score_max'])}] | {_g(m['hypervolume_mean'])} | "
                f"{_f(m['epsilon_mean'])} | {len(m['front'])} | "
                f"{_f(m['seconds_per_iteration'], 3)} | {_f(m['comm_per_iteration'], 0)} |")
        lines += ["", f"## {scenario}: per seed", "",
                  "| method | seed | " + " | ".join(
                      f"J {o} [95 % interval]" for o in objectives) + " | paper score | ε |",
                  "|---" * (len(objectives) + 4) + "|"]
        for r in (r for r in payload["runs"] if r["scenario"] == scenario):
            cells = [f"{_f(v)} [{_f(lo)}, {_f(hi)}]"
                     for v, lo, hi in zip(r["J"], r["J_low"], r["J_high"], strict=True)]
            lines.append(f"| {r['method']} | {r['seed']} | " + " | ".join(cells)
                         + f" | {_f(r['paper_score'])} | {_f(r['epsilon'])} |")
        lines.append("")
    lines += ["## What it shows", ""]
    for scenario in budget["scenarios"]:
        methods = [m for m in payload["methods"] if m["scenario"] == scenario]
        runs = [r for r in payload["runs"] if r["scenario"] == scenario]
        best = max(methods, key=lambda m: m["paper_score_mean"])
        coasting = [r for r in runs if min(r["J"][1], r["J"][2]) > -COASTING_TOLERANCE]
        lines.append(
            f"{scenario}: highest mean paper score {best['method']} "
            f"({_f(best['paper_score_mean'])}); {len(coasting)} of {len(runs)} runs ended at "
            f"(nearly) the coasting policy (J speed and J comfort within {COASTING_TOLERANCE}"
            " of 0).")
        lines.append("")
    lines += ["The coasting policy keeps every vehicle's speed and never closes a gap: "
              "in catch-up it is perfect on speed, comfort and safety and worst on headway "
              "(a Pareto-optimal corner, since 0 is the best value of those three). "
              "MOMAPPO trains on the PettingZoo view one Python step at a time, with "
              "MOMAland's reward normalisation before the scalarization.", ""]
    if payload["quick"]:
        lines += ["Quick mode shortens episodes (H = 100 instead of the paper's 600), the "
                  "batch, the networks and the number of iterations: its runs have not "
                  "converged, so differences between methods are mostly noise. Its ε is to "
                  "the front of the long run at these episodes (docs/measures.md, "
                  "section 4).", ""]
    lines += [f"![{name}](plots/{name})" for name in plot_names]
    return "\n".join(lines) + "\n"
