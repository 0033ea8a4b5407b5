"""The formulations of the critic's TD sums that ``benchmarks/primitives.py`` times give the
same sums as the slow, obvious one (a Python loop over samples in NumPy), and its byte count
is the one its docstring states."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import primitives  # noqa: E402


def _loop_sums(layout: primitives.Layout) -> np.ndarray:
    """``[D·n, M]``: every (step, episode, column, agent) adds its values at its row."""
    rows, values = np.asarray(layout.rows), np.asarray(layout.values, np.float64)
    horizon, batch, columns, n = rows.shape
    out = np.zeros((layout.dim * n, values.shape[-1]))
    for t in range(horizon):
        for b in range(batch):
            for k in range(columns):
                for i in range(n):
                    out[rows[t, b, k, i]] += values[t, b, i]
    return out


@pytest.fixture(scope="module")
def layout() -> primitives.Layout:
    # 20 agents on the benchmark's network, 3 steps, 2 episodes: real widths, a small loop.
    return primitives.critic_layout(20, seed=3, horizon=3, batch=2)


def test_layout_has_the_default_preset_s_columns(layout: primitives.Layout) -> None:
    # 10-10-10-5 has 14 states: five neighbour-state columns of 14, the own (state,
    # action) column of 14 × 4 actions, then the step block of H = 15 (not sparse).
    assert layout.widths == (14, 14, 14, 14, 14, 56) and layout.dim == 14 * 9 + 15
    assert layout.offsets == (0, 14, 28, 42, 56, 70)
    local = np.asarray(layout.local)
    assert (local >= 0).all() and (local < np.asarray(layout.widths)[:, None]).all()
    n = local.shape[-1]
    expected = (local + np.asarray(layout.offsets)[:, None]) * n + np.arange(n)
    assert (np.asarray(layout.rows) == expected).all()


def test_every_formulation_gives_the_loop_s_sums(layout: primitives.Layout) -> None:
    import jax

    expected = _loop_sums(layout)
    order, sorted_rows = jax.jit(primitives.sort_rows)(layout)
    assert (np.diff(np.asarray(sorted_rows)) >= 0).all()
    got = {
        "row_scatter": primitives.row_scatter(layout),
        "dense_compare": primitives.table_sums(layout, primitives.dense_compare(layout)),
        "sorted_segments": primitives.sorted_segments(layout, order, sorted_rows),
        "one_hot_matmul": primitives.table_sums(layout, primitives.one_hot_matmul(layout)),
        # 20 agents in blocks of 16 and of 3: the last block padded.
        "blocked_reduction": primitives.table_sums(layout, primitives.blocked_reduction(layout)),
    }
    got["blocked_reduction_3"] = primitives.table_sums(
        layout, primitives.blocked_reduction(layout, block=3))
    assert set(got) == set(primitives.FORMULATIONS) | {"blocked_reduction_3"}
    for name, sums in got.items():
        np.testing.assert_allclose(np.asarray(sums), expected, rtol=1e-5, atol=1e-5,
                                   err_msg=name)


def test_bytes_per_agent_step() -> None:
    # M = 3, 6 columns, 4 passes: (16 + 40) per pass and column, 12 for the counts.
    assert primitives.bytes_per_agent_step(6, 4, 3) == 6 * (4 * 56 + 12)
    assert primitives.bytes_per_agent_step(1, 0, 5) == 12


def test_column_widths_from_offsets() -> None:
    offsets = np.array([0, 16, 32, 96, 80])
    assert primitives.column_widths(offsets, 111, np.array([0, 1, 2, 4])) == (16, 16, 48, 16)


def test_measure_reports_every_formulation_and_consistent_ceilings() -> None:
    result = primitives.measure(20, repeats=1, bandwidth_floats=2**16)
    sums = result["td_sums_ns_per_row"]
    assert set(sums) == set(primitives.FORMULATIONS) and all(v > 0 for v in sums.values())
    assert result["best_td_sums"] == min(sums, key=sums.__getitem__)
    assert result["scatter_ns_per_row"] == sums["row_scatter"]
    assert result["bytes_per_agent_step"] == primitives.bytes_per_agent_step(6, 4, 3)
    steps = 15 * 8 * 20  # H · B · n of one iteration
    floor = (4 * (result["gather_ns_per_row"] + sums[result["best_td_sums"]])
             + sums[result["best_td_sums"]]) * 6 * steps * 1e-9
    assert result["critic_floor_s"] == pytest.approx(floor)
    assert result["train_ceiling_agent_steps_per_s"] == pytest.approx(steps / floor)
    fastest = max(result["bandwidth_gb_per_s"].values())
    assert result["bandwidth_ceiling_agent_steps_per_s"] == pytest.approx(
        fastest * 1e9 / result["bytes_per_agent_step"])
