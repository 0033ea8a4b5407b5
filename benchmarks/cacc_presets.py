"""The quick ``cacc-v0`` study's learners under two or more neural GT-MOAC presets, side by
side at equal agent-steps (docs/neural.md, Speed: whether a preset that is faster on a CPU
learns as well).

    netmorl reproduce cacc --quick --preset default --out DIR_DEFAULT
    netmorl reproduce cacc --quick --preset fast --out DIR_FAST
    python -m benchmarks.cacc_presets DIR_DEFAULT/cacc.json DIR_FAST/cacc.json

prints the docs table: per scenario and method, each preset's mean additive ε to the shipped
reference front (lower is better), mean paper score w·J (higher is better) and compute seconds
per iteration, all from the studies' JSONs (``benchmarks/results/cacc-quick-default.json``
and ``cacc-quick-fast.json`` are the committed ones). MOMAPPO's rows do not depend on the
preset and are left out.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from netmorl.experiments.studies.cacc import MOMAPPO

#: The budget fields that must agree for the comparison to be at equal agent-steps.
SAME = ("seeds", "iterations", "horizon", "batch_size", "n", "scenarios")


def check_comparable(payloads: list[dict[str, Any]]) -> None:
    """Refuse studies of different budgets (other than the networks), or a preset twice."""
    first = payloads[0]["budget"]
    for payload in payloads[1:]:
        for name in SAME:
            if payload["budget"][name] != first[name]:
                raise ValueError(f"the studies differ in {name}: {first[name]!r} vs "
                                 f"{payload['budget'][name]!r}")
    presets = [p["budget"].get("preset", "default") for p in payloads]
    if len(set(presets)) != len(presets):
        raise ValueError(f"a preset appears twice among {presets}")


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table(payloads: list[dict[str, Any]]) -> str:
    """The markdown table: a row per (scenario, method), for each study (its preset, hidden
    width and critic passes in the header) ε, w·J and seconds per iteration."""
    check_comparable(payloads)
    heads = [f"{p['budget'].get('preset', 'default')} ({p['budget']['hidden']} wide, "
             f"{p['budget']['critic_passes']} passes)" for p in payloads]
    lines = ["| scenario | method | " + " | ".join(
        f"{kind} {head}" for kind in ("ε", "w·J", "s / iteration") for head in heads) + " |",
             "|---|---|" + "---:|" * (3 * len(payloads))]
    first = payloads[0]
    for summary in (m for m in first["methods"] if m["method"] != MOMAPPO):
        rows = [next(m for m in p["methods"] if m["method"] == summary["method"]
                     and m["scenario"] == summary["scenario"]) for p in payloads]
        cells = ([_cell(r["epsilon_mean"], 1) for r in rows]
                 + [_cell(r["paper_score_mean"], 1) for r in rows]
                 + [_cell(r["seconds_per_iteration"], 3) for r in rows])
        lines.append(f"| {summary['scenario']} | {summary['method']} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("studies", type=Path, nargs="+", help="cacc.json of each study")
    args = parser.parse_args(argv)
    try:
        print(table([json.loads(path.read_text()) for path in args.studies]))
    except ValueError as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
