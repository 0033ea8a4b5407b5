"""XLA:CPU's two fusion emitters side by side: compile and iteration time of GT-MOAC.

``netmorl.algos.runner.compiler_options`` compiles the runner's programs with XLA:CPU's
LLVM-IR fusion emitters (``xla_cpu_use_fusion_emitters=False``) up to
``runner.SMALL_PROGRAM_AGENT_STEPS`` agent-steps per iteration, and with the default MLIR ones
above. This benchmark measures both on the same problems, each measurement in a fresh process
with the persistent compilation cache off (so a compile is a compile), the two emitters
alternating repeat by repeat:

* ``chunk``: the ``train`` path on ``3-3-2`` (the ``default`` preset, B = 16), chunks of
  50 iterations through ``runner.Compiled.chunk``: the first call (trace, compile, run), the
  median of the later, compiled ones (``chunk_s``) and their steady agent-steps/s;
* ``update``: one ``default`` iteration (B = 8) on the throughput benchmark's robot network of n
  agents through ``gtmoac.make_update``: the first call (trace, compile, run) and the median
  of later calls (``iteration_s``).

Each worker also returns Σθ and Σ|θ| after its calls, so a change of numbers shows: the two
emitters agree bit for bit on ``3-3-2`` and ``5-5-5-3`` and to float rounding elsewhere.

    python -m benchmarks.emitters --repeats 3 --json benchmarks/results/emitters.json
    python -m benchmarks.emitters --same-numbers     # the paper study's runs, both emitters

``--same-numbers`` trains each configuration of the paper's study (robot paths ``3-3-2`` and
``5-5-5-3``; GT-MOAC ``default``, ``paper``, ``independent``, and MOAC) for 300 iterations
with each emitter in this process and prints whether the final θ are equal bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.throughput_settings import parse_agents, robot_network

ROOT = Path(__file__).resolve().parents[1]
#: The problems measured: ``("chunk", 6)`` is the ``train`` path on 3-3-2, the others are
#: iterations at n agents.
PROBLEMS: tuple[tuple[str, int], ...] = (("chunk", 6), ("update", 100), ("update", 1000),
                                         ("update", 10_000))
#: The two settings: the runner's choice below the threshold, and XLA's default.
EMITTERS: tuple[str, ...] = ("llvm_ir", "default")

__all__ = ["EMITTERS", "PROBLEMS", "main", "measure", "same_numbers", "summarise", "worker"]

#: The paper study's configurations that ``--same-numbers`` compares.
PAPER_RUNS: tuple[tuple[str, str, str], ...] = tuple(
    (network, algorithm, preset) for network in ("3-3-2", "5-5-5-3")
    for algorithm, preset in (("gtmoac", "plain"), ("gtmoac", "paper"),
                              ("gtmoac", "independent"), ("moac", "default")))


def worker(kind: str, n: int, emitter: str, calls: int) -> dict[str, Any]:
    """One measurement in this process (``emitter``: ``"llvm_ir"`` or ``"default"``)."""
    import time

    import jax
    import numpy as np

    import netmorl
    from netmorl.algos import gtmoac, runner

    # The threshold decides: every problem here is below 2^30, none below 0.
    runner.SMALL_PROGRAM_AGENT_STEPS = 2**30 if emitter == "llvm_ir" else -1
    if kind == "chunk":
        env = netmorl.make("robot-paths-v0", network="3-3-2")
        cfg = gtmoac.preset("plain", batch_size=16)
        compiled = runner.Compiled(gtmoac.ALGORITHM, env, cfg)
        state = compiled.own(compiled.init(jax.random.key(0)))

        def call(k: int) -> Any:  # chunk k: iterations 50k … 50k + 49
            nonlocal state
            state, rows = compiled.chunk(state, jax.random.key(1), 50 * k, 50, 50)
            return rows
    else:
        env = netmorl.make("robot-paths-v0", network=robot_network(n))
        cfg = gtmoac.preset("plain", batch_size=8)
        state = gtmoac.init(jax.random.key(0), env, cfg)
        update = gtmoac.make_update(env, cfg, donate=True)

        def call(k: int) -> Any:
            nonlocal state
            state, metrics = update(state, jax.random.key(1 + k))
            return jax.block_until_ready(metrics)

    seconds = []
    for k in range(calls + 1):  # call 0 traces and compiles
        started = time.perf_counter()
        out = call(k)
        seconds.append(time.perf_counter() - started)
    steady = statistics.median(seconds[1:])
    timed = ({"chunk_s": steady,
              "agent_steps_per_s": float(np.sum(out["agent_steps"])) / steady}
             if kind == "chunk" else {"iteration_s": steady})
    return {"first_call_s": seconds[0], **timed, **_theta_sums(state.theta),
            "options": runner.compiler_options(env, cfg)}


def same_numbers(iterations: int = 300, runs: Sequence[tuple[str, str, str]] = PAPER_RUNS,
                 note: Any = print) -> list[dict[str, Any]]:
    """Each of ``runs`` trained ``iterations`` iterations from seed 0 with each emitter:
    ``{network, algorithm, preset, identical, max_abs_diff}`` per run."""
    import jax
    import numpy as np

    import netmorl
    from netmorl.algos import registry, runner

    saved = runner.SMALL_PROGRAM_AGENT_STEPS
    out = []
    try:
        for network, name, preset in runs:
            env = netmorl.make("robot-paths-v0", network=network)
            algorithm = registry.get(name)
            cfg = algorithm.preset(preset)
            thetas = []
            for threshold in (2**30, -1):  # LLVM IR, then XLA's default
                runner.SMALL_PROGRAM_AGENT_STEPS = threshold
                state, _ = runner.train(algorithm, jax.random.key(0), env, cfg, iterations)
                thetas.append(np.asarray(state.theta))
            row = {"network": network, "algorithm": name, "preset": preset,
                   "identical": bool(np.array_equal(*thetas)),
                   "max_abs_diff": float(np.abs(thetas[0] - thetas[1]).max())}
            note(f"{network} {name} {preset}: "
                 + ("identical" if row["identical"] else f"differ by {row['max_abs_diff']:.2e}"))
            out.append(row)
    finally:
        runner.SMALL_PROGRAM_AGENT_STEPS = saved
    return out


def _theta_sums(theta: Any) -> dict[str, float]:
    import numpy as np

    theta = np.asarray(theta, np.float64)
    return {"theta_sum": float(theta.sum()), "theta_abs_sum": float(np.abs(theta).sum())}


def _run_worker(kind: str, n: int, emitter: str, calls: int) -> dict[str, Any]:
    env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false", "NETMORL_NO_CACHE": "1"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT / "src"), str(ROOT),
                                                      env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-m", "benchmarks.emitters", "--worker", kind, str(n), emitter,
           str(calls)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900,
                         check=False, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(f"worker {kind} n={n} {emitter} failed: "
                           f"{out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def summarise(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Medians over repeats of every timed field of one (problem, emitter)."""
    timed = [k for k in runs[0] if k.endswith("_s") or k.endswith("_per_s")]
    return {"median": {k: statistics.median(r[k] for r in runs) for k in timed},
            "theta_sums": sorted({r["theta_sum"] for r in runs}),
            "theta_abs_sums": sorted({r["theta_abs_sum"] for r in runs}),
            "options": runs[0]["options"], "runs": list(runs)}


