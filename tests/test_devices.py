"""One GT-MOAC run across many devices (:mod:`netmorl.algos.sharding`).

JAX fixes its device count when it starts, so every multi-device check runs in a fresh
Python process with ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (4 CPU devices).
A run split over 4 devices must give the one-device run's numbers up to the order of float
sums: per-iteration sampled objectives and the final θ within ``TOL`` (absolute; the values
are of order 1 and float32 rounding is ~1e-7).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from host_devices import python_with_devices as _python

from netmorl.algos import gtmoac, momappo, sharding

ROOT = Path(__file__).resolve().parents[1]
#: Largest absolute difference allowed between a 1-device and an N-device run.
TOL = 1e-5
ITERATIONS = 6


SPLIT_RUN = """
    import json
    import jax, numpy as np
    from netmorl.algos import gtmoac, runner, sharding
    from netmorl.envs import RobotPaths

    env, cfg = RobotPaths(network="4-3-1"), gtmoac.preset("plain")  # n = 8 over 4 devices
    init_key, loop_key = jax.random.split(jax.random.PRNGKey(3))
    out = {"devices": jax.device_count()}
    for devices in (1, 4):
        compiled = sharding.compile_sharded(gtmoac.ALGORITHM, env, cfg, devices)
        state, rows = runner.train_loop(compiled, compiled.init(init_key), loop_key, ITERATIONS,
                                        eval_every=3)
        out[devices] = {
            "J": [r["J_sample"] for r in rows if r["iteration"] >= 0],
            "J_exact": rows[-1]["J_exact"],
            "theta": np.asarray(state.theta).tolist(),
            "split": [str(leaf.sharding.spec) for leaf in state[:3]] if devices > 1 else None,
        }
    mesh = sharding.agent_mesh(4)
    train = sharding.make_train(gtmoac.ALGORITHM, env, cfg, ITERATIONS, mesh)
    state, metrics = train(jax.random.PRNGKey(3))
    out["make_train"] = {"J": np.asarray(metrics["J_sample"]).tolist(),
                         "theta": sharding.gather(state.theta).tolist()}
    out["collectives"] = sharding.collectives(train.compile().as_text())
    # the default preset's split Gram and contrast prior: the whole iteration, under GSPMD
    default = gtmoac.preset("default")
    for devices in (1, 4):
        compiled = sharding.compile_sharded(gtmoac.ALGORITHM, env, default, devices)
        state, rows = runner.train_loop(compiled, compiled.init(init_key), loop_key, ITERATIONS,
                                        eval_every=3)
        out[f"default-{devices}"] = {"J": [r["J_sample"] for r in rows if r["iteration"] >= 0],
                                     "theta": np.asarray(state.theta).tolist()}
    uneven = RobotPaths(network="3-3-2")  # n = 6: not divisible by 4, held whole at the boundary
    shapes = jax.eval_shape(lambda: gtmoac.init(init_key, uneven, cfg))
    out["uneven"] = [str(s.spec) for s in sharding.state_shardings(shapes, mesh)]
    print(json.dumps(out))
""".replace("ITERATIONS", str(ITERATIONS))


def test_four_devices_give_the_one_device_numbers():
    out = _python(SPLIT_RUN, 4)
    assert out["devices"] == 4
    one, four = out["1"], out["4"]
    # θ [n, S, A], critic [D, n, M], λ [n, M]: each split on its agent axis
    assert four["split"] == ["P('agents',)", "P(None, 'agents')", "P('agents',)"]
    assert out["uneven"] == ["P()"] * 4
    assert len(one["J"]) == len(four["J"]) == ITERATIONS
    np.testing.assert_allclose(four["J"], one["J"], rtol=0, atol=TOL)
    np.testing.assert_allclose(four["J_exact"], one["J_exact"], rtol=0, atol=TOL)
    np.testing.assert_allclose(four["theta"], one["theta"], rtol=0, atol=TOL)
    for key in ("J", "theta"):
        np.testing.assert_allclose(out["default-4"][key], out["default-1"][key], rtol=0,
                                   atol=TOL)
    assert np.abs(out["default-4"]["theta"]).max() > 0.1
    # the training moved θ: equal numbers are not two untouched zero states
    assert np.abs(np.asarray(one["theta"])).max() > 0.1
    # the pure train(key) over the mesh: the same keys, the same numbers
    np.testing.assert_allclose(out["make_train"]["J"], one["J"], rtol=0, atol=TOL)
    np.testing.assert_allclose(out["make_train"]["theta"], one["theta"], rtol=0, atol=TOL)
    # the sums over agents (Gram matrix, λ, objectives) are all-reduces XLA inserted, and the
    # neighbours' states reach each shard by collectives too
    assert out["collectives"].get("all-reduce", 0) >= 1
    assert out["collectives"].get("all-gather", 0) + out["collectives"].get(
        "collective-permute", 0) >= 1


CLI_RUNS = """
    import contextlib, io, json, sys
    from netmorl.cli import main

    def cli(*args):
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            try:
                main(list(args))
            except SystemExit as exc:
                return exc.code, err.getvalue()
        return 0, err.getvalue()

    base = ["train", "--network", "3-3-2", "--iterations", "ITERATIONS", "--eval-every", "3",
            "--no-progress", "--preset", "plain", "--out"]
    out = {}
    for devices in (1, 4):  # n = 6 on 4 devices: the state crosses whole, the work is split
        out[devices] = cli(*base, sys.argv[1] + f"/d{devices}", "--devices", str(devices))
    out["too_many"] = cli(*base, sys.argv[1] + "/d5", "--devices", "5")
    # the default preset: its split Gram and contrast prior run as one partitioned iteration
    out["default"] = cli(*base[:-3], "--out", sys.argv[1] + "/dd", "--devices", "4")
    print(json.dumps(out))
