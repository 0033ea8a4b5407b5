"""Start-up cost of netmorl as a user meets it: the CLI run as whole processes.

Every number comes from fresh Python processes started as a user starts them
(``python -m netmorl ...``), each repeat in its own empty temporary cache folder
(``XDG_CACHE_HOME``), so the user's own cache is never read or written:

* ``startup_import_s``: seconds of ``import netmorl`` inside a fresh process (beside it
  ``import_jax_s``, ``import jax`` measured the same way, and ``import_make_s``,
  ``import netmorl`` plus building the ``3-3-2`` robot-paths environment);
* ``first_iteration_s``: ``netmorl train --preset plain --network 3-3-2 --iterations 60``
  (the ``local`` critic the other speed benchmarks measure) with an empty
  persistent compilation cache, the seconds until iteration 0's result exists: the
  ``wall_time_s`` of the rows of its first chunk summed (tracing and compiling the update,
  running the chunk's 10 iterations and the exact evaluation ending it);
* ``cached_first_iteration_s``: the same command again with the cache the first one filled;
* ``whole_command_s``: ``{"cold": …, "warm": …}``, wall seconds of those two processes;
* ``small_n_train_agent_steps_per_s``: steady training at n = 6, B = 16 (the ``plain``
  preset on ``3-3-2``): ``netmorl train --iterations 400 --eval-every 0`` with a warm cache,
  agent-steps of the iterations after the first chunk (50, the checkpoint period) over
  their summed ``wall_time_s``.

Each is the median over ``--repeats`` repeats (the runs of every repeat are in ``runs``),
with the load average before and after.

    python benchmarks/startup.py --repeats 3 --json startup.json

``netmorl bench`` puts these fields into its JSON (null with ``--quick``, which skips them).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
NETWORK = "3-3-2"
#: Iterations of the timed ``netmorl train`` commands.
ITERATIONS = 60
#: Iterations of the steady-training run.
STEADY_ITERATIONS = 400
#: The fields this benchmark adds to ``netmorl bench``'s JSON.
FIELDS: tuple[str, ...] = ("startup_import_s", "first_iteration_s", "cached_first_iteration_s",
                           "whole_command_s", "small_n_train_agent_steps_per_s")
#: Environment variables of the caller's own cache settings, dropped from every process.
_CACHE_VARIABLES = ("JAX_COMPILATION_CACHE_DIR", "JAX_ENABLE_COMPILATION_CACHE",
                    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "NETMORL_NO_CACHE")

__all__ = ["FIELDS", "empty_fields", "first_chunk_end", "first_iteration_seconds",
           "import_seconds", "main", "measure", "steady_agent_steps_per_s", "train_process"]


def process_env(cache_home: Path) -> dict[str, str]:
    """The environment of a measured process: the checkout's ``src`` first on the path,
    ``XDG_CACHE_HOME=cache_home`` and none of the caller's cache settings."""
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_VARIABLES}
    src = ROOT / "src"
    if src.is_dir():
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(src), env.get("PYTHONPATH")]))
    env["XDG_CACHE_HOME"] = str(cache_home)
    return env


def import_seconds(statement: str, cache_home: Path) -> float:
    """Seconds of ``statement`` (``"import netmorl"``) timed inside a fresh Python process."""
    code = ("import time; _t = time.perf_counter(); " + statement
            + "; print(time.perf_counter() - _t)")
    out = subprocess.run([sys.executable, "-c", code], env=process_env(cache_home),
                         capture_output=True, text=True, timeout=600, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{statement!r} failed: {out.stderr.strip().splitlines()[-1:]}")
    return float(out.stdout.strip().splitlines()[-1])


def train_process(out: Path, cache_home: Path, *, iterations: int = ITERATIONS,
                  global_args: Sequence[str] = (), train_args: Sequence[str] = (),
                  ) -> dict[str, Any]:
    """Run ``python -m netmorl GLOBAL_ARGS train --preset plain --network 3-3-2 --iterations N
    --out out TRAIN_ARGS`` as a whole process with ``XDG_CACHE_HOME=cache_home``. Returns
    ``{"whole_s", "returncode", "stderr"}``."""
    cmd = [sys.executable, "-m", "netmorl", *global_args, "train", "--preset", "plain",
           "--network", NETWORK, "--iterations", str(iterations), "--out", str(out),
           "--no-progress", *train_args]
    started = time.perf_counter()
    done = subprocess.run(cmd, env=process_env(cache_home), capture_output=True, text=True,
                          timeout=1200, check=False)
    return {"whole_s": time.perf_counter() - started, "returncode": done.returncode,
            "stderr": done.stderr}


def _iteration_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as handle:
        return [row for row in csv.DictReader(handle) if int(row["iteration"]) >= 0]


def first_chunk_end(run_dir: Path) -> int:
    """The iteration where the run's first chunk ends: ``netmorl train`` runs its iterations
    in chunks of one compiled loop (ending at every exact evaluation and checkpoint, from
    ``config.json``), and every row of a chunk carries an equal share of its seconds."""
    from netmorl.algos.runner import chunk_ends

    config = json.loads((run_dir / "config.json").read_text())
    spec = config["spec"]
    every = (int(spec.get("eval_every", 0)), int(config.get("checkpoint_every", 0)))
    ends = chunk_ends(0, int(spec["iterations"]), every)
    if not ends:
        raise ValueError(f"{run_dir / 'config.json'} describes a run without iterations")
    return ends[0]


def first_iteration_seconds(run_dir: Path) -> float:
    """Seconds until iteration 0's result exists: the whole first chunk (tracing, compiling
    or loading the program from the cache, running the chunk's iterations and the exact
    evaluation that ends it), the summed ``wall_time_s`` of its rows in ``metrics.csv``
    (row -1 is θ_0). Iteration 0 alone is not timed apart: it ends with its chunk."""
    end = first_chunk_end(run_dir)
    rows = [row for row in _iteration_rows(run_dir) if int(row["iteration"]) < end]
    if not any(int(row["iteration"]) == 0 for row in rows):
        raise ValueError(f"{run_dir / 'metrics.csv'} has no row of iteration 0")
    return sum(float(row["wall_time_s"]) for row in rows)


def steady_agent_steps_per_s(run_dir: Path) -> float:
    """Agent-steps per second of the iterations after the first chunk (which carries the
    compilation): their agent-steps (from ``summary.json``, B·H·n per iteration) over their
    summed ``wall_time_s``."""
    end = first_chunk_end(run_dir)
    rows = [row for row in _iteration_rows(run_dir) if int(row["iteration"]) >= end]
    summary = json.loads((run_dir / "summary.json").read_text())
    per_iteration = summary["agent_steps"] / summary["iterations"]
    seconds = sum(float(row["wall_time_s"]) for row in rows)
    if not rows or seconds <= 0:
        raise ValueError(f"{run_dir} has no timed iteration after the first chunk")
    return per_iteration * len(rows) / seconds


def _checked(result: dict[str, Any]) -> dict[str, Any]:
    if result["returncode"] != 0:
        last = result["stderr"].strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"netmorl train exited with status {result['returncode']}: {last[0]}")
    return result


