"""The findings of the paper and scale studies in words, written from their ``summary.json``.

:func:`findings` reads a summary of :func:`netmorl.experiments.studies.study_summary.study_summary`
(plain JSON data, nothing else) and returns the markdown bullets the README shows, so the text
cannot drift from the runs. A seed is *on* the exact front when its gap is at most
:data:`ON_FRONT_GAP` and its Pareto-improvement margin at most :data:`ON_FRONT_MARGIN`
(docs/measures.md), *at its edge* when the gap is that small but the margin is not (weakly
Pareto-optimal: the front still offers that much on one objective at no loss on the others),
and *off* it when the gap is larger. Medians hide single runs, so the seeds off the front are
named with their gaps.

Print the text of a committed summary with
``python -m netmorl.experiments.studies.findings docs/study/paper/summary.json``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["LEAN", "ON_FRONT_GAP", "ON_FRONT_MARGIN", "findings", "paper_findings",
           "scale_findings"]

#: Largest gap to the exact front of a seed that ends on it.
ON_FRONT_GAP = 0.01
#: Largest Pareto-improvement margin of a seed that ends on the front (larger: at its edge).
ON_FRONT_MARGIN = 0.05
#: A final λ (mean over seeds, as shown to two digits) with at least this weight on one
#: objective is said to rest on it.
LEAN = 0.95

Method = Mapping[str, Any]
Network = Mapping[str, Any]


# ---- small pieces ---------------------------------------------------------------------------
def _join(items: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _span(values: Sequence[float], fmt: str = ".3f") -> str:
    """``lo–hi`` of the values as formatted (one value where both format alike)."""
    lo, hi = format(min(values), fmt), format(max(values), fmt)
    return lo if lo == hi else f"{lo}–{hi}"


def _name(method: Method) -> str:
    """The method's short name in the text: ``GT-MOAC `default```, ``MOAC``, …"""
    algo = method["algo"]
    if algo == "gtmoac":
        return f"GT-MOAC `{method['preset']}`"
    return str({"central": "exact central MGDA", "moac": "MOAC"}.get(algo, method["label"]))


def _find(network: Network, algo: str, preset: str | None = None) -> Method | None:
    for method in network["methods"]:
        if method["algo"] == algo and (preset is None or method["preset"] == preset):
            return method
    return None


def _comparison(network: Network, a: Method, b: Method) -> dict[str, Any]:
    """The set comparison of ``a`` against ``b`` (swapped into that order if stored the
    other way): ``eps_ab``, ``eps_ba``, ``a_dominates``, ``b_dominates``, ``pairs``,
    ``verdict`` (``A`` / ``B`` / ``mixed``)."""
    for c in network["comparisons"]:
        if (c["a"], c["b"]) == (a["label"], b["label"]):
            return dict(c)
        if (c["a"], c["b"]) == (b["label"], a["label"]):
            return {"eps_ab": c["eps_ba"], "eps_ba": c["eps_ab"], "a_dominates": c["b_dominates"],
                    "b_dominates": c["a_dominates"], "pairs": c["pairs"],
                    "verdict": {"A": "B", "B": "A"}.get(c["verdict"], "mixed")}
    raise KeyError(f"no comparison of {a['label']!r} with {b['label']!r} in {network['network']}")


def _versus(c: Mapping[str, Any], other: str) -> str:
    """The set comparison of "it" against ``other`` in words."""
    eps = f"ε {c['eps_ab']:.3f} against {c['eps_ba']:.3f}"
    if c["verdict"] == "A":
        return (f"by the set comparison it is ahead of {other} ({eps}; it dominates "
                f"{c['a_dominates']} of {c['pairs']} seed pairs, {other} {c['b_dominates']})")
    if c["verdict"] == "B":
        eps = f"ε {c['eps_ba']:.3f} against {c['eps_ab']:.3f}"
        return (f"by the set comparison {other} is ahead of it ({eps}; {other} dominates "
                f"{c['b_dominates']} of {c['pairs']} seed pairs, it {c['a_dominates']})")
    pairs = ("no seed pair dominated either way" if c["a_dominates"] == c["b_dominates"] == 0
             else f"seed pairs dominated: {c['a_dominates']} its way, {c['b_dominates']} the "
                  "other")
    return f"against {other} the set comparison is a trade-off ({eps}, {pairs})"


