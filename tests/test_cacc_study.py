"""``netmorl reproduce cacc`` on a tiny budget: every file written, the report's numbers are
the JSON's, the JSON's summaries are those of its runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from netmorl.cli import app
from netmorl.experiments.studies import cacc

DOCS_CACC = Path(__file__).resolve().parents[1] / "docs" / "study" / "cacc"
#: A one-point reference front for the tiny study's catch-up platoon (none for slow-down).
TINY_FRONT = [[-5.0, -2.0, -0.5, 0.0]]


def _write_front(folder, env, front):
    payload = {"env_id": "cacc-v0", "env_kwargs": env.kwargs, "front": front}
    name = f"cacc-v0-{env.kwargs['scenario']}-h{env.kwargs['horizon']}-sampled.json"
    (folder / name).write_text(json.dumps(payload))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    import netmorl
    from netmorl.experiments.fronts import sampled

    out = tmp_path_factory.mktemp("cacc_study")
    fronts = tmp_path_factory.mktemp("fronts")
    budget = cacc.tiny_budget()
    _write_front(fronts, netmorl.make("cacc-v0", **budget.env_kwargs("catchup")), TINY_FRONT)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sampled, "FRONTS_DIR", fronts)
        report = cacc.reproduce_cacc(out, budget=budget)
    return out, report


@pytest.mark.slow
def test_the_tiny_study_writes_every_file(study):
    out, report = study
    payload = json.loads((out / "cacc.json").read_text())
    labels = ["independent (κ = 0)", "centralized (κ = 1)", "scalarized (paper weights)",
              cacc.MOMAPPO]
    assert [(m["scenario"], m["method"]) for m in payload["methods"]] == [
        (s, label) for s in ("catchup", "slowdown") for label in labels]
    assert len(payload["runs"]) == 2 * 2 * len(labels)  # seeds · scenarios · methods
    for name in ("kappa-catchup.png", "front-catchup.png", "kappa-slowdown.png",
                 "front-slowdown.png"):
        assert (out / "plots" / name).stat().st_size > 0
    for run in payload["runs"]:
        folder = out / "runs" / run["run_name"]
        if run["method"] == cacc.MOMAPPO:
            sampled = json.loads((folder / "record.json").read_text())["result"]["sampled"]
        else:
            summary = json.loads((folder / "summary.json").read_text())
            sampled = summary["sampled"]
            assert summary["env_kwargs"]["scenario"] == run["scenario"]
        assert run["J"] == sampled["J_mean"]
        assert run["hypervolume"] == sampled["hypervolume"]
        if run["scenario"] == "catchup":  # one front point f: ε = max_m (f_m − J_m)
            expected = max(f - j for f, j in zip(TINY_FRONT[0], run["J"], strict=True))
            assert run["epsilon"] == pytest.approx(expected, rel=1e-12)
        else:
            assert run["epsilon"] is None  # no front of these arguments
    steps = {m["agent_steps"] for m in payload["methods"]}
    assert steps == {2 * 2 * 10 * 2}  # iterations · B · H · n: equal for every method


@pytest.mark.slow
def test_the_method_summaries_follow_from_the_runs(study):
    out, _ = study
    payload = json.loads((out / "cacc.json").read_text())
    for summary in payload["methods"]:
        runs = [r for r in payload["runs"] if r["method"] == summary["method"]
                and r["scenario"] == summary["scenario"]]
        assert len(runs) == 2
        np.testing.assert_allclose(summary["hypervolume_mean"],
                                   np.mean([r["hypervolume"] for r in runs]))
        points = np.asarray([r["J"] for r in runs])
        np.testing.assert_allclose(summary["J_mean"], points.mean(axis=0))
        scores = [float(np.dot(cacc.PAPER_WEIGHTS, p)) for p in points]
        np.testing.assert_allclose(summary["paper_score_mean"], np.mean(scores))
        # the front: a subset of the seeds' points, none dominating another
        front = np.asarray(summary["front"])
        assert all(any(np.array_equal(f, p) for p in points) for f in front)
        for a in front:
            assert not any(np.all(b >= a) and np.any(b > a) for b in front)


@pytest.mark.slow
def test_the_report_numbers_are_the_json_numbers(study):
    out, report = study
    payload = json.loads((out / "cacc.json").read_text())
    text = report.read_text()
    sections = text.split("## ")
    for summary in payload["methods"]:
        (section,) = [s for s in sections if s.startswith(f"{summary['scenario']}: methods")]
        rows = {line.split("|")[1].strip(): line for line in section.splitlines()
                if line.startswith("| ") and "[" in line and line.count("|") == 12}
        cells = [c.strip() for c in rows[summary["method"]].split("|")[2:-1]]
        assert [float(c) for c in cells[:4]] == [round(v, 1) for v in summary["J_mean"]]
        mean, low, high = map(float, re.findall(r"-?\d+\.\d", cells[4]))
        assert (mean, low, high) == tuple(round(summary[k], 1) for k in (
            "paper_score_mean", "paper_score_min", "paper_score_max"))
        assert float(cells[5]) == float(f"{summary['hypervolume_mean']:.4g}")
        if summary["scenario"] == "catchup":
            assert float(cells[6]) == round(summary["epsilon_mean"], 1)
        else:
            assert cells[6] == "-"  # no front of the slow-down platoon of 2
        assert float(cells[8]) == round(summary["seconds_per_iteration"], 3)
    for run in payload["runs"]:
        assert f"| {run['method']} | {run['seed']} | {run['J'][0]:.1f} [" in text


@pytest.mark.slow
def test_a_second_call_reads_the_finished_runs_back(study):
    out, _ = study
    before = json.loads((out / "cacc.json").read_text())["runs"]
    cacc.reproduce_cacc(out, budget=cacc.tiny_budget())
    after = json.loads((out / "cacc.json").read_text())["runs"]
    assert [r["J"] for r in after] == [r["J"] for r in before]
    assert not any(r["read_back"] for r in before) and all(r["read_back"] for r in after)
    assert f"({len(after)} of {len(after)} runs read back" in (out / "report.md").read_text()


def test_the_cli_lists_reproduce_cacc():
    from typer.testing import CliRunner

    result = CliRunner().invoke(app, ["reproduce", "cacc", "--help"])
    assert result.exit_code == 0 and "--quick" in result.stdout
    bad = CliRunner().invoke(app, ["reproduce", "cacc", "--out", "x", "--format", "bmp"])
    assert bad.exit_code == 2


def test_a_preset_sets_the_networks_of_the_neural_runs_and_keeps_the_agent_steps():
    quick = cacc.cacc_budget(True)
    fast = cacc.with_preset(quick, "fast")
    assert (fast.hidden, fast.critic_passes, fast.preset) == (32, 2, "fast")
    assert (fast.seeds, fast.iterations, fast.batch_size, fast.horizon, fast.n) == (
        quick.seeds, quick.iterations, quick.batch_size, quick.horizon, quick.n)
    default = cacc.with_preset(quick, "default")
    assert (default.hidden, default.critic_passes) == (64, 8)
    for method in cacc.study_methods(fast):
        spec = cacc._spec(fast, method, 0, "catchup")
        cfg = spec.config()
        assert spec.preset == "fast" and (cfg.hidden, cfg.critic_passes) == (32, 2)
        assert cfg.kappa == method.overrides["kappa"]
        assert spec.run_name() != cacc._spec(quick, method, 0, "catchup").run_name()
    with pytest.raises(ValueError, match="'quick'"):
        cacc.with_preset(quick, "quick")


def test_the_report_names_a_preset_other_than_the_default():
    payload = json.loads((DOCS_CACC / "cacc.json").read_text())
    assert "preset" not in cacc.report_text(payload).split("\n\n")[1]
    payload["budget"] = {**payload["budget"], "preset": "fast", "critic_passes": 2}
    assert "32, 2 critic passes (neural GT-MOAC preset fast)." in cacc.report_text(payload)


def test_reproduce_cacc_refuses_an_unknown_preset_in_one_line(tmp_path):
    from typer.testing import CliRunner

    result = CliRunner().invoke(app, ["reproduce", "cacc", "--quick", "--preset", "quick",
                                      "--out", str(tmp_path / "x")])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "'quick'" in lines[0], result.stderr
    assert not (tmp_path / "x").exists()


def test_momappo_policy_sees_what_momappo_sees_on_the_view():
    """The study's MOMAPPO policy feeds its actor [o_i, indicator_i]: the observation the view
    gives, then what supersuit's agent indicator (MOMAPPO's own wrapper) appends."""
    pytest.importorskip("supersuit")
    from supersuit import agent_indicator_v0

    import netmorl
    from netmorl.experiments.studies.cacc_momappo import indicator_rows

    env = netmorl.make("cacc-v0", n=3, horizon=5)
    view = env.parallel_env()
    rows = indicator_rows(view)
    plain, _ = view.reset(seed=4)
    wrapped, _ = agent_indicator_v0(env.parallel_env()).reset(seed=4)
    for i, agent in enumerate(view.possible_agents):
        np.testing.assert_array_equal(np.concatenate([plain[agent], rows[i]]), wrapped[agent])
    assert rows.shape == (3, 3) and np.count_nonzero(rows) == 3


def test_shipped_front_is_found_by_the_environment_arguments(tmp_path, monkeypatch):
    import netmorl
    from netmorl.experiments.fronts import sampled

    monkeypatch.setattr(sampled, "FRONTS_DIR", tmp_path)
    env = netmorl.make("cacc-v0", n=3, scenario="slowdown", horizon=20)
    assert sampled.shipped_front(env) is None
    _write_front(tmp_path, netmorl.make("cacc-v0", n=3, scenario="slowdown", horizon=30),
                 [[0.0, 0.0, 0.0, 0.0]])
    assert sampled.shipped_front(env) is None  # another horizon's front is not this one's
    _write_front(tmp_path, env, [[-1.0, -2.0, -3.0, -4.0], [-2.0, -1.0, -3.0, -4.0]])
    np.testing.assert_array_equal(sampled.shipped_front(env),
                                  [[-1.0, -2.0, -3.0, -4.0], [-2.0, -1.0, -3.0, -4.0]])


def test_the_long_run_preferences_and_its_merge():
    from benchmarks.cacc_reference_front import merged_front, preferences

    weights = preferences(2)
    assert weights.shape == (11, 4)  # the paper's weights, then the 10 grid points
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    np.testing.assert_allclose(weights[0], np.asarray(cacc.PAPER_WEIGHTS) / 7.1)
    assert np.all(weights[1:].max(axis=1)[:-1] <= weights[1:].max(axis=1)[1:])  # interior first
    mixtures = np.array([[-1.0, -5.0, 0.0, 0.0], [-4.0, -1.0, 0.0, 0.0]])
    learned = [[-2.0, -2.0, 0.0, 0.0], [-3.0, -3.0, 0.0, 0.0]]  # the second is dominated
    front = merged_front(learned, mixtures)
    assert sorted(map(tuple, front)) == sorted(map(tuple, [*mixtures.tolist(), learned[0]]))


@pytest.mark.parametrize("scenario", cacc.SCENARIOS)
def test_the_shipped_long_run_front_is_of_the_quick_study(scenario):
    """The quick study's platoon has a front from the documented long run: the centralized
    critic at more iterations than the study, over several preferences and training seeds
    (the runs done of those planned), every learned point weakly dominated by the front, the
    front mutually non-dominated."""
    import netmorl
    from netmorl.experiments.fronts import sampled

    budget = cacc.cacc_budget(quick=True)
    env = netmorl.make("cacc-v0", **budget.env_kwargs(scenario))
    front = sampled.shipped_front(env)
    assert front is not None
    path = sampled.FRONTS_DIR / f"cacc-v0-{scenario}-h{budget.horizon}-sampled.json"
    payload = json.loads(path.read_text())
    assert payload["built_by"].startswith("python -m benchmarks.cacc_reference_front ")
    run = payload["budget"]
    assert run["iterations"] > budget.iterations and len(run["training_seeds"]) >= 2
    assert run["critic"].startswith(f"centralized, kappa = reward_hop = {budget.n - 1}")
    learned = payload["learned"]
    assert len(learned) == run["runs_done"] <= run["runs_planned"]
    assert len({tuple(p["preference"]) for p in learned}) >= 5
    assert {p["seed"] for p in learned} == set(run["training_seeds"])
    for point in payload["learned"]:
        assert any(np.all(f >= np.asarray(point["J"]) - 1e-9) for f in front)
    for a in front:
        assert not any(np.all(b >= a) and np.any(b > a) for b in front)


def test_the_docs_report_is_generated_from_the_committed_study_json():
    """docs/study/cacc/report.md is report_text of the committed cacc.json and its plots."""
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "docs" / "study" / "cacc"
    payload = json.loads((folder / "cacc.json").read_text())
    text = (folder / "report.md").read_text()
    plots = re.findall(r"!\[([^\]]+)\]\(plots/", text)
    assert plots and all((folder / "plots" / name).is_file() for name in plots)
    assert text == cacc.report_text(payload, plots)
    assert payload["quick"] and payload["budget"]["scenarios"] == list(cacc.SCENARIOS)