""".replace("ITERATIONS", str(ITERATIONS))


def _sampled(run: Path) -> np.ndarray:
    import csv

    with (run / "metrics.csv").open() as handle:
        rows = [r for r in csv.DictReader(handle) if int(r["iteration"]) >= 0]
    names = [k for k in rows[0] if k.startswith("J_sample")]
    return np.array([[float(r[k]) for k in names] for r in rows])


def test_cli_devices_four_matches_one_and_five_is_refused(tmp_path):
    out = _python(CLI_RUNS, 4, str(tmp_path))
    assert out["1"][0] == 0 and out["4"][0] == 0, out
    one, four = _sampled(tmp_path / "d1"), _sampled(tmp_path / "d4")
    assert one.shape == (ITERATIONS, 3)
    np.testing.assert_allclose(four, one, rtol=0, atol=TOL)
    one_final = json.loads((tmp_path / "d1" / "summary.json").read_text())
    four_final = json.loads((tmp_path / "d4" / "summary.json").read_text())
    assert one_final["iterations"] == four_final["iterations"] == ITERATIONS
    code, err = out["too_many"]
    assert code == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "--devices 5" in lines[0] and "(4 cpu devices" in lines[0], err
    assert not (tmp_path / "d5").exists()
    assert out["default"][0] == 0, out["default"]
    assert json.loads((tmp_path / "dd" / "summary.json").read_text())["iterations"] == ITERATIONS


def test_bad_device_counts_are_one_line_errors():
    with pytest.raises(ValueError, match=r"--devices must be an integer >= 1, got 0"):
        sharding.check_devices(0)
    with pytest.raises(ValueError, match=r"--devices 2 asks for more devices than JAX sees"):
        sharding.check_devices(2)  # the test process has one device
    assert sharding.check_devices(1) == 1


def test_one_device_is_the_plain_runner():
    from netmorl.algos import runner
    from netmorl.envs import RobotPaths

    compiled = sharding.compile_sharded(gtmoac.ALGORITHM, RobotPaths(network="3-3-2"),
                                        gtmoac.preset("plain"), 1)
    assert type(compiled) is runner.Compiled


def test_other_algorithms_are_refused_on_a_mesh():
    from netmorl.envs import RobotPaths

    mesh = sharding.agent_mesh(1)
    with pytest.raises(ValueError, match="runs on one device"):
        sharding.ShardedCompiled(momappo.ALGORITHM, RobotPaths(network="3-3-2"),
                                 momappo.preset("default"), mesh)


def test_collectives_are_counted_from_hlo_text():
    text = """
      %all-reduce.8 = f32[3,3]{1,0} all-reduce(%ynn_fusion), channel_id=79
      %ag = s32[16,8]{0,1} all-gather(%copy), channel_id=31
      %ag.2 = s32[16,8]{0,1} all-gather-start(%copy), channel_id=32
      %cp = s32[16,2]{1,0} collective-permute(%slice), channel_id=17
      %ar = (s32[1,1]{1,0}, /*index=5*/s32[1,1]{1,0}) all-reduce(%p, %q), channel_id=18
      %x = f32[3] add(%all-reduce.8, %y)
    """
    assert sharding.collectives(text) == {"all-reduce": 2, "all-gather": 2,
                                          "collective-permute": 1}


DISTRIBUTED = """
    import json, sys
    import jax
    jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2,
                               process_id=int(sys.argv[2]))
    import numpy as np
    from netmorl.algos import gtmoac, sharding
    from netmorl.envs import RobotPaths

    env, cfg = RobotPaths(network="4-3-1"), gtmoac.preset("plain")
    mesh = sharding.agent_mesh(4)  # 2 devices of each process
    state, metrics = sharding.make_train(gtmoac.ALGORITHM, env, cfg, ITERATIONS, mesh)(
        jax.random.PRNGKey(3))
    print(json.dumps({"devices": jax.device_count(), "local": jax.local_device_count(),
                      "J": np.asarray(metrics["J_sample"]).tolist(),
                      "theta": sharding.gather(state.theta).tolist()}))