def _on(seed: Mapping[str, Any]) -> bool:
    return seed["gap"] <= ON_FRONT_GAP and seed["margin"] <= ON_FRONT_MARGIN


def _edge(seed: Mapping[str, Any]) -> bool:
    return seed["gap"] <= ON_FRONT_GAP and seed["margin"] > ON_FRONT_MARGIN


def _off(seed: Mapping[str, Any]) -> bool:
    return seed["gap"] > ON_FRONT_GAP


def _worse_on(seeds: Sequence[Mapping[str, Any]], objectives: Sequence[str]) -> list[str]:
    """The objectives on which every one of ``seeds`` is not better than θ = 0."""
    return [name for m, name in enumerate(objectives)
            if not any(s["better_than_zero"][m] for s in seeds)]


def _margins(seeds: Sequence[Mapping[str, Any]]) -> str:
    """``margin m`` of one seed, ``margins lo–hi`` of several."""
    return ("margin " if len(seeds) == 1 else "margins ") + _span([s["margin"] for s in seeds])


def _placement(seeds: Sequence[Mapping[str, Any]], objectives: Sequence[str]) -> str:
    """Where a method's seeds end against the exact front (module docstring)."""
    gaps = [s["gap"] for s in seeds]
    margins = [s["margin"] for s in seeds]
    if all(_on(s) for s in seeds):
        return (f"ends on the exact front: every seed's gap is {_span(gaps)} and its margin "
                f"{_span(margins)}")
    on = [s for s in seeds if _on(s)]
    off = [s for s in seeds if _off(s)]
    edge = [s for s in seeds if _edge(s)]
    parts = []
    if off:
        if len(off) <= 3:
            seeds_off = _join([str(s["seed"]) for s in off])
            gaps_off = _join([format(s["gap"], ".3f") for s in off])
            parts.append(f"{len(off)} (seed{'' if len(off) == 1 else 's'} {seeds_off}) "
                         f"{'ends' if len(off) == 1 else 'end'} "
                         f"{gaps_off} off the front ({_margins(off)})")
        else:
            parts.append(f"{len(off)} end {_span([s['gap'] for s in off])} off the front "
                         f"({_margins(off)})")
    if edge:
        worse = _worse_on(edge, objectives)
        parts.append(f"{len(edge)} at its edge (gap ≤ {ON_FRONT_GAP} but {_margins(edge)}: "
                     "weakly Pareto-optimal"
                     + (f", yet worse than θ = 0 on {_join(worse)})" if worse else ")"))
    if on:
        parts.append(f"{len(on)} on it")
    lead = ("does not always end on the exact front (the report's strip plot shows its "
            "seeds split)" if on else "never ends on the exact front")
    return (f"{lead}: median gap {np.median(gaps):.3f}, worst {max(gaps):.3f}; of its "
            f"{len(seeds)} seeds " + _join(parts))


def _outcome(seeds: Sequence[Mapping[str, Any]], objectives: Sequence[str]) -> str:
    """How many runs exact MGDA dominates and how many beat θ = 0, and the hypervolume."""
    n = len(seeds)
    dominated = sum(bool(s["dominated_by_mgda"]) for s in seeds)
    beat = sum(all(s["better_than_zero"]) for s in seeds)
    text = ("exact central MGDA's point dominates "
            + (f"none of its {n} runs" if dominated == 0 else f"{dominated} of its {n} runs")
            + ", " + (f"all {n} beat θ = 0 on every objective" if beat == n else
                      f"{beat} of {n} {'beats' if beat == 1 else 'beat'} θ = 0 on every "
                      "objective"))
    if beat < n:
        counts = [sum(bool(s["better_than_zero"][m]) for s in seeds) for m in
                  range(len(objectives))]
        text += " (per objective: " + ", ".join(
            f"{name} {k}" for name, k in zip(objectives, counts, strict=True)) + ")"
    hv = np.asarray([s["hypervolume"] for s in seeds])
    return text + f", and its hypervolume is {hv.mean():.3f} ± {hv.std():.3f}"


