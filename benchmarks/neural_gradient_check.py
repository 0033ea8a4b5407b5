"""The neural learner's actor gradients against the exact ones, along training (docs/neural.md).

For seeds of ``benchmarks.neural_exact_check`` (seed k is ``split(key(0), 10)[k]``), train the
neural learner on robot paths in chunks of ``--every`` iterations and, at the start and at the
end of every chunk, compare its sampled per-objective gradient (N.6) with the exact one:

* sampled: ``g^m`` of one batch of the preset's B episodes, with the critic fitted on that
  batch as in training (the learner's own ``learn`` with λ fixed to objective m's unit
  vector and a plain actor step of size 1 without a clip, so that the step it returns is
  ``g^m`` itself);
* exact: ``∇_w J^m = (∂θ/∂w)ᵀ ∇_θ J^m``, the exact gradient of the tabulated policy
  ``θ = neural.tabulate(w)`` (``netmorl.exact``) pulled back through the actor's parameters w.

Per objective, the cosine of the two, the median over ``--batches`` batches::

    python -m benchmarks.neural_gradient_check --network 5-5-5-3 --seeds 0 3 5 8 \\
        --presets exact-check-slow-critic exact-check \\
        --json benchmarks/results/neural-gradient-check.json
    python -m benchmarks.neural_gradient_check --table benchmarks/results/neural-gradient-check.json

(the second prints docs/neural.md's table of the first's JSON and runs nothing).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import netmorl
from benchmarks.neural_exact_trace import add_trace_arguments
from netmorl import exact
from netmorl.algos import neural, runner
from netmorl.envs.observed import rollout


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """``⟨a, b⟩ / (‖a‖ ‖b‖)`` (0 where either is zero)."""
    norm = float(np.linalg.norm(a) * np.linalg.norm(b))
    return 0.0 if norm == 0.0 else float(np.dot(a, b) / norm)


def objective_probes(env: Any, cfg: neural.Config) -> list[Any]:
    """Per objective m, a jitted ``(state, batch, key) -> g^m [P]``: the learner of ``cfg``
    with λ fixed to e_m and the plain unclipped actor step of size 1, whose step is g^m."""
    spec = env.observed_spec
    m = spec.num_objectives
    probes = []
    for k in range(m):
        probe_cfg = dataclasses.replace(
            cfg, lambda_mode="fixed", preference=tuple(float(j == k) for j in range(m)),
            actor_optimizer="sgd", actor_lr=1.0, max_grad_norm=1e30, entropy_coef=0.0,
            gram="batch")
        pieces = neural.learner(spec, probe_cfg)
        blank = pieces.init(jax.random.key(0))

        def gradient(state: Any, batch: Any, key: jax.Array, pieces: Any = pieces,
                     blank: Any = blank) -> jax.Array:
            start = state._replace(actor_opt=blank.actor_opt, lam=blank.lam)
            new, _ = pieces.learn(start, batch, key)
            return ravel_pytree(new.actor)[0] - ravel_pytree(state.actor)[0]

        probes.append(jax.jit(gradient))
    return probes


def exact_gradients(state: Any, env: Any, evaluator: Any) -> np.ndarray:
    """``[M, P]``: ∇_w J^m of the tabulated policy, pulled back through the actor."""
    theta, pullback = jax.vjp(lambda w: neural.tabulate(state._replace(actor=w), env),
                              state.actor)
    tables = np.asarray(evaluator.gradients(np.asarray(theta, np.float64)), np.float32)
    return np.stack([np.asarray(ravel_pytree(pullback(jnp.asarray(g))[0])[0])
                     for g in tables])


class Programs(NamedTuple):
    """One preset's compiled pieces, shared by its seeds: the per-objective probes, a batch
    draw ``(actor, key) -> Rollout`` and a chunk of ``every`` training iterations
    ``(state, loop_key, start) -> (state, metrics)``."""

    probes: list[Any]
    draw: Any
    chunk: Any


def programs(env: Any, cfg: neural.Config, every: int) -> Programs:
    update = neural.bind(env, cfg)
    act = neural.learner(env.observed_spec, cfg).act
    return Programs(
        objective_probes(env, cfg),
        jax.jit(lambda params, k: rollout(env, act, params, k, cfg.batch_size)),
        jax.jit(lambda s, loop_key, start: runner.iterate(update, update.tables, s, loop_key,
                                                          start, every, every)))


def check_seed(env: Any, cfg: neural.Config, run: Programs, key: jax.Array, iterations: int,
               every: int, batches: int, evaluator: Any) -> list[dict[str, Any]]:
    """One record per checkpoint (iteration 0 and every ``every``): J of the tabulated
    policy and, per objective, the median cosine of ``batches`` sampled gradients."""
    init_key, loop_key = jax.random.split(key)
    state = neural.init(init_key, env, cfg)
    records = []
    for done in range(0, iterations + 1, every):
        exact_g = exact_gradients(state, env, evaluator)
        cosines = np.zeros((batches, len(run.probes)))
        for b in range(batches):
            batch_key, learn_key = jax.random.split(jax.random.fold_in(loop_key, 10**6 + done
                                                                       * batches + b))
            batch = run.draw(state.actor, batch_key)
            for m, probe in enumerate(run.probes):
                cosines[b, m] = cosine(np.asarray(probe(state, batch, learn_key)), exact_g[m])
        theta = np.asarray(neural.tabulate(state, env), np.float64)
        records.append({"iteration": done, "J": np.asarray(evaluator.objectives(theta)).tolist(),
                        "cosine": np.median(cosines, axis=0).tolist()})
        if done < iterations:
            state, _ = run.chunk(state, loop_key, jnp.asarray(done, jnp.int32))
    return records


TABLE_ITERATIONS = (0, 25, 50, 100, 150)


def table(results: dict[str, Any]) -> str:
    """docs/neural.md's table: per preset and seed, the median cosines (one per objective,
    in the environment's order) at those of :data:`TABLE_ITERATIONS` that were recorded."""
    first = next(iter(results["presets"].values()))[0]
    shown = [t for t in TABLE_ITERATIONS if t in {row["iteration"] for row in first}]
    lines = ["| preset | seed | " + " | ".join(f"cosine at {t}" for t in shown) + " |",
             "|---|---|" + "---|" * len(shown)]
    for preset, by_seed in results["presets"].items():
        for seed, rows in zip(results["seeds"], by_seed, strict=True):
            at = {row["iteration"]: row for row in rows}
            cells = [" / ".join(f"{c:+.2f}" for c in at[t]["cosine"]) for t in shown]
            lines.append(f"| {preset} | {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_trace_arguments(parser, iterations=150, every=25)
    parser.add_argument("--batches", type=int, default=4)
    parser.add_argument("--presets", nargs="+", default=["exact-check-slow-critic",
                                                          "exact-check"])
    args = parser.parse_args(argv)
    if args.table is not None:
        print(table(json.loads(args.table.read_text())))
        return
    if args.json is None:
        parser.error("--json is required unless --table is given")
    for name in args.presets:
        if name not in neural.PRESETS:
            parser.error(f"unknown neural preset {name!r}; choose from {sorted(neural.PRESETS)}")
    env = netmorl.make("robot-paths-v0", network=args.network)
    evaluator = exact.evaluator(env)
    keys = jax.random.split(jax.random.key(0), 10)
    out: dict[str, Any] = {"network": args.network, "kappa": args.kappa, "seeds": args.seeds,
                           "batches": args.batches, "objectives": list(env.spec.objectives),
                           "cpu": platform.processor() or platform.machine(), "presets": {}}
    started = time.perf_counter()
    for name in args.presets:
        cfg = neural.preset(name, kappa=args.kappa)
        run = programs(env, cfg, args.every)
        out["presets"][name] = [check_seed(env, cfg, run, keys[seed], args.iterations,
                                           args.every, args.batches, evaluator)
                                for seed in args.seeds]
        print(f"{name}: done ({time.perf_counter() - started:.0f} s)", flush=True)
    out["wall_s"] = round(time.perf_counter() - started, 1)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    print(table(out))


if __name__ == "__main__":
    main()
