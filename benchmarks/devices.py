"""One GT-MOAC run split over N devices against the same run on one: agreement, collectives
and memory per agent.

Uses every device JAX sees (N = ``jax.device_count()``); on a CPU give it host devices
before it starts, e.g. ``XLA_FLAGS=--xla_force_host_platform_device_count=4``. Three parts:

* **check**: ``--iterations`` iterations of the ``default`` preset on ``--network``, on one
  device and on N (:func:`netmorl.algos.sharding.make_train`, the same keys): the largest
  differences of the per-iteration sampled objectives and of the final θ;
* **collectives**: the collective operations XLA put in the compiled N-device run
  (:func:`netmorl.algos.sharding.collectives`);
* **memory**: at each n of ``--agents`` (the benchmark's robot network of n robots, the
  ``default`` preset with B = 8 as ``netmorl bench`` runs it), XLA's ``memory_analysis`` of
  one compiled iteration (as ``netmorl train --devices`` runs it, state donated) on 1 and on
  N devices: bytes per device of arguments (state and tables), outputs and temporaries, the
  bytes per agent held by one device, and the collectives with their shapes.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m benchmarks.devices
    XLA_FLAGS=--xla_force_host_platform_device_count=4 \
        python -m benchmarks.devices --variants --agents 8
    python -m benchmarks.devices --agents 1000,10000,100000 --json out.json   # on GPUs
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["VARIANTS", "check", "collective_shapes", "main", "memory"]

#: The configurations of ``--variants`` (overrides of the ``default`` preset; ``env`` picks
#: the ring epidemic of 8 agents instead of the robot network).
VARIANTS: tuple[dict[str, Any], ...] = (
    {"features": "joint"},
    {"features": "hashed", "kappa": 2},
    {"features": "pairwise-t", "lambda_mode": "consensus"},
    {"baseline": False},
    {"env": "epidemic-v0"},
)


def check(network: str, iterations: int, devices: int, kernels_too: bool = False,
          **overrides: Any) -> dict[str, Any]:
    """1 device against ``devices`` on robot paths ``network`` (or ``env="epidemic-v0"``: its
    ring of 8 agents) under the ``default`` preset with ``overrides``: the largest absolute
    differences ``max_abs_dJ`` (sampled objectives, every iteration) and ``max_abs_dtheta``,
    the size of θ (``max_abs_theta``), and the collectives of the split program. With
    ``kernels_too``, also ``kernel_dtheta``: θ on one device with the ``reference`` kernels
    against the ``fast`` ones (the same maths summed in another order), the float
    sensitivity of the configuration to compare ``max_abs_dtheta`` with."""
    import jax
    import numpy as np

    import netmorl
    from netmorl.algos import gtmoac, sharding
    from netmorl.envs import RobotPaths

    env_id = overrides.pop("env", None)
    env = (RobotPaths(network=network) if env_id is None
           else netmorl.make(env_id, n=8, topology="ring"))
    cfg = gtmoac.preset("plain", **overrides)
    key = jax.random.PRNGKey(0)
    runs = {}
    for count in sorted({1, devices}):
        train = sharding.make_train(gtmoac.ALGORITHM, env, cfg, iterations,
                                    sharding.agent_mesh(count))
        started = time.perf_counter()
        state, metrics = train(key)
        runs[count] = (sharding.gather(state.theta), np.asarray(metrics["J_sample"]),
                       time.perf_counter() - started, train)
    (theta1, j1, s1, _), (theta_n, j_n, s_n, split) = runs[1], runs[devices]
    kernel_dtheta = None
    if kernels_too:
        from netmorl import kernels

        with kernels.using("reference"):
            reference = sharding.make_train(gtmoac.ALGORITHM, env, cfg, iterations,
                                            sharding.agent_mesh(1))
        kernel_dtheta = float(np.abs(sharding.gather(reference(key)[0].theta) - theta1).max())
    return {
        "kernel_dtheta": kernel_dtheta,
        "network": network if env_id is None else f"{env_id} ring", "overrides": overrides,
        "n": env.spec.n, "iterations": iterations, "devices": devices,
        "max_abs_dJ": float(np.abs(j_n - j1).max()),
        "max_abs_dtheta": float(np.abs(theta_n - theta1).max()),
        "max_abs_theta": float(np.abs(theta1).max()),
        "seconds": {"1": s1, str(devices): s_n},
        "collectives": sharding.collectives(split.compile().as_text()),
    }


def _step_program(n: int, devices: int) -> Any:
    """One compiled training iteration at ``n`` agents on ``devices`` devices, as ``netmorl
    train --devices`` runs it (state donated): a ``jax.stages.Compiled``."""
    import jax

    from benchmarks.throughput import gtmoac_config, robot_network
    from netmorl.algos import gtmoac, sharding
    from netmorl.envs import RobotPaths

    env, cfg = RobotPaths(network=robot_network(n)), gtmoac_config()
    compiled = sharding.compile_sharded(gtmoac.ALGORITHM, env, cfg, devices)
    state = compiled.own(compiled.init(jax.random.PRNGKey(0)))
    return jax.jit(compiled.update.apply, donate_argnums=(1,)).lower(
        compiled.update.tables, state, jax.random.PRNGKey(1)).compile()


def memory(n: int, devices: int) -> list[dict[str, Any]]:
    """XLA's memory analysis of one compiled iteration at ``n`` agents on 1 and on
    ``devices`` devices (per device): ``argument_bytes``, ``output_bytes``, ``temp_bytes``,
    ``alias_bytes`` and ``bytes_per_agent = (argument + output − alias + temp) / (n / N)``
    (the bytes one device holds per agent it trains); ``gathered`` lists the distinct
    collectives of the split program with their result shapes."""
    rows = []
    for count in sorted({1, devices}):
        started = time.perf_counter()
        program = _step_program(n, count)
        stats = program.memory_analysis()
        held = (stats.argument_size_in_bytes + stats.output_size_in_bytes
                - stats.alias_size_in_bytes + stats.temp_size_in_bytes)
        rows.append({
            "n": n, "devices": count, "argument_bytes": stats.argument_size_in_bytes,
            "output_bytes": stats.output_size_in_bytes, "alias_bytes": stats.alias_size_in_bytes,
            "temp_bytes": stats.temp_size_in_bytes, "bytes_per_device": held,
            "bytes_per_agent": held / (n / count),
            "gathered": collective_shapes(program.as_text()) if count > 1 else {},
            "compile_s": time.perf_counter() - started,
        })
    return rows


def collective_shapes(hlo_text: str) -> dict[str, int]:
    """``{"all-gather f32[159,1000,3]": 3, ...}``: each collective of the HLO text with its
    result type, and how often it appears."""
    import re

    from netmorl.algos.sharding import COLLECTIVES

    pattern = re.compile(r"=\s*(\([^()]*\)|\S+)\s+(" + "|".join(COLLECTIVES) + r")(?:-start)?\(")
    counts: dict[str, int] = {}
    for shape, name in pattern.findall(hlo_text):
        shape = "tuple" if shape.startswith("(") else re.sub(r"[{][^}]*[}]", "", shape)
        label = f"{name} {shape}"
        counts[label] = counts.get(label, 0) + 1
    return counts


def _table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| n | devices | arguments (MB) | temporaries (MB) | per device (MB) | "
             "bytes per agent |", "|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        lines.append(f"| {row['n']:,} | {row['devices']} | {row['argument_bytes'] / 1e6:.2f} "
                     f"| {row['temp_bytes'] / 1e6:.2f} | {row['bytes_per_device'] / 1e6:.2f} "
                     f"| {row['bytes_per_agent']:,.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.devices",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--network", default="4-3-1", help="robot network of the check")
    parser.add_argument("--iterations", type=int, default=10, help="iterations of the check")
    parser.add_argument("--agents", default="1000,10000",
                        help="comma-separated n of the memory analysis (even, >= 4)")
    parser.add_argument("--variants", action="store_true",
                        help="also check other feature maps, consensus λ, no baseline and the "
                        "ring epidemic (VARIANTS)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    import jax

    from benchmarks.throughput import parse_agents

    try:
        agents = parse_agents(args.agents)
    except ValueError as exc:
        parser.error(str(exc))
    devices = jax.device_count()
    print(f"devices: {devices} × {jax.devices()[0].device_kind} ({jax.default_backend()})")
    result = check(args.network, args.iterations, devices)
    print(f"check {args.network} (n = {result['n']}), {args.iterations} iterations, 1 vs "
          f"{devices} devices: max |ΔJ| = {result['max_abs_dJ']:.3g}, max |Δθ| = "
          f"{result['max_abs_dtheta']:.3g} (max |θ| = {result['max_abs_theta']:.3g})")
    print(f"collectives of the {devices}-device run: {result['collectives']}")
    variants = []
    for overrides in VARIANTS if args.variants else ():
        row = check(args.network, args.iterations, devices, kernels_too=True, **overrides)
        variants.append(row)
        print(f"check {row['network']} {row['overrides'] or ''}: max |ΔJ| = "
              f"{row['max_abs_dJ']:.3g}, max |Δθ| = {row['max_abs_dtheta']:.3g} (max |θ| = "
              f"{row['max_abs_theta']:.3g}; reference against fast kernels on 1 device: "
              f"max |Δθ| = {row['kernel_dtheta']:.3g})")
    rows = [row for n in agents for row in memory(n, devices)]
    print(_table(rows))
    for row in rows:
        if row["gathered"]:
            print(f"collectives at n = {row['n']:,} on {row['devices']} devices: "
                  + ", ".join(f"{k} ×{v}" for k, v in sorted(row["gathered"].items())))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"check": result, "variants": variants, "memory": rows},
                                        indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