def _lambda(method: Method) -> str:
    """The final λ, mean over seeds, as ``(0.03, 0.02, 0.95)``."""
    return "(" + ", ".join(f"{v:.2f}" for v in _mean_lambda(method)) + ")"


def _mean_lambda(method: Method) -> np.ndarray:
    """``[M]``: the final λ, mean over seeds, rounded to the two digits the text shows."""
    lam = np.asarray([s["lambda"] for s in method["seeds"]], dtype=np.float64)
    return np.asarray(np.round(lam.mean(axis=0), 2))


def _rests_on(method: Method, objectives: Sequence[str]) -> str | None:
    """The objective the mean final λ rests on (weight ≥ LEAN as shown), else None."""
    lam = _mean_lambda(method)
    top = int(np.argmax(lam))
    return objectives[top] if lam[top] >= LEAN else None


def _comm(method: Method) -> float:
    """The median over seeds of the numbers one agent sends and receives per iteration."""
    return float(np.median([s["comm_per_agent_iteration"] for s in method["seeds"]]))


def _converged(networks: Sequence[Network]) -> str:
    states = [s["converged"] for net in networks for m in net["methods"] for s in m["seeds"]]
    unknown = sum(c is None for c in states)
    return (f"{sum(c is True for c in states)} of {len(states)} runs have converged by the "
            "report's criterion" + (f", {unknown} too short to tell" if unknown else ""))


# ---- the paper study ------------------------------------------------------------------------
#: How the findings name each GT-MOAC preset of the paper study.
SETTINGS: dict[str, str] = {
    "default": "κ = 1, the `pairwise-t` critic with the contrast prior, the split Gram",
    "plain": "κ = 1, the `local` critic, the batch Gram",
}


def _preset_bullet(net: Network, preset: str) -> str:
    method = _find(net, "gtmoac", preset)
    central = _find(net, "central")
    assert method is not None
    objectives = net["objectives"]
    text = (f"On `{net['network']}` ({net['n_agents']} robots), GT-MOAC `{preset}` "
            f"({SETTINGS[preset]}) {_placement(method['seeds'], objectives)}; "
            f"{_outcome(method['seeds'], objectives)}")
    if central is not None:
        text += (f" against exact central MGDA's {central['seeds'][0]['hypervolume']:.3f}; "
                 + _versus(_comparison(net, method, central), "exact central MGDA"))
    return text + "."


def _paper_bullet(networks: Sequence[Network]) -> str:
    pairs = []
    for net in networks:
        p, d = _find(net, "gtmoac", "paper"), _find(net, "gtmoac", "plain")
        if p is not None and d is not None:
            pairs.append((net, p, d))
    ps = [(net["network"], np.mean([s["pareto_stationarity"] for s in p["seeds"]]),
           np.mean([s["pareto_stationarity"] for s in d["seeds"]]),
           net["pareto_stationarity_zero"]) for net, p, d in pairs]
    small = all(z is not None and a <= 1e-3 * z and a <= 10 * b for _, a, b, z in ps)
    text = ("The `paper` preset (`plain` without the baseline, as in the study) ends with a PS "
            + ("within a factor 10 of `plain`'s and under a thousandth of θ = 0's"
               if small else "of")
            + " (mean " + "; ".join(
                f"{a:.1e} against `plain`'s {b:.1e} on `{name}`" for name, a, b, _ in ps)
            + ")")
    worse = any(sum(all(s["better_than_zero"]) for s in p["seeds"])
                < sum(all(s["better_than_zero"]) for s in d["seeds"]) for _, p, d in pairs)
    text += ", and the other measures show what PS hides" if worse else (
        ", and the other measures agree")
    parts = []
    for net, p, _ in pairs:
        objectives = net["objectives"]
        parts.append(f"on `{net['network']}` it {_placement(p['seeds'], objectives)}; "
                     f"{_outcome(p['seeds'], objectives)}; its final λ (mean over seeds) is "
                     f"{_lambda(p)}")
        rest = _rests_on(p, objectives)
        if rest is not None:
            parts[-1] += f", weight ≥ {LEAN} on {rest}"
    parts = [parts[0]] + [part[0].upper() + part[1:] for part in parts[1:]]
    return text + ": " + ". ".join(parts) + "."


