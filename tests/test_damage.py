"""Damage that is not seen: a results table that disagrees with its run folders, a config
edited by hand, the temporary files of killed writes, a checkpoint with a flipped byte, and
the token file of a local Ray.

The runs are tiny MOAC runs on ``epidemic-v0`` (no exact evaluator to compile).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from netmorl.cli import app
from netmorl.experiments.run_store import store
from netmorl.experiments.run_store.run import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    SUMMARY_FILE,
    is_finished,
    run,
    unfinished_reason,
)
from netmorl.experiments.run_store.run_files import record_difference
from netmorl.experiments.run_store.spec import RunSpec
from netmorl.experiments.sweeps import sweep as sweeps
from netmorl.experiments.sweeps.sweep import (
    RESULTS_FILE,
    RUNS_DIR,
    checked_results,
    load_results,
    sweep,
)

RUNNER = CliRunner()
#: MOAC on an SIS epidemic, tiny: the cheapest real training.
MOAC = {"env_id": "epidemic-v0", "algo": "moac", "overrides": {"batch_size": 4,
        "critic_passes": 1}, "iterations": 4, "eval_every": 0, "seed": 1}  # fmt: skip


def invoke(*args: object):
    return RUNNER.invoke(app, [str(a) for a in args])


def one_line_exit_2(result) -> str:
    """The single stderr line of a command that must fail with status 2."""
    assert result.exit_code == 2, (result.stdout, result.stderr, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stdout + result.stderr, result.stderr
    return lines[0]


def copy_tree(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return target


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished MOAC run: (spec, directory, the bytes of its files)."""
    spec = RunSpec(**MOAC)
    out = tmp_path_factory.mktemp("finished") / "run"
    run(spec, out, progress=False, checkpoint_every=2)
    names = (CONFIG_FILE, METRICS_FILE, SUMMARY_FILE, CHECKPOINT_FILE)
    return spec, out, {name: (out / name).read_bytes() for name in names}


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """A finished serial sweep of two seeds."""
    out = tmp_path_factory.mktemp("sweep")
    sweep([RunSpec(**{**MOAC, "seed": s}) for s in (1, 2)], out, progress=False)
    return out


# ---- results.csv against the run folders -------------------------------------------------
def _rewrite_results(root: Path, edit) -> None:
    """``results.csv`` with its rows passed through ``edit(rows) -> rows``."""
    text = (root / RESULTS_FILE).read_text()
    reader = csv.DictReader(io.StringIO(text))
    rows = edit(list(reader))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=reader.fieldnames or [], lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    (root / RESULTS_FILE).write_text(buffer.getvalue())


def test_an_intact_sweep_passes_the_check(two_runs):
    assert [r["status"] for r in checked_results(two_runs)] == ["ok", "ok"]
    assert checked_results(two_runs) == load_results(two_runs)


def test_results_cut_short_are_named(two_runs, tmp_path):
    root = copy_tree(two_runs, tmp_path / "cut")
    last = load_results(root)[-1]["run_name"]
    _rewrite_results(root, lambda rows: rows[:-1])
    with pytest.raises(ValueError, match=f"no row for run '{re.escape(last)}'.*cut short.*re-run"):
        checked_results(root)


def test_a_changed_status_is_named(two_runs, tmp_path):
    root = copy_tree(two_runs, tmp_path / "status")
    first = load_results(root)[0]["run_name"]

    def fail_first(rows):
        rows[0]["status"] = "failed"
        return rows

    _rewrite_results(root, fail_first)
    expected = f"run '{first}' is failed, but runs/{first} holds"
    with pytest.raises(ValueError, match=re.escape(expected)):
        checked_results(root)


def test_an_ok_row_of_a_damaged_run_folder_is_named(two_runs, tmp_path):
    root = copy_tree(two_runs, tmp_path / "damaged")
    second = load_results(root)[1]["run_name"]
    (root / RUNS_DIR / second / METRICS_FILE).write_text("iteration\n")
    with pytest.raises(ValueError, match=f"run '{re.escape(second)}' is ok, but .*metrics.csv"):
        checked_results(root)


def test_a_row_of_no_run_is_named(two_runs, tmp_path):
    root = copy_tree(two_runs, tmp_path / "extra")

    def add_row(rows):
        return [*rows, {**rows[0], "run_name": "nobody"}]

    _rewrite_results(root, add_row)
    with pytest.raises(ValueError, match="lists run 'nobody', which the sweep does not hold"):
        checked_results(root)


