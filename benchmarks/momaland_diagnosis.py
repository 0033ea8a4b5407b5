"""What the neural GT-MOAC does on a MOMAland drone problem, iteration by iteration.

For each setting (neural config fields over the study's), problem and seed:
``--iterations`` iterations of the neural learner (κ = κ_r = 1, ``--batch`` episodes each,
hidden width 64: the momaland study's neural row) on the problem stepped in host workers,
recording per iteration the episode lengths, the mean and standard deviation of each
objective's per-step rewards over the steps at which an agent acted, the mean (clipped)
action and the policy's ``log_std``, the Pareto weights λ, the critic's TD error per
objective (``td_error``) and ``J_sample``. The initial and final actors, the uniform random
policy and the zero action are scored by the study's team return ``V = Σ_t γ^t Σ_i r_i``
on the study's 32 held-out episodes of the seed
(:func:`netmorl.experiments.studies.momaland.team_values`), and summarised by the study's
EUM (10 weights; of one point ``(V_1 + V_2) / 2``).

    python -m benchmarks.momaland_diagnosis --problems surround escort --seeds 0 1 2 \\
        --settings '{"reward_scale": "auto"}' '{"init_log_std": -1.5}' --json OUT.json
    python -m benchmarks.momaland_diagnosis --problems escort --seeds 0 --scales none auto
    python -m benchmarks.momaland_diagnosis --table-from OUT.json [MORE.json ...] [--runs]

The keys are a run's (:func:`netmorl.experiments.run_store.run.run_keys`, iteration t's
``fold_in(loop_key, t)`` split as :mod:`netmorl.algos.host_runner` splits it), so at the
study's budget a setting's final V is the point the study's κ = 1 row of that seed gets
with the same setting.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["diagnose", "eum", "main", "merge", "parse_setting", "reward_statistics",
           "setting_label", "summary", "table"]


def reward_statistics(rewards: np.ndarray, alive: np.ndarray) -> tuple[list[float],
                                                                        list[float]]:
    """``(mean [M], std [M])`` of ``rewards [H, B, n, M]`` over the entries with ``alive
    [H, B, n]`` true."""
    live = np.asarray(rewards, np.float64)[np.asarray(alive, bool)]  # [K, M]
    return live.mean(axis=0).tolist(), live.std(axis=0).tolist()


def diagnose(problem: str, setting: dict[str, Any], seed: int, iterations: int, batch: int
             ) -> dict[str, Any]:
    """One setting's record (module docstring); ``setting`` maps neural config fields (e.g.
    ``reward_scale``, ``actor_lr``, ``init_log_std``) to values, on top of the study's."""
    import jax
    import jax.numpy as jnp

    import netmorl
    from netmorl.algos import host_runner, neural
    from netmorl.envs.host import uniform_policy
    from netmorl.experiments.run_store.run import run_keys
    from netmorl.experiments.studies import momaland as study

    env: Any = netmorl.make(study.PROBLEMS[problem][0], gamma=study.GAMMA)
    spec = env.observed_spec
    cfg = neural.preset("default", **{"kappa": 1, "reward_hop": 1, "batch_size": batch,
                                      "hidden": 64, **setting})
    scale = cfg.reward_scale
    pieces = neural.learner(spec, cfg)
    act, learn = jax.jit(pieces.act), jax.jit(pieces.learn)
    init_key, loop_key = run_keys(seed)
    state = pieces.init(init_key)
    heldout = study.heldout_key(seed)

    def policy(params: Any) -> Any:
        return lambda obs, key: np.asarray(act(params, jnp.asarray(obs, jnp.float32), key))

    record: dict[str, Any] = {
        "problem": problem, "setting": _jsonable(setting), "reward_scale": scale,
        "seed": seed,
        "initial_V": study.team_values(env, policy(state.actor), heldout).tolist(),
        "iterations": []}
    try:
        for t in range(iterations):
            collect_key, learn_key = jax.random.split(jax.random.fold_in(loop_key, t))
            batch_ = env.collect(policy(state.actor), collect_key, batch)
            alive = np.asarray(batch_.alive)
            actions = np.clip(np.asarray(batch_.actions), spec.action_space.low,
                              spec.action_space.high)
            mean, std = reward_statistics(np.asarray(batch_.rewards), alive)
            state, metrics = learn(state, host_runner._as_jax(batch_), learn_key)
            record["iterations"].append({
                "episode_steps": alive[:, :, 0].sum(axis=0).tolist(),
                "reward_mean": mean, "reward_std": std,
                "action_mean": actions[alive].mean(axis=0).tolist(),
                "log_std": np.asarray(state.actor["params"]["log_std"]).tolist(),
                **{name: np.asarray(metrics[name]).tolist()
                   for name in ("lambda", "td_error", "J_sample", *(
                       ("reward_scale",) if scale == "auto" else ()))}})
        record["final_V"] = study.team_values(env, policy(state.actor), heldout).tolist()
        record["uniform_V"] = study.team_values(env, uniform_policy(spec), heldout).tolist()
        record["zero_V"] = study.team_values(env, study.zero_action_policy(spec),
                                             heldout).tolist()
    finally:
        env.close()
    return record


def _jsonable(setting: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in setting.items()}


