"""The studies' findings in words (:mod:`netmorl.experiments.studies.findings`), on small
hand-made summaries whose text is worked out by hand from the rules of the module."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from netmorl.experiments.studies.findings import findings, main


def _seed(seed: int, gap: float | None, margin: float | None, dominated: bool | None,
          better: list[bool], hv: float, ps: float, lam: list[float], comm: float | None,
          converged: bool | None, *, episodes: float = 16.0, run_s: float = 1.0) -> dict[str, Any]:
    return {"seed": seed, "J": [-1.0, -1.0], "J_exact": True, "gap": gap, "margin": margin,
            "dominated_by_mgda": dominated, "better_than_zero": better, "hypervolume": hv,
            "pareto_stationarity": ps, "lambda": lam, "comm_per_agent_iteration": comm,
            "episodes_per_iteration": episodes, "agent_steps": 100, "total_s": run_s + 1.0,
            "compile_s": 1.0, "run_s": run_s, "converged": converged}


def _comparison(a: str, b: str, eps_ab: float, eps_ba: float, a_dom: int, b_dom: int,
                pairs: int, verdict: str) -> dict[str, Any]:
    return {"a": a, "b": b, "eps_ab": eps_ab, "eps_ba": eps_ba, "a_dominates": a_dom,
            "b_dominates": b_dom, "pairs": pairs, "verdict": verdict}


def paper_summary() -> dict[str, Any]:
    """One network, two objectives: GT-MOAC default (one seed on the front, one off),
    GT-MOAC plain (both on), GT-MOAC paper (one at the front's edge, one off), exact central
    MGDA and MOAC (both on)."""
    T, F = True, False
    methods = [
        {"label": "D", "algo": "gtmoac", "preset": "default", "seeds": [
            _seed(0, 0.002, 0.010, F, [T, T], 1.0, 2e-8, [0.5, 0.5], 100.0, T),
            _seed(1, 0.200, 0.500, T, [T, F], 0.0, 4e-8, [0.3, 0.7], 100.0, F)]},
        {"label": "L", "algo": "gtmoac", "preset": "plain", "seeds": [
            _seed(0, 0.003, 0.010, F, [T, T], 0.9, 5e-8, [0.5, 0.5], 100.0, T),
            _seed(1, 0.005, 0.030, F, [T, T], 0.7, 7e-8, [0.4, 0.6], 100.0, T)]},
        {"label": "P", "algo": "gtmoac", "preset": "paper", "seeds": [
            _seed(0, 0.000, 0.300, F, [F, T], 0.0, 1e-8, [0.0, 1.0], 100.0, T),
            _seed(1, 0.400, 0.900, T, [F, T], 0.0, 3e-8, [0.02, 0.98], 100.0, None)]},
        {"label": "C", "algo": "central", "preset": "default", "seeds": [
            _seed(0, 0.001, 0.004, F, [T, T], 1.5, 1e-8, [0.4, 0.6], None, T, episodes=0.0)]},
        {"label": "M", "algo": "moac", "preset": "default", "seeds": [
            _seed(0, 0.001, 0.020, F, [T, T], 0.8, 3e-7, [0.3, 0.7], 40.0, T),
            _seed(1, 0.003, 0.030, F, [T, T], 0.6, 3e-7, [0.3, 0.7], 40.0, T)]},
    ]
    comparisons = [
        _comparison("D", "P", 0.1, 0.8, 2, 0, 4, "A"),
        _comparison("D", "C", 0.3, 0.05, 0, 1, 2, "B"),
        _comparison("D", "M", 0.01, 0.2, 1, 0, 4, "A"),
        _comparison("L", "C", 0.04, 0.06, 0, 0, 2, "mixed"),
        _comparison("P", "C", 0.9, 0.1, 0, 1, 2, "B"),
        _comparison("P", "M", 0.9, 0.3, 0, 0, 4, "mixed"),
        _comparison("C", "M", 0.02, 0.02, 0, 0, 2, "mixed"),
    ]
    network = {"network": "2-1", "n_agents": 3, "objectives": ["time", "energy"],
               "J_zero": [-2.0, -2.0], "pareto_stationarity_zero": 1e-2, "exact_front": True,
               "mgda_point": [-1.0, -1.0], "methods": methods, "comparisons": comparisons}
    return {"study": "paper", "command": "netmorl reproduce paper --out x", "mode": "full",
            "budget": {"iterations": 10, "seeds": 2, "eval_every": 1}, "networks": [network]}


def _bullets(text: str) -> list[str]:
    """The bullets of ``text`` with their wrapping undone."""
    assert all(len(line) <= 92 for line in text.splitlines()), text
    assert all(line.startswith(("- ", "  ")) for line in text.splitlines()), text
    return [" ".join(b.split()) for b in text.removeprefix("- ").split("\n- ")]


PAPER_BULLETS = [
    "A seed counts as on the exact front when its gap is at most 0.01 and its margin at most "
    "0.05, off it when its gap is larger; medians hide single runs, so those off it are "
    "named. 7 of 9 runs have converged by the report's criterion, 1 too short to tell.",

    "On `2-1` (3 robots), GT-MOAC `default` (κ = 1, the `pairwise-t` critic with the contrast "
    "prior, the split Gram) does not always end on "
    "the exact front (the report's strip plot shows its seeds split): median gap 0.101, "
    "worst 0.200; of its 2 seeds 1 (seed 1) ends 0.200 off the front (margin 0.500) and 1 on "
    "it; exact central MGDA's point dominates 1 of its 2 runs, 1 of 2 beats θ = 0 on every "
    "objective (per objective: time 2, energy 1), and its hypervolume is 0.500 ± 0.500 "
    "against exact central MGDA's 1.500; by the set comparison exact central MGDA is ahead of "
    "it (ε 0.050 against 0.300; exact central MGDA dominates 1 of 2 seed pairs, it 0).",

    "On `2-1` (3 robots), GT-MOAC `plain` (κ = 1, the `local` critic, the batch Gram) ends on "
    "the exact front: every seed's gap is 0.003–0.005 and its margin 0.010–0.030; exact "
    "central MGDA's point dominates none of its 2 runs, all 2 beat θ = 0 on every objective, "
    "and its hypervolume is 0.800 ± 0.100 against exact central MGDA's 1.500; against exact "
    "central MGDA the set comparison is a trade-off (ε 0.040 against 0.060, no seed pair "
    "dominated either way).",

    "The `paper` preset (`plain` without the baseline, as in the study) ends with a PS within "
    "a factor 10 of `plain`'s and under a thousandth of θ = 0's (mean 2.0e-08 against "
    "`plain`'s 6.0e-08 on `2-1`), and the other measures show what PS hides: on `2-1` it "
    "never ends on the exact front: median gap 0.200, worst 0.400; of its 2 seeds 1 (seed 1) "
    "ends 0.400 off the front (margin 0.900) and 1 at its edge (gap ≤ 0.01 but margin 0.300: "
    "weakly Pareto-optimal, yet worse than θ = 0 on time); exact central MGDA's point dominates 1 "
    "of "
    "its 2 runs, 0 of 2 beat θ = 0 on every objective (per objective: time 0, energy 2), and "
    "its hypervolume is 0.000 ± 0.000; its final λ (mean over seeds) is (0.01, 0.99), weight "
    "≥ 0.95 on energy.",

    "Exact central MGDA is one Pareto-stationary point of the exact gradients from θ = 0, not "
    "an optimum: its own gap is 0.001 on `2-1` (margin 0.004).",

    "With equal episodes per iteration (16), the set comparison's rule calls GT-MOAC "
    "`default` ahead of MOAC on `2-1` (ε 0.010 against 0.200; 1 of 4 seed pairs dominated by "
    "GT-MOAC, 0 by MOAC). By the exact front, all 2 runs of MOAC end on the front (worst gap "
    "0.003) and 1 of 2 runs of GT-MOAC does not (worst gap 0.200): GT-MOAC is not the more "
    "reliable of the two there. GT-MOAC `default` sends 100 numbers per agent and iteration "
    "against MOAC's 40.",
]


def test_paper_findings_are_the_hand_worked_text() -> None:
    assert _bullets(findings(paper_summary())) == PAPER_BULLETS


def test_paper_findings_follow_the_numbers() -> None:
    summary = paper_summary()
    network = summary["networks"][0]
    default = network["methods"][0]["seeds"]
    # Both default seeds on the front and undominated: the first bullet's placement and the
    # central bullet's clause change; MOAC and GT-MOAC are then as reliable.
    default[1].update(gap=0.004, margin=0.02, dominated_by_mgda=False,
                      better_than_zero=[True, True], hypervolume=1.2)
    bullets = _bullets(findings(summary))
    assert bullets[1].startswith(
        "On `2-1` (3 robots), GT-MOAC `default` (κ = 1, the `pairwise-t` critic with the "
        "contrast prior, the split Gram) ends on the exact front: every seed's gap is "
        "0.002–0.004 and its margin 0.010–0.020; exact central MGDA's point dominates none of its "
        "2 runs, all 2 beat θ = 0 on every objective, and its "
        "hypervolume is 1.100 ± 0.100 against")
    assert bullets[4] == (
        "Exact central MGDA is one Pareto-stationary point of the exact gradients from θ = 0, "
        "not an optimum: its own gap is 0.001 on `2-1` (margin 0.004); on `2-1` it dominates "
        "no seed of GT-MOAC `default`, and by the set comparison exact central MGDA is ahead "
        "there.")
    assert "and all 2 runs of GT-MOAC end on the front (worst gap 0.004): by this count the two " \
           "are as reliable." in bullets[5]
    # The comparison stored the other way round reads the same.
    swapped = copy.deepcopy(paper_summary())
    for c in swapped["networks"][0]["comparisons"]:
        c.update(a=c["b"], b=c["a"], eps_ab=c["eps_ba"], eps_ba=c["eps_ab"],
                 a_dominates=c["b_dominates"], b_dominates=c["a_dominates"],
                 verdict={"A": "B", "B": "A"}.get(c["verdict"], "mixed"))
    assert _bullets(findings(swapped)) == PAPER_BULLETS


def scale_summary() -> dict[str, Any]:
    """Two sizes, no exact front: GT-MOAC default ahead at n = 4 and a trade-off at n = 8
    (stored MOAC-first there); MOAC's runs fail θ = 0 on time at n = 8."""
    T, F = True, False
    objectives = ["time", "congestion", "energy"]

    def network(n: int, name: str, default: list[dict[str, Any]], moac: list[dict[str, Any]],
                comparison: dict[str, Any]) -> dict[str, Any]:
        return {"network": name, "n_agents": n, "objectives": objectives,
                "J_zero": [-5.0] * 3, "pareto_stationarity_zero": 1e-3, "exact_front": False,
                "mgda_point": None, "comparisons": [comparison], "methods": [
                    {"label": "D", "algo": "gtmoac", "preset": "default", "seeds": default},
                    {"label": "M", "algo": "moac", "preset": "default", "seeds": moac}]}

    small = network(4, "2-2-2-1", [
        _seed(0, None, None, None, [T, T, T], 2.0, 1e-6, [0.1, 0.1, 0.8], 300.0, T, run_s=2.0),
        _seed(1, None, None, None, [T, T, T], 1.0, 1e-6, [0.1, 0.1, 0.8], 300.0, T, run_s=4.0),
    ], [
        _seed(0, None, None, None, [T, T, T], 0.5, 1e-6, [0.0, 0.0, 1.0], 50.0, F, run_s=1.0),
        _seed(1, None, None, None, [T, T, T], 0.5, 1e-6, [0.0, 0.0, 1.0], 50.0, None, run_s=1.0),
    ], _comparison("D", "M", -0.1, 0.5, 3, 0, 4, "A"))
    large = network(8, "4-4-4-2", [
        _seed(0, None, None, None, [T, T, T], 1.0, 1e-6, [0.02, 0.02, 0.96], 320.0, T, run_s=5.0),
        _seed(1, None, None, None, [T, T, T], 1.0, 1e-6, [0.02, 0.02, 0.96], 340.0, T, run_s=5.0),
    ], [
        _seed(0, None, None, None, [F, T, F], 0.0, 1e-6, [0.5, 0.5, 0.0], 50.0, T, run_s=2.0),
        _seed(1, None, None, None, [F, T, T], 0.0, 1e-6, [0.5, 0.5, 0.0], 50.0, T, run_s=2.0),
    ], _comparison("M", "D", 0.2, 0.3, 1, 1, 4, "mixed"))
    return {"study": "scale", "command": "netmorl reproduce scale --quick --out s",
            "mode": "quick", "budget": {"iterations": 100, "seeds": 2, "eval_every": 10},
            "networks": [small, large]}


def test_scale_findings_are_the_hand_worked_text() -> None:
    assert _bullets(findings(scale_summary())) == [
        "`netmorl reproduce scale --quick --out s` runs GT-MOAC `default` (κ = 1) against "
        "MOAC on `L-L-L-L/2` networks with 4 and 8 robots, both with 16 episodes per iteration "
        "(2 seeds × 100 iterations, quick mode; 6 of 8 runs have converged by the report's "
        "criterion, 1 too short to tell). No exact reference front is stored for these "
        "networks, so the verdict per size comes from the method-against-method table.",
        "GT-MOAC `default` is ahead of MOAC at n = 4: ε-indicator (GT-MOAC's/MOAC's) "
        "-0.100/0.500; seed pairs dominated by GT-MOAC 3, by MOAC 0, of 4 (n = 4).",
        "GT-MOAC `default` and MOAC are a trade-off at n = 8: ε-indicator "
        "(GT-MOAC's/MOAC's) 0.300/0.200; seed pairs dominated by GT-MOAC 1, by MOAC 1, of 4 "
        "(n = 8).",
        "The runs of GT-MOAC `default` all beat θ = 0 on every objective at every n. Its final "
        "λ (mean over seeds) at n = 4, 8: (0.10, 0.10, 0.80); (0.02, 0.02, 0.96), weight ≥ "
        "0.95 on energy at n = 8.",
        "The runs of MOAC all beat θ = 0 on every objective at n = 4 only; at n = 8 0 of 2 "
        "(none better than θ = 0 on time; hypervolume 0.000). Its final λ (mean over seeds) at "
        "n = 4, 8: (0.00, 0.00, 1.00); (0.50, 0.50, 0.00), weight ≥ 0.95 on energy at n = 4.",
        "MOAC sends fewer numbers per agent and iteration (50 against GT-MOAC's 300–330). "
        "Median seconds per run without compilation (iterations and exact evaluations, shared "
        "cores), MOAC against GT-MOAC: 1 against 3 at n = 4, 2 against 5 at n = 8.",
    ]


def test_findings_refuses_an_unknown_study_and_main_prints_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValueError, match="unknown study 'cacc'"):
        findings({"study": "cacc"})
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(paper_summary()), encoding="utf-8")
    assert main([str(path)]) == 0
    assert capsys.readouterr().out == findings(paper_summary()) + "\n"
    assert main([]) == 2
