"""benchmarks/cacc_presets.py: the side-by-side table of the cacc study under two presets,
its numbers those of the studies' JSONs, studies of different budgets refused."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from benchmarks import cacc_presets

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def shipped():
    return json.loads((ROOT / "docs" / "study" / "cacc" / "cacc.json").read_text())


def _as_preset(payload, name, hidden, passes, shift):
    out = copy.deepcopy(payload)
    out["budget"].update(preset=name, hidden=hidden, critic_passes=passes)
    for m in out["methods"]:
        m["paper_score_mean"] += shift
        m["seconds_per_iteration"] /= 4.0
    return out


def test_each_row_holds_each_studys_numbers(shipped):
    fast = _as_preset(shipped, "fast", 32, 2, 10.0)
    rows = cacc_presets.table([shipped, fast]).splitlines()
    assert "ε default (32 wide, 4 passes)" in rows[0] and "w·J fast (32 wide, 2 passes)" in rows[0]
    neural = [m for m in shipped["methods"] if m["method"] != cacc_presets.MOMAPPO]
    assert len(rows) == 2 + len(neural)
    for line, m in zip(rows[2:], neural, strict=True):
        cells = [c.strip() for c in line.split("|")[1:-1]]
        assert cells[:2] == [m["scenario"], m["method"]]
        eps = "-" if m["epsilon_mean"] is None else f"{m['epsilon_mean']:.1f}"
        assert cells[2:4] == [eps, eps]
        assert [float(c) for c in cells[4:6]] == [round(m["paper_score_mean"], 1),
                                                 round(m["paper_score_mean"] + 10.0, 1)]
        assert [float(c) for c in cells[6:8]] == pytest.approx(
            [m["seconds_per_iteration"], m["seconds_per_iteration"] / 4.0], abs=6e-4)


def test_studies_of_other_budgets_or_the_same_preset_are_refused(shipped):
    longer = _as_preset(shipped, "fast", 32, 2, 0.0)
    longer["budget"]["iterations"] = 40
    with pytest.raises(ValueError, match="iterations: 20 vs 40"):
        cacc_presets.table([shipped, longer])
    with pytest.raises(ValueError, match="twice"):
        cacc_presets.table([shipped, shipped])


def test_docs_table_is_generated_from_the_committed_studies():
    """docs/neural.md's block is :func:`cacc_presets.table` of the two committed quick
    studies, and they are the same budget under the two presets."""
    payloads = [json.loads((ROOT / "benchmarks" / "results" / f"cacc-quick-{name}.json")
                           .read_text()) for name in ("default", "fast")]
    assert [p["budget"]["preset"] for p in payloads] == ["default", "fast"]
    assert [(p["budget"]["hidden"], p["budget"]["critic_passes"]) for p in payloads] == [
        (64, 8), (32, 2)]
    text = (ROOT / "docs" / "neural.md").read_text()
    block = text.split("<!-- cacc-presets -->\n", 1)[1].split("<!-- /cacc-presets -->", 1)[0]
    assert block.strip() == cacc_presets.table(payloads)


def test_docs_fitted_table_and_counts_are_those_of_the_committed_studies():
    """docs/neural.md's `fitted` block is :func:`cacc_presets.table` of the committed quick
    studies under ``default`` and ``fitted``, and its counts are those of the table."""
    payloads = [json.loads((ROOT / "benchmarks" / "results" / f"cacc-quick-{name}.json")
                           .read_text()) for name in ("default", "fitted")]
    assert [p["budget"]["preset"] for p in payloads] == ["default", "fitted"]
    text = (ROOT / "docs" / "neural.md").read_text()
    block = text.split("<!-- cacc-presets-fitted -->\n", 1)[1].split(
        "<!-- /cacc-presets-fitted -->", 1)[0]
    table = cacc_presets.table(payloads)
    assert block.strip() == table
    rows = [line.split("|")[1:-1] for line in table.splitlines()[2:]]
    eps = [(float(r[2]), float(r[3])) for r in rows]
    score = [(float(r[4]), float(r[5])) for r in rows]
    lower = sum(b < a for a, b in eps)
    higher = sum(b > a for a, b in score)
    means = [round(sum(e[k] for e in eps) / len(eps)) for k in (0, 1)]
    prose = " ".join(text.split("<!-- /cacc-presets-fitted -->", 1)[1].split())
    assert (f"the lower ε in {lower} of the 10 rows and the higher w·J in {higher}, and the "
            f"higher mean ε over the rows ({means[1]} against {means[0]})") in prose