def parse_setting(text: str) -> dict[str, Any]:
    """A JSON object of neural config fields (lists become tuples); one-line ValueError for
    anything else."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = None
    if not isinstance(value, dict):
        raise ValueError(f"a setting must be a JSON object of config fields, got {text!r}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}


def setting_label(setting: dict[str, Any]) -> str:
    """``k=v, …`` of a setting (``defaults`` where empty)."""
    return ", ".join(f"{k}={v}" for k, v in setting.items()) or "defaults"


def _vector(values: Sequence[float], digits: int = 3) -> str:
    return "(" + ", ".join(f"{v:.{digits}g}" for v in values) + ")"


def table(result: dict[str, Any]) -> str:
    """The markdown table of a results file: per problem, setting and seed, the first
    iteration's per-step reward std, the first and last iterations' mean episode length, TD
    error and λ, the last iteration's mean action and log-std, and the held-out V of the
    initial actor, the final actor and the uniform random policy."""
    lines = ["| problem | setting | seed | reward std (it 0) | episode steps (first → last) | "
             "TD error (first → last) | λ (last) | mean action (last) | log-std (last) | "
             "V initial | V final | V uniform |", "|---" * 12 + "|"]
    for run in result["runs"]:
        first, last = run["iterations"][0], run["iterations"][-1]
        lines.append(
            f"| {run['problem']} | {setting_label(run['setting'])} | {run['seed']} | "
            f"{_vector(first['reward_std'])} | {np.mean(first['episode_steps']):.0f} → "
            f"{np.mean(last['episode_steps']):.0f} | {_vector(first['td_error'], 2)} → "
            f"{_vector(last['td_error'], 2)} | {_vector(last['lambda'], 2)} | "
            f"{_vector(last['action_mean'], 2)} | {_vector(last['log_std'], 2)} | "
            f"{_vector(run['initial_V'])} | {_vector(run['final_V'])} | "
            f"{_vector(run['uniform_V'])} |")
    return "\n".join(lines)


def merge(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One results dict of several: their commands and their runs, in turn."""
    return {"commands": [r["command"] for r in results],
            "runs": [run for r in results for run in r["runs"]]}


def eum(point: Sequence[float]) -> float:
    """The study's expected utility of one point (10 weights, morl-baselines' definition)."""
    from netmorl.mo import expected_utility, utility_weights

    values = np.asarray([point], np.float64)
    return float(expected_utility(values, utility_weights(values.shape[1], 10)))


def summary(result: dict[str, Any]) -> str:
    """Per problem and setting, over its seeds: mean ± sample sd of the EUM of the initial
    actor, the final actor, the uniform random policy and the zero action, and on how many
    seeds the final actor's EUM is above the uniform random policy's."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for run in result["runs"]:
        groups.setdefault((run["problem"], setting_label(run["setting"])), []).append(run)
    lines = ["| problem | setting | seeds | EUM initial | EUM final | EUM uniform | EUM zero "
             "action | final > uniform |", "|---|---|---|---|---|---|---|---|"]
    for (problem, label), runs in groups.items():
        cells = []
        for key in ("initial_V", "final_V", "uniform_V", "zero_V"):
            values = [eum(run[key]) for run in runs]
            spread = f" ± {np.std(values, ddof=1):.3g}" if len(values) > 1 else ""
            cells.append(f"{np.mean(values):.4g}{spread}")
        wins = sum(eum(run["final_V"]) > eum(run["uniform_V"]) for run in runs)
        lines.append(f"| {problem} | {label} | {len(runs)} | {' | '.join(cells)} | "
                     f"{wins} of {len(runs)} |")
    return "\n".join(lines)


def _scale(text: str) -> Any:
    """``none`` → None, ``auto``, or a JSON list of factors → a tuple."""
    if text in ("none", "auto"):
        return None if text == "none" else text
    return tuple(float(c) for c in json.loads(text))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problems", nargs="+", default=["surround"],
                        choices=["surround", "escort"])
    parser.add_argument("--scales", nargs="+", default=["none", "auto", "[1,0.01]"],
                        help="reward_scale settings: none, auto or a JSON list (unless "
                        "--settings)")
    parser.add_argument("--settings", nargs="+", default=None, type=parse_setting,
                        help="settings as JSON objects of neural config fields, e.g. "
                        "'{\"reward_scale\": \"auto\", \"init_log_std\": -1.5}'")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table-from", type=Path, nargs="+", default=None,
                        help="print the summary table of results files (their runs in turn) "
                        "and exit")
    parser.add_argument("--runs", action="store_true",
                        help="with --table-from: the table of every run instead")
    args = parser.parse_args(argv)
    if args.table_from is not None:
        merged = merge([json.loads(path.read_text()) for path in args.table_from])
        print(table(merged) if args.runs else summary(merged))
        return 0
    if args.json is not None and args.json.exists():
        print(f"error: {args.json} exists; remove it or choose another --json", file=sys.stderr)
        return 2
    settings = args.settings or [{"reward_scale": _scale(text)} for text in args.scales]
    result: dict[str, Any] = {
        "command": "python -m benchmarks.momaland_diagnosis " + shlex.join(
            sys.argv[1:] if argv is None else argv), "runs": []}
    for problem in args.problems:
        for setting in settings:
            for seed in args.seeds:
                record = diagnose(problem, setting, seed, args.iterations, args.batch)
                result["runs"].append(record)
                print(json.dumps({k: record[k] for k in ("problem", "setting", "seed",
                                                         "initial_V", "final_V", "uniform_V")}),
                      flush=True)
                if args.json is not None:
                    args.json.parent.mkdir(parents=True, exist_ok=True)
                    args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