""".replace("ITERATIONS", str(ITERATIONS))


@pytest.mark.slow
def test_two_processes_over_jax_distributed_give_the_one_device_numbers():
    import jax

    from netmorl.algos import runner
    from netmorl.envs import RobotPaths

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"), env.get("PYTHONPATH")]))
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    env["JAX_PLATFORMS"] = "cpu"
    procs = [subprocess.Popen([sys.executable, "-c", textwrap.dedent(DISTRIBUTED),
                               f"127.0.0.1:{port}", str(rank)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for rank in range(2)]
    results = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr[-3000:]
        results.append(json.loads(stdout.strip().splitlines()[-1]))

    run = runner.make_train(gtmoac.ALGORITHM, RobotPaths(network="4-3-1"),
                            gtmoac.preset("plain"), ITERATIONS)
    state, metrics = jax.jit(run)(jax.random.PRNGKey(3))
    for result in results:
        assert (result["devices"], result["local"]) == (4, 2)
        np.testing.assert_allclose(result["J"], np.asarray(metrics["J_sample"]), rtol=0, atol=TOL)
        np.testing.assert_allclose(result["theta"], np.asarray(state.theta), rtol=0, atol=TOL)


# ---- netmorl bench --devices -----------------------------------------------------------------
def _throughput():
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from benchmarks import throughput

    return throughput


def test_device_counts_double_up_to_the_count():
    throughput = _throughput()
    assert throughput.device_counts(1) == [1]
    assert throughput.device_counts(2) == [1, 2]
    assert throughput.device_counts(6) == [1, 2, 4, 6]
    assert throughput.device_counts(8) == [1, 2, 4, 8]


def test_bench_lists_the_throughput_per_device_count(tmp_path, monkeypatch):
    from benchmarks import reference_loop

    throughput = _throughput()
    monkeypatch.setattr(reference_loop, "check_against_jax", lambda env: 1)
    monkeypatch.setattr(throughput, "_measure", lambda n, settings, note: {
        "n": n, "horizon": 15, "iteration_s": 1e-5 * n, "errors": {}})
    workers = []

    def worker(n, settings, cores=False, note=print, devices=0):  # a stand-in: no processes
        workers.append((n, devices))
        return {"devices": devices, "agents": n, "train_agent_steps_per_s": 1e6 * devices,
                "iteration_s": 1.0 / devices, "device_kind": "cpu"}

    monkeypatch.setattr(throughput, "_run_worker", worker)
    out = tmp_path / "bench.json"
    settings = throughput.dataclasses.replace(throughput.QUICK, devices=4)
    report = throughput.run_benchmark([100, 1000], settings, json_path=out, progress=False)
    assert workers == [(1000, 1), (1000, 2), (1000, 4)]  # the largest n, 1, 2, 4 devices
    assert [r["devices"] for r in report["devices"]] == [1, 2, 4]
    assert json.loads(out.read_text())["devices"] == report["devices"]
    assert "| 1,000 | 4 | cpu | 4e+06 | 0.25 |" in throughput.format_devices(report["devices"])
    plain = throughput.run_benchmark([100], throughput.QUICK, progress=False)
    assert plain["devices"] is None and workers[3:] == []


def test_bench_devices_option(monkeypatch):
    from typer.testing import CliRunner

    from netmorl.cli import app

    throughput = _throughput()
    calls = []
    monkeypatch.setattr(throughput, "run_benchmark", lambda agents, settings, **kw: (
        calls.append(settings) or throughput.build_report([], settings, agents, "x", 1, 0.0)))
    runner = CliRunner()
    assert runner.invoke(app, ["bench", "--quick", "--devices", "1"]).exit_code == 0
    assert calls[0].devices == 1
    result = runner.invoke(app, ["bench", "--quick", "--devices", "2"])  # one device here
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and "--devices 2" in lines[0], result.stderr
    assert len(calls) == 1
