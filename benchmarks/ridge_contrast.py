"""Why the ``ridge``-shrunk critic fails with ``pairwise-t``, and the ``contrast`` prior
(docs/gtmoac.md, "The shrunk critic", (C.2) and (C.2c)).

``--diagnose``: on robot paths ``3-3-2``, ``pairwise-t``, κ = 1, at two frozen policies
(θ = 0, and the θ that 150 iterations of the unshrunk split-Gram learner reach from it), the
critic is fitted as in training (``gtmoac.preset("plain")``'s passes, warm-started from the
previous batch's fit, ``--warm`` batches, then ``--repeats`` measured ones) with no shrink,
with ``ridge`` and with ``contrast`` at ρ = ``--prior``. Per measured batch: the cosine of
each objective's actor gradient (G.9) to the exact truncated gradient
(``netmorl.truncation.truncated_gradients``), and the on-policy relative error of the fitted
critic's advantages (weighted by ``π_i(a|s_i)`` over the batch's states) against those of
the plain κ-ball critic fitted on ``--target-episodes`` episodes (its target, with little
noise; ``3-3-2`` is too large for the exact fixed point of ``netmorl.truncation``), and the
mean signed error of the advantage of the actions with ``π_i(a|s_i) < 0.1`` (the rarely
visited ones, whose weights the ridge shrinks most; averaged over objectives).

``--train``: the truncation study's training rows (``netmorl reproduce truncation --quick``:
150 iterations, 5 seeds, ``pairwise-t``, split Gram) for ``--shrinks`` at B = 64 and 256,
κ = 1 and 2, in its row format (``netmorl.experiments.studies.truncation.training_summary``
prints them)::

    python -m benchmarks.ridge_contrast --diagnose --json benchmarks/results/ridge-diagnosis.json
    python -m benchmarks.ridge_contrast --train --json benchmarks/results/ridge-contrast-train.json
    python -m benchmarks.ridge_contrast --table-from benchmarks/results/ridge-diagnosis.json
    python -m benchmarks.ridge_contrast --train-table-from docs/study/truncation/truncation.json \
        benchmarks/results/ridge-contrast-train.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import netmorl
from netmorl import exact
from netmorl import truncation as tr
from netmorl.algos import central, critic_shrink, features, gtmoac, td
from netmorl.algos.policy import action_probs
from netmorl.experiments.fronts.measures import front_gap, front_margin, point_hypervolume
from netmorl.experiments.fronts.reference import find_reference
from netmorl.experiments.studies.truncation import training_summary
from netmorl.mo import dominates
from netmorl.rollout import rollout

#: Rarely taken: ``π_i(a|s_i)`` below this.
RARE = 0.1


def _config(kappa: int, batch: int, shrink: str, prior: float) -> gtmoac.Config:
    """The truncation study's shrunk rows: ``pairwise-t``, split Gram; ``off`` is ``ridge``
    at ρ = 0 (the plain κ-ball critic, the same numbers)."""
    if shrink == "off":
        shrink, prior = "ridge", 0.0
    return gtmoac.preset("plain", kappa=kappa, features="pairwise-t", batch_size=batch,
                         gram="split", shrink=shrink, shrink_prior=prior)


def _advantages(critic: jax.Array, fmap: features.FeatureMap, theta: jax.Array,
                states: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """``(A [H, B, n, A, M], π [H, B, n, A])``: a linear critic's advantages
    ``Q(s, a, t) − Σ_a' π_i(a'|s_i) Q(s, a', t)`` of every own action at a batch's states
    ``[H, B, n]``, and the policy there."""
    out, pis = [], []
    for t in range(states.shape[0]):
        q = np.asarray(features.action_values(critic, fmap, states[t].astype(jnp.int32), t),
                       np.float64)  # [B, n, A, M]
        pi = np.asarray(action_probs(theta, states[t].astype(jnp.int32)), np.float64)
        out.append(q - np.einsum("bna,bnam->bnm", pi, q)[:, :, None])
        pis.append(pi)
    return np.stack(out), np.stack(pis)


def _advantage_errors(fit: np.ndarray, target: np.ndarray, pi: np.ndarray
                      ) -> tuple[list[float], float | None]:
    """``([M] ‖Â − A‖_π / ‖A‖_π, mean of Â − A over the actions with π < RARE, averaged
    over objectives, or None)``: both advantages ``[H, B, n, A, M]`` at the batch's states,
    weighted by ``π_i(a|s_i)`` (on-policy, the advantages the actor's expectation reads)."""
    diff = fit - target
    w = pi[..., None]
    error = np.sqrt(np.sum(w * diff**2, axis=(0, 1, 2, 3))
                    / np.maximum(np.sum(w * target**2, axis=(0, 1, 2, 3)), 1e-300))
    rare = pi < RARE
    return error.tolist(), (float(diff[rare].mean()) if rare.any() else None)


def _cosines(estimate: np.ndarray, reference: np.ndarray) -> list[float]:
    a = estimate.reshape(estimate.shape[0], -1)
    b = reference.reshape(reference.shape[0], -1)
    return [float(x @ y / (np.linalg.norm(x) * np.linalg.norm(y))) for x, y in zip(a, b,
                                                                                  strict=True)]


def _trained_theta(env: Any, iterations: int) -> np.ndarray:
    """Seed 0 of the unshrunk split-Gram ``pairwise-t`` κ = 1 learner after ``iterations``."""
    cfg = dataclasses.replace(_config(1, 64, "off", 0.0), shrink="off")
    states, _ = gtmoac.make_train_seeds(env, cfg, iterations, 1)(jax.random.split(
        jax.random.key(0), 1))
    return np.asarray(states.theta[0], np.float64)


def _target_critic(env: Any, theta: np.ndarray, kappa: int, episodes: int,
                   passes: int = 200) -> jax.Array:
    """The plain κ-ball critic ``[D, n, M]`` fitted by ``passes`` TD passes on ``episodes``
    episodes under θ: the target of every fit above, with little sampling noise."""
    cfg = dataclasses.replace(_config(kappa, 64, "off", 0.0), shrink="off")
    tables = gtmoac.make_tables(env, cfg)
    gamma = jnp.asarray(env.spec.gamma, jnp.float32)
    traj = rollout(env, jnp.asarray(theta, jnp.float32), jax.random.key(7), episodes,
                   lambda r: gtmoac.truncated_rewards(r, tables.reward_index,
                                                      tables.reward_mask), compact=True)
    zero = jnp.zeros((tables.fmap.num_features, env.spec.n, env.spec.num_objectives))
    critic, _ = jax.jit(lambda w: td.td_update(w, tables.fmap, traj.states, traj.actions,
                                               traj.rewards, gamma, cfg.critic_lr, passes))(zero)
    return critic


def diagnose(network: str, kappa: int, batches: list[int], shrinks: list[str], prior: float,
             warm: int, repeats: int, iterations: int,
             target_episodes: int) -> list[dict[str, Any]]:
    """One row per (θ, B, shrink): per measured batch the gradient cosines ``[M]``, the
    critic's advantage error ``[M]`` and the rare actions' mean advantage error."""
    env = netmorl.make("robot-paths-v0", network=network)
    spec = env.spec
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    num_obj = spec.num_objectives
    thetas = {"θ = 0": np.zeros((spec.n, spec.num_states, spec.num_actions)),
              f"θ after {iterations} iterations": _trained_theta(env, iterations)}
    rows = []
    for label, theta in thetas.items():
        reference = tr.truncated_gradients(env, theta, kappa)
        target = _target_critic(env, theta, kappa, target_episodes)
        for batch in batches:
            for shrink in shrinks:
                start = time.perf_counter()
                cfg = _config(kappa, batch, shrink, prior)
                plain_cfg = dataclasses.replace(cfg, shrink="off", shrink_prior=0.0)
                tables = gtmoac.make_tables(env, cfg)
                fmap = tables.fmap

                def plain(fm: Any, w: Any, th: Any, s: Any, a: Any, r: Any,
                          pc: gtmoac.Config = plain_cfg) -> Any:
                    return gtmoac.learn_step(fm, w, th, s, a, r, gamma, pc)

                step = jax.jit(lambda c, th, s, a, r, cfg=cfg, fmap=fmap, plain=plain:
                               critic_shrink.learn_step(fmap, c, th, s, a, r, gamma, cfg,
                                                        plain))

                def stacked(r: jax.Array, tables: Any = tables) -> jax.Array:
                    bar = gtmoac.truncated_rewards(r, tables.reward_index, tables.reward_mask)
                    return jnp.concatenate([r / r.shape[-2], bar], axis=-1)

                critic = jnp.zeros((fmap.num_features, spec.n, 2 * num_obj), jnp.float32)
                th = jnp.asarray(theta, jnp.float32)
                cosines, errors, rare = [], [], []
                for k in range(warm + repeats):
                    traj = rollout(env, th, jax.random.key(1000 + k), batch, stacked,
                                   compact=True)
                    critic, _, grads, actor_critic = step(critic, th, traj.states[:-1],
                                                          traj.actions, traj.rewards)
                    if k < warm:
                        continue
                    cosines.append(_cosines(np.asarray(grads, np.float64), reference))
                    fit, pi = _advantages(actor_critic, fmap, th, traj.states[:-1])
                    goal, _ = _advantages(target, fmap, th, traj.states[:-1])
                    error, rare_error = _advantage_errors(fit, goal, pi)
                    errors.append(error)
                    rare.append(rare_error)
                rows.append({"network": network, "kappa": kappa, "theta": label,
                             "batch_size": batch, "shrink": shrink,
                             "shrink_prior": 0.0 if shrink == "off" else prior,
                             "warm": warm, "repeats": repeats,
                             "target_episodes": target_episodes, "cosine": cosines,
                             "advantage_error": errors, "rare_advantage_error": rare,
                             "wall_s": time.perf_counter() - start})
                print(diagnosis_table(rows[-1:]).splitlines()[-1], flush=True)
    return rows


def diagnosis_table(rows: list[dict[str, Any]]) -> str:
    """Markdown: medians over the measured batches (cosine: the worst objective's)."""
    lines = ["| policy | B | critic shrink | gradient cosine to exact truncated (worst "
             "objective) | critic advantage error (worst objective) | advantage error of "
             f"actions with π < {RARE:g} |", "|---|---|---|---|---|---|"]
    for r in rows:
        shrink = r["shrink"] if r["shrink"] == "off" else f"{r['shrink']} ρ={r['shrink_prior']:g}"
        rare = [x for x in r["rare_advantage_error"] if x is not None]
        lines.append(f"| {r['theta']} | {r['batch_size']} | {shrink} | "
                     f"{np.median([min(c) for c in r['cosine']]):.3f} | "
                     f"{np.median([max(e) for e in r['advantage_error']]):.3f} | "
                     + (f"{np.median(rare):+.3f}" if rare else "—") + " |")
    return "\n".join(lines)


def train(network: str, shrinks: list[str], prior: float, batches: list[int],
          kappas: list[int], seeds: int, iterations: int) -> list[dict[str, Any]]:
    """The truncation study's training rows (``_training_rows`` of
    ``netmorl.experiments.studies.truncation``) for these shrinks."""
    env = netmorl.make("robot-paths-v0", network=network)
    _, ref_rows = central.train(jax.random.key(0), env, central.PRESETS["default"], iterations)
    reference = np.asarray(ref_rows[-1]["J_exact"], np.float64)
    evaluator = exact.evaluator(env)
    start_j = evaluator.objectives(np.zeros(evaluator.shape))
    front = find_reference("robot-paths-v0", env.kwargs)
    if front is None:
        raise ValueError(f"no reference front for network {network!r}")
    rows = []
    for batch in batches:
        for shrink in shrinks:
            for kappa in kappas:
                start = time.perf_counter()
                cfg = _config(kappa, batch, shrink, prior)
                keys = jax.random.split(jax.random.key(0), seeds)
                states, _ = gtmoac.make_train_seeds(env, cfg, iterations, seeds)(keys)
                finals = [evaluator.objectives(np.asarray(states.theta[k], np.float64))
                          for k in range(seeds)]
                rows.append({
                    "case": network, "features": cfg.features, "kappa": kappa,
                    "batch_size": batch, "gram": cfg.gram, "shrink": cfg.shrink,
                    "shrink_prior": cfg.shrink_prior, "iterations": iterations, "seeds": seeds,
                    "agent_steps": iterations * batch * env.spec.horizon * env.spec.n,
                    "J": [j.tolist() for j in finals],
                    "distance": [float(np.linalg.norm(j - reference)) for j in finals],
                    "better_than_start": int(sum(bool(np.all(j > start_j)) for j in finals)),
                    "dominated_by_central": int(sum(dominates(reference, j) for j in finals)),
                    "central_J": reference.tolist(),
                    "front_gap": [front_gap(j, front.points) for j in finals],
                    "front_margin": [front_margin(j, front.points) for j in finals],
                    "hypervolume": [point_hypervolume(j, start_j) for j in finals],
                    "wall_s": time.perf_counter() - start,
                })
                print(f"B={batch} {shrink} κ={kappa}: median gap "
                      f"{np.median(rows[-1]['front_gap']):.3f}, HV "
                      f"{np.median(rows[-1]['hypervolume']):.3f} "
                      f"({rows[-1]['wall_s']:.0f} s)", flush=True)
    return rows


def train_table(study: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """The truncation study's table (``training_summary``) of its split-Gram ``pairwise-t``
    rows at B ≥ 64 on ``3-3-2``, κ = 0 included (``study``: its ``truncation.json``), with
    ``rows`` (this script's ``--train`` rows) beside them, ordered by B, κ and shrink."""
    order = {"off": 0, "blend": 1, "ridge": 2, "contrast": 3}
    old = [r for r in study["training"] if r["case"] == "3-3-2" and r["features"] == "pairwise-t"
           and r.get("gram") == "split" and r["batch_size"] >= 64]
    # Where the study has a row of the same B, κ and shrink (its contrast rows are the same
    # runs), the study's row stands for both.
    seen = {(r["batch_size"], r["kappa"], r.get("shrink", "off")) for r in old}
    new = [r for r in rows if (r["batch_size"], r["kappa"], r.get("shrink", "off")) not in seen]
    merged = sorted(old + new, key=lambda r: (r["batch_size"], r["kappa"],
                                              order[r.get("shrink", "off")]))
    return training_summary({"training": merged})


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--diagnose", action="store_true")
    mode.add_argument("--train", action="store_true")
    mode.add_argument("--table-from", type=Path, default=None,
                      help="print the diagnosis table of this JSON and run nothing")
    mode.add_argument("--train-table-from", type=Path, nargs=2, default=None,
                      metavar=("STUDY_JSON", "TRAIN_JSON"),
                      help="print the training table of the truncation study's truncation.json "
                           "with this script's --train JSON beside it, and run nothing")
    parser.add_argument("--network", default="3-3-2")
    parser.add_argument("--prior", type=float, default=64.0, help="ρ in visits")
    parser.add_argument("--shrinks", nargs="+", default=None,
                        help="default: off ridge contrast (--diagnose), contrast (--train)")
    parser.add_argument("--batches", nargs="+", type=int, default=[64, 256])
    parser.add_argument("--kappas", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=150)
    parser.add_argument("--warm", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--target-episodes", type=int, default=4096,
                        help="episodes of the plain critic the advantages are compared with")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.train_table_from is not None:
        study, ours = (json.loads(path.read_text()) for path in args.train_table_from)
        print(train_table(study, ours["rows"]))
        return
    if args.table_from is not None:
        print(diagnosis_table(json.loads(args.table_from.read_text())["rows"]))
        return
    start = time.perf_counter()
    if args.diagnose:
        rows = diagnose(args.network, 1, args.batches, args.shrinks or ["off", "ridge",
                                                                         "contrast"],
                        args.prior, args.warm, args.repeats, args.iterations,
                        args.target_episodes)
    else:
        rows = train(args.network, args.shrinks or ["contrast"], args.prior, args.batches,
                     args.kappas, args.seeds, args.iterations)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows, "wall_s": time.perf_counter() - start},
                                        indent=1))
    if args.diagnose:
        print(diagnosis_table(rows))


if __name__ == "__main__":
    main()
