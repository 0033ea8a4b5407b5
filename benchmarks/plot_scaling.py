"""Plot the benchmark's scaling and print its table.

Reads the JSON of :mod:`benchmarks.throughput` and draws, log-log against the number of
agents n, the throughput (agent-steps per second: the jitted env step, GT-MOAC training,
the per-robot Python loop, the ring environment and seeds trained at once with vmap) and
the iteration time (GT-MOAC, MOAC, GT-MOAC on the ring) with a slope-1 guide; then prints
the Markdown table of the README.

    python benchmarks/plot_scaling.py                                # results/cpu.json
    python benchmarks/plot_scaling.py out.json --out benchmarks/results/scaling.png
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
DEFAULT_JSON = HERE / "results" / "cpu.json"
DEFAULT_OUT = HERE / "results" / "scaling.png"

__all__ = ["main", "plot"]


def _series(results: list[dict[str, Any]], *path: str) -> tuple[list[float], list[float]]:
    """(n, value) pairs of a nested key, skipping sizes where it was not measured."""
    ns, values = [], []
    for row in results:
        value: Any = row
        for key in path:
            value = value.get(key) if isinstance(value, dict) else None
        if isinstance(value, (int, float)) and value > 0:
            ns.append(float(row["n"]))
            values.append(float(value))
    return ns, values


def plot(report: dict[str, Any], out: Path) -> Path:
    """Draw the two log-log panels of ``report`` into ``out`` (PNG) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = report["results"]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    throughput = [
        ("env step (robot paths)", ("env_agent_steps_per_s",), "o-"),
        ("GT-MOAC training (robot paths)", ("train_agent_steps_per_s",), "s-"),
        ("Python loop step (robot paths)", ("loop_agent_steps_per_s",), "x--"),
        ("env step (ring)", ("ring", "env_agent_steps_per_s"), "o:"),
        ("GT-MOAC training (ring)", ("ring", "train_agent_steps_per_s"), "s:"),
        ("GT-MOAC, seeds with vmap (1 device)", ("vmap", "agent_steps_per_s"), "d-"),
        ("GT-MOAC, seeds over one device per core", ("vmap_cores", "agent_steps_per_s"), "D-"),
    ]
    for label, path, style in throughput:
        ns, values = _series(results, *path)
        if ns:
            left.plot(ns, values, style, label=label)
    left.set(xscale="log", yscale="log", xlabel="agents n", ylabel="agent-steps per second",
             title="Throughput")
    left.legend(fontsize=7)
    times = [
        ("GT-MOAC (robot paths)", ("iteration_s",), "s-"),
        ("MOAC (robot paths)", ("moac_iteration_s",), "^-"),
        ("GT-MOAC (ring)", ("ring", "iteration_s"), "s:"),
    ]
    for label, path, style in times:
        ns, values = _series(results, *path)
        if ns:
            right.plot(ns, values, style, label=label)
    ns, values = _series(results, "iteration_s")
    if ns:  # slope-1 guide through the largest measured size
        guide = [values[-1] * n / ns[-1] for n in ns]
        right.plot(ns, guide, "k--", lw=0.8, label="∝ n")
    exponent = report.get("scaling_exponent")
    title = "Iteration time" + ("" if exponent is None else f" (slope {exponent:.2f})")
    right.set(xscale="log", yscale="log", xlabel="agents n", ylabel="seconds per iteration",
              title=title)
    right.legend(fontsize=7)
    machine = report.get("machine", {})
    fig.suptitle(f"{machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
                 f"JAX {machine.get('jax_version', '?')} ({machine.get('backend', '?')}), B = "
                 f"{report.get('batch_size', '?')}", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Plot a benchmark JSON and print its Markdown table."""
    from benchmarks.throughput import format_table

    parser = argparse.ArgumentParser(description="Plot benchmark scaling (log-log).")
    parser.add_argument("json", type=Path, nargs="?", default=DEFAULT_JSON,
                        help=f"benchmark results (default {DEFAULT_JSON.relative_to(HERE.parent)})")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="PNG to write")
    args = parser.parse_args(argv)
    try:
        report = json.loads(args.json.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        parser.error(f"cannot read benchmark results {str(args.json)!r}: {exc}")
    print(f"wrote {plot(report, args.out)}", file=sys.stderr)
    print(format_table(report))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parent))
    sys.exit(main())
