"""The paper's study and the scale study: specs, tables, and end-to-end runs on tiny budgets."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from netmorl.experiments import study  # noqa: E402
from netmorl.experiments.sweep import load_results  # noqa: E402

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
        expected = {("gtmoac", "paper"): [0, 1, 2], ("gtmoac", "default"): [0, 1, 2],
                    ("central", "default"): [0]}  # deterministic: one run
        if network == "5-5-5-3":
            expected[("moac", "default")] = [0, 1, 2]
        assert methods == expected


def _fake(J, ps, lam, wall, steps, J0=(-3.0, -2.0), ps0=1e-2):
    summary = {"J": list(J), "J_exact": True, "pareto_stationarity": ps, "lambda": list(lam),
               "wall_time_s": wall, "agent_steps": steps, "J_initial": list(J0),
               "pareto_stationarity_initial": ps0}
    return SimpleNamespace(summary=summary)


def test_after_first_iteration_wall_time() -> None:
    rows = [{"iteration": -1, "wall_time_s": 0.0}, {"iteration": 0, "wall_time_s": 9.0},
            {"iteration": 1, "wall_time_s": 0.5}, {"iteration": 2, "wall_time_s": 0.25}]
    assert study._after_first(SimpleNamespace(rows=rows)) == 0.75


def test_summary_table_numbers() -> None:
    runs = [_fake((-1.0, -2.0), 1e-4, (0.2, 0.8), 2.0, 100),
            _fake((-2.0, -1.0), 1e-3, (0.4, 0.6), 4.0, 100)]
    table = study.summary_table({"method": runs}, ("time", "congestion"))
    lines = table.splitlines()
    assert lines[0].startswith("| method | runs | J[time] | J[congestion] | PS (exact)")
    start = lines[2].split(" | ")
    assert start[2:5] == ["-3.000", "-2.000", "1.00e-02"]
    cells = [c.strip() for c in lines[3].strip("|").split("|")]
    assert cells[0] == "method" and cells[1] == "2"
    assert cells[2] == f"{-1.5:.3f} ± {np.std([-1.0, -2.0]):.3f}"
    assert cells[4] == f"{np.mean([1e-4, 1e-3]):.2e} ± {np.std([1e-4, 1e-3]):.2e}"
    # PS fall: geometric mean of 1e-2/1e-4 = 100 and 1e-2/1e-3 = 10.
    assert float(cells[5]) == pytest.approx(np.sqrt(1000.0), rel=1e-3)
    assert cells[6] == "(0.30, 0.70)"
    assert cells[7] == "3 [2–4]"  # median [min–max] of the wall times
    assert cells[8] == cells[9] == "—"  # no compile time, no metrics rows in these fakes
    assert cells[10] == "100"
    timed = [_fake((-1.0, -2.0), 1e-4, (0.2, 0.8), 2.0, 100) for _ in range(3)]
    for run, (total, comp) in zip(timed, ((9.0, 6.0), (3.0, 1.0), (4.0, 0.5)), strict=True):
        run.summary.update(total_s=total, compile_s=comp, run_s=total - comp - 0.5)
    cells = study.summary_table({"m": timed}, ("time", "congestion")).splitlines()[3].split("|")
    assert [c.strip() for c in cells[8:11]] == ["4 [3–9]", "1 [0.5–6]", "2.5 [1.5–3]"]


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
    # A dominates B on the means; A and C trade off; seed 1 of A is not better than θ = 0
    # on every objective; B has not converged.
    a = [_curve_run({0: (-3.0, -2.0), 90: (-1.0, -1.0), 100: (-1.0, -1.0)}, 100, seed=0),
         _curve_run({0: (-3.0, -2.0), 90: (-1.0, -2.5), 100: (-1.0, -2.5)}, 100, seed=1)]
    b = [_curve_run({0: (-3.0, -2.0), 90: (-2.5, -2.2), 100: (-1.5, -2.0)}, 100, seed=0)]
    c = [_curve_run({0: (-3.0, -2.0), 90: (-2.9, -0.5), 100: (-2.9, -0.5)}, 100, seed=0)]
    text = study.interpret({"A": a, "B": b, "C": c}, ("time", "congestion"))
    assert text[0] == ("A dominates B: its mean objectives are at least as good on every "
                       "objective and better on at least one.")
    assert len([t for t in text if t.endswith("better on at least one.")]) == 1  # none else
    assert ("No method dominates the others among A, C: each is better on some objective "
            "(A best on time; C best on congestion).") in text
    assert "A: 1 of 2 run(s) (seed 0) better than θ = 0 on every objective." in text
    assert "B: 0 of 1 run(s) better than θ = 0 on every objective." in text
    d = [_curve_run({0: (-3.0, -2.0), 90: (-1.5, -0.8), 100: (-1.5, -0.8)}, 100)]  # between
    middle = " ".join(study.interpret({"A": a[:1], "C": c, "D": d}, ("time", "congestion")))
    assert "(A best on time; C best on congestion; D best on no single objective)." in middle
    assert text[-1].startswith("Converged (no objective moved by more than 1% of the largest")
    assert text[-1].endswith(": 3 of 4 runs; not converged: B.")


def _table_rows(report: str, heading: str) -> dict[str, list[str]]:
    section = report.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        if line.startswith("| ") and not line.startswith("| method"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells
    return rows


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
    assert len(results) == 3 + 4 and all(r["status"] == "ok" for r in results)
    for network, labels in (
        ("2-1", [study.GTMOAC_PAPER, study.GTMOAC_DEFAULT, study.CENTRAL]),
        ("2-2-1", [study.GTMOAC_PAPER, study.GTMOAC_DEFAULT, study.CENTRAL, study.MOAC]),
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
            assert cells[5] == f"{result['pareto_stationarity']:.2e}"
        prefix = network.replace("-", "_")
        for kind in ("objectives", "pareto_stationarity", "lambda", "wall_time"):
            png = tmp_path / "plots" / f"{prefix}_{kind}.png"
            assert png.read_bytes()[:4] == b"\x89PNG"
            assert f"(plots/{png.name})" in report
    # Re-running skips every finished run (attempts 0) and rewrites the same table.
    again = study.reproduce_paper(tmp_path, budget=TINY, progress=False, echo=False)
    assert {r["attempts"] for r in load_results(tmp_path)} == {0}
    strip = re.compile(r"on \d{4}-\d\d-\d\d \d\d:\d\d UTC")
    assert strip.sub("", again.read_text()) == strip.sub("", report)


def test_bad_backend_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown backend 'gpu'"):
        study.reproduce_paper(tmp_path / "x", backend="gpu", budget=TINY)
    assert not (tmp_path / "x").exists()