def _central_bullet(networks: Sequence[Network]) -> str:
    rows = []
    for net in networks:
        c = _find(net, "central")
        if c is not None:
            rows.append((net, c, _find(net, "gtmoac", "default")))
    own = _join([f"{c['seeds'][0]['gap']:.3f} on `{net['network']}`" for net, c, _ in rows])
    margins = _join([f"{c['seeds'][0]['margin']:.3f}" for _, c, _ in rows])
    text = ("Exact central MGDA is one Pareto-stationary point of the exact gradients from "
            f"θ = 0, not an optimum: its own gap is {own} "
            f"({'margin' if len(rows) == 1 else 'margins'} {margins})")
    for net, c, d in rows:
        if d is not None and not any(s["dominated_by_mgda"] for s in d["seeds"]):
            verdict = _comparison(net, d, c)["verdict"]
            reading = {"A": "GT-MOAC `default` is ahead", "B": "exact central MGDA is ahead"}.get(
                verdict, "it is a trade-off")
            text += (f"; on `{net['network']}` it dominates no seed of GT-MOAC `default`, and "
                     f"by the set comparison {reading} there")
    return text + "."


def _reliability(seeds: Sequence[Mapping[str, Any]], name: str) -> str:
    worst = max(s["gap"] for s in seeds)
    left = sum(not _on(s) for s in seeds)
    if left == 0:
        return f"all {len(seeds)} runs of {name} end on the front (worst gap {worst:.3f})"
    return (f"{left} of {len(seeds)} runs of {name} {'does' if left == 1 else 'do'} not "
            f"(worst gap {worst:.3f})")


def _moac_bullet(net: Network) -> str:
    d, m = _find(net, "gtmoac", "default"), _find(net, "moac")
    assert d is not None and m is not None
    c = _comparison(net, d, m)
    per = [_join(sorted({format(s["episodes_per_iteration"], ".0f") for s in x["seeds"]}))
           for x in (d, m)]
    episodes = (f"With equal episodes per iteration ({per[0]})" if per[0] == per[1] else
                f"With {per[0]} (GT-MOAC) and {per[1]} (MOAC) episodes per iteration")
    verdict = {"A": "GT-MOAC `default` ahead of MOAC", "B": "MOAC ahead of GT-MOAC `default`"}.get(
        c["verdict"], "GT-MOAC `default` and MOAC a trade-off")
    dominated = (f"{c['a_dominates']} of {c['pairs']} seed pairs dominated by GT-MOAC, "
                 f"{c['b_dominates']} by MOAC")
    rate_d = sum(not _on(s) for s in d["seeds"]) / len(d["seeds"])
    rate_m = sum(not _on(s) for s in m["seeds"]) / len(m["seeds"])
    reading = ("GT-MOAC is not the more reliable of the two there" if rate_d > rate_m else
               "GT-MOAC is the more reliable of the two there" if rate_d < rate_m else
               "by this count the two are as reliable")
    return (f"{episodes}, the set comparison's rule calls "
            f"{verdict} on `{net['network']}` (ε {c['eps_ab']:.3f} against "
            f"{c['eps_ba']:.3f}; {dominated}). By the exact front, "
            f"{_reliability(m['seeds'], 'MOAC')} and {_reliability(d['seeds'], 'GT-MOAC')}: "
            f"{reading}. GT-MOAC `default` sends {_comm(d):,.0f} numbers per agent and iteration "
            f"against MOAC's {_comm(m):,.0f}.")