@pytest.mark.parametrize("damage", ["cut", "status"])
def test_plot_of_a_sweep_whose_table_disagrees_exits_2(damage, two_runs, tmp_path):
    pytest.importorskip("matplotlib")
    root = copy_tree(two_runs, tmp_path / damage)
    names = [r["run_name"] for r in load_results(root)]

    def edit(rows):
        if damage == "cut":
            return rows[:1]
        rows[1]["status"] = "unfinished"
        return rows

    _rewrite_results(root, edit)
    line = one_line_exit_2(invoke("plot", root))
    assert names[1] in line and RESULTS_FILE in line
    assert not (root / "plots").exists()  # nothing drawn from a table that lies


# ---- config.json edited by hand ----------------------------------------------------------
def test_record_difference_names_the_first_edited_field():
    rebuilt = {"config": {"actor_lr": 1.0, "scale": True}, "env": {"n": 8}}
    assert record_difference(rebuilt, rebuilt) is None
    assert record_difference({"config": {"actor_lr": 0.5, "scale": True}, "env": {"n": 8}},
                             rebuilt) == ("config.actor_lr", 0.5, 1.0)
    assert record_difference({"config": {"actor_lr": 1.0, "scale": 1}}, rebuilt) == (
        "config.scale", 1, True)  # 1 is not true
    # A field only one side has (another netmorl version's record) is not compared.
    assert record_difference({"config": {"actor_lr": 1.0}, "extra": 3}, rebuilt) is None


@pytest.mark.parametrize(("block", "field", "value"),
                         [("config", "actor_lr", 0.5), ("env", "horizon", 11)])
def test_resume_refuses_an_edited_config_naming_the_field(block, field, value, finished,
                                                          tmp_path):
    spec, full, files = finished
    out = copy_tree(full, tmp_path / "edited")
    config = json.loads(files[CONFIG_FILE])
    config[block][field] = value
    (out / CONFIG_FILE).write_text(json.dumps(config))
    with pytest.raises(ValueError, match=re.escape(f"{block}.{field} is {value}, but the spec")):
        run(spec, out, resume=True, progress=False)
    line = one_line_exit_2(invoke("train", "--resume", "--out", out, "--no-progress"))
    assert f"{block}.{field} is {value}" in line
    assert json.loads((out / CONFIG_FILE).read_text())[block][field] == value  # left as found


def test_a_finished_run_of_another_config_is_not_finished(finished, tmp_path, monkeypatch):
    """A preset whose fields changed since the run (the same spec, another config) leaves
    the run unfinished, naming the field, and resuming it refuses: its results are never
    taken for the changed preset's."""
    from netmorl.algos import moac

    spec, full, _ = finished
    out = copy_tree(full, tmp_path / "old")
    assert unfinished_reason(out, spec) is None
    changed = dataclasses.replace(moac.PRESETS[spec.preset], actor_lr=0.25)
    monkeypatch.setitem(moac.PRESETS, spec.preset, changed)
    old = json.loads((out / CONFIG_FILE).read_text())["config"]["actor_lr"]
    assert unfinished_reason(out, spec) == (
        f"{CONFIG_FILE} has config.actor_lr {json.dumps(old)}, where the spec now gives 0.25")
    assert unfinished_reason(out) is None  # without a spec: the files agree with each other
    with pytest.raises(ValueError, match=re.escape(f"config.actor_lr is {json.dumps(old)}")):
        run(spec, out, resume=True, progress=False)


def test_resume_of_an_unedited_finished_run_changes_nothing(finished, tmp_path):
    spec, full, files = finished
    out = copy_tree(full, tmp_path / "same")
    assert run(spec, out, resume=True, progress=False) == json.loads(files[SUMMARY_FILE])
    assert (out / CONFIG_FILE).read_bytes() == files[CONFIG_FILE]


# ---- temporary files of killed writes ----------------------------------------------------
def test_remove_temporaries_removes_only_the_files_of_that_name(tmp_path):
    target = tmp_path / "metrics.csv"
    left = [tmp_path / ".metrics.csv.k3j2x9.tmp", tmp_path / ".metrics.csv.a.tmp"]
    kept = [tmp_path / ".summary.json.k3j2x9.tmp", tmp_path / "metrics.csv.tmp",
            tmp_path / ".metrics.csv.k3j2x9"]
    for path in [*left, *kept]:
        path.write_bytes(b"partial")
    assert store.remove_temporaries(target) == sorted(left)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in kept)


