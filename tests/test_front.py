"""Pareto-front tracing: preferences, the reward-scaling equivalence, the front and its
hypervolume on a tiny budget."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jax
import numpy as np
import pytest

import netmorl
from netmorl import mo
from netmorl.algos import gtmoac
from netmorl.experiments.fronts import front
from netmorl.mo import hypervolume

ENV = "robot-paths-v0"
TWO = {"network": "3-3-2", "objectives": ["time", "congestion"]}


def test_preference_vectors() -> None:
    three = front.preference_vectors(3, 2)
    assert {tuple(r) for r in three} == {(1, 0), (0.5, 0.5), (0, 1)}
    six = front.preference_vectors(6, 3)  # the whole grid with 2 divisions
    assert six.shape == (6, 3) and {tuple(r) for r in six} == {
        (1, 0, 0), (0, 1, 0), (0, 0, 1), (0.5, 0.5, 0), (0.5, 0, 0.5), (0, 0.5, 0.5)
    }
    four = front.preference_vectors(4, 3)  # 3 vertices + the farthest other grid point
    assert len(four) == 4 and {tuple(r) for r in np.eye(3)} <= {tuple(r) for r in four}
    for count, m in ((1, 2), (5, 2), (7, 3), (10, 4)):
        w = front.preference_vectors(count, m)
        assert w.shape == (count, m) and np.all(w >= 0)
        np.testing.assert_allclose(w.sum(axis=1), 1.0)
        assert len({tuple(r) for r in w}) == count
    with pytest.raises(ValueError, match="positive integer"):
        front.preference_vectors(0, 2)


def test_hypervolume_reference_is_the_uniform_policys_exact_j() -> None:
    from netmorl import exact

    env = netmorl.make(ENV, **TWO)
    ref, rule = front.zero_reference(env)
    zero = np.zeros((env.spec.n, env.spec.num_states, env.spec.num_actions))
    np.testing.assert_allclose(ref, exact.objectives(env, zero))
    assert rule == "J(θ = 0), exact"
    big = netmorl.make("epidemic-v0", n=30)  # no exact evaluator: a fixed sampled estimate
    ref1, rule1 = front.zero_reference(big)
    ref2, _ = front.zero_reference(big)
    np.testing.assert_array_equal(ref1, ref2)
    assert "sampled from 4096 episodes" in rule1


def test_scaled_rewards_scale_the_critic_and_the_gradients() -> None:
    """One GT-MOAC update on rewards × s equals the update with gradients × s: the critic
    (linear TD from 0) comes out × s, and so do the sampled objectives."""
    env = netmorl.make(ENV, **TWO)
    scale = np.array([0.3, 2.0])
    scaled = front.ScaledRewards(env, scale)
    cfg = gtmoac.PRESETS["plain"]  # one critic column per objective
    key = jax.random.key(3)
    s0 = gtmoac.init(key, env, cfg)
    s1, m1 = gtmoac.make_update(env, cfg)(s0, key)
    s2, m2 = gtmoac.make_update(scaled, cfg)(gtmoac.init(key, scaled, cfg), key)
    np.testing.assert_allclose(np.asarray(s2.critic), np.asarray(s1.critic) * scale,
                               rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(m2["J_sample"]), np.asarray(m1["J_sample"]) * scale,
                               rtol=1e-5)
    with pytest.raises(ValueError, match="finite numbers > 0"):
        front.ScaledRewards(env, [1.0, 0.0])
    with pytest.raises(ValueError, match="2 finite numbers"):
        front.ScaledRewards(env, [1.0, 1.0, 1.0])


def _hypervolume_2d(points: np.ndarray, ref: np.ndarray) -> float:
    """The obvious slow 2-D hypervolume (maximisation): a staircase of rectangles."""
    pts = sorted((tuple(p) for p in points if np.all(p > ref)), key=lambda p: -p[0])
    area, best_y = 0.0, ref[1]
    for x, y in pts:
        if y > best_y:
            area += (x - ref[0]) * (y - best_y)
            best_y = y
    return area


@pytest.fixture(scope="module")
def tiny_front(tmp_path_factory: pytest.TempPathFactory) -> front.FrontResult:
    out = tmp_path_factory.mktemp("front")
    return front.trace_front(ENV, TWO, preferences=2, starts=2, iterations=3, seed=1,
                             out_dir=out)


@pytest.mark.slow
def test_front_is_mutually_non_dominated(tiny_front: front.FrontResult) -> None:
    r = tiny_front
    assert r.points.shape == (2 * 2 * 2, 2) and r.exact
    assert r.modes.count("scalarized") == 4 and r.modes.count("scaled_min_norm") == 4
    np.testing.assert_array_equal(r.nondominated, r.points[r.is_nondominated])
    for p in r.nondominated:  # no kept point is dominated by any run's point
        assert not any(np.all(q >= p) and np.any(q > p) for q in r.points)
    for k in np.flatnonzero(~r.is_nondominated):  # each dropped one is (or duplicates one)
        p = r.points[k]
        assert any(np.all(q >= p) for q in r.nondominated)


@pytest.mark.slow
def test_front_hypervolume_matches_mo_and_brute_force(tiny_front: front.FrontResult) -> None:
    r = tiny_front
    assert r.hypervolume == pytest.approx(hypervolume(r.nondominated, r.reference_point))
    assert r.hypervolume == pytest.approx(_hypervolume_2d(r.nondominated, r.reference_point))
    env = netmorl.make(ENV, **TWO)
    np.testing.assert_allclose(r.reference_point, front.zero_reference(env)[0])
    assert r.hypervolume > 0 and r.reference_gap is None  # no exact front for two objectives
    # The field's front metrics of the non-dominated points (docs/measures.md, section 4).
    assert r.sparsity == pytest.approx(mo.sparsity(r.nondominated))
    assert r.expected_utility == pytest.approx(mo.expected_utility(r.nondominated))
    assert r.maximum_utility_loss is None  # no reference front to lose utility against


@pytest.mark.slow
def test_front_points_are_exact_objectives_of_the_runs(tiny_front: front.FrontResult) -> None:
    from netmorl import exact

    env = netmorl.make(ENV, **TWO)
    # The starts are the documented N(0, 1) draws; their J is the exact J of those logits.
    thetas = front._random_starts(env, 2, 1, 1.0)
    np.testing.assert_allclose(
        tiny_front.start_points, [exact.objectives(env, t.astype(np.float64)) for t in thetas]
    )
    scalarized = [k for k, m in enumerate(tiny_front.modes) if m == "scalarized"]
    np.testing.assert_allclose(tiny_front.scales[scalarized], tiny_front.preferences[scalarized])
    scaled = [k for k, m in enumerate(tiny_front.modes) if m == "scaled_min_norm"]
    np.testing.assert_allclose(
        tiny_front.scales[scaled], 0.8 * tiny_front.preferences[scaled] + 0.1
    )


@pytest.mark.slow
def test_front_files(tiny_front: front.FrontResult) -> None:
    out = tiny_front.out_dir
    data = json.loads((out / "front.json").read_text())
    np.testing.assert_allclose(data["points"], tiny_front.points)
    assert data["hypervolume"] == pytest.approx(tiny_front.hypervolume)
    assert data["objectives"] == ["time", "congestion"]
    with (out / "front.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(tiny_front.points)
    assert [r["nondominated"] == "True" for r in rows] == tiny_front.is_nondominated.tolist()
    np.testing.assert_allclose([float(r["J_time"]) for r in rows], tiny_front.points[:, 0])
    assert (out / "front.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"preferences": [[1.0, 0.0, 0.0]]}, "vectors of length 2"),
        ({"preferences": [[-1.0, 2.0]]}, "non-negative"),
        ({"modes": ["pareto"]}, "unknown front mode"),
        ({"starts": 0}, "starts must be an integer >= 1"),
        ({"overrides": {"kappa": -1}}, "kappa"),
    ],
)
def test_bad_input_is_a_clear_error(tmp_path: Path, kwargs: dict, message: str) -> None:
    args = {"preferences": 2, "starts": 1, "iterations": 1, "seed": 0, **kwargs}
    with pytest.raises(ValueError, match=message):
        front.trace_front(ENV, TWO, out_dir=tmp_path / "f", **args)
    assert not (tmp_path / "f").exists()
