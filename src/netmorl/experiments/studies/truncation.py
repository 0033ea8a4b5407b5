"""The κ study: does learning from κ-hop neighbourhoods approach the centralized answer?

``netmorl reproduce truncation [--quick] --out DIR`` measures, on robot paths ``3-3-2``,
``4-3-1``, ``5-5-5-3`` and a line epidemic, for every critic feature map and κ = 0 … diameter:

* **bias**: the relative error of the gradient under a fully fitted critic, against the exact
  gradient, with no sampling (:mod:`netmorl.truncation`): by enumeration for the epidemic
  (every map), and for robot paths, whose robots move independently, the reward-truncated
  gradient, which is the exact bias of the time-crossed maps ``pairwise-t`` and ``joint-t``
  there (``docs/truncation.md``); the other maps' bias on robot paths is not computed;
* **sampled**: the error of :func:`netmorl.algos.gtmoac.estimate_gradients` with a stated
  number of episodes (bias plus noise);
* **critic size and communication** per agent and iteration;
* **training**: the exact final objectives of GT-MOAC over several seeds against κ, and their
  distance to exact central MGDA's point from the same start (θ = 0).

at θ = 0 and at random θ (``N(0, 1)`` logits, seeds 0, 1, …). Everything is written to
``DIR/truncation.json``, ``DIR/report.md`` and ``DIR/plots/``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import central, features, gtmoac
from netmorl.envs.base import NetworkedEnv
from netmorl.experiments.fronts.measures import front_gap, front_margin, point_hypervolume
from netmorl.experiments.fronts.reference import find_reference
from netmorl.mo import dominates

__all__ = ["CASES", "MAPS", "TruncationBudget", "count_units", "refresh_report",
           "reproduce_truncation", "training_summary", "truncation_budget"]

#: The instances: (name, env id, env arguments).
CASES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("3-3-2", "robot-paths-v0", {"network": "3-3-2"}),
    ("4-3-1", "robot-paths-v0", {"network": "4-3-1"}),
    ("5-5-5-3", "robot-paths-v0", {"network": "5-5-5-3"}),
    ("epidemic line n=5", "epidemic-v0", {"topology": "line", "n": 5}),
)

#: Feature maps compared; the time-crossed ones are the candidates for an exact critic.
MAPS: tuple[str, ...] = ("local", "pairwise", "pairwise-t", "joint-t")


@dataclass(frozen=True)
class TruncationBudget:
    """How much the study computes.

    Attributes:
        random_thetas: random θ besides θ = 0 at which gradients are compared.
        episodes: episodes of each sampled gradient estimate.
        sampled_maps: maps whose sampled estimate is measured.
        sample_random: measure the sampled estimate at the random θ too (else at θ = 0).
        sampled_cases: the instances on which sampled estimates are measured.
        seeds, iterations: GT-MOAC training runs per κ and their length.
        train_cases: the instances trained on.
        train_map: the feature map trained beside ``local`` (at the default batch size and at
            each of ``train_batches``).
        train_batches: the larger batch sizes of the ``train_map`` runs (more episodes per
            weight), each run with every Gram estimate of ``train_grams``.
        train_grams: ``gtmoac.Config.gram`` values trained at ``train_batches``: ``batch``
            (the old min-norm weights) and ``split`` (the split-batch Gram, docs/gtmoac.md).
        train_shrinks: ``gtmoac.Config.shrink`` values trained at ``train_batches`` with the
            split Gram and κ ≥ 1 (at κ = 0 the shrunk critic is the κ = 0 one): the κ-ball
            critic shrunk towards the κ = 0 one (docs/gtmoac.md (C.1)–(C.3), (C.2c)).
        shrink_prior: ρ of the ``ridge`` and ``contrast`` runs, in visits (C.2), (C.2c).
    """

    random_thetas: int
    episodes: int
    sampled_maps: tuple[str, ...]
    sample_random: bool
    sampled_cases: tuple[str, ...]
    seeds: int
    iterations: int
    train_cases: tuple[str, ...]
    train_map: str
    train_batches: tuple[int, ...] = (64, 256)
    train_grams: tuple[str, ...] = ("batch", "split")
    train_shrinks: tuple[str, ...] = ("ridge", "contrast", "blend")
    shrink_prior: float = 64.0


def truncation_budget(quick: bool) -> TruncationBudget:
    """The full study, or the quick one (minutes on 2 cores; not converged)."""
    if quick:
        return TruncationBudget(
            random_thetas=1, episodes=2048, sampled_maps=("local", "pairwise-t"),
            sample_random=False,
            sampled_cases=("3-3-2", "epidemic line n=5"), seeds=5, iterations=150,
            train_cases=("3-3-2",), train_map="pairwise-t",
        )
    return TruncationBudget(
        random_thetas=3, episodes=8192, sampled_maps=MAPS, sample_random=True,
        sampled_cases=tuple(c[0] for c in CASES), seeds=5, iterations=600,
        train_cases=tuple(c[0] for c in CASES), train_map="pairwise-t",
    )


def count_units(budget: TruncationBudget) -> int:
    """How many lines :func:`reproduce_truncation` logs: one per (instance, map, κ, θ) and
    one per trained (instance, map, κ)."""
    total = 0
    for case, env_id, kwargs in CASES:
        env = netmorl.make(env_id, **kwargs)
        kappas = range(env.spec.graph.diameter() + 1)
        fitting = {name: sum(_fits(env, k, name) for k in kappas) for name in MAPS}
        total += sum(fitting.values()) * (1 + budget.random_thetas)
        if case in budget.train_cases:
            larger = len(budget.train_batches) * len(budget.train_grams)
            shrunk = len(budget.train_batches) * len(budget.train_shrinks)
            total += fitting["local"] + (1 + larger) * fitting[budget.train_map]
            total += shrunk * sum(_fits(env, k, budget.train_map) for k in kappas if k > 0)
    return total


def _thetas(env: NetworkedEnv, count: int) -> list[tuple[str, np.ndarray]]:
    spec = env.spec
    shape = (spec.n, spec.num_states, spec.num_actions)
    out = [("θ=0", np.zeros(shape))]
    for k in range(count):
        out.append((f"random {k}", np.random.default_rng(k).normal(size=shape)))
    return out


def _fits(env: NetworkedEnv, kappa: int, name: str) -> bool:
    try:
        features.make_feature_map(env.spec, kappa, name, True)
    except ValueError:
        return False
    return True


def _gradient_rows(env: NetworkedEnv, case: str, budget: TruncationBudget,
                   log: Callable[[str], None]) -> list[dict[str, Any]]:
    diameter = env.spec.graph.diameter()
    evaluator = exact.evaluator(env)
    model = tr.enumerate_model(env) if evaluator.method == "enumeration" else None
    thetas = _thetas(env, budget.random_thetas)
    references = {label: evaluator.gradients(theta) for label, theta in thetas}
    jacobians = {label: tr.agent_jacobian(env, theta, model) for label, theta in thetas}
    central_q = ({label: tr.action_averaged_q(env, theta, model=model) for label, theta in thetas}
                 if model is not None else {})
    rows = []
    for name in MAPS:
        for kappa in range(diameter + 1):
            if not _fits(env, kappa, name):
                continue
            cfg = gtmoac.preset("plain", kappa=kappa, features=name)
            estimator = (gtmoac.make_gradient_estimator(env, cfg, budget.episodes)
                         if name in budget.sampled_maps and case in budget.sampled_cases
                         else None)
            for label, theta in thetas:
                start = time.perf_counter()
                reference = references[label]
                truncated = tr.truncated_gradients(env, theta, kappa, jacobians[label])
                row: dict[str, Any] = {
                    "case": case, "theta": label, "features": name, "kappa": kappa,
                    "bias": None, "critic_error": None, "sampled": None, "episodes": None,
                    "truncation": float(tr.relative_error(truncated, reference).max()),
                    "num_features": features.make_feature_map(env.spec, kappa, name,
                                                              True).num_features,
                    "comm_received_mean": gtmoac.communication(env, cfg)["comm_received_mean"],
                }
                if model is not None:  # enumeration: the critic's exact fixed point, any map
                    values = tr.critic_fixed_point(env, theta, kappa, name, model=model)
                    projected = tr.projected_gradients(env, theta, values, model=model)
                    row["bias"] = float(tr.relative_error(projected, reference).max())
                    row["critic_error"] = float(tr.advantage_error(
                        env, theta, values, central_q[label], model=model).max())
                elif name.endswith("-t"):  # robot paths: independent robots, the -t maps'
                    row["bias"] = row["truncation"]  # bias is the reward truncation
                if estimator is not None and (label == "θ=0" or budget.sample_random):
                    est = estimator(jax.random.key(kappa), theta)
                    row["sampled"] = float(tr.relative_error(est, reference).max())
                    row["episodes"] = budget.episodes
                rows.append(row)
                log(f"{case} · {label} · {name} κ={kappa}: bias {_fmt(row['bias'])}, "
                    f"sampled {_fmt(row['sampled'])} ({time.perf_counter() - start:.1f} s)")
    return rows


def _training_rows(env: NetworkedEnv, case: str, budget: TruncationBudget,
                   log: Callable[[str], None]) -> list[dict[str, Any]]:
    diameter = env.spec.graph.diameter()
    _, ref_rows = central.train(jax.random.key(0), env, central.PRESETS["default"],
                                budget.iterations)
    reference = np.asarray(ref_rows[-1]["J_exact"], np.float64)
    evaluator = exact.evaluator(env)
    start_j = evaluator.objectives(np.zeros(evaluator.shape))
    rows = []
    variants = [("local", 16, "batch", "off"), (budget.train_map, 16, "batch", "off")]
    variants += [(budget.train_map, batch, gram, "off") for batch in budget.train_batches
                 for gram in budget.train_grams]
    variants += [(budget.train_map, batch, "split", shrink) for batch in budget.train_batches
                 for shrink in budget.train_shrinks]
    for name, batch, gram, shrink in variants:
        for kappa in range(diameter + 1):
            if not _fits(env, kappa, name) or (shrink != "off" and kappa == 0):
                continue
            start = time.perf_counter()
            prior = budget.shrink_prior if shrink in ("ridge", "contrast") else 0.0
            cfg = gtmoac.preset("plain", kappa=kappa, features=name, batch_size=batch,
                                gram=gram, shrink=shrink, shrink_prior=prior)
            keys = jax.random.split(jax.random.key(0), budget.seeds)
            states, _ = gtmoac.make_train_seeds(env, cfg, budget.iterations, budget.seeds)(keys)
            finals = [evaluator.objectives(np.asarray(states.theta[k], np.float64))
                      for k in range(budget.seeds)]
            distances = [float(np.linalg.norm(j - reference)) for j in finals]
            rows.append({
                "case": case, "features": name, "kappa": kappa, "batch_size": batch,
                "gram": gram, "shrink": shrink, "shrink_prior": prior,
                "iterations": budget.iterations, "seeds": budget.seeds,
                "agent_steps": budget.iterations * batch * env.spec.horizon * env.spec.n,
                "J": [j.tolist() for j in finals], "distance": distances,
                "better_than_start": int(sum(bool(np.all(j > start_j)) for j in finals)),
                "dominated_by_central": int(sum(dominates(reference, j) for j in finals)),
                "central_J": reference.tolist(),
                **_front_measures(case, finals, start_j),
            })
            log(f"{case} · train {name} B={batch} {gram} Gram {_shrink(rows[-1])} κ={kappa}: "
                f"distance to central MGDA "
                f"{np.median(distances):.3f} (median of {budget.seeds}; "
                f"{time.perf_counter() - start:.1f} s)")
    return rows


def _front_measures(case: str, finals: Sequence[Any], zero: Any) -> dict[str, Any]:
    """Per seed, the gap to the case's shipped reference front, the Pareto-improvement
    margin (both None without a front) and the hypervolume against ``J(θ = 0)``
    (docs/measures.md)."""
    env_id, kwargs = next((e, k) for c, e, k in CASES if c == case)
    front = find_reference(env_id, netmorl.make(env_id, **kwargs).kwargs)
    return {
        "front_gap": None if front is None else [front_gap(j, front.points) for j in finals],
        "front_margin": None if front is None else [front_margin(j, front.points)
                                                    for j in finals],
        "hypervolume": [point_hypervolume(j, zero) for j in finals],
    }


def refresh_report(out: Path | str) -> Path:
    """Recompute the training rows' front measures from their stored ``J`` against the
    reference fronts found now, and rewrite ``out/truncation.json`` and ``out/report.md``
    (the plots stay): a rebuilt front changes the gaps, never the runs."""
    out = Path(out)
    payload = json.loads((out / "truncation.json").read_text())
    for row in payload["training"]:
        env_id, kwargs = next((e, k) for c, e, k in CASES if c == row["case"])
        env = netmorl.make(env_id, **kwargs)
        evaluator = exact.evaluator(env)
        zero = np.asarray(evaluator.objectives(np.zeros(evaluator.shape)), np.float64)
        finals = [np.asarray(j, np.float64) for j in row["J"]]
        row.update(_front_measures(row["case"], finals, zero))
    _write_text(out / "truncation.json", json.dumps(payload, indent=1))
    plots = sorted((out / "plots").glob("*.png"))
    _write_text(out / "report.md", _report(payload, plots, out))
    return out / "report.md"


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def _fmt(value: float | None) -> str:
    return "—" if value is None else f"{value:.3g}"


def _recommend(grad_rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per instance, the cheapest (κ, map) whose bias at every θ is below 5 %."""
    out = {}
    for case in dict.fromkeys(r["case"] for r in grad_rows):
        good: dict[tuple[str, int], list[dict[str, Any]]] = {}
        for r in grad_rows:
            if r["case"] != case or r["bias"] is None:
                continue
            key = (r["features"], r["kappa"])
            good.setdefault(key, []).append(r)
        ok = [(rows[0]["num_features"], key) for key, rows in good.items()
              if all(r["bias"] < 0.05 for r in rows)]
        if ok:
            _, (name, kappa) = min(ok)
            out[case] = {"features": name, "kappa": kappa}
    return out


