"""The paper's study, reproduced, and its extension to wide networks.

:func:`reproduce_paper` — robot paths ``3-3-2`` (6 robots): GT-MOAC with κ = 1 in the
``paper`` preset (``plain`` without the baseline, as the study), the ``plain`` preset (the
``local`` critic with the state baseline) and the ``default`` preset (the contrast critic)
against exact central MGDA; ``5-5-5-3`` (10 robots): the same plus MOAC. Every run starts from
θ = 0; 10 seeds (3 with ``quick``). Exact central MGDA is deterministic (exact gradients, no
sampling), so it runs once per network.

:func:`reproduce_scale` — GT-MOAC (``plain``) against MOAC on ``L-L-L-L/2`` networks with
two robots per start node, n = 2L ∈ {20, 40, 100, 400}; exact (factorised) evaluation
throughout; 5 seeds (2 with ``quick``).

Both go through :func:`netmorl.experiments.sweeps.sweep.sweep` into ``out_dir`` (``runs/``,
``results.csv``; a re-run skips finished runs and resumes unfinished ones), then write
``out_dir/report.md`` (one table per network: exact final objectives and exact
Pareto-stationarity, mean ± std over seeds, the final λ, wall time and agent-steps per run),
the plots under ``out_dir/plots/`` and ``out_dir/summary.json``, the per-seed numbers of the
tables (:mod:`netmorl.experiments.studies.study_summary`) from which
:func:`netmorl.experiments.studies.findings.findings` writes the findings in words.

JAX compiles every run's update anew (a run builds its own environment and closure). The
study turns on JAX's persistent compilation cache (``$JAX_COMPILATION_CACHE_DIR``, else
``out_dir/.jax_cache``) so that the seeds of one method share one XLA compilation, in this
process and in the workers of the ``process`` backend.
"""

from __future__ import annotations

import datetime
import os
import platform
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from netmorl.experiments import plots
from netmorl.experiments.run_store import store
from netmorl.experiments.run_store.spec import RunSpec
from netmorl.experiments.studies.tables import (
    CONVERGED_RTOL,
    _front_of,
    _zero_point,
    compare_methods,
    comparison_table,
    cost_table,
    has_converged,
    interpret,
    run_times,
    summary_table,
    utility_table,
)

__all__ = [
    "Budget",
    "CONVERGED_RTOL",
    "Method",
    "PAPER_NETWORKS",
    "SCALE_ROBOTS",
    "compare_methods",
    "comparison_table",
    "cost_table",
    "has_converged",
    "interpret",
    "paper_budget",
    "paper_specs",
    "reproduce_paper",
    "reproduce_scale",
    "run_times",
    "scale_budget",
    "scale_network",
    "scale_specs",
    "summary_table",
]

ENV_ID = "robot-paths-v0"
#: The study's networks; MOAC joins the comparison on those of ``MOAC_NETWORKS``.
PAPER_NETWORKS: tuple[str, ...] = ("3-3-2", "5-5-5-3")
MOAC_NETWORKS: tuple[str, ...] = ("5-5-5-3",)
#: Robots n of the scale study (n = 2L on ``L-L-L-L/2``).
SCALE_ROBOTS: tuple[int, ...] = (20, 40, 100, 400)
REPORT_FILE = "report.md"
PLOTS_DIR = "plots"


