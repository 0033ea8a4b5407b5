"""benchmarks/momaland_diagnosis.py: its statistics and summary against hand computations, its
settings' errors, and docs/study.md's table of the drones' settings generated from the JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import momaland_diagnosis as diag

ROOT = Path(__file__).resolve().parents[1]
RESULTS = [ROOT / "benchmarks" / "results" / f"momaland-diagnosis-{name}.json" for name in (
    "surround", "escort", "sgd-surround", "sgd-escort")]


def test_reward_statistics_are_those_of_the_alive_entries():
    rewards = np.arange(2 * 1 * 2 * 2, dtype=float).reshape(2, 1, 2, 2)  # [H, B, n, M]
    alive = np.array([[[True, False]], [[True, True]]])
    mean, std = diag.reward_statistics(rewards, alive)
    live = np.array([[0.0, 1.0], [4.0, 5.0], [6.0, 7.0]])  # the three alive (t, i)
    np.testing.assert_allclose(mean, live.mean(0))
    np.testing.assert_allclose(std, live.std(0))


def test_eum_of_one_point_is_its_mean_over_symmetric_weights():
    # The 10 or more weights of the simplex grid for M = 2 are symmetric: mean weight (½, ½).
    assert diag.eum([0.0, 571.2]) == pytest.approx(285.6, rel=1e-12)
    assert diag.eum([-7.0, 273.0]) == pytest.approx(133.0, rel=1e-12)


def test_summary_counts_seeds_above_uniform_and_gives_mean_and_sd():
    def run(seed, final):
        return {"problem": "surround", "setting": {"init_log_std": -1.5}, "seed": seed,
                "initial_V": [0.0, 2.0], "final_V": final, "uniform_V": [0.0, 4.0],
                "zero_V": [0.0, 6.0]}

    text = diag.summary({"runs": [run(0, [0.0, 2.0]), run(1, [0.0, 10.0])]})
    row = text.splitlines()[2]
    # final EUMs 1 and 5: mean 3, sample sd √8 ≈ 2.83; only seed 1 is above uniform's 2.
    assert row == ("| surround | init_log_std=-1.5 | 2 | 1 ± 0 | 3 ± 2.83 | 2 ± 0 | 3 ± 0 | "
                   "1 of 2 |")


@pytest.mark.parametrize("text", ["[1, 2]", "nope", "3"])
def test_a_setting_that_is_not_a_json_object_raises_one_line_error(text):
    with pytest.raises(ValueError) as err:
        diag.parse_setting(text)
    assert repr(text) in str(err.value) and "\n" not in str(err.value)


def test_parse_setting_turns_lists_into_tuples():
    assert diag.parse_setting('{"reward_scale": [1, 0.01], "actor_lr": 0.001}') == {
        "reward_scale": (1, 0.01), "actor_lr": 0.001}


def test_docs_table_of_the_drones_settings_is_generated_from_the_json():
    page = (ROOT / "docs" / "study.md").read_text()
    block = page.split("<!-- momaland-diagnosis -->\n", 1)[1].split(
        "<!-- /momaland-diagnosis -->", 1)[0].strip()
    merged = diag.merge([json.loads(path.read_text()) for path in RESULTS])
    assert block == diag.summary(merged)