def paper_findings(summary: Mapping[str, Any]) -> str:
    """The paper study's findings (module docstring) as markdown bullets."""
    networks = [net for net in summary["networks"] if net["exact_front"] and all(
        s["gap"] is not None for m in net["methods"] for s in m["seeds"])]
    bullets = [f"A seed counts as on the exact front when its gap is at most {ON_FRONT_GAP} "
               f"and its margin at most {ON_FRONT_MARGIN}, off it when its gap is larger; "
               f"medians hide single runs, so those off it are named. "
               f"{_converged(summary['networks'])}."]
    bullets += [_preset_bullet(net, preset) for net in networks for preset in SETTINGS
                if _find(net, "gtmoac", preset) is not None]
    if any(_find(net, "gtmoac", "paper") and _find(net, "gtmoac", "plain") for net in networks):
        bullets.append(_paper_bullet(networks))
    if any(_find(net, "central") for net in networks):
        bullets.append(_central_bullet(networks))
    bullets += [_moac_bullet(net) for net in networks
                if _find(net, "moac") and _find(net, "gtmoac", "default")]
    return "\n".join(_wrap_bullet(b) for b in bullets)


# ---- the scale study ------------------------------------------------------------------------
def scale_findings(summary: Mapping[str, Any]) -> str:
    """The scale study's findings (GT-MOAC against MOAC per n) in words."""
    budget = summary["budget"]
    nets = summary["networks"]
    sizes = [net["n_agents"] for net in nets]
    pairs = [(net, _find(net, "gtmoac"), _find(net, "moac")) for net in nets]
    assert pairs and pairs[0][1] is not None
    ours = _name(pairs[0][1])
    episodes = _join(sorted({format(s["episodes_per_iteration"], ".0f") for _, d, m in pairs
                             for x in (d, m) if x is not None for s in x["seeds"]}))
    lead = (f"`{summary['command']}` runs {ours} (κ = 1) against MOAC on "
            f"`L-L-L-L/2` networks with {_join([str(n) for n in sizes])} robots, both with "
            f"{episodes} episodes per iteration ({budget['seeds']} seeds × "
            f"{budget['iterations']} iterations, {summary['mode']} mode; "
            f"{_converged(nets)}).")
    if not any(net["exact_front"] for net in nets):
        lead += (" No exact reference front is stored for these networks, so the verdict per "
                 "size comes from the method-against-method table.")
    bullets = [lead]
    groups: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    for net, d, m in pairs:
        assert d is not None and m is not None
        groups.setdefault(_comparison(net, d, m)["verdict"], []).append(
            (net["n_agents"], _comparison(net, d, m)))
    word = {"A": f"{ours} is ahead of MOAC", "B": f"MOAC is ahead of {ours}",
            "mixed": f"{ours} and MOAC are a trade-off"}
    for verdict, rows in groups.items():
        where = "at every n" if len(rows) == len(nets) else (
            "at n = " + _join([str(n) for n, _ in rows]))
        bullets.append(
            f"{word[verdict]} {where}: ε-indicator (GT-MOAC's/MOAC's) "
            + ", ".join(f"{c['eps_ab']:.3f}/{c['eps_ba']:.3f}" for _, c in rows)
            + "; seed pairs dominated by GT-MOAC "
            + ", ".join(str(c["a_dominates"]) for _, c in rows)
            + ", by MOAC " + ", ".join(str(c["b_dominates"]) for _, c in rows)
            + f", of {_join(sorted({str(c['pairs']) for _, c in rows}))} (n = "
            + ", ".join(str(n) for n, _ in rows) + ").")
    for index in (1, 2):
        bullets.append(_scale_start(pairs, index))
    bullets.append(_scale_cost(pairs))
    return "\n".join(_wrap_bullet(b) for b in bullets)


