"""Experiment tracking: the TensorBoard event files hold every metrics column as a scalar,
the config as hyper-parameters and the plots; wandb (where installed) runs offline."""

from __future__ import annotations

import csv
import math
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from netmorl.cli import app

pytest.importorskip("tensorboardX")

TRAIN = ["train", "--algo", "central", "--network", "3-3-2", "--iterations", "4",
         "--eval-every", "2", "--no-progress"]  # fmt: skip


def read_events(path: Path) -> list:
    """The ``Event`` protos of one event file: TFRecords of ``uint64 length, uint32 crc,
    data, uint32 crc``."""
    from tensorboardX.proto import event_pb2

    data, events, at = path.read_bytes(), [], 0
    while at < len(data):
        (length,) = struct.unpack("<Q", data[at : at + 8])
        events.append(event_pb2.Event.FromString(data[at + 12 : at + 12 + length]))
        at += 12 + length + 4
    return events


def test_tensorboard_has_every_metrics_column_the_config_and_the_plots(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = CliRunner().invoke(app, [*TRAIN, "--out", str(out), "--track", "tensorboard"])
    assert result.exit_code == 0, (result.output, result.exception)
    (main,) = (out / "tensorboard").glob("events.out.tfevents.*")
    events = read_events(main)
    steps: dict[str, list[int]] = {}
    values: dict[tuple[str, int], float] = {}
    for event in events:
        for value in event.summary.value:
            steps.setdefault(value.tag, []).append(event.step)
            if value.HasField("simple_value"):
                values[(value.tag, event.step)] = value.simple_value
    with (out / "metrics.csv").open() as handle:
        table = [row for row in csv.DictReader(handle) if int(row["iteration"]) >= 0]
    columns = {k for row in table for k, v in row.items() if v != "" and k != "iteration"}
    assert columns and columns <= set(steps)  # every column that has a value is a scalar
    for row in table:  # ... with the value of metrics.csv, at step = iteration + 1
        step = int(row["iteration"]) + 1
        for name, text in row.items():
            if text != "" and name != "iteration":
                got, want = values[(name, step)], float(text)
                assert got == pytest.approx(want, rel=1e-6, abs=1e-9) or (
                    math.isnan(got) and math.isnan(want)), name
    assert steps["J_exact_time"] == [2, 4]  # evaluated every 2 iterations and at the end
    assert {"plots/objectives", "plots/pareto_stationarity", "plots/lambda"} <= set(steps)
    assert any(tag.startswith("config") for tag in steps)  # the config as text
    (hparams,) = (out / "tensorboard" / "hparams").glob("events.out.tfevents.*")
    tags = {v.tag for e in read_events(hparams) for v in e.summary.value}
    assert {"final/J_time", "final/pareto_stationarity"} <= tags


def test_track_rejects_an_unknown_tracker(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, [*TRAIN, "--out", str(tmp_path / "r"), "--track", "mlflow"])
    assert result.exit_code == 2 and "'mlflow'" in result.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.slow  # wandb starts a service process: seconds
def test_wandb_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "run"
    result = CliRunner().invoke(app, [*TRAIN, "--out", str(out), "--track", "wandb"])
    assert result.exit_code == 0, (result.output, result.exception)
    (offline,) = (out / "wandb").glob("offline-run-*")
    assert list(offline.glob("*.wandb"))
