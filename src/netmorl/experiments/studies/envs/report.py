"""The report of the environments study (:mod:`netmorl.experiments.studies.envs.study`): its tables,
the findings read off them, and its plots."""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from netmorl.experiments import plots
from netmorl.experiments.studies.envs import MC_SEED, PLOTS_DIR, REFERENCE_BATCH, Planned
from netmorl.experiments.studies.paper import _machine
from netmorl.experiments.studies.tables import _mean_std, _median_range
from netmorl.mo import dominates

__all__ = ["plot_study", "report_text"]

def _objectives(env_id: str, kwargs: Mapping[str, Any]) -> tuple[str, ...]:
    from netmorl.experiments.run_store.spec import cached_env

    return tuple(cached_env(env_id, json.dumps(dict(kwargs), sort_keys=True)).spec.objectives)


def _instance_line(env_id: str, kwargs: Mapping[str, Any], steps: int) -> str:
    from netmorl import exact
    from netmorl.experiments.run_store.spec import cached_env

    env = cached_env(env_id, json.dumps(dict(kwargs), sort_keys=True))
    spec = env.spec
    args = ", ".join(f"{k}={v!r}" for k, v in sorted(kwargs.items())) or "defaults"
    how = ("exact J (netmorl.exact)" if exact.supports(env) else
           "no exact evaluator: final J by Monte Carlo, curves from the training batches")
    return (f"`{env_id}` ({args}): n = {spec.n} agents, {spec.num_states} local states, "
            f"{spec.num_actions} actions, H = {spec.horizon}, graph diameter "
            f"{spec.graph.diameter()}; {how}. Budget: **{steps:,} agent-steps per run**.")


