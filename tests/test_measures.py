"""Success measures that can fail: the ε-indicator, the front gap, dominance, the fixed-reference
hypervolume, and the exact reference fronts they are measured against."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

import netmorl
from netmorl import exact
from netmorl.algos import central
from netmorl.experiments.fronts import reference as ref
from netmorl.experiments.fronts.measures import (
    better_than,
    front_gap,
    front_margin,
    point_hypervolume,
    run_measures,
)
from netmorl.mo import (
    dominates,
    epsilon_additive,
    hypervolume,
    maximum_utility_loss,
    non_dominated,
)

TINY = ref.ReferenceSettings(preferences=3, starts=2, iterations=30, record_every=10)


def _epsilon_brute(points, reference, maximize=True):
    """``max_r min_a max_m (r_m − a_m)`` (maximisation), written as the definition reads."""
    sign = 1.0 if maximize else -1.0
    return max(min(max(sign * (r - a)) for a in points) for r in reference)


@pytest.mark.parametrize("maximize", [True, False])
def test_epsilon_additive_is_the_definition(maximize):
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.normal(size=(rng.integers(1, 6), 3))
        r = rng.normal(size=(rng.integers(1, 6), 3))
        want = _epsilon_brute(a, r, maximize)
        assert epsilon_additive(a, r, maximize=maximize) == pytest.approx(want, abs=1e-12)


def test_epsilon_additive_refuses_empty_and_mismatched_sets():
    with pytest.raises(ValueError, match="non-empty"):
        epsilon_additive(np.zeros((0, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="columns"):
        epsilon_additive(np.zeros((1, 2)), np.zeros((1, 3)))


def test_dominates_by_hand():
    assert dominates([1, 2], [1, 1]) and not dominates([1, 1], [1, 1])
    assert not dominates([2, 0], [1, 1]) and dominates([0, 0], [1, 1], maximize=False)
    with pytest.raises(ValueError, match="shape"):
        dominates([1, 2], [1, 2, 3])


def test_front_gap_is_zero_on_the_front_and_the_margin_below_it():
    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(60, 3))
    front = cloud[non_dominated(cloud)]
    for f in front:  # no front point dominates another by a uniform margin
        assert front_gap(f, front) == pytest.approx(0.0, abs=1e-15)
    for f, delta in itertools.product(front[:5], (0.1, 0.7)):
        assert front_gap(f - delta, front) >= delta - 1e-12
    beyond = front.max(axis=0) + 1.0  # better than the whole front: a negative gap
    brute = max(min(f - beyond) for f in front)
    assert front_gap(beyond, front) == pytest.approx(brute, abs=1e-12) and brute <= -1.0


def _margin_brute(J, front):
    """``max_{f ≥ J} max_m (f_m − J_m)``, 0 without such f, written as the definition reads."""
    gains = [max(f - J) for f in front if all(f >= J)]
    return max(gains) if gains else 0.0


def test_a_weakly_optimal_point_has_gap_zero_and_a_positive_margin():
    # J is optimal on congestion (0) and bad on the others: no front point beats it there,
    # so no front point beats it on every objective, yet (0, 0, 0) is better by 2 on one.
    front = np.array([[0.0, 0.0, 0.0], [-1.0, 1.0, -1.0]])
    J = np.array([-1.0, 1.0, -2.0])
    assert front_gap(J, front) == 0.0
    assert front_margin(J, front) == pytest.approx(1.0)  # (-1, 1, -1) ≥ J: gain 1 on energy
    J = np.array([0.0, -1.0, -2.0])
    assert front_gap(J, front) == 0.0 and front_margin(J, front) == pytest.approx(2.0)
    assert front_margin(front[0], front) == 0.0  # a front point: nothing to gain for free
    assert front_margin([0.5, 2.0, 0.5], front) == 0.0  # beyond the front


def test_front_margin_is_the_definition_and_bounds_the_gap():
    rng = np.random.default_rng(1)
    for _ in range(30):
        cloud = rng.normal(size=(rng.integers(2, 30), 3))
        front = cloud[non_dominated(cloud)]
        for J in rng.normal(size=(5, 3)):
            margin = front_margin(J, front)
            assert margin == pytest.approx(_margin_brute(J, front), abs=1e-12)
            assert margin >= 0.0
            # a uniform lead on every objective is a lead on one: margin ≥ gap when gap > 0
            assert margin >= front_gap(J, front) - 1e-12
            # > 0 exactly when some front point dominates J
            assert (margin > 0) == any(dominates(f, J) for f in front)


def test_point_hypervolume_is_moocores_and_zero_unless_better_everywhere():
    zero = np.array([-3.0, -2.0, -1.0])
    for J in ([-2.0, -1.5, -0.5], [-1.0, -1.0, -0.9]):
        assert point_hypervolume(J, zero) == pytest.approx(hypervolume([J], zero))
    assert point_hypervolume([-2.0, -2.5, -0.5], zero) == 0.0
    assert better_than([-2.0, -2.5, -0.5], zero) == [True, False, True]


# ---- reference fronts ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_front():
    return ref.build_reference("robot-paths-v0", {"network": "3-3-2"}, TINY)


def test_reference_front_is_non_dominated_and_its_mgda_point_is_central_mgdas(tiny_front):
    front = tiny_front
    assert front.points.shape[1] == 3 and len(front.points) == len(front.solvers)
    assert non_dominated(front.points).all()
    assert front.candidates == 2 * (1 + 3 + 3) * 4  # starts × ascents × (3 records + end)
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    zero = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    np.testing.assert_allclose(front.zero_point, exact.objectives(env, zero), rtol=1e-12)
    import jax

    state, _ = central.train(jax.random.key(0), env, central.Config(), TINY.iterations)
    np.testing.assert_allclose(
        front.mgda_point, exact.objectives(env, np.asarray(state.theta)), rtol=1e-9
    )
    # Every front point is achievable, so MGDA's end point is not beyond the front.
    assert front_gap(front.mgda_point, front.points) >= -1e-12


def test_reference_front_files_round_trip_and_follow_the_environment(tiny_front, tmp_path,
                                                                     monkeypatch):
    monkeypatch.setenv("NETMORL_FRONTS_DIR", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    path = ref.write_reference(tiny_front, tmp_path)
    assert path.name.startswith("robot-paths-v0-3-3-2-")
    got = ref.find_reference("robot-paths-v0", tiny_front.env_kwargs)
    assert got is not None
    np.testing.assert_array_equal(got.points, tiny_front.points)
    assert got.settings == TINY and got.solvers == tiny_front.solvers
    other = {**tiny_front.env_kwargs, "hover_cost": 0.25}  # another model: another file
    assert ref.reference_filename("robot-paths-v0", other) != path.name
    data = json.loads(path.read_text())
    data["format_version"] = 0
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="rebuild it"):
        ref.find_reference("robot-paths-v0", tiny_front.env_kwargs)


def test_reference_refuses_an_environment_without_an_exact_evaluator():
    with pytest.raises(ValueError, match="no exact evaluator"):
        ref.build_reference("epidemic-v0", {"n": 30}, TINY)


def test_bad_reference_settings_name_the_value():
    with pytest.raises(ValueError, match="preferences.*0"):
        ref.ReferenceSettings(preferences=0)
    with pytest.raises(ValueError, match="interior_mix"):
        ref.ReferenceSettings(interior_mix=1.0)


@pytest.mark.parametrize("network", ref.REFERENCE_NETWORKS)
def test_shipped_fronts_exist_for_the_study_networks(network, monkeypatch, tmp_path):
    monkeypatch.delenv("NETMORL_FRONTS_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # only the packaged ones
    env = netmorl.make("robot-paths-v0", network=network)
    front = ref.find_reference("robot-paths-v0", env.kwargs)
    assert front is not None, f"no shipped reference front for {network}"
    assert non_dominated(front.points).all() and len(front.points) >= 10
    zero = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    np.testing.assert_allclose(front.zero_point, exact.objectives(env, zero), rtol=1e-12)
    # The front beats the uniform start: MGDA from θ = 0 improves every objective.
    assert all(better_than(front.mgda_point, front.zero_point))


# ---- the measures fail where PS does not -----------------------------------------------------
def _saturated_policies(env):
    spec = env.spec
    shape = (spec.n, spec.num_states, spec.num_actions)
    random = 30.0 * np.random.default_rng(0).normal(size=shape)
    stay = np.zeros(shape)
    stay[:, :, spec.num_actions - 1] = 30.0  # the last action stays
    return {"random ×30": random, "always stay": stay}


def test_saturated_policies_have_a_tiny_ps_and_fail_every_other_measure(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    for name, theta in _saturated_policies(env).items():
        result = exact.evaluate(env, theta)
        assert result.pareto_stationarity < 1e-7, name  # PS calls it converged ...
        got = run_measures(env, "robot-paths-v0", result.objectives.tolist())
        assert got["better_than_zero"] == [False, False, False], name  # ... it is not
        assert got["hypervolume"] == 0.0
        assert got["dominated_by_mgda"] is True
        assert got["front_gap"] > 0.1, (name, got["front_gap"])
        # A front point better by the gap everywhere is better by it under every weight.
        assert got["maximum_utility_loss"] >= got["front_gap"] - 1e-12
        assert got["front_margin"] >= got["front_gap"]
    assert run_measures(env, "robot-paths-v0", None) == {}


def test_every_run_summary_carries_the_measures(tmp_path, monkeypatch):
    from netmorl.experiments.run_store.run import run
    from netmorl.experiments.run_store.spec import RunSpec

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the shipped fronts only
    spec = RunSpec(env_id="robot-paths-v0", env_kwargs={"network": "3-3-2"}, algo="gtmoac",
                   iterations=2)
    summary = run(spec, tmp_path / "run", progress=False)
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    front = ref.find_reference("robot-paths-v0", env.kwargs)
    J = summary["J"]
    assert summary["front_gap"] == pytest.approx(front_gap(J, front.points), abs=1e-12)
    assert summary["front_margin"] == pytest.approx(front_margin(J, front.points), abs=1e-12)
    assert summary["dominated_by_mgda"] == dominates(front.mgda_point, J)
    assert summary["better_than_zero"] == better_than(J, front.zero_point)
    assert summary["hypervolume"] == pytest.approx(point_hypervolume(J, front.zero_point))
    assert summary["reference_front"] == ref.reference_filename("robot-paths-v0", env.kwargs)
    assert summary["expected_utility"] == pytest.approx(float(np.mean(J)))  # symmetric weights
    assert summary["maximum_utility_loss"] == pytest.approx(
        maximum_utility_loss([J], front.points), abs=1e-12)
    # Two iterations from θ = 0 have moved little: exact MGDA's point dominates the run.
    assert summary["dominated_by_mgda"] is True and summary["front_gap"] > 0


@pytest.mark.slow
def test_reference_front_command_builds_refuses_to_overwrite_and_replaces_with_force(tmp_path):
    import subprocess
    import sys

    args = [sys.executable, "-m", "netmorl", "reference-front", "--network", "2-2-1",
            "--preferences", "2", "--starts", "1", "--iterations", "10", "--out",
            str(tmp_path), "--no-progress"]  # fmt: skip
    first = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    (path,) = tmp_path.glob("robot-paths-v0-2-2-1-*.json")
    built = ref.build_reference("robot-paths-v0", {"network": "2-2-1"}, ref.ReferenceSettings(
        preferences=2, starts=1, iterations=10))
    saved = ref.ReferenceFront.from_json(json.loads(path.read_text()))
    np.testing.assert_array_equal(saved.points, built.points)  # same settings, same front
    assert f"{len(built.points)} non-dominated of {built.candidates}" in first.stdout
    before = path.read_bytes()
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "give --force" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1 and path.read_bytes() == before
    forced = subprocess.run([*args, "--force"], capture_output=True, text=True, timeout=300)
    assert forced.returncode == 0, forced.stderr


# ---- the shipped fronts: nothing in the repository beats them -----------------------------
#: How far a committed end point may lie beyond a shipped front.
BEYOND_TOLERANCE = 0.005


def _committed_end_points(network):
    """Every exact final J of ``network`` that a committed study or benchmark JSON holds:
    the paper study's seeds, the environments study's robot-paths runs (exact J), the
    truncation study's training runs, the κ curve of ``benchmarks/kappa_samples`` and the
    defaults sweep of ``benchmarks/defaults_sweep``."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    points = []
    paper = json.loads((root / "docs/study/paper/summary.json").read_text())
    points += [s["J"] for net in paper["networks"] if net["network"] == network
               for m in net["methods"] for s in m["seeds"]]
    envs = json.loads((root / "docs/study/envs/envs.json").read_text())
    points += [r["J"] for r in envs["runs"] if r["env"] == "robot-paths-v0"
               and r["env_kwargs"].get("network") == network and r["J_kind"] == "exact"]
    truncation = json.loads((root / "docs/study/truncation/truncation.json").read_text())
    points += [j for r in truncation["training"] if r["case"] == network for j in r["J"]]
    results = root / "benchmarks/results"
    for path in sorted([*results.glob("kappa-samples*.json"),
                        *results.glob("defaults-sweep*.json")]):
        rows = json.loads(path.read_text())["rows"]
        points += [j for r in rows if r["network"] == network for j in r["J"]]
    return np.asarray(points, dtype=np.float64).reshape(-1, 3)


