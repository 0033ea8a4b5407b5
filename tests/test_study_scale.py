"""The scale study end to end on a tiny budget (its own file: the paper study's runs and
these compile different programs, and each file stays well under a minute)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

from netmorl.experiments.studies import paper as study  # noqa: E402
from netmorl.experiments.sweeps.sweep import load_results  # noqa: E402

TINY = study.Budget(iterations=2, seeds=1, eval_every=1, robots=(2, 4))


def _table_rows(report: str, heading: str) -> dict[str, list[str]]:
    """The rows of the first table (the outcome table) under ``heading``, by method."""
    section = report.split(heading, 1)[1].split("\n## ", 1)[0]
    table = section.split("| method", 1)[1].split("\n\n", 1)[0]
    rows = {}
    for line in table.splitlines()[2:]:  # past the header's rest and the rule
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells
    return rows


@pytest.mark.slow
def test_reproduce_scale_tiny(tmp_path: Path) -> None:
    report = study.reproduce_scale(tmp_path, budget=TINY, progress=False, echo=False).read_text()
    assert "## n = 2 robots, `1-1-1-1`" in report and "## n = 4 robots, `2-2-2-1`" in report
    for name in ("scale_objectives.png", "scale_wall_time.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:4] == b"\x89PNG"
        assert f"(plots/{name})" in report
    rows = _table_rows(report, "`2-2-2-1`")
    assert set(rows) == {"θ = 0 (uniform start)", "GT-MOAC κ=1 (plain)", study.MOAC.label}
    # summary.json holds every run with its final J, and the findings read it.
    import json

    from netmorl.experiments.studies.findings import findings

    summary = json.loads((tmp_path / "summary.json").read_text())
    final = {(r["env.network"], r["algo"], int(r["seed"])): [r[f"J_{m}"] for m in
             ("time", "congestion", "energy")] for r in load_results(tmp_path)}
    stored = {(net["network"], m["algo"], s["seed"]): s["J"] for net in summary["networks"]
              for m in net["methods"] for s in m["seeds"]}
    assert stored.keys() == final.keys()
    for key, J in stored.items():
        assert J == pytest.approx([float(v) for v in final[key]])
    assert findings(summary).startswith("- `netmorl reproduce scale --out")
    assert "GT-MOAC `plain` (κ = 1) against MOAC" in " ".join(findings(summary).split())