def measure_once(workdir: Path) -> dict[str, Any]:
    """One repeat: the imports, then the cold, warm and steady ``netmorl train`` processes,
    all with a fresh cache folder under ``workdir``."""
    cache_home = workdir / "xdg-cache"
    row: dict[str, Any] = {
        "startup_import_s": import_seconds("import netmorl", cache_home),
        "import_jax_s": import_seconds("import jax", cache_home),
        "import_make_s": import_seconds(
            f"import netmorl; netmorl.make('robot-paths-v0', network={NETWORK!r})", cache_home),
    }
    cold = _checked(train_process(workdir / "cold", cache_home))
    warm = _checked(train_process(workdir / "warm", cache_home))
    _checked(train_process(workdir / "steady", cache_home, iterations=STEADY_ITERATIONS,
                           train_args=("--eval-every", "0")))
    row["first_iteration_s"] = first_iteration_seconds(workdir / "cold")
    row["cached_first_iteration_s"] = first_iteration_seconds(workdir / "warm")
    row["whole_command_s"] = {"cold": cold["whole_s"], "warm": warm["whole_s"]}
    row["small_n_train_agent_steps_per_s"] = steady_agent_steps_per_s(workdir / "steady")
    row["cache_files"] = sum(1 for p in (cache_home / "netmorl" / "jax").rglob("*")
                             if p.is_file())
    return row


def _median(runs: list[dict[str, Any]], key: str, sub: str | None = None) -> float:
    return statistics.median(r[key][sub] if sub else r[key] for r in runs)


def measure(repeats: int = 3, log: Any = None) -> dict[str, Any]:
    """The start-up fields, each the median over ``repeats`` repeats, with every repeat's
    numbers in ``runs`` and the load average (1, 5, 15 min) before and after."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    load_before = list(os.getloadavg())
    runs = []
    for k in range(repeats):
        with tempfile.TemporaryDirectory(prefix="netmorl-startup-") as tmp:
            runs.append(measure_once(Path(tmp)))
        if log is not None:
            log(f"start-up repeat {k + 1}/{repeats}: " + describe(runs[-1]))
    out: dict[str, Any] = {key: _median(runs, key) for key in (
        "startup_import_s", "import_jax_s", "import_make_s", "first_iteration_s",
        "cached_first_iteration_s", "small_n_train_agent_steps_per_s")}
    out["whole_command_s"] = {"cold": _median(runs, "whole_command_s", "cold"),
                              "warm": _median(runs, "whole_command_s", "warm")}
    out["startup"] = {"repeats": repeats, "network": NETWORK, "iterations": ITERATIONS,
                      "steady_iterations": STEADY_ITERATIONS, "runs": runs,
                      "load_average_before": load_before,
                      "load_average_after": list(os.getloadavg())}
    return out


def empty_fields() -> dict[str, Any]:
    """The fields as ``netmorl bench --quick`` reports them: not measured (null)."""
    return {key: None for key in FIELDS}


def describe(row: dict[str, Any]) -> str:
    """One line of the start-up numbers."""
    whole = row["whole_command_s"]
    return (f"import netmorl {row['startup_import_s']:.3f} s (jax {row['import_jax_s']:.2f} s), "
            f"first iteration {row['first_iteration_s']:.2f} s cold / "
            f"{row['cached_first_iteration_s']:.2f} s cached, whole command "
            f"{whole['cold']:.1f} s cold / {whole['warm']:.1f} s warm, n=6 training "
            f"{row['small_n_train_agent_steps_per_s']:.3g} agent-steps/s")


def main(argv: Sequence[str] | None = None) -> int:
    """``python benchmarks/startup.py``."""
    parser = argparse.ArgumentParser(prog="python benchmarks/startup.py",
                                     description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--repeats", type=int, default=3, help="repeats; medians are reported")
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    result = measure(args.repeats, log=lambda text: print(text, file=sys.stderr, flush=True))
    print(describe(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