def test_resume_removes_the_temporary_files_a_killed_run_left(finished, tmp_path):
    spec, full, files = finished
    out = copy_tree(full, tmp_path / "killed")
    leftovers = [out / f".{CHECKPOINT_FILE}.q8w1zr0c.tmp", out / f".{METRICS_FILE}.0b9s7dke.tmp"]
    for path in leftovers:
        path.write_bytes(files[CHECKPOINT_FILE][:1000])  # a write cut short
    (out / "notes.txt").write_text("the user's own file")
    run(spec, out, resume=True, progress=False)
    assert not any(path.exists() for path in leftovers)
    assert (out / "notes.txt").read_text() == "the user's own file"
    assert (out / SUMMARY_FILE).read_bytes() == files[SUMMARY_FILE] and is_finished(out, spec)


# ---- a flipped byte in a checkpoint ------------------------------------------------------
def test_a_flipped_checkpoint_byte_fails_in_a_sweep_saying_how_to_recover(two_runs, tmp_path):
    root = copy_tree(two_runs, tmp_path / "flipped")
    before = load_results(root)
    name = before[0]["run_name"]
    checkpoint = root / RUNS_DIR / name / CHECKPOINT_FILE
    data = bytearray(checkpoint.read_bytes())
    data[len(data) // 2] ^= 0xFF
    checkpoint.write_bytes(bytes(data))
    assert "checkpoint.npz" in (unfinished_reason(checkpoint.parent) or "")
    specs = [RunSpec(**{**MOAC, "seed": s}) for s in (1, 2)]
    rows = sweep(specs, root, progress=False, retries=0)
    assert [r["status"] for r in rows] == ["failed", "ok"]
    error = rows[0]["error"]
    assert "corrupt" in error and f"delete {checkpoint}" in error
    assert "--resume" in error and "re-run the sweep" in error and "summary.json" in error
    assert (checkpoint.parent / SUMMARY_FILE).is_file()  # the intact files stay
    # Following the advice recovers the run, with the numbers it had.
    checkpoint.unlink()
    again = sweep(specs, root, progress=False)
    assert [r["status"] for r in again] == ["ok", "ok"]
    assert again[0]["J_health"] == before[0]["J_health"]
    assert again[0]["J_economy"] == before[0]["J_economy"]


# ---- Ray's token file --------------------------------------------------------------------
@pytest.fixture
def ray_tmpdir(monkeypatch, tmp_path):
    """A short, empty ``RAY_TMPDIR`` (Ray's socket paths must stay short) and a home without
    a token of the user's, so that a local Ray gets netmorl's token file."""
    pytest.importorskip("ray")
    folder = Path(tempfile.mkdtemp(prefix="nr", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(folder))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("RAY_AUTH_TOKEN_PATH", raising=False)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def _tokens(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("netmorl-auth-token-*"))


def test_a_ray_that_cannot_start_leaves_no_token(ray_tmpdir, tmp_path, monkeypatch):
    import ray

    def refuse(*args, **kwargs):
        raise RuntimeError("no cluster today")

    monkeypatch.setattr(ray, "init", refuse)
    out = tmp_path / "sweep"
    line = one_line_exit_2(
        invoke("sweep", "--env", "epidemic-v0", "--algo", "moac", "--iterations", "1",
               "--backend", "ray", "--no-progress", "--out", out)
    )  # fmt: skip
    assert "no cluster today" in line and "nothing was written" in line
    assert not out.exists() and _tokens(ray_tmpdir) == []
    assert "RAY_AUTH_TOKEN_PATH" not in os.environ


@pytest.mark.slow  # a real local Ray starts and stops (~10 s)
def test_a_local_ray_sweep_removes_its_token_on_exit(ray_tmpdir, tmp_path, monkeypatch):
    """The sweep starts and shuts down a real local Ray; its one run is trained in this
    process (the serial dispatcher), which keeps the test short."""
    real_dispatch = sweeps._dispatch
    seen: list[list[str]] = []

    def serial_while_ray_runs(backend, *args):
        seen.append(_tokens(ray_tmpdir))  # the token exists while the cluster runs
        yield from real_dispatch("serial", *args)

    monkeypatch.setattr(sweeps, "_dispatch", serial_while_ray_runs)

    rows = sweep([RunSpec(**MOAC)], tmp_path / "out", backend="ray", workers=1,
                 progress=False)
    assert [r["status"] for r in rows] == ["ok"]
    assert seen == [[f"netmorl-auth-token-{os.getpid()}"]]
    assert _tokens(ray_tmpdir) == [] and "RAY_AUTH_TOKEN_PATH" not in os.environ
    import ray

    assert not ray.is_initialized()