@dataclass(frozen=True)
class Budget:
    """How long a study runs: the knobs ``quick`` turns, and tests shrink further.

    Attributes:
        iterations: updates of θ per run.
        seeds: seeds per stochastic method (seeds 0 … seeds−1).
        eval_every: exact J and PS every this many iterations (and at θ₀ and the end).
        robots: the n of the scale study (ignored by the paper study).
    """

    iterations: int
    seeds: int
    eval_every: int
    robots: tuple[int, ...] = SCALE_ROBOTS

    def __post_init__(self) -> None:
        for name in ("iterations", "seeds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"budget {name} must be a positive integer, got {value!r}")
        if isinstance(self.eval_every, bool) or not isinstance(self.eval_every, int) or (
            self.eval_every < 0
        ):
            raise ValueError(f"budget eval_every must be an integer >= 0, got {self.eval_every!r}")
        if not self.robots or any(
            not isinstance(n, int) or n < 2 or n % 2 for n in self.robots
        ):
            raise ValueError(f"budget robots must be even integers >= 2, got {self.robots!r}")


def paper_budget(quick: bool) -> Budget:
    """Full: 10 seeds × 1000 iterations. Quick: 3 seeds × 300 iterations (minutes on 2 cores)."""
    if quick:
        return Budget(iterations=300, seeds=3, eval_every=10)
    return Budget(iterations=1000, seeds=10, eval_every=10)


def scale_budget(quick: bool) -> Budget:
    """Full: 5 seeds × 500 iterations. Quick: 2 seeds × 100 iterations."""
    if quick:
        return Budget(iterations=100, seeds=2, eval_every=10)
    return Budget(iterations=500, seeds=5, eval_every=25)


@dataclass(frozen=True)
class Method:
    """One compared method: a label and what it runs.

    Attributes:
        label: the name in tables and legends.
        algo: ``gtmoac``, ``moac`` or ``central``.
        preset: the algorithm's preset.
        overrides: config fields set on top of the preset.
        deterministic: True when seeds cannot change the run (exact central MGDA): it then
            runs with seed 0 only.
    """

    label: str
    algo: str
    preset: str = "default"
    overrides: Mapping[str, Any] | None = None
    deterministic: bool = False


GTMOAC_PAPER = Method("GT-MOAC κ=1 (paper: plain, no baseline)", "gtmoac", "paper", {"kappa": 1})
GTMOAC_PLAIN = Method("GT-MOAC κ=1 (plain: local critic, baseline)", "gtmoac", "plain",
                      {"kappa": 1})
GTMOAC_DEFAULT = Method("GT-MOAC κ=1 (default: contrast critic)", "gtmoac", "default",
                        {"kappa": 1})
CENTRAL = Method("exact central MGDA", "central", deterministic=True)
#: GT-MOAC's episodes per iteration in its ``default`` preset; MOAC samples as many in the
#: studies, so that the two spend equal samples per iteration (the cost table shows it).
EQUAL_BATCH = 16
MOAC = Method("MOAC (centralized critic)", "moac", overrides={"batch_size": EQUAL_BATCH})


def paper_methods(network: str) -> tuple[Method, ...]:
    """The methods compared on a network of the paper's study."""
    methods = (GTMOAC_PAPER, GTMOAC_PLAIN, GTMOAC_DEFAULT, CENTRAL)
    return (*methods, MOAC) if network in MOAC_NETWORKS else methods


def scale_network(robots: int) -> str:
    """``L-L-L-L/2`` with L = robots / 2 (two robots per start node): 20 → ``10-10-10-5``."""
    if robots < 2 or robots % 2:
        raise ValueError(f"the scale study needs an even number of robots >= 2, got {robots}")
    width = robots // 2
    return f"{width}-{width}-{width}-{max(1, width // 2)}"


def _specs(
    network: str, methods: Sequence[Method], budget: Budget
) -> list[tuple[Method, RunSpec]]:
    out = []
    for method in methods:
        seeds = [0] if method.deterministic else range(budget.seeds)
        for seed in seeds:
            spec = RunSpec(
                env_id=ENV_ID,
                env_kwargs={"network": network, "robots_per_start": 2},
                algo=method.algo,
                preset=method.preset,
                overrides=dict(method.overrides or {}),
                iterations=budget.iterations,
                seed=seed,
                eval_every=budget.eval_every,
            )
            out.append((method, spec))
    return out


def paper_specs(budget: Budget) -> dict[str, list[tuple[Method, RunSpec]]]:
    """``{network: [(method, spec), …]}`` of the paper's study."""
    return {net: _specs(net, paper_methods(net), budget) for net in PAPER_NETWORKS}


def scale_specs(budget: Budget) -> dict[str, list[tuple[Method, RunSpec]]]:
    """``{network: [(method, spec), …]}`` of the scale study (GT-MOAC ``plain`` vs MOAC:
    the ``default`` preset's ``pairwise-t`` critic has 77,760 weights per agent and objective
    at n = 400 where ``plain``'s ``local`` one has 159)."""
    methods = (Method("GT-MOAC κ=1 (plain)", "gtmoac", "plain", {"kappa": 1}), MOAC)
    return {scale_network(n): _specs(scale_network(n), methods, budget) for n in budget.robots}


# ---- running -------------------------------------------------------------------------------
def enable_compilation_cache(out_dir: Path) -> Path | None:
    """Turn on JAX's persistent compilation cache (here and in spawned workers).

    Uses ``$JAX_COMPILATION_CACHE_DIR`` when set, else ``out_dir/.jax_cache``. Returns the
    directory (None where the cache is off or unusable)."""
    from netmorl.experiments.run_store.cache import enable_compilation_cache as enable

    return enable(out_dir / ".jax_cache")


def _run_all(
    groups: Mapping[str, Sequence[tuple[Method, RunSpec]]],
    out_dir: Path,
    backend: str,
    workers: int | None,
    progress: bool,
) -> dict[str, dict[str, list[Any]]]:
    """Run every spec in one sweep; ``{network: {method label: [RunResult, …]}}``."""
    from netmorl.experiments.run_store.run import load_run
    from netmorl.experiments.sweeps.sweep import RUNS_DIR, sweep

    specs = [spec for pairs in groups.values() for _, spec in pairs]
    rows = sweep(specs, out_dir, backend=backend, workers=workers, progress=progress)
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        first = failed[0]
        raise RuntimeError(
            f"{len(failed)} of {len(rows)} runs failed (first: {first['run_name']}: "
            f"{first['error']}); see {out_dir / 'results.csv'}"
        )
    results: dict[str, dict[str, list[Any]]] = {}
    for network, pairs in groups.items():
        by_method: dict[str, list[Any]] = {}
        for method, spec in pairs:
            result = load_run(out_dir / RUNS_DIR / spec.run_name())
            by_method.setdefault(method.label, []).append(result)
        results[network] = by_method
    return results


# ---- the report ----------------------------------------------------------------------------
def _curves(by_method: Mapping[str, Sequence[Any]]) -> dict[str, list[plots.RunCurves]]:
    return {
        label: [plots.curves_from_rows(r.rows, r.objectives, r.summary) for r in runs]
        for label, runs in by_method.items()
    }


def _machine() -> str:
    import jax

    cpu = platform.processor() or platform.machine()
    return (
        f"{platform.system()} {platform.machine()} ({cpu}), {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}, JAX {jax.__version__} on "
        f"{jax.default_backend()}"
    )


def _load_average() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:  # not available on this platform
        return "unknown"


def _network_section(
    network: str,
    by_method: Mapping[str, Sequence[Any]],
    out_dir: Path,
    *,
    heading: str,
    fmt: str = "png",
) -> tuple[str, str]:
    """``(markdown section, tables)`` of one network, writing its plots."""
    from netmorl.experiments.plots.seed_plots import plot_seed_strips

    some = next(iter(by_method.values()))[0]
    objectives = some.objectives
    n = some.summary.get("n_agents")
    front = _front_of(next(iter(by_method.values())))
    table = summary_table(by_method, objectives, front)
    costs = cost_table(by_method)
    compared = comparison_table(by_method)
    utilities = utility_table(by_method, objectives, front)
    prefix = network.replace("-", "_") + "_"
    title = f"{network} ({n} robots)"
    figures = plots.method_figures(
        _curves(by_method), out_dir / PLOTS_DIR, prefix=prefix, title=title, fmt=fmt
    )
    references: dict[str, Any] = {}
    zero = _zero_point(next(iter(by_method.values())))
    if zero is not None:
        references["θ = 0"] = zero
    if front is not None:
        references["exact MGDA from θ = 0"] = front.mgda_point
    strips = plot_seed_strips(
        {label: np.asarray([r.summary["J"] for r in runs]) for label, runs in by_method.items()},
        objectives, out_dir / PLOTS_DIR / f"{prefix}seeds.{plots.check_format(fmt)}",
        references=references, title=f"{title}: final J of every seed",
    )
    images = "\n\n".join(
        f"![{p.stem.replace('_', ' ')}]({PLOTS_DIR}/{p.name})" for p in [strips, *figures]
    )
    reading = " ".join(interpret(by_method, objectives, front))
    field = f"**Front metrics** (seeds' final points as one front).\n\n{utilities}\n\n" \
        if utilities else ""
    section = (f"## {heading}\n\n{table}\n\n{field}**Cost.**\n\n{costs}\n\n**Method against "
               f"method** (final points of all seeds as sets).\n\n{compared}\n\n"
               f"**What the tables show.** {reading}\n\n{images}\n")
    return section, f"{heading}\n\n{table}\n\n{compared}\n"


def _header(title: str, command: str, budget: Budget, mode: str) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    from netmorl import __version__

    return (
        f"# {title}\n\n"
        f"Generated by `{command}` ({mode} mode) on {now}, netmorl {__version__}.\n"
        f"Machine: {_machine()}; load average (1, 5, 15 min) when this report was written: "
        f"{_load_average()} (times are of a shared machine where it is above the core count).\n\n"
        f"Budget: {budget.iterations} iterations per run, {budget.seeds} seeds per stochastic "
        f"method (exact central MGDA is deterministic: one run), exact evaluation every "
        f"{budget.eval_every} iterations. Every run starts from θ = 0 (the uniform policy).\n\n"
        + (
            "**Quick mode**: short runs that check the pipeline, not final numbers; each "
            "network's summary below says which runs have not converged.\n\n"
            if mode == "quick"
            else ""
        )
    )


_COLUMNS_NOTE = (
    "**Outcome columns** (docs/measures.md). `J[m]`: exact objective at the final θ, the "
    "expected discounted sum of the rewards, which are negative costs, so every value is "
    "negative and the one closer to 0 is better; mean ± std over seeds (the per-seed points "
    "are in the first plot of each network: outcomes that split into groups show there). "
    "`gap to exact front`: max over the exact reference front's points f of min_m (f_m − J_m), "
    "median [min–max] over seeds; > 0 means some exactly computed policy is better by that "
    "much on every objective, ≤ 0 that none is (the front is built by exact central solvers "
    "from many starts and preferences: `netmorl reference-front`). `margin to exact front`: "
    "the Pareto-improvement margin, max over the front points f ≥ J of max_m (f_m − J_m) (0 "
    "when no front point weakly dominates J), median [min–max]: what the front still offers "
    "on one objective at no loss on the others, which a gap ≤ 0 hides (a J optimal on its "
    "best objective has gap ≤ 0 however bad the others are). `dominated by exact MGDA`: "
    "runs whose final J the exact central MGDA point reached from θ = 0 dominates (one "
    "Pareto-stationary point, not an optimum: runs can dominate it too; the reference "
    "front's point, after its own iterations, 1000 by default; on the exact MGDA row of a "
    "shorter study, such as quick mode's, the cell compares that run with the same method "
    "further along, and says so). `better "
    "than θ = 0`: per objective, the runs whose final J beats the uniform start. `HV vs "
    "J(θ = 0)`: hypervolume of the final J against the fixed reference point J(θ = 0), "
    "Π_m max(J_m − J_m(0), 0): 0 unless the run beats the start on every objective, and "
    "comparable between runs and methods. `PS (exact)`: exact Pareto-stationarity "
    "min_λ ‖Σ_m λ_m ∇J^m‖² at the final θ; a small PS alone is not success (saturated "
    "policies worse than θ = 0 on every objective reach 1e-12): read it with the columns "
    "before it. Where a method has 5 seeds or more, a cell of mean ± std also gives the "
    "interquartile mean of the seeds with its 95 % stratified-bootstrap interval (rliable's "
    "IQM, in the plot extra).\n\n"
    "**Front metrics** (as morl-baselines reports them; docs/measures.md): a method's seeds' "
    "final points taken as one front; `sparsity` of its non-dominated points (mean squared "
    "gap between neighbours per objective, smaller is denser), `EUM` the mean over 105 "
    "(M = 3) evenly spread weights w of the best w · J among the points (larger is better), "
    "`MUL` the largest loss of that best utility against the exact reference front's "
    "(smaller is better; ≤ 0: no weight prefers the front).\n\n"
    "**Cost columns.** `episodes / iteration` and `agent-steps` (B·H·n per iteration, "
    "summed; 0 for exact central MGDA, which samples nothing): the samples each method spends; "
    "the studies give GT-MOAC and MOAC the same episodes per iteration. `comm / agent / "
    "iteration`: numbers one agent sends and receives per iteration (mean over agents; for "
    "MOAC, to and from its centre). `final λ`: the Pareto weights of the last iteration (mean "
    "over seeds). `time / run`: seconds of the whole run (building the environment and the "
    "update, JAX compilation, the iterations and the exact evaluations; a persistent "
    "compilation cache shares compilations between the seeds of a method, so the first seed "
    "of each method pays most of it); `compile`: the part spent in JAX compilation, measured "
    "from JAX's own compile events; `run`: the iterations and evaluations without it; each as "
    "median [min–max] over seeds.\n\n"
    "**Method against method.** The seeds' final points of two methods compared as sets: "
    "I_ε+(A, B) is the smallest shift that makes A's points weakly dominate every point of B "
    "(smaller is better for A); `pairs A ≻ B` counts the seed pairs in which A's point "
    "dominates B's. A method is `ahead` when its ε is the smaller and it dominates more "
    "pairs; else `mixed` (a smaller ε without more dominated pairs is a trade-off).\n"
)


def _write_report(out_dir: Path, text: str) -> Path:
    return store.atomic_write_text(out_dir / REPORT_FILE, text)


def _write_summary(study: str, out_dir: Path, command: str, mode: str, budget: Budget,
                   results: Mapping[str, Mapping[str, Sequence[Any]]]) -> Path:
    """``out_dir/summary.json`` (:mod:`netmorl.experiments.studies.study_summary`)."""
    import json

    from netmorl.experiments.studies.study_summary import SUMMARY_FILE, study_summary

    payload = study_summary(study, command, mode, budget, results)
    return store.atomic_write_text(out_dir / SUMMARY_FILE,
                                   json.dumps(payload, indent=1, ensure_ascii=False) + "\n")


def _check_backend(backend: str) -> None:
    from netmorl.experiments.sweeps.sweep import BACKENDS

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {list(BACKENDS)}")


def _run_study(
    study: str,
    out_dir: str | os.PathLike[str],
    quick: bool,
    budget: Budget | None,
    backend: str,
    workers: int | None,
    progress: bool,
    fmt: str,
) -> tuple[Path, Budget, dict[str, dict[str, list[Any]]], str, str]:
    """Check the options, run the ``paper`` or ``scale`` study's sweep into ``out_dir``.

    Returns ``(root, budget, results, mode, command)``: the study directory, the budget used,
    ``{network: {method label: [RunResult, …]}}``, ``full`` / ``quick`` / ``custom-budget`` and
    the command line that reproduces it.
    """
    _check_backend(backend)
    plots.check_format(fmt)
    custom = budget is not None
    make_budget, make_specs = (
        (paper_budget, paper_specs) if study == "paper" else (scale_budget, scale_specs))
    budget = budget or make_budget(quick)
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    enable_compilation_cache(root)
    results = _run_all(make_specs(budget), root, backend, workers, progress)
    mode = "custom-budget" if custom else ("quick" if quick else "full")
    command = f"netmorl reproduce {study}{' --quick' if quick else ''} --out {root}"
    return root, budget, results, mode, command


def reproduce_paper(
    out_dir: str | os.PathLike[str],
    *,
    quick: bool = False,
    backend: str = "serial",
    workers: int | None = None,
    progress: bool = True,
    budget: Budget | None = None,
    echo: bool = True,
    fmt: str = "png",
) -> Path:
    """Reproduce the paper's study into ``out_dir`` (module docstring); return report.md.

    Args:
        out_dir: the study directory (runs, results.csv, plots/, report.md).
        quick: 3 seeds and 300 iterations instead of 10 seeds and 1000.
        backend: sweep backend (``serial``, ``process``, ``ray``).
        workers: parallel runs for ``process`` / ``ray``.
        progress: show the sweep's progress bar.
        budget: override the iterations, seeds and evaluation cadence (for tests and smoke
            runs); ``quick`` is then ignored.
        echo: print the tables to stdout when done.
        fmt: file format of the plots: ``png``, ``svg`` or ``pdf``.

    Returns:
        The path of ``report.md``.
    """
    root, budget, results, mode, command = _run_study(
        "paper", out_dir, quick, budget, backend, workers, progress, fmt)
    sections, tables = [], []
    for network, by_method in results.items():
        n = next(iter(by_method.values()))[0].summary.get("n_agents")
        section, table = _network_section(
            network, by_method, root, heading=f"robot-paths-v0 `{network}` ({n} robots)",
            fmt=fmt,
        )
        sections.append(section)
        tables.append(table)
    text = (
        _header("GT-MOAC on robot paths: the paper's study", command, budget, mode)
        + "GT-MOAC with κ = 1, in the `paper` preset (`plain` without the baseline, as the "
        "study), the `plain` preset (the `local` critic with the state baseline) and the "
        "`default` preset (the `pairwise-t` critic with the contrast prior and the split "
        "Gram), against exact central MGDA (one "
        "Pareto-stationary point of the exact gradients from θ = 0, not an optimum) and, on "
        "5-5-5-3, MOAC (one centralized learner).\n\n"
        + _COLUMNS_NOTE
        + "\n"
        + "\n".join(sections)
    )
    report = _write_report(root, text)
    _write_summary("paper", root, command, mode, budget, results)
    if echo:
        print("\n".join(tables))
    return report


def reproduce_scale(
    out_dir: str | os.PathLike[str],
    *,
    quick: bool = False,
    backend: str = "serial",
    workers: int | None = None,
    progress: bool = True,
    budget: Budget | None = None,
    echo: bool = True,
    fmt: str = "png",
) -> Path:
    """GT-MOAC (``plain``) against MOAC on ``L-L-L-L/2`` networks of n = 20 … 400 robots.

    The same tables and plots as :func:`reproduce_paper` per network, plus the final exact
    objectives and the wall time per run against n (``plots/scale_*.png``).

    Args:
        out_dir: the study directory.
        quick: 2 seeds and 100 iterations instead of 5 seeds and 500.
        backend, workers, progress, echo, fmt: as :func:`reproduce_paper`.
        budget: override iterations, seeds, cadence and the robot counts (tests).

    Returns:
        The path of ``report.md``.
    """
    root, budget, results, mode, command = _run_study(
        "scale", out_dir, quick, budget, backend, workers, progress, fmt)
    sections, tables = [], []
    by_n: dict[str, dict[int, list[plots.RunCurves]]] = {}
    for network, by_method in results.items():
        n = int(next(iter(by_method.values()))[0].summary["n_agents"])
        section, table = _network_section(
            network, by_method, root, heading=f"n = {n} robots, `{network}`", fmt=fmt
        )
        sections.append(section)
        tables.append(table)
        for label, curves in _curves(by_method).items():
            by_n.setdefault(label, {})[n] = curves
    scale_figures = plots.plot_scale(
        by_n, root / PLOTS_DIR, title="robot-paths-v0 L-L-L-L/2", fmt=fmt
    )
    images = "\n\n".join(f"![{p.stem.replace('_', ' ')}]({PLOTS_DIR}/{p.name})"
                         for p in scale_figures)
    text = (
        _header("GT-MOAC against MOAC on wide networks", command, budget, mode)
        + "Networks `L-L-L-L/2` with two robots per start node (n = 2L), GT-MOAC (`plain`, "
        "κ = 1: each robot's critic sees its start-neighbours' states) against MOAC (one "
        "critic on the global state, additive over robots). Exact (factorised) evaluation "
        "throughout.\n\n"
        + _COLUMNS_NOTE
        + f"\n## Against n\n\n{images}\n\n"
        + "\n".join(sections)
    )
    report = _write_report(root, text)
    _write_summary("scale", root, command, mode, budget, results)
    if echo:
        print("\n".join(tables))
    return report
