"""The paper's study and the scale study: specs, tables, and end-to-end runs on tiny budgets."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from netmorl.experiments.studies import paper as study  # noqa: E402
from netmorl.experiments.studies import tables
from netmorl.experiments.sweeps.sweep import load_results  # noqa: E402

TINY = study.Budget(iterations=2, seeds=1, eval_every=1, robots=(2, 4))


def test_budget_validation() -> None:
    with pytest.raises(ValueError, match="iterations"):
        study.Budget(iterations=0, seeds=1, eval_every=1)
    with pytest.raises(ValueError, match="seeds"):
        study.Budget(iterations=1, seeds=0, eval_every=1)
    with pytest.raises(ValueError, match="eval_every"):
        study.Budget(iterations=1, seeds=1, eval_every=-1)
    with pytest.raises(ValueError, match="robots"):
        study.Budget(iterations=1, seeds=1, eval_every=1, robots=(5,))
    assert study.paper_budget(quick=False).seeds == 10
    assert study.paper_budget(quick=True).seeds == 3
    assert study.scale_budget(quick=False).seeds == 5
    assert study.scale_budget(quick=True).seeds == 2


def test_scale_networks_have_the_stated_robot_counts() -> None:
    import netmorl

    assert [study.scale_network(n) for n in study.SCALE_ROBOTS] == [
        "10-10-10-5", "20-20-20-10", "50-50-50-25", "200-200-200-100"
    ]
    env = netmorl.make("robot-paths-v0", network=study.scale_network(20), robots_per_start=2)
    assert env.spec.n == 20
    with pytest.raises(ValueError, match="even number"):
        study.scale_network(7)


def test_paper_specs_are_the_study() -> None:
    specs = study.paper_specs(study.Budget(iterations=5, seeds=3, eval_every=1))
    assert list(specs) == ["3-3-2", "5-5-5-3"]
    for network, pairs in specs.items():
        methods = {}
        for _, spec in pairs:
            methods.setdefault((spec.algo, spec.preset), []).append(spec.seed)
            assert spec.env_kwargs == {"network": network, "robots_per_start": 2}
            assert spec.iterations == 5
            if spec.algo == "gtmoac":
                assert spec.overrides == {"kappa": 1}
        expected = {("gtmoac", "paper"): [0, 1, 2], ("gtmoac", "plain"): [0, 1, 2],
                    ("gtmoac", "default"): [0, 1, 2],
                    ("central", "default"): [0]}  # deterministic: one run
        if network == "5-5-5-3":
            expected[("moac", "default")] = [0, 1, 2]
        assert methods == expected


def _fake(J, ps, lam, wall, steps, J0=(-3.0, -2.0), ps0=1e-2, rows=None):
    summary = {"J": list(J), "J_exact": True, "pareto_stationarity": ps, "lambda": list(lam),
               "wall_time_s": wall, "agent_steps": steps, "J_initial": list(J0),
               "pareto_stationarity_initial": ps0, "iterations": 5, "n_agents": 2,
               "env_kwargs": {"horizon": 5}}
    return SimpleNamespace(summary=summary, rows=rows or [])


def test_after_first_iteration_wall_time() -> None:
    rows = [{"iteration": -1, "wall_time_s": 0.0}, {"iteration": 0, "wall_time_s": 9.0},
            {"iteration": 1, "wall_time_s": 0.5}, {"iteration": 2, "wall_time_s": 0.25}]
    assert tables._after_first(SimpleNamespace(rows=rows)) == 0.75


#: A hand-made exact front of two objectives and its MGDA point.
FRONT = SimpleNamespace(points=np.array([[-1.0, -1.0], [-0.5, -3.0]]),
                        mgda_point=np.array([-1.0, -1.0]))


def test_summary_table_numbers() -> None:
    runs = [_fake((-1.0, -2.0), 1e-4, (0.2, 0.8), 2.0, 100),
            _fake((-2.0, -0.5), 1e-3, (0.4, 0.6), 4.0, 100)]
    table = study.summary_table({"method": runs}, ("time", "congestion"), FRONT)
    lines = table.splitlines()
    assert lines[0] == ("| method | runs | J[time] | J[congestion] | gap to exact front | "
                        "margin to exact front | dominated by exact MGDA | better than θ = 0 "
                        "(time · congestion) | HV vs J(θ = 0) | PS (exact) |")
    start = [c.strip() for c in lines[2].strip("|").split("|")]
    # θ = 0 at (-3, -2): the front point (-1, -1) is better by min(2, 1) = 1 on both, and by
    # max(2, 1) = 2 on one.
    assert start[2:7] == ["-3.000", "-2.000", "1.000", "2.000", "—"]
    assert start[-1] == "1.00e-02"
    cells = [c.strip() for c in lines[3].strip("|").split("|")]
    assert cells[0] == "method" and cells[1] == "2"
    assert cells[2] == f"{-1.5:.3f} ± {np.std([-1.0, -2.0]):.3f}"
    # gaps: (-1, -2) is on the front's corner (0); (-2, -0.5) lies beyond it (-0.5).
    assert cells[4] == "-0.250 [-0.500–0.000]"
    # margins: the corner (-1, -2) gains 1 on congestion at (-1, -1) (a gap of 0 hides it);
    # no front point is ≥ (-2, -0.5).
    assert cells[5] == "0.500 [0.000–1.000]"
    assert cells[6] == "1 / 2"  # (-1, -1) dominates (-1, -2) only
    assert cells[7] == "2 · 1 of 2"  # both beat -3 on time; only the second beats -2
    assert cells[8] == "0.750 ± 0.750"  # HV: 2·0 and 1·1.5
    assert cells[9] == f"{np.mean([1e-4, 1e-3]):.2e} ± {np.std([1e-4, 1e-3]):.2e}"
    bare = study.summary_table({"method": runs}, ("time", "congestion"))  # no front
    assert [c.strip() for c in bare.splitlines()[3].strip("|").split("|")][4:7] == ["—"] * 3


def test_cost_table_numbers() -> None:
    comm = [{"iteration": 4, "comm_sent_mean": 30.0, "comm_received_mean": 12.0}]
    timed = [_fake((-1.0, -2.0), 1e-4, (0.2, 0.8), 2.0, 100, rows=comm) for _ in range(3)]
    for run, (total, comp) in zip(timed, ((9.0, 6.0), (3.0, 1.0), (4.0, 0.5)), strict=True):
        run.summary.update(total_s=total, compile_s=comp, run_s=total - comp - 0.5)
    exact = [_fake((-1.0, -2.0), 1e-4, (0.5, 0.5), 1.0, 0)]
    lines = study.cost_table({"m": timed, "central": exact}).splitlines()
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    # 100 agent-steps over 5 iterations of n = 2 robots and H = 5: 2 episodes per iteration.
    assert cells[1:5] == ["2", "100", "42", "(0.20, 0.80)"]
    assert cells[5:8] == ["4 [3–9]", "1 [0.5–6]", "2.5 [1.5–3]"]
    central = [c.strip() for c in lines[3].strip("|").split("|")]
    assert central[1] == "0 (exact gradients)" and central[3] == "— (central)"


def test_compare_methods_by_epsilon_and_dominated_pairs() -> None:
    a = np.array([[-1.0, -1.0], [-1.0, -1.2]])
    b = np.array([[-2.0, -1.5], [-0.5, -3.0]])
    c = study.compare_methods(a, b)
    # A must shift by 0.5 to cover (-0.5, -3); B by 1.0 to cover (-1, -1) from (-2, -1.5)
    # or (0.5, 2) from (-0.5, -3): min over B of max, then max over A.
    assert c["eps_ab"] == pytest.approx(0.5) and c["eps_ba"] == pytest.approx(1.0)
    assert (c["a_dominates"], c["b_dominates"], c["pairs"]) == (2, 0, 4)
    assert c["verdict"] == "A" and study.compare_methods(b, a)["verdict"] == "B"
    tie = study.compare_methods(np.array([[0.0, 1.0]]), np.array([[1.0, 0.0]]))
    assert tie["verdict"] == "mixed" and tie["eps_ab"] == tie["eps_ba"] == 1.0


def test_studies_give_moac_the_episodes_of_gtmoac() -> None:
    from netmorl.algos import gtmoac

    assert study.MOAC.overrides == {"batch_size": gtmoac.PRESETS["default"].batch_size}


def _curve_run(J_by_update: dict[int, tuple[float, float]], iterations: int, seed: int = 0,
               J0=(-3.0, -2.0)):
    """A fake run whose exact J is evaluated at the given update counts."""
    updates = np.asarray(sorted(J_by_update))
    values = np.asarray([J_by_update[u] for u in updates])
    summary = {"J": list(values[-1]), "J_initial": list(J0), "iterations": iterations,
               "seed": seed, "J_exact": True}
    return SimpleNamespace(summary=summary,
                           per_objective=lambda name: (updates - 1, values))


def test_has_converged_by_the_stated_criterion() -> None:
    its = np.asarray([0, 50, 90, 100])
    settled = np.asarray([[-3.0, -2.0], [-2.0, -1.0], [-1.005, -2.0], [-1.0, -2.0]])
    assert study.has_converged(its, settled, 100) is True  # moved 0.005 ≤ 1 % of 2
    moving = settled.copy()
    moving[-1] = [-0.9, -2.0]
    assert study.has_converged(its, moving, 100) is False  # moved 0.105 > 0.02
    assert study.has_converged(its[[0, 3]], settled[[0, 3]], 100) is None  # nothing near 90 %
    assert study.has_converged(its[:3], settled[:3], 100) is None  # no final evaluation


def test_interpret_says_what_the_numbers_show() -> None:
    # A is ahead of B by ε and dominated pairs; A and C trade off; seed 1 of A is not better
    # than θ = 0 on every objective; B has not converged.
    a = [_curve_run({0: (-3.0, -2.0), 90: (-1.0, -1.0), 100: (-1.0, -1.0)}, 100, seed=0),
         _curve_run({0: (-3.0, -2.0), 90: (-1.0, -2.5), 100: (-1.0, -2.5)}, 100, seed=1)]
    b = [_curve_run({0: (-3.0, -2.0), 90: (-2.5, -2.2), 100: (-1.5, -2.0)}, 100, seed=0)]
    c = [_curve_run({0: (-3.0, -2.0), 90: (-2.9, -0.5), 100: (-2.9, -0.5)}, 100, seed=0)]
    text = study.interpret({"A": a, "B": b, "C": c}, ("time", "congestion"), FRONT)
    # I_ε+(A, B): B's (-1.5, -2) is covered by A's (-1, -1) with room 0.5 to spare; B needs
    # a shift of 1 to cover A's (-1, -1). C's (-2.9, -0.5) against A: A's (-1, -1) needs 0.5
    # more congestion, C needs 1.9 more time, and no pair dominates: a trade-off.
    assert text[0] == ("Ahead (smaller ε-indicator and more dominated seed pairs): A over B "
                       "(ε -0.500 against 1.000; it dominates 1 of 2 seed pairs, the other 0).")
    assert text[1] == "Mixed (neither is ahead: a trade-off): A and C; B and C."
    # Against FRONT: neither of A's points is dominated by a front point with a margin
    # (gap 0), yet (-1, -1) offers (-1, -2.5) 1.5 more congestion at no loss (margin 1.5);
    # MGDA's (-1, -1) dominates (-1, -2.5) only.
    assert ("A: gap to the exact front 0.000, Pareto-improvement margin 0.750 [0.000–1.500]; "
            "exact central MGDA's point from θ = 0 (one Pareto-stationary point) dominates 1 "
            "of 2 run(s).") in text
    assert "A: 1 of 2 run(s) (seed 0) better than θ = 0 on every objective." in text
    assert "B: 0 of 1 run(s) better than θ = 0 on every objective." in text
    assert text[-1].startswith("Converged (no objective moved by more than 1% of the largest")
    assert text[-1].endswith(": 3 of 4 runs; not converged: B (seed 0).")
    assert not any("mean objectives" in t for t in text)  # no verdict from means any more


def test_a_shorter_exact_mgda_row_says_it_meets_the_fronts_longer_run() -> None:
    """Exact central MGDA after 300 iterations, against the front's MGDA after 1000: the
    same method further along dominates it, and the row and the sentence say why."""
    front = SimpleNamespace(points=FRONT.points, mgda_point=FRONT.mgda_point,
                            settings=SimpleNamespace(iterations=1000))
    central = _curve_run({0: (-3.0, -2.0), 270: (-1.2, -1.1), 300: (-1.1, -1.05)}, 300)
    central.summary.update(algo="central", J_initial=[-3.0, -2.0], pareto_stationarity=1e-3,
                           pareto_stationarity_initial=1e-2)
    table = study.summary_table({"exact central MGDA": [central]}, ("time", "congestion"),
                                front)
    cells = [c.strip() for c in table.splitlines()[3].strip("|").split("|")]
    assert cells[6] == "1 / 1 (its 300 iterations against the front's 1000)"
    text = study.interpret({"exact central MGDA": [central]}, ("time", "congestion"), front)
    assert ("exact central MGDA: gap to the exact front 0.050, Pareto-improvement margin "
            "0.100; exact central MGDA's point from θ = 0 (one Pareto-stationary point) "
            "dominates 1 of 1 run(s) (this is exact MGDA itself after 300 iterations; the "
            "reference front's point is the same method from the same start after 1000, "
            "further along).") in text
    # As long as the front's run: no remark (a GT-MOAC row never gets one).
    front.settings.iterations = 300
    table = study.summary_table({"exact central MGDA": [central]}, ("time", "congestion"),
                                front)
    assert [c.strip() for c in table.splitlines()[3].strip("|").split("|")][6] == "1 / 1"


def _table_rows(report: str, heading: str) -> dict[str, list[str]]:
    """The rows of the first table (the outcome table) under ``heading``, by method."""
    section = report.split(heading, 1)[1].split("\n## ", 1)[0]
    table = section.split("| method", 1)[1].split("\n\n", 1)[0]
    rows = {}
    for line in table.splitlines()[2:]:  # past the header's rest and the rule
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells
    return rows


def _check_summary(root: Path, results: list[dict[str, Any]], name: str) -> None:
    """``root/summary.json`` holds every run of ``results.csv`` with its final J, and
    :func:`~netmorl.experiments.studies.findings.findings` reads it."""
    import json

    from netmorl.experiments.studies.findings import findings

    summary = json.loads((root / "summary.json").read_text())
    assert (summary["study"], summary["mode"]) == (name, "custom-budget")
    seen = 0
    for network in summary["networks"]:
        for method in network["methods"]:
            for seed in method["seeds"]:
                (row,) = [r for r in results if r["env.network"] == network["network"]
                          and r["algo"] == method["algo"] and r["preset"] == method["preset"]
                          and int(r["seed"]) == seed["seed"]]
                assert seed["J"] == pytest.approx(
                    [float(row[f"J_{m}"]) for m in network["objectives"]])
                seen += 1
    assert seen == len(results)
    assert findings(summary).startswith("- ")


@pytest.mark.slow
def test_reproduce_paper_tiny(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # The study's wiring on two small networks (test_paper_specs_are_the_study checks the
    # real ones): compiling for 3-3-2 and 5-5-5-3 would dominate the test's time.
    monkeypatch.setattr(study, "PAPER_NETWORKS", ("2-1", "2-2-1"))
    monkeypatch.setattr(study, "MOAC_NETWORKS", ("2-2-1",))
    report_path = study.reproduce_paper(tmp_path, budget=TINY, progress=False)
    assert report_path == tmp_path / "report.md"
    report = report_path.read_text()
    printed = capsys.readouterr().out
    assert "| method | runs |" in printed and "`2-1`" in printed and "`2-2-1`" in printed
    results = load_results(tmp_path)
    assert len(results) == 4 + 5 and all(r["status"] == "ok" for r in results)
    gtmoacs = [study.GTMOAC_PAPER, study.GTMOAC_PLAIN, study.GTMOAC_DEFAULT]
    for network, labels in (
        ("2-1", [*gtmoacs, study.CENTRAL]),
        ("2-2-1", [*gtmoacs, study.CENTRAL, study.MOAC]),
    ):
        rows = _table_rows(report, f"`{network}`")
        assert set(rows) == {"θ = 0 (uniform start)", *(m.label for m in labels)}
        for method in labels:
            (result,) = [
                r for r in results
                if r["env.network"] == network and r["algo"] == method.algo
                and r["preset"] == method.preset
            ]
            cells = rows[method.label]
            assert cells[2:5] == [f"{result[f'J_{m}']:.3f}"
                                  for m in ("time", "congestion", "energy")]
            assert cells[10] == f"{result['pareto_stationarity']:.2e}"
        prefix = network.replace("-", "_")
        for kind in ("seeds", "objectives", "pareto_stationarity", "lambda", "wall_time"):
            png = tmp_path / "plots" / f"{prefix}_{kind}.png"
            assert png.read_bytes()[:4] == b"\x89PNG"
            assert f"(plots/{png.name})" in report
    _check_summary(tmp_path, results, "paper")
    # Re-running skips every finished run (attempts 0) and rewrites the same table.
    again = study.reproduce_paper(tmp_path, budget=TINY, progress=False, echo=False)
    assert {r["attempts"] for r in load_results(tmp_path)} == {0}
    # The date and the machine's load change between the two writes; nothing else may.
    strip = re.compile(r"on \d{4}-\d\d-\d\d \d\d:\d\d UTC|written: [\d., ]+|written: unknown")
    assert strip.sub("", again.read_text()) == strip.sub("", report)


def test_bad_backend_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown backend 'gpu'"):
        study.reproduce_paper(tmp_path / "x", backend="gpu", budget=TINY)
    assert not (tmp_path / "x").exists()