def _table(records: Sequence[dict[str, Any]], planned: Sequence[Planned],
           objectives: Sequence[str], mc_episodes: int) -> str:
    """One row per method (or κ): J per objective mean ± sd and per seed, agent-steps, time."""
    head = (["method", "runs", *(f"J[{o}]" for o in objectives), "J per seed",
             "agent-steps / run", "time / run (s)", "compile (s)", "run (s)"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    start = next((r["J_initial"] for r in records if r["J_initial"]), None)
    if start is not None:
        lines.append("| θ = 0 (uniform start) | — | " + " | ".join(f"{v:.3f}" for v in start)
                     + " | — | — | — | — | — |")
    for p in planned:
        runs = [r for r in records if r["method"] == p.method.label]
        if p.skipped is not None:
            lines.append(f"| {p.method.label} | 0 | " + " | ".join("—" for _ in objectives)
                         + f" | skipped: {p.skipped} | — | — | — | — |")
            continue
        J = np.asarray([r["J"] for r in runs], np.float64)
        kind = runs[0]["J_kind"]
        label = p.method.label + ("" if kind == "exact" else
                                  f" (Monte Carlo J, {mc_episodes} episodes)")
        if p.part == "peer":
            label += " — at the peers' budget"
        per_seed = "; ".join("(" + ", ".join(f"{v:.3f}" for v in r["J"]) + ")" for r in runs)
        cells = [label, str(len(runs)), *(_mean_std(J[:, m], ".3f") for m in
                                          range(len(objectives))), per_seed,
                 f"{runs[0]['agent_steps']:,}",
                 *(_median_range([r[k] for r in runs], ".3g")
                   for k in ("total_s", "compile_s", "run_s"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _findings(records: Sequence[dict[str, Any]], planned: Sequence[Planned],
              objectives: Sequence[str]) -> list[str]:
    """Where each method wins, from the numbers: the best mean per objective, dominance of
    the means, the fastest run and the least wall time, and J at a quarter of the budget
    (samples)."""
    ran = [p.method.label for p in planned if p.skipped is None]
    by = {m: [r for r in records if r["method"] == m] for m in ran}
    means = {m: np.mean([r["J"] for r in by[m]], axis=0) for m in ran}
    out = []
    for k, name in enumerate(objectives):
        best = max(ran, key=lambda m: means[m][k])
        out.append(f"best mean J[{name}]: {best} ({means[best][k]:.3f})")
    pairs = [f"{a} dominates {b}" for a in ran for b in ran if a != b
             and dominates(means[a], means[b])]
    out.append("; ".join(pairs) + " (mean objectives)" if pairs
               else "no method's mean objectives dominate another's")
    running = {m: float(np.median([r["run_s"] for r in by[m]])) for m in ran}
    fastest = min(ran, key=lambda m: running[m])
    total = {m: float(np.sum([r["total_s"] for r in by[m]])) for m in ran}
    cheapest = min(ran, key=lambda m: total[m])
    out.append(f"fastest run without compiling: {fastest} ({running[fastest]:.3g} s median); "
               f"least wall time over all seeds, compilation included: {cheapest} "
               f"({total[cheapest]:.3g} s)")
    early = {}
    for m in ran:
        points = []
        for r in by[m]:
            x, J = np.asarray(r["curve_agent_steps"]), np.asarray(r["curve_J"])
            if len(x):
                k = int(np.argmin(np.abs(x - 0.25 * r["agent_steps"])))
                points.append(J[k])
        if points:
            early[m] = np.mean(points, axis=0)
    if early:
        firsts = [f"J[{name}] {max(early, key=lambda m: early[m][k])}"
                  for k, name in enumerate(objectives)]
        kind = "exact" if by[ran[0]][0]["J_kind"] == "exact" else "sampled, training batches"
        out.append(f"best at a quarter of the budget ({kind}): " + ", ".join(firsts))
    return out


def _speed(runs: Sequence[dict[str, Any]]) -> float:
    """Median agent-steps per second of the runs, compilation excluded."""
    return float(np.median([r["agent_steps"] / r["run_s"] for r in runs if r["run_s"]]))


def _at_peer_budget(records: Sequence[dict[str, Any]], planned: Sequence[Planned],
                    objectives: Sequence[str]) -> tuple[str, list[str]]:
    """Every learner at the peers' budget X: a table (J at X from each curve, mean ± sd and
    per seed, agent-steps per second) and where each wins there (best mean per objective,
    dominance of the means, speed)."""
    ran = [p for p in planned if p.skipped is None]
    head = ["method", "runs", *(f"J[{o}] at X" for o in objectives), "J at X per seed",
            "agent-steps / s (median, without compiling)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    means, speeds = {}, {}
    for p in ran:
        runs = [r for r in records if r["method"] == p.method.label
                and r["J_at_peer_budget"] is not None]
        if not runs:
            continue
        J = np.asarray([r["J_at_peer_budget"] for r in runs], np.float64)
        means[p.method.label], speeds[p.method.label] = J.mean(axis=0), _speed(runs)
        per_seed = "; ".join("(" + ", ".join(f"{v:.3f}" for v in j) + ")" for j in J)
        lines.append("| " + " | ".join([
            p.method.label, str(len(runs)), *(_mean_std(J[:, m], ".3f")
                                              for m in range(len(objectives))),
            per_seed, f"{speeds[p.method.label]:.3g}"]) + " |")
    for p in planned:
        if p.skipped is not None:
            lines.append(f"| {p.method.label} | 0 | " + " | ".join("—" for _ in objectives)
                         + f" | skipped: {p.skipped} | — |")
    labels = list(means)
    out = [f"best mean J[{name}] at X: {max(labels, key=lambda m: means[m][k])} "
           f"({max(means[m][k] for m in labels):.3f})" for k, name in enumerate(objectives)]
    pairs = [f"{a} dominates {b}" for a in labels for b in labels
             if a != b and dominates(means[a], means[b])]
    out.append("; ".join(pairs) + " (mean J at X)" if pairs
               else "no learner's mean J at X dominates another's")
    peers = [p.method.label for p in ran if p.part == "peer" and p.method.label in means]
    fast = [p.method.label for p in ran if p.part == "compare" and p.method.label in means]
    if peers and fast:
        slowest = min(fast, key=lambda m: speeds[m])
        out += [f"{peer} runs {speeds[peer]:.3g} agent-steps/s, "
                f"{speeds[slowest] / speeds[peer]:.0f}× fewer than the slowest other learner "
                f"({slowest}, {speeds[slowest]:.3g})" for peer in peers]
        wall = {m: float(np.median([r["total_s"] for r in records if r["method"] == m]))
                for m in (*peers, *fast)}
        longest = max(fast, key=lambda m: wall[m])
        out += [f"wall time per run, compilation included (median): {peer} {wall[peer]:.3g} s "
                f"for X agent-steps, every other learner at most {wall[longest]:.3g} s "
                f"({longest}) for its full budget" for peer in peers]
    return "\n".join(lines), out


def _runs_minutes(records: Sequence[dict[str, Any]]) -> float:
    """The wall time of the study's distinct runs, summed, in minutes."""
    seen = {(r["env"], json.dumps(r["env_kwargs"], sort_keys=True), r["method"], r["seed"]):
            r["total_s"] or 0.0 for r in records}
    return float(sum(seen.values())) / 60


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def plot_study(out: Path, records: Sequence[dict[str, Any]], planned: Sequence[Planned],
           fmt: str) -> list[Path]:
    """Per case: J against agent-steps (a second row zoomed to the peers' budget X, where a
    peer ran), wall time per method, final J against κ."""
    try:
        plt = plots._pyplot()
    except ImportError:  # the plot extra is not installed: the report has the tables
        return []
    paths = []
    for case in dict.fromkeys(p.case for p in planned):
        compare = [p for p in planned if p.case == case and p.part in ("compare", "peer")
                   and p.skipped is None]
        some = next(r for r in records if r["case"] == case and r["part"] == "compare")
        objectives = _objectives(some["env"], some["env_kwargs"])
        peer_steps = [r["agent_steps"] for r in records if r["case"] == case
                      and r["part"] == "peer"]
        rows = 2 if peer_steps else 1
        fig, axes = plt.subplots(rows, len(objectives),
                                 figsize=(4.2 * len(objectives), 3.6 * rows), squeeze=False)
        zoom = np.full((2, len(objectives)), np.nan)  # y-range of the zoomed row: min, max
        for c, p in enumerate(compare):
            runs = [r for r in records if r["case"] == case and r["part"] == p.part
                    and r["method"] == p.method.label]
            x = np.asarray(runs[0]["curve_agent_steps"])
            J = np.asarray([r["curve_J"] for r in runs])  # [seeds, T, M]
            for row, m in ((row, m) for row in range(rows) for m in range(len(objectives))):
                mu, sd = J[:, :, m].mean(axis=0), J[:, :, m].std(axis=0)
                axes[row, m].plot(x, mu, color=f"C{c}", lw=1.6, label=p.method.label,
                                  marker="." if p.part == "peer" else None)
                axes[row, m].fill_between(x, mu - sd, mu + sd, color=f"C{c}", alpha=0.2, lw=0)
                if peer_steps and np.any(x <= peer_steps[0]):
                    inside = x <= peer_steps[0]
                    zoom[0, m] = np.nanmin([zoom[0, m], *(mu - sd)[inside]])
                    zoom[1, m] = np.nanmax([zoom[1, m], *(mu + sd)[inside]])
        kind = ("exact J" if some["J_kind"] == "exact"
                else "sampled J (training batches, block means)")
        for row, m in ((row, m) for row in range(rows) for m in range(len(objectives))):
            name = objectives[m]
            axes[row, m].set_title(name if row == 0 else f"{name}, up to the peers' budget X")
            axes[row, m].set_xlabel("agent-steps")
            axes[row, m].set_ylabel(f"J[{name}]")
            axes[row, m].grid(alpha=0.3)
            if peer_steps:
                axes[row, m].axvline(peer_steps[0], color="0.4", ls=":", lw=1)
            if row == 1:
                pad = 0.05 * (zoom[1, m] - zoom[0, m]) or 0.05
                axes[row, m].set_xlim(0, 1.03 * peer_steps[0])
                axes[row, m].set_ylim(zoom[0, m] - pad, zoom[1, m] + pad)
        axes[0, 0].legend(fontsize=7, loc="best")
        fig.suptitle(f"{case}: {kind} against agent-steps (higher is better), mean ± std over "
                     "seeds")
        fig.tight_layout()
        paths.append(plots.save_figure(fig, out / PLOTS_DIR
                                       / f"{_slug(case)}_sample_efficiency.{fmt}"))
        groups = {p.method.label: [_as_curves(r, objectives) for r in records
                                   if r["case"] == case and r["part"] == p.part
                                   and r["method"] == p.method.label] for p in compare}
        paths.append(plots.plot_wall_time(groups, out / PLOTS_DIR / f"{_slug(case)}_wall_time."
                                          f"{fmt}", title=case))
        sweep = [r for r in records if r["case"] == case and r["part"] == "kappa"]
        if sweep:
            fig, axes = plt.subplots(1, len(objectives), figsize=(4.2 * len(objectives), 3.4),
                                     squeeze=False)
            for m, name in enumerate(objectives):
                ks = np.asarray([r["kappa"] for r in sweep])
                axes[0, m].scatter(ks, [r["J"][m] for r in sweep], s=14)
                axes[0, m].set_xticks(sorted(set(ks.tolist())))
                axes[0, m].set_xlabel("κ")
                axes[0, m].set_ylabel(f"final J[{name}] per seed")
                axes[0, m].grid(alpha=0.3)
            how = "exact J" if sweep[0]["J_kind"] == "exact" else "Monte Carlo J"
            fig.suptitle(f"{case}, larger instance: GT-MOAC against κ ({how})")
            fig.tight_layout()
            paths.append(plots.save_figure(fig, out / PLOTS_DIR / f"{_slug(case)}_kappa.{fmt}"))
    return paths


def _as_curves(record: dict[str, Any], objectives: Sequence[str]) -> plots.RunCurves:
    """The wall-time part of a record as the :class:`~netmorl.experiments.plots.RunCurves`
    that :func:`~netmorl.experiments.plots.plot_wall_time` draws."""
    empty = np.zeros((0, len(objectives)))
    return plots.RunCurves(objectives=tuple(objectives), updates=np.zeros(0), J=empty,
                           J_is_exact=record["J_kind"] == "exact", ps=np.zeros(0),
                           ps_is_exact=False, lam=empty, wall_time_s=record["total_s"],
                           agent_steps=record["agent_steps"], seed=record["seed"],
                           compile_s=(math.nan if record["compile_s"] is None
                                      else record["compile_s"]))


def report_text(payload: dict[str, Any], planned: Sequence[Planned],
                plot_paths: Sequence[Path], command: str) -> str:
    """The text of ``report.md`` from the study's ``envs.json`` payload."""
    budget = payload["budget"]
    records = payload["runs"]
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    from netmorl import __version__

    parts = [
        "# Every environment, every learner",
        "",
        f"Generated by `{command}` ({payload['mode']} mode) on {now}, netmorl {__version__}. "
        f"Machine: {_machine()}. The runs took {_runs_minutes(records):.1f} min of wall time "
        f"in all (the sum over runs, whichever invocation ran them; this one took "
        f"{payload['wall_time_s'] / 60:.1f} min, finished runs are not run again).",
        "",
        f"Every run starts from θ = 0 (the uniform policy); {budget['seeds']} seeds per method; "
        f"every method on an instance spends the same agent-steps ({budget['updates']} "
        f"iterations of batch {REFERENCE_BATCH} · H · n; MOAC's batch of 32 gets half the "
        "iterations). `J[m]`: the objective at the final θ (higher is better), mean ± sd over "
        "seeds, then each seed's point; exact where the instance has an exact evaluator, else "
        f"Monte Carlo: {budget['mc_episodes']} episodes drawn with the fixed key "
        f"`PRNGKey({MC_SEED})` (the same for every run), standard errors in `envs.json`. "
        "Times: the whole run, its JAX compilation and the rest, median [min–max] over seeds "
        "(a persistent compilation cache lets a method's later seeds skip compiling). The "
        "κ sweep runs GT-MOAC's `default` preset with κ_r = κ on a larger instance.",
        "",
        f"MOMAland's MOMAPPO is hundreds of times slower per agent-step (it steps one "
        f"environment in Python), so it runs a smaller budget X = {budget['peer_updates']} "
        f"reference iterations ({budget['peer_updates']} · {REFERENCE_BATCH} · H · n "
        f"agent-steps, {budget['peer_seeds']} seeds, its own `default` preset: 128 joint "
        "steps per update, so X / (128 · n) updates), with uniform weights (the same as the "
        "scalarized learner's λ) and the environment's γ and horizon. Every other learner is "
        "evaluated at exactly X along its run, so each instance has a second table: every "
        "learner at X agent-steps. MOMAPPO's run starts from its own initial network, not "
        "θ = 0 (its curve's first point shows it). Its policy is tabulated over local states, "
        "so its J is exact where the instance has an exact evaluator.",
        "",
        "The methods: GT-MOAC (`default` preset, κ = 1, min-norm λ from the split Gram, the "
        "`pairwise-t` critic with the contrast prior); independent learners (GT-MOAC's "
        "`independent` preset: `plain` at κ = κ_r = 0, each agent learns from its own state "
        "and reward alone); fixed-weight scalarization (the `scalarized` preset: `plain` "
        "with λ fixed to uniform weights, κ = 1); MOAC (one learner on the global state, its "
        "critic linear in per-agent one-hots, n·S weights per objective, so it runs on every "
        "instance here). "
        "**Where each wins** is read off the tables: the best mean per objective, which "
        "method's mean objectives dominate another's, the fastest median run without "
        "compiling and the least wall time over all seeds, and the best mean J at a quarter "
        "of the budget (the early end of the sample-efficiency curve).",
        "",
    ]
    if payload["mode"] == "quick":
        parts += ["**Quick mode**: short runs that check the pipeline and show the early "
                  "curves; the learners have not converged.", ""]
    for case in dict.fromkeys(p.case for p in planned):
        compare = [p for p in planned if p.case == case and p.part == "compare"]
        peers = [p for p in planned if p.case == case and p.part == "peer"]
        sweep = [p for p in planned if p.case == case and p.part == "kappa"]
        some = next(s for p in compare + sweep for s in p.specs)
        objectives = _objectives(some.env_id, some.env_kwargs)
        rec_c = [r for r in records if r["case"] == case and r["part"] == "compare"]
        rec_p = [r for r in records if r["case"] == case and r["part"] == "peer"]
        rec_k = [r for r in records if r["case"] == case and r["part"] == "kappa"]
        parts += [f"## {case}", ""]
        if rec_c:
            first = rec_c[0]
            parts += [_instance_line(first["env"], first["env_kwargs"], first["agent_steps"]),
                      "", _table(rec_c + rec_p, compare + peers, objectives,
                                 budget["mc_episodes"]), "",
                      "**Where each wins, at the full budget** (the peers excluded: they ran "
                      "fewer agent-steps). "
                      + "; ".join(_findings(rec_c, compare, objectives)) + ".", ""]
            if peers:
                steps_x = next(r["agent_steps"] for r in rec_p) if rec_p else None
                table, wins = _at_peer_budget(rec_c + rec_p, compare + peers, objectives)
                how = ("exact J" if first["J_kind"] == "exact" else
                       "sampled J of the training batches (block means, as the curves)")
                at = f"X = {steps_x:,} agent-steps" if steps_x else "the peers' budget"
                parts += [f"**Every learner at the peers' budget, {at}** ({how}, read off "
                          "each run's curve at X: the peers' final point, the others' "
                          "evaluation at X).", "", table, "",
                          "**Where each wins at X.** " + "; ".join(wins) + ".", ""]
        if sweep:
            spec = next((s for p in sweep for s in p.specs), None)
            if spec is not None:
                steps = next(r["agent_steps"] for r in rec_k)
                parts += ["**κ sweep.** " + _instance_line(spec.env_id, spec.env_kwargs, steps),
                          "", _table(rec_k, sweep, objectives, budget["mc_episodes"]), ""]
        for p in plot_paths:
            if p.name.startswith(_slug(case) + "_"):
                parts += [f"![{p.stem.replace('_', ' ')}]({PLOTS_DIR}/{p.name})", ""]
    return "\n".join(parts)