def _table(grad_rows: Sequence[dict[str, Any]], case: str, theta: str) -> str:
    rows = [r for r in grad_rows if r["case"] == case and r["theta"] == theta]
    kappas = sorted({r["kappa"] for r in rows})
    head = "| features | measure | " + " | ".join(f"κ={k}" for k in kappas) + " |"
    lines = [head, "|" + "---|" * (len(kappas) + 2)]
    for name in MAPS:
        by_k = {r["kappa"]: r for r in rows if r["features"] == name}
        if not by_k:
            continue
        for measure in ("bias", "critic_error", "sampled", "num_features"):
            if all(by_k[k][measure] is None for k in by_k):
                continue
            cells = [_fmt(by_k[k][measure]) if k in by_k and measure != "num_features"
                     else (str(by_k[k][measure]) if k in by_k else "—") for k in kappas]
            lines.append(f"| `{name}` | {measure} | " + " | ".join(cells) + " |")
    trunc = {r["kappa"]: r["truncation"] for r in rows}
    lines.append("| (any exact critic) | reward truncation | "
                 + " | ".join(_fmt(trunc.get(k)) for k in kappas) + " |")
    return "\n".join(lines)


def _shrink(row: dict[str, Any]) -> str:
    """The row's critic shrink (docs/gtmoac.md (C.1)–(C.3)): ``off``, ``blend``,
    ``ridge ρ=…`` or ``contrast ρ=…``."""
    shrink = row.get("shrink", "off")
    return f"{shrink} ρ={row['shrink_prior']:g}" if shrink in ("ridge", "contrast") else shrink


