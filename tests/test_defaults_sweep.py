"""benchmarks/defaults_sweep.py: its settings, its comparison with the default, and its
committed JSON against the exact evaluator and the shipped fronts."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

import netmorl
from benchmarks import defaults_sweep as sweep
from netmorl import exact
from netmorl.algos import gtmoac
from netmorl.experiments.fronts.measures import front_gap, front_margin
from netmorl.experiments.fronts.reference import find_reference

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks/results"


def _rows(name: str = "defaults-sweep") -> list[dict]:
    return json.loads((RESULTS / f"{name}.json").read_text())["rows"]


def test_every_setting_moves_one_field_off_its_default() -> None:
    defaults = gtmoac.Config()
    names = sweep.setting_names()
    assert names[0] == "plain" and sweep.overrides("plain") == {}
    assert len(names) == len(set(names))
    for name in names[1:len(names) - len(sweep.CANDIDATES)]:
        change = sweep.overrides(name)
        assert len(change) == 1, name
        (field, value), = change.items()
        assert getattr(defaults, field) != value, name
        moved = dataclasses.asdict(gtmoac.preset("plain", **change))
        assert {k for k, v in moved.items() if v != getattr(defaults, k)} == {field}, name
    assert set(sweep.SETTINGS) == {"actor_lr", "batch_size", "critic_lr", "critic_passes",
                                   "step_features", "lambda_momentum"}


def test_the_candidates_are_the_presets_they_name() -> None:
    assert list(sweep.CANDIDATES) == sweep.setting_names()[-len(sweep.CANDIDATES):]
    assert gtmoac.preset("plain", **sweep.overrides("gram=split")) == gtmoac.preset(
        "plain", gram="split")
    assert gtmoac.preset("plain", **sweep.overrides("contrast")) == gtmoac.PRESETS["default"]
    assert gtmoac.preset("plain", **sweep.overrides("contrast-b64")) == gtmoac.PRESETS[
        "contrast"]


def test_an_unknown_setting_is_rejected_by_name() -> None:
    with pytest.raises(ValueError, match="unknown setting 'actor_lr=3'"):
        sweep.overrides("actor_lr=3")


def _row(network: str, setting: str, gap: list, margin: list, hv: list,
         iterations: int = sweep.ITERATIONS) -> dict:
    return {"network": network, "setting": setting, "gap": gap, "margin": margin,
            "hypervolume": hv, "seeds": len(hv), "better_than_zero": [True] * len(hv),
            "ps_fall": [1.0] * len(hv), "batch_size": 16, "iterations": iterations}


def test_a_setting_wins_only_on_every_measure_on_every_network() -> None:
    rows = [
        _row("a", "plain", [0.2, 0.3, 0.4], [0.5, 0.6, 0.7], [1.0, 1.1, 1.2]),
        _row("a", "x=1", [0.1, 0.2, 0.9], [0.4, 0.5, 0.6], [1.0, 1.2, 1.3]),  # better medians
        _row("a", "y=1", [0.1, 0.2, 0.9], [0.4, 0.6, 0.6], [1.0, 1.2, 1.3]),  # margin ties
        _row("b", "plain", [0.2], [0.5], [1.0]),
        _row("b", "x=1", [0.1], [0.4], [1.1]),
        _row("b", "y=1", [0.1], [0.4], [1.1]),
    ]
    assert sweep.better_on(rows[1], rows[0]) == ["gap", "margin", "hypervolume"]
    assert sweep.better_on(rows[2], rows[0]) == ["gap", "hypervolume"]
    assert sweep.winners(rows) == ["x=1"]
    # the same setting at other iterations is another one, and must win on both networks too
    rows += [_row("a", "x=1", [0.1], [0.4], [1.2], iterations=9),
             _row("b", "x=1", [0.1], [0.4], [0.9], iterations=9)]
    assert sweep.winners(rows) == ["x=1"]
    rows[-1] = _row("b", "x=1", [0.1], [0.4], [1.1], iterations=9)
    assert sweep.winners(rows) == ["x=1", "x=1 at 9 iterations"]
    rows[4] = _row("b", "x=1", [0.1], [0.4], [0.9])  # x loses the hypervolume on b
    assert sweep.winners(rows) == ["x=1 at 9 iterations"]
    rows[-1] = _row("b", "x=1", [0.1], [0.4], [0.9], iterations=9)
    assert sweep.table(rows).endswith("on `a`, `b`: none.")
    assert "on `a`" not in sweep.table(rows[1:3])  # no plain row, no verdict


def test_committed_rows_hold_the_exact_measures_of_their_final_J() -> None:
    """Every stored number follows from the stored ``J``: the hypervolume and "better on
    every objective" against ``J(θ = 0)`` (itself exact), the gap and margin against the
    shipped front, the PS fall from the PS values."""
    candidates = _rows("defaults-sweep-contrast") + _rows("defaults-sweep-contrast-equal-episodes")
    rows = _rows() + _rows("defaults-sweep-equal-episodes") + candidates
    singles = sweep.setting_names()[:len(sweep.setting_names()) - len(sweep.CANDIDATES)]
    assert {(r["network"], r["setting"]) for r in _rows()} == {
        (n, s) for n in ("3-3-2", "5-5-5-3") for s in singles}
    assert {(r["network"], r["setting"]) for r in candidates} == {
        (n, s) for n in ("3-3-2", "5-5-5-3", "4-3-1") for s in sweep.CANDIDATES} | {
        ("4-3-1", "plain")}
    for network in ("3-3-2", "5-5-5-3", "4-3-1"):
        env = netmorl.make("robot-paths-v0", network=network)
        evaluator = exact.evaluator(env)
        theta0 = np.zeros(evaluator.shape)
        zero = evaluator.objectives(theta0)
        front = find_reference("robot-paths-v0", env.kwargs).points
        for r in (r for r in rows if r["network"] == network):
            assert r["overrides"] == sweep.overrides(r["setting"])
            np.testing.assert_allclose(r["J_zero"], zero, rtol=1e-12)
            assert r["ps_zero"] == pytest.approx(evaluator.pareto_stationarity(theta0), rel=1e-9)
            J = np.asarray(r["J"])
            assert J.shape == (r["seeds"], 3)
            gains = J - zero
            np.testing.assert_allclose(r["hypervolume"], np.prod(np.maximum(gains, 0), axis=1),
                                       rtol=1e-12)
            assert r["better_than_zero"] == [bool(g.min() > 0) for g in gains]
            np.testing.assert_allclose(r["gap"], [front_gap(j, front) for j in J], atol=1e-12)
            np.testing.assert_allclose(r["margin"], [front_margin(j, front) for j in J],
                                       atol=1e-12)
            np.testing.assert_allclose(r["ps_fall"], r["ps_zero"] / np.asarray(r["ps"]),
                                       rtol=1e-12)


@pytest.mark.parametrize("name, setting, alone", [
    ("defaults-sweep", "critic_passes=1", True),
    ("defaults-sweep-contrast", "contrast", False),
])
def test_a_committed_seed_is_what_its_key_trains(name: str, setting: str, alone: bool) -> None:
    """Seed 0 of a ``3-3-2`` row (``contrast``: the ``default`` preset), retrained from its
    key and evaluated exactly, gives the stored ``J`` and PS. ``alone``: by the unbatched
    program; else beside seed 1 as the sweep batches seeds. The contrast prior's runs carry
    the last-bit differences between the batched and unbatched programs' float32 sums
    (2e-6 in θ after 30 iterations) to 0.04 in J after 300, so they are compared within the
    batched program, where every seed count gives bit-identical seeds (``python -m
    benchmarks.batch_drift`` measures the drift)."""
    row = next(r for r in _rows(name) if (r["network"], r["setting"]) == ("3-3-2", setting))
    env = netmorl.make("robot-paths-v0", network="3-3-2")
    cfg = gtmoac.preset("plain", **sweep.overrides(row["setting"]))
    keys = jax.random.split(jax.random.key(0), row["seeds"])
    if alone:
        state, _ = jax.jit(gtmoac.make_train(env, cfg, row["iterations"]))(keys[0])
        theta = state.theta
    else:
        states, _ = gtmoac.make_train_seeds(env, cfg, row["iterations"], 2)(keys[:2])
        theta = states.theta[0]
    result = exact.evaluator(env).evaluate(np.asarray(theta, np.float64))
    np.testing.assert_allclose(result.objectives, row["J"][0], atol=1e-5)
    assert result.pareto_stationarity == pytest.approx(row["ps"][0], rel=1e-3)


def test_batch_drift_is_float_rounding_over_a_few_iterations() -> None:
    """``benchmarks/batch_drift``: after 3 iterations a seed trained alone and beside
    another differ by float rounding only."""
    from benchmarks.batch_drift import drift

    theta, objectives = drift("2-2", "default", 3, 2)
    assert 0.0 <= theta < 1e-4 and 0.0 <= objectives < 1e-5