@pytest.mark.parametrize("network", ref.REFERENCE_NETWORKS)
def test_no_committed_end_point_beats_the_shipped_front(network, monkeypatch, tmp_path):
    monkeypatch.delenv("NETMORL_FRONTS_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # only the packaged ones
    env = netmorl.make("robot-paths-v0", network=network)
    front = ref.find_reference("robot-paths-v0", env.kwargs)
    points = _committed_end_points(network)
    gaps = [front_gap(j, front.points) for j in points]
    assert not gaps or min(gaps) >= -BEYOND_TOLERANCE, (network, min(gaps), len(gaps))


@pytest.mark.slow
def test_batched_ascent_is_the_one_start_ascent():
    env = netmorl.make("robot-paths-v0", network="2-2-1")
    evaluator = exact.evaluator(env)
    starts = ref.random_starts(env, 2, 3, 1.0)
    weights = np.array([[0.6, 0.3, 0.1], [0.2, 0.2, 0.6]])
    settings = ref.ReferenceSettings(iterations=20, record_every=10)
    for solver in ("scaled_mgda",):  # min-norm weights and preferences: both paths
        recorded, final = ref.batched_ascent(evaluator, starts, solver, weights, 20, 10)
        for k in range(2):
            one = ref._ascend(evaluator, starts[k], solver, weights[k], settings)
            np.testing.assert_allclose(recorded[k], np.asarray(one), rtol=1e-7, atol=1e-9)
        assert final.shape == (2, *evaluator.shape)


@pytest.mark.slow
def test_extension_keeps_the_front_and_polished_points_dominate_their_runs(tiny_front):
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    evaluator = exact.evaluator(env)
    runs = ref.random_starts(env, 2, 11, 2.0)  # stand-ins for the end policies of runs
    ends = np.asarray([evaluator.objectives(t) for t in runs])
    grown = ref.extend_reference(
        tiny_front, ref.Extension(random_starts=0, polish_iterations=40, record_every=10),
        runs)  # polishing only: one compiled ascent
    assert non_dominated(grown.points).all() and len(grown.extensions) == 1
    assert grown.extensions[0]["polished"] == 2
    for f in tiny_front.points:  # nothing the old front had is lost or beaten for free
        assert front_gap(f, grown.points) >= -1e-12
    for j in ends:  # MGDA improves every objective: the polished end is no worse anywhere
        assert front_gap(j, grown.points) > 0 and front_margin(j, grown.points) > 0
    again = ref.ReferenceFront.from_json(json.loads(json.dumps(grown.to_json())))
    assert again.extensions == grown.extensions
    with pytest.raises(ValueError, match="record_every"):
        ref.Extension(iterations=25, record_every=10)


def test_kappa_seed_table_has_every_seed_and_matches_the_median_table() -> None:
    """``kappa_samples --per-seed``: one line per (row, seed), whose values' medians are the
    median table's (checked on the committed κ curve)."""
    from pathlib import Path

    from benchmarks.kappa_samples import seed_table, table

    rows = json.loads((Path(__file__).parents[1] / "benchmarks/results/kappa-samples.json")
                      .read_text())["rows"]
    lines = seed_table(rows).splitlines()[2:]
    assert len(lines) == sum(len(r["hypervolume"]) for r in rows)
    medians = table(rows).splitlines()[2:]
    start = 0
    for r, median_line in zip(rows, medians, strict=True):
        cells = [line.strip("|").split("|") for line in lines[start:start + r["seeds"]]]
        start += r["seeds"]
        assert [int(c[4]) for c in cells] == list(range(r["seeds"]))
        hv = float(median_line.strip("|").split("|")[6].split("[")[0])
        assert abs(np.median([float(c[7]) for c in cells]) - hv) <= 1e-3