def _train_table(train_rows: Sequence[dict[str, Any]], case: str) -> str:
    rows = [r for r in train_rows if r["case"] == case]
    if not rows:
        return ""
    lines = ["| features | B | λ's Gram | critic shrink | agent-steps / run | κ | distance to "
             "central MGDA: median "
             "[min–max] | per seed | gap to exact front: median [min–max] | margin to exact "
             "front: median [min–max] | HV vs J(θ = 0): median [min–max] | dominated by "
             "central MGDA | better than θ = 0 on every objective |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["distance"]
        dominated = r.get("dominated_by_central")
        lines.append(f"| `{r['features']}` | {r['batch_size']} | {r.get('gram', 'batch')} | "
                     f"{_shrink(r)} | {r['agent_steps']:,} | "
                     f"{r['kappa']} | {np.median(d):.3f} "
                     f"[{min(d):.3f}–{max(d):.3f}] | {', '.join(f'{x:.3f}' for x in d)} | "
                     f"{_spread(r.get('front_gap'))} | {_spread(r.get('front_margin'))} | "
                     f"{_spread(r.get('hypervolume'))} | "
                     f"{'—' if dominated is None else dominated}/{r['seeds']} | "
                     f"{r['better_than_start']}/{r['seeds']} |")
    return "\n".join(lines)


def training_summary(payload: dict[str, Any]) -> str:
    """The README's table of a truncation study's training runs, from its ``truncation.json``
    payload (so the README cannot drift from the runs; ``tests/test_docs.py`` compares
    them): per instance, map, B, Gram and κ, the median and the worst (largest) gap to the
    exact front, the median margin, the median hypervolume against ``J(θ = 0)``, and the
    runs exact central MGDA's point dominates."""
    lines = ["| instance | critic | B | λ's Gram | critic shrink | κ | median gap | worst gap "
             "| median margin | median HV | dominated by central MGDA |", "|" + "---|" * 11]
    for r in payload["training"]:
        gap, margin = r.get("front_gap"), r.get("front_margin")
        cells = [f"`{r['case']}`", f"`{r['features']}`", str(r["batch_size"]),
                 r.get("gram", "batch"), _shrink(r), str(r["kappa"]),
                 "—" if gap is None else f"{np.median(gap):.3f}",
                 "—" if gap is None else f"{max(gap):.3f}",
                 "—" if margin is None else f"{np.median(margin):.3f}",
                 "—" if r.get("hypervolume") is None else f"{np.median(r['hypervolume']):.3f}",
                 f"{r['dominated_by_central']} of {r['seeds']}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _spread(values: Sequence[float] | None) -> str:
    """``median [min–max]`` to 3 decimals, ``—`` without values."""
    if not values:
        return "—"
    return f"{np.median(values):.3f} [{min(values):.3f}–{max(values):.3f}]"


def _plots(out: Path, grad_rows: Sequence[dict[str, Any]],
           train_rows: Sequence[dict[str, Any]]) -> list[Path]:
    try:
        from netmorl.experiments.plots import _pyplot, save_figure
        plt = _pyplot()
    except Exception:  # the plot extra is not installed: the report has the tables
        return []
    paths = []
    for case in dict.fromkeys(r["case"] for r in grad_rows):
        fig, ax = plt.subplots(figsize=(6, 4))
        for name in MAPS:
            for measure, style in (("bias", "-"), ("sampled", "--")):
                pts = [(r["kappa"], r[measure]) for r in grad_rows
                       if r["case"] == case and r["theta"] == "θ=0" and r["features"] == name
                       and r[measure] is not None]
                if pts:
                    ks, vs = zip(*pts, strict=True)
                    ax.plot(ks, np.maximum(vs, 1e-16), style, marker="o",
                            label=f"{name} ({measure})")
        pts = [(r["kappa"], r["truncation"]) for r in grad_rows
               if r["case"] == case and r["theta"] == "θ=0" and r["features"] == MAPS[0]]
        ks, vs = zip(*pts, strict=True)
        ax.plot(ks, np.maximum(vs, 1e-16), ":", color="black", label="reward truncation")
        ax.set_yscale("log")
        ax.set_xlabel("κ")
        ax.set_ylabel("relative gradient error (max over objectives)")
        ax.set_title(f"{case}, θ = 0")
        ax.axhline(0.05, color="grey", lw=0.8)
        ax.legend(fontsize=7)
        paths.append(save_figure(fig, out / "plots" / f"{_slug(case)}_gradient_error.png"))
        plt.close(fig)
    for case in dict.fromkeys(r["case"] for r in train_rows):
        fig, ax = plt.subplots(figsize=(6, 4))
        def variant(r: dict[str, Any]) -> tuple[str, int, str, str]:
            return r["features"], r["batch_size"], r.get("gram", "batch"), _shrink(r)

        variants = list(dict.fromkeys(variant(r) for r in train_rows if r["case"] == case))
        for v, (name, batch, gram, shrink) in enumerate(variants):
            offset = 0.06 * (v - (len(variants) - 1) / 2)
            for k, r in enumerate(r for r in train_rows if r["case"] == case
                                  and variant(r) == (name, batch, gram, shrink)):
                ax.scatter([r["kappa"] + offset] * len(r["distance"]), r["distance"], s=14,
                           color=f"C{v % 10}", marker="o" if v < 10 else "^",
                           label=(f"{name}, B={batch}, {gram} Gram, shrink {shrink}"
                                  if k == 0 else None))
        ax.set_xlabel("κ")
        ax.set_ylabel("‖J − J(central MGDA)‖ per seed")
        ax.set_title(f"{case}: final objectives after training")
        ax.legend(fontsize=8)
        paths.append(save_figure(fig, out / "plots" / f"{_slug(case)}_training.png"))
        plt.close(fig)
    return paths


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def reproduce_truncation(out: Path | str, *, quick: bool = False,
                         log: Callable[[str], None] = print) -> Path:
    """Run the κ study into ``out`` and return the path of its ``report.md``."""
    out = Path(out)
    budget = truncation_budget(quick)
    begin = time.perf_counter()
    grad_rows: list[dict[str, Any]] = []
    train_rows: list[dict[str, Any]] = []
    for case, env_id, kwargs in CASES:
        env = netmorl.make(env_id, **kwargs)
        grad_rows += _gradient_rows(env, case, budget, log)
        if case in budget.train_cases:
            train_rows += _training_rows(env, case, budget, log)
    recommended = _recommend(grad_rows)
    out.mkdir(parents=True, exist_ok=True)
    payload = {"budget": asdict(budget), "quick": quick, "gradients": grad_rows,
               "training": train_rows, "recommended": recommended,
               "wall_time_s": time.perf_counter() - begin}
    tmp = out / "truncation.json.tmp"
    tmp.write_text(json.dumps(payload, indent=1))
    tmp.replace(out / "truncation.json")
    plots = _plots(out, grad_rows, train_rows)
    report = out / "report.md"
    tmp = out / "report.md.tmp"
    tmp.write_text(_report(payload, plots, out))
    tmp.replace(report)
    return report


def _report(payload: dict[str, Any], plots: Sequence[Path], out: Path) -> str:
    budget = payload["budget"]
    mode = "quick" if payload["quick"] else "full"
    parts = [
        "# Truncation: does the κ-hop critic approach the centralized gradient?",
        "",
        f"`netmorl reproduce truncation{' --quick' if payload['quick'] else ''}` ({mode} mode, "
        f"{payload['wall_time_s'] / 60:.1f} min). Errors are ‖g − ∇J‖ / ‖∇J‖ against the "
        "exact gradient, the largest over the objectives. **bias**: the critic at its exact "
        "TD fixed point, no sampling (robot paths: computed for the time-crossed maps only, "
        "whose bias there is the reward truncation); **sampled**: "
        f"`gtmoac.estimate_gradients` with {budget['episodes']} episodes (bias + noise); "
        "**reward truncation**: the error any critic exact for its truncated reward makes. "
        "See docs/truncation.md for the maths.",
        "",
    ]
    recommended = payload["recommended"]
    for case in dict.fromkeys(r["case"] for r in payload["gradients"]):
        parts += [f"## {case}", ""]
        for theta in dict.fromkeys(r["theta"] for r in payload["gradients"]
                                   if r["case"] == case):
            parts += [f"**{theta}**", "", _table(payload["gradients"], case, theta), ""]
        if case in recommended:
            rec = recommended[case]
            parts += [f"Cheapest critic with bias below 5 % at every θ measured: "
                      f"`{rec['features']}` with κ = {rec['kappa']}.", ""]
        table = _train_table(payload["training"], case)
        if table:
            parts += [f"Training: {budget['iterations']} iterations, {budget['seeds']} seeds, "
                      "from θ = 0"
                      + (" (quick mode: not converged)" if payload["quick"] else "") + ".", "",
                      table, ""]
        for p in plots:
            if p.name.startswith(_slug(case) + "_"):
                parts += [f"![{p.stem}]({p.relative_to(out).as_posix()})", ""]
    return "\n".join(parts)