def _scale_start(pairs: Sequence[tuple[Network, Any, Any]], index: int) -> str:
    """One method's runs against θ = 0 and its final λ at each n (index 1: GT-MOAC, 2: MOAC)."""
    name = _name(pairs[0][index])
    full, short = [], []
    for net, *methods in pairs:
        seeds, objectives = methods[index - 1]["seeds"], net["objectives"]
        beat = sum(all(s["better_than_zero"]) for s in seeds)
        if beat == len(seeds):
            full.append(str(net["n_agents"]))
            continue
        worse = _worse_on(seeds, objectives)
        hv = np.mean([s["hypervolume"] for s in seeds])
        short.append(f"at n = {net['n_agents']} {beat} of {len(seeds)} ("
                     + (f"none better than θ = 0 on {_join(worse)}; " if worse else "")
                     + f"hypervolume {hv:.3f})")
    where = ("at every n" if not short else "at no n" if not full else
             "at n = " + _join(full) + " only")
    text = f"The runs of {name} all beat θ = 0 on every objective {where}"
    if short:
        text += "; " + ", ".join(short)
    sizes = [str(net["n_agents"]) for net, *_ in pairs]
    text += (f". Its final λ (mean over seeds) at n = {', '.join(sizes)}: "
             + "; ".join(_lambda(methods[index - 1]) for _, *methods in pairs))
    rests = [(net["n_agents"], _rests_on(methods[index - 1], net["objectives"]))
             for net, *methods in pairs]
    for objective in dict.fromkeys(r for _, r in rests if r is not None):
        at = [str(n) for n, r in rests if r == objective]
        text += (f", weight ≥ {LEAN} on {objective} " + (
            "at every n" if len(at) == len(pairs) else "at n = " + _join(at)))
    return text + "."


def _scale_cost(pairs: Sequence[tuple[Network, Any, Any]]) -> str:
    """Communication and seconds of the two methods across n."""
    comm_d = [_comm(d) for _, d, _ in pairs]
    comm_m = [_comm(m) for _, _, m in pairs]
    runs = [(net["n_agents"], float(np.median([s["run_s"] for s in d["seeds"]])),
             float(np.median([s["run_s"] for s in m["seeds"]]))) for net, d, m in pairs]
    fewer = "fewer" if max(comm_m) < min(comm_d) else "not always fewer"
    return (f"MOAC sends {fewer} numbers per agent and iteration ({_span(comm_m, ',.0f')} "
            f"against GT-MOAC's {_span(comm_d, ',.0f')}). Median seconds per run without "
            "compilation (iterations and exact evaluations, shared cores), MOAC against "
            "GT-MOAC: " + ", ".join(f"{m:.3g} against {d:.3g} at n = {n}" for n, d, m in runs)
            + ".")


# ---- both -----------------------------------------------------------------------------------
def _wrap_bullet(text: str, width: int = 92) -> str:
    """``- text`` wrapped at ``width`` columns, continuation lines indented by two."""
    import textwrap

    return textwrap.fill(text, width=width, initial_indent="- ", subsequent_indent="  ",
                         break_long_words=False, break_on_hyphens=False)


def findings(summary: Mapping[str, Any]) -> str:
    """The findings of a ``paper`` or ``scale`` study summary as markdown bullets."""
    study = summary.get("study")
    if study == "paper":
        return paper_findings(summary)
    if study == "scale":
        return scale_findings(summary)
    raise ValueError(f"findings: unknown study {study!r}; expected 'paper' or 'scale'")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m netmorl.experiments.studies.findings SUMMARY.json``: print its findings."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m netmorl.experiments.studies.findings SUMMARY.json",
              file=sys.stderr)
        return 2
    print(findings(json.loads(Path(args[0]).read_text(encoding="utf-8"))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
