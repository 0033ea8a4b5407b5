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
    assert cells[7] == "3 ± 1"
    assert cells[8] == "—"  # no metrics rows in these fakes
    assert cells[9] == "100"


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
