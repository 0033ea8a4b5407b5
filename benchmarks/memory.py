"""Where the resident memory of GT-MOAC training goes, phase by phase.

Builds the benchmark's robot-paths environment of n robots, initialises the ``default``
preset (B = 8) and runs three iterations of ``gtmoac.make_update(env, cfg, donate=True)``
(as ``gtmoac.train`` does), printing the process's resident memory (``VmRSS``) and its peak
so far (``VmHWM``) after each phase, and XLA's ``memory_analysis`` of the compiled update
(its temporaries, arguments and outputs). Run it in a fresh process: the peak is the
process's.

    python -m benchmarks.memory                    # n = 10^5
    python -m benchmarks.memory --agents 10000 --json out.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["main", "resident_mb"]


def resident_mb() -> tuple[float, float]:
    """``(VmRSS, VmHWM)`` of this process in MiB (Linux ``/proc``)."""
    fields: dict[str, float] = {}
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(("VmRSS", "VmHWM")):
                name, value = line.split(":")
                fields[name] = int(value.split()[0]) / 1024
    return fields["VmRSS"], fields["VmHWM"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=100_000)
    parser.add_argument("--json", type=Path, help="write the phases here")
    args = parser.parse_args(argv)
    phases: list[dict[str, Any]] = []

    def phase(name: str) -> None:
        rss, peak = resident_mb()
        phases.append({"phase": name, "rss_mb": rss, "peak_mb": peak})
        print(f"{name:34s} resident {rss:7.0f} MB   peak so far {peak:7.0f} MB", flush=True)

    phase("start")
    import jax

    jax.block_until_ready(jax.numpy.zeros(1))
    phase("JAX started")
    from benchmarks.throughput import BATCH_SIZE, robot_network
    from netmorl.algos import gtmoac
    from netmorl.envs import RobotPaths

    phase("netmorl imported")
    env = RobotPaths(network=robot_network(args.agents))
    phase("environment built")
    cfg = gtmoac.preset("plain", batch_size=BATCH_SIZE)
    key = jax.random.key(0)
    state = jax.block_until_ready(gtmoac.init(key, env, cfg))
    phase("state initialised")
    update = gtmoac.make_update(env, cfg, donate=True)
    for iteration in range(3):
        state, _ = update(state, jax.random.fold_in(key, iteration))
        jax.block_until_ready(state)
        phase(f"iteration {iteration + 1}")
    tables = gtmoac.make_tables(env, cfg)
    compiled = jax.jit(gtmoac._update_fn(env, cfg), donate_argnums=(1,)).lower(
        tables, state, key).compile()
    analysis = compiled.memory_analysis()
    xla = {name: getattr(analysis, f"{name}_size_in_bytes") / 2**20
           for name in ("temp", "argument", "output", "alias")}
    print("XLA memory_analysis of the update (MB): "
          + ", ".join(f"{name} {value:.0f}" for name, value in xla.items()))
    if args.json is not None:
        args.json.write_text(json.dumps({"n": args.agents, "phases": phases,
                                         "xla_update_mb": xla}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
