"""What the neural GT-MOAC does on a MOMAland problem, iteration by iteration.

For each reward-scale setting and seed: ``--iterations`` iterations of the neural learner
(κ = κ_r = 1, ``--batch`` episodes each, hidden width 64: the momaland study's neural row)
on the problem stepped in host workers, recording per iteration the episode lengths, the
mean and standard deviation of each objective's per-step rewards over the steps at which an
agent acted, the mean (clipped) action and the policy's ``log_std``, the Pareto weights λ,
the critic's TD error per objective (``td_error``) and ``J_sample``. The initial and final
actors and the uniform random policy are scored by the study's team return
``V = Σ_t γ^t Σ_i r_i`` on the study's 32 held-out episodes of the seed
(:func:`netmorl.experiments.studies.momaland.team_values`).

    python -m benchmarks.momaland_diagnosis --json benchmarks/results/momaland-diagnosis.json
    python -m benchmarks.momaland_diagnosis --problem escort --seeds 0 --scales auto
    python -m benchmarks.momaland_diagnosis --table-from benchmarks/results/momaland-diagnosis.json

The keys are a run's (:func:`netmorl.experiments.run_store.run.run_keys`, iteration t's
``fold_in(loop_key, t)`` split as :mod:`netmorl.algos.host_runner` splits it), so at the
study's budget a setting's final V is the point of the study's κ = 1 row of that seed.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["diagnose", "main", "reward_statistics", "table"]


def reward_statistics(rewards: np.ndarray, alive: np.ndarray) -> tuple[list[float],
                                                                        list[float]]:
    """``(mean [M], std [M])`` of ``rewards [H, B, n, M]`` over the entries with ``alive
    [H, B, n]`` true."""
    live = np.asarray(rewards, np.float64)[np.asarray(alive, bool)]  # [K, M]
    return live.mean(axis=0).tolist(), live.std(axis=0).tolist()


def diagnose(problem: str, scale: Any, seed: int, iterations: int, batch: int
             ) -> dict[str, Any]:
    """One setting's record (module docstring); ``scale`` is a ``reward_scale`` value."""
    import jax
    import jax.numpy as jnp

    import netmorl
    from netmorl.algos import host_runner, neural
    from netmorl.envs.host import uniform_policy
    from netmorl.experiments.run_store.run import run_keys
    from netmorl.experiments.studies import momaland as study

    env: Any = netmorl.make(study.PROBLEMS[problem][0], gamma=study.GAMMA)
    spec = env.observed_spec
    cfg = neural.preset("default", kappa=1, reward_hop=1, batch_size=batch, hidden=64,
                        reward_scale=scale)
    pieces = neural.learner(spec, cfg)
    act, learn = jax.jit(pieces.act), jax.jit(pieces.learn)
    init_key, loop_key = run_keys(seed)
    state = pieces.init(init_key)
    heldout = study.heldout_key(seed)

    def policy(params: Any) -> Any:
        return lambda obs, key: np.asarray(act(params, jnp.asarray(obs, jnp.float32), key))

    record: dict[str, Any] = {
        "problem": problem, "reward_scale": scale, "seed": seed,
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
    finally:
        env.close()
    return record


def _vector(values: Sequence[float], digits: int = 3) -> str:
    return "(" + ", ".join(f"{v:.{digits}g}" for v in values) + ")"


def table(result: dict[str, Any]) -> str:
    """The markdown table of a results file: per setting and seed, the first iteration's
    per-step reward std, the first and last iterations' mean episode length, TD error and
    λ, the last iteration's mean action, and the held-out V of the initial actor, the final
    actor and the uniform random policy."""
    lines = ["| reward_scale | seed | reward std (it 0) | episode steps (first → last) | "
             "TD error (first → last) | λ (last) | mean action (last) | V initial | "
             "V final | V uniform |", "|---|---|---|---|---|---|---|---|---|---|"]
    for run in result["runs"]:
        first, last = run["iterations"][0], run["iterations"][-1]
        scale = run["reward_scale"]
        lines.append(
            f"| {'none' if scale is None else scale} | {run['seed']} | "
            f"{_vector(first['reward_std'])} | {np.mean(first['episode_steps']):.0f} → "
            f"{np.mean(last['episode_steps']):.0f} | {_vector(first['td_error'], 2)} → "
            f"{_vector(last['td_error'], 2)} | {_vector(last['lambda'], 2)} | "
            f"{_vector(last['action_mean'], 2)} | {_vector(run['initial_V'])} | "
            f"{_vector(run['final_V'])} | {_vector(run['uniform_V'])} |")
    return "\n".join(lines)


def _scale(text: str) -> Any:
    """``none`` → None, ``auto``, or a JSON list of factors → a tuple."""
    if text in ("none", "auto"):
        return None if text == "none" else text
    return tuple(float(c) for c in json.loads(text))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", default="surround", choices=["surround", "escort"])
    parser.add_argument("--scales", nargs="+", default=["none", "auto", "[1,0.01]"],
                        help="reward_scale settings: none, auto or a JSON list")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table-from", type=Path, default=None,
                        help="print the markdown table of a results file and exit")
    args = parser.parse_args(argv)
    if args.table_from is not None:
        print(table(json.loads(args.table_from.read_text())))
        return 0
    if args.json is not None and args.json.exists():
        print(f"error: {args.json} exists; remove it or choose another --json", file=sys.stderr)
        return 2
    result: dict[str, Any] = {
        "command": "python -m benchmarks.momaland_diagnosis " + " ".join(
            sys.argv[1:] if argv is None else argv), "runs": []}
    for text in args.scales:
        for seed in args.seeds:
            record = diagnose(args.problem, _scale(text), seed, args.iterations, args.batch)
            result["runs"].append(record)
            print(json.dumps({k: record[k] for k in ("reward_scale", "seed", "initial_V",
                                                     "final_V", "uniform_V")}), flush=True)
            if args.json is not None:
                args.json.parent.mkdir(parents=True, exist_ok=True)
                args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