def measure(problems: Sequence[tuple[str, int]] = PROBLEMS, repeats: int = 3,
            calls: int = 7, note: Any = print) -> dict[str, Any]:
    """Every problem with both emitters, ``repeats`` fresh processes each (alternating)."""
    out: dict[str, Any] = {"load_average_before": list(os.getloadavg()), "problems": []}
    for kind, n in problems:
        runs: dict[str, list[dict[str, Any]]] = {e: [] for e in EMITTERS}
        for _ in range(repeats):
            for emitter in EMITTERS:
                runs[emitter].append(_run_worker(kind, n, emitter, calls))
        row = {"kind": kind, "n": n, **{e: summarise(runs[e]) for e in EMITTERS}}
        row["same_theta"] = row["llvm_ir"]["theta_sums"] == row["default"]["theta_sums"]
        out["problems"].append(row)
        note(describe_row(row))
    out["load_average_after"] = list(os.getloadavg())
    return out


def describe_row(row: dict[str, Any]) -> str:
    """One line: first call and steady time of both emitters."""
    steady = "chunk_s" if row["kind"] == "chunk" else "iteration_s"
    parts = [f"{e}: first call {row[e]['median']['first_call_s']:.2f} s, "
             f"{steady} {row[e]['median'][steady]:.4f}" for e in EMITTERS]
    return (f"{row['kind']} n={row['n']}: " + "; ".join(parts)
            + f"; same θ: {row['same_theta']}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.emitters",
                                     description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--calls", type=int, default=7, help="timed iterations per worker")
    parser.add_argument("--agents", default=None,
                        help="comma-separated n of the update problems (default 100,1000,10000)")
    parser.add_argument("--json", default=None, help="write the numbers here")
    parser.add_argument("--same-numbers", action="store_true",
                        help="compare the paper study's runs under both emitters instead")
    parser.add_argument("--worker", nargs=4, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        kind, n, emitter, calls = args.worker
        print(json.dumps(worker(kind, int(n), emitter, int(calls))))
        return 0
    if args.same_numbers:
        rows = same_numbers()
        return 0 if all(r["identical"] for r in rows) else 1
    for name in ("repeats", "calls"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    problems = list(PROBLEMS)
    if args.agents is not None:
        try:
            sizes = parse_agents(args.agents)
        except ValueError as error:
            parser.error(str(error))
        problems = [("chunk", 6)] + [("update", n) for n in sizes]
    result = measure(problems, args.repeats, args.calls)
    if args.json is not None:
        with open(args.json, "w") as handle:
            handle.write(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
