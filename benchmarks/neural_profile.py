"""Where one neural GT-MOAC iteration spends its time: the iteration cut into its steps
(docs/neural.md, One iteration and Speed), each compiled and timed on its own.

The pieces, in the order of the iteration (discrete actions, central or fixed λ):

* ``rollout``: B episodes of H steps of ``cacc-v0`` (observe, act, step).
* ``targets``: the κ-ball gathered once (N.2), the truncated rewards (N.1), π(·|o) of the
  iteration's actor, the expected-SARSA values (N.5) and the λ-returns (N.4).
* ``critic_passes``: the ``critic_passes`` Adam steps of the critic on the batch.
* ``advantages``: ``Q̂(a_taken) − E_π Q̂`` under the refitted critic, times ``γ^t alive``.
* ``actor_jacobian``: the per-objective actor gradients ``g^m`` (N.6), ``[M, P]``.
* ``pareto_and_step``: the min-norm weights (N.7) and the actor's Adam step (N.8).

The pieces are compiled as the runner compiles the preset's programs
(:func:`netmorl.algos.runner.compiler_options`: ``default`` with XLA:CPU's LLVM-IR fusion
emitters at these sizes, ``fast`` with the MLIR ones). ``whole`` is the iteration as
``netmorl train`` runs it (rollout + learn, one program), timed under both emitters in
turn, repeat by repeat; the
pieces' sum differs from it by what one program saves or loses (fusion across the steps,
fewer calls). :func:`compose` chains the pieces into the learner's step
(tests/test_neural_profile.py checks it equals ``neural.learner(...).learn``), so the pieces
time what the learner does. A candidate, :func:`fused_objective_gradients` (one backward pass
for the M objectives instead of ``jax.jacrev``'s M), is timed beside the Jacobian
(``actor_jacobian_fused``); the learner does not use it.

    python -m benchmarks.neural_profile --json benchmarks/results/neural-profile.json
    python -m benchmarks.neural_profile --n 100 --preset default,fast --repeats 7
    python -m benchmarks.neural_profile --table benchmarks/results/neural-profile.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

import netmorl
from benchmarks.neural_throughput import batch_for, check_presets, cpu_model, horizon_for
from netmorl.algos import neural, runner
from netmorl.algos import neural_nets as nets
from netmorl.algos.neural_ops import actor_outputs, lambda_returns, merge_steps, policy_surrogate
from netmorl.algos.truncated_reward import truncated_rewards
from netmorl.algos.weighting import pareto_weights
from netmorl.envs.observed import rollout

PIECES = ("rollout", "targets", "critic_passes", "advantages", "actor_jacobian",
          "pareto_and_step")


def fused_objective_gradients(params: Any, obs: jax.Array, actions: jax.Array,
                              coef: jax.Array) -> jax.Array:
    """The per-objective actor gradients of (N.6), ``[M, P]`` (P in ``ravel_pytree`` order of
    ``params``), by one forward and one backward pass of the discrete, embedding-free
    :class:`~netmorl.algos.neural_nets.Actor` instead of M backward passes.

    ``L^m = (1/B) Σ_r c_r^m log π(a_r | o_r)`` is linear in the rows' log-probabilities, so its
    gradient shares every row's back-propagated signal: with ``e_r = onehot(a_r) − π(·|o_r)``
    the signal at the logits and ``δ_r^ℓ`` its value at layer ℓ's pre-activation under the
    unit cotangent, the weights' gradients are ``∂L^m/∂W_ℓ = (1/B) Σ_r c_r^m x_r^ℓ ⊗ δ_r^ℓ``
    (``x^ℓ`` the layer's input): one ``[M·h_in, R] @ [R, h_out]`` product per layer.

    Args:
        params: the actor's parameters (``Dense_0`` … ``Dense_2``, no ``agent_embedding``).
        obs: ``[H, B, n, d]``; actions: ``[H, B, n]`` int; coef: ``[H, B, n, M]``.

    Returns:
        ``[M, P]`` float32, equal to ``jax.jacrev`` of :func:`policy_surrogate` (to float32
        rounding): tests/test_neural_profile.py.
    """
    layers = params["params"]
    if set(layers) != {"Dense_0", "Dense_1", "Dense_2"}:
        raise ValueError(f"the fused gradient needs the embedding-free discrete actor, got "
                         f"layers {sorted(layers)}")
    batch = obs.shape[1]
    x0 = obs.reshape(-1, obs.shape[-1])
    c = coef.reshape(-1, coef.shape[-1]) / batch  # [R, M]
    w = [layers[f"Dense_{k}"]["kernel"] for k in range(3)]
    b = [layers[f"Dense_{k}"]["bias"] for k in range(3)]
    a1 = jnp.tanh(x0 @ w[0] + b[0])
    a2 = jnp.tanh(a1 @ w[1] + b[1])
    logits = a2 @ w[2] + b[2]
    e = jax.nn.one_hot(actions.reshape(-1), logits.shape[-1], dtype=logits.dtype) - \
        jax.nn.softmax(logits, axis=-1)  # [R, A]
    d2 = (e @ w[2].T) * (1.0 - a2**2)
    d1 = (d2 @ w[1].T) * (1.0 - a1**2)
    m = c.shape[-1]

    def weight_grads(x: jax.Array, delta: jax.Array) -> tuple[jax.Array, jax.Array]:
        scaled = (c[:, :, None] * x[:, None, :]).reshape(x.shape[0], -1)  # [R, M·h_in]
        kernel = (scaled.T @ delta).reshape(m, x.shape[1], delta.shape[1])
        return c.T @ delta, kernel  # bias [M, h_out], kernel [M, h_in, h_out]

    grads = {f"Dense_{k}": dict(zip(("bias", "kernel"), weight_grads(x, delta), strict=True))
             for k, (x, delta) in enumerate(((x0, d1), (a1, d2), (a2, e)))}
    return jax.vmap(lambda tree: ravel_pytree(tree)[0])({"params": grads})


def make_pieces(env: Any, cfg: neural.Config) -> dict[str, Callable[..., Any]]:
    """The iteration's steps on ``env`` under ``cfg`` as pure functions (module docstring),
    each reading what the one before it gives; discrete actions, central or fixed λ, no
    reward factors, no target critic, no entropy bonus (the ``default`` and ``fast``
    presets)."""
    spec = env.observed_spec
    if not spec.action_space.is_discrete or cfg.lambda_mode == "consensus" or (
            cfg.gram != "batch" or cfg.reward_scale is not None or cfg.target_update < 1
            or cfg.entropy_coef > 0):
        raise ValueError(f"the profile covers discrete actions under the default and fast "
                         f"presets' settings, got {spec.action_space} and {cfg}")
    pieces = neural.learner(spec, cfg)
    actor, critic, tab = pieces.actor, pieces.critic, pieces.tables
    n, m, horizon = spec.n, spec.num_objectives, spec.horizon
    agents = jnp.arange(n)
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    tx_critic = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                            optax.adam(cfg.critic_lr))
    tx_actor = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                           optax.adam(cfg.actor_lr) if cfg.actor_optimizer == "adam" else
                           optax.sgd(cfg.actor_lr))

    def q_rows(params: Any, rows: neural.CriticRows) -> jax.Array:
        return nets.apply(critic, params, rows.own, rows.others, tab.hops, tab.others_mask,
                          rows.time, agents, None)  # [R, n, M, A]

    def run_rollout(state: neural.State, key: jax.Array) -> Any:
        return rollout(env, pieces.act, state.actor, key, cfg.batch_size)

    def targets(state: neural.State, batch: Any) -> tuple[Any, jax.Array, jax.Array]:
        obs = jnp.asarray(batch.obs, jnp.float32)
        b = obs.shape[1]
        own, others, _, _ = neural.critic_inputs(tab, merge_steps(obs[:-1], 2))
        t = jnp.broadcast_to(jnp.arange(horizon)[:, None], (horizon, b))
        time_code = nets.time_code(jnp.broadcast_to(t.reshape(-1, 1), own.shape[:-1]),
                                   horizon, cfg.time_input)
        rows = neural.CriticRows(own, others, time_code)
        rewards_bar = truncated_rewards(batch.rewards, tab.reward_index, tab.reward_mask)
        probs = jax.nn.softmax(actor_outputs(actor, state.actor, obs[:-1], agents), -1)
        next_rows = jax.tree_util.tree_map(lambda x: x[b:], rows)
        inner = jnp.einsum("rnma,rna->rnm", q_rows(state.critic, next_rows), probs[b:])
        edge = jnp.zeros((1, b, n, m), inner.dtype)
        values = jnp.concatenate([edge, inner.reshape(horizon - 1, b, n, m), edge], axis=0)
        g = lambda_returns(rewards_bar, values, gamma, cfg.td_lambda).reshape(-1, n, m)
        return rows, probs, g

    def critic_passes(state: neural.State, rows: Any, actions: jax.Array, g: jax.Array
                      ) -> tuple[Any, Any]:
        def loss(params: Any) -> jax.Array:
            return jnp.mean((nets.at_action(q_rows(params, rows), actions) - g) ** 2)

        def one(carry: tuple[Any, Any], _: Any) -> tuple[tuple[Any, Any], None]:
            params, opt = carry
            updates, opt = tx_critic.update(jax.grad(loss)(params), opt, params)
            return (optax.apply_updates(params, updates), opt), None

        out, _ = jax.lax.scan(one, (state.critic, state.critic_opt), None,
                              length=cfg.critic_passes)
        return out

    def advantages(critic_params: Any, rows: Any, actions: jax.Array, probs: jax.Array,
                   alive: jax.Array) -> jax.Array:
        q = q_rows(critic_params, rows)
        adv = nets.at_action(q, actions) - jnp.einsum("rnma,rna->rnm", q, probs)
        adv = (adv if cfg.baseline else nets.at_action(q, actions)).reshape(
            horizon, -1, n, m)
        discount = gamma[None, :] ** jnp.arange(horizon)[:, None]
        return adv * discount[:, None, None, :] * jnp.asarray(alive, jnp.float32)[..., None]

    def jacobian(state: neural.State, obs: jax.Array, actions: jax.Array, coef: jax.Array
                 ) -> jax.Array:
        flat, unravel = ravel_pytree(state.actor)
        return jax.jacrev(lambda x: policy_surrogate(actor, True, unravel(x), obs, actions,
                                                     coef))(flat)

    def jacobian_fused(state: neural.State, obs: jax.Array, actions: jax.Array,
                       coef: jax.Array) -> jax.Array:
        return fused_objective_gradients(state.actor, obs, actions, coef)

    def pareto_and_step(state: neural.State, grads: jax.Array) -> tuple[Any, Any, jax.Array]:
        lam, _, _ = pareto_weights(grads[:, None, :, None], state.lam, cfg, None,
                                   tab.preference)
        _, unravel = ravel_pytree(state.actor)
        direction = unravel(lam[0] @ grads)
        updates, opt = tx_actor.update(jax.tree_util.tree_map(jnp.negative, direction),
                                       state.actor_opt, state.actor)
        return optax.apply_updates(state.actor, updates), opt, lam

    return {"rollout": run_rollout, "targets": targets, "critic_passes": critic_passes,
            "advantages": advantages, "actor_jacobian": jacobian,
            "actor_jacobian_fused": jacobian_fused, "pareto_and_step": pareto_and_step}


def compose(fns: dict[str, Callable[..., Any]], state: neural.State, batch: Any
            ) -> tuple[neural.State, dict[str, tuple[Any, ...]]]:
    """The learner's step from the pieces (rollout excluded: ``batch`` is given): the new
    state, and each piece's arguments (what :func:`profile` times them on)."""
    args: dict[str, tuple[Any, ...]] = {"targets": (state, batch)}
    rows, probs, g = fns["targets"](*args["targets"])
    actions = merge_steps(batch.actions, 1)
    args["critic_passes"] = (state, rows, actions, g)
    critic_params, critic_opt = fns["critic_passes"](*args["critic_passes"])
    args["advantages"] = (critic_params, rows, actions, probs, batch.alive)
    coef = jax.lax.stop_gradient(fns["advantages"](*args["advantages"]))
    args["actor_jacobian"] = args["actor_jacobian_fused"] = (
        state, jnp.asarray(batch.obs[:-1], jnp.float32), batch.actions, coef)
    grads = fns["actor_jacobian"](*args["actor_jacobian"])
    args["pareto_and_step"] = (state, grads)
    actor_params, actor_opt, lam = fns["pareto_and_step"](*args["pareto_and_step"])
    new = state._replace(actor=actor_params, critic=critic_params, actor_opt=actor_opt,
                         critic_opt=critic_opt, lam=lam, step=state.step + 1)
    return new, args


def _median_seconds(fn: Callable[..., Any], args: tuple[Any, ...], repeats: int,
                    options: dict[str, Any] | None) -> tuple[float, list[float], float]:
    compiled = jax.jit(fn, compiler_options=options)
    started = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    first = time.perf_counter() - started
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        seconds.append(time.perf_counter() - started)
    return statistics.median(seconds), seconds, first


def _alternating(fn: Callable[..., Any], args: tuple[Any, ...], repeats: int
                 ) -> dict[str, dict[str, Any]]:
    """``fn`` compiled with each fusion emitter (LLVM-IR, MLIR), the two timed in turn repeat
    by repeat (so a change of the machine's load falls on both): median seconds each."""
    programs = {"llvm_ir": jax.jit(fn, compiler_options={"xla_cpu_use_fusion_emitters": False}),
                "mlir": jax.jit(fn, compiler_options={"xla_cpu_use_fusion_emitters": True})}
    for program in programs.values():
        jax.block_until_ready(program(*args))
    seconds: dict[str, list[float]] = {name: [] for name in programs}
    for _ in range(repeats):
        for name, program in programs.items():
            started = time.perf_counter()
            jax.block_until_ready(program(*args))
            seconds[name].append(time.perf_counter() - started)
    return {name: {"median_s": statistics.median(s), "seconds": s} for name, s in seconds.items()}


def profile(n: int, preset: str, repeats: int, warm_iterations: int = 2) -> dict[str, Any]:
    """Median seconds of each piece and of the whole iteration at ``n`` vehicles
    (:func:`~benchmarks.neural_throughput.batch_for` episodes of
    :func:`~benchmarks.neural_throughput.horizon_for` steps, as the throughput benchmark),
    after ``warm_iterations`` iterations from the seed-0 start (a trained, not a zero,
    actor)."""
    horizon = horizon_for(n)
    env = netmorl.make("cacc-v0", n=n, horizon=horizon)
    cfg = neural.preset(preset, batch_size=batch_for(n, horizon), time_input="fraction")
    fns = make_pieces(env, cfg)
    bound = neural.bind(env, cfg)
    options = runner.compiler_options(env, cfg)  # what the runner compiles with

    def whole(s: neural.State, k: jax.Array) -> neural.State:
        return bound.apply(bound.tables, s, k)[0]

    init_key, key = jax.random.split(jax.random.key(0))
    state = neural.init(init_key, env, cfg)
    for i in range(warm_iterations):
        state = jax.jit(whole, compiler_options=options)(state, jax.random.fold_in(key, i))
    batch = jax.jit(fns["rollout"], compiler_options=options)(state, key)
    _, args = compose(fns, state, batch)
    args["rollout"] = (state, key)
    out: dict[str, Any] = {}
    for name in (*PIECES, "actor_jacobian_fused"):
        median, seconds, first = _median_seconds(fns[name], args[name], repeats, options)
        out[name] = {"median_s": median, "seconds": seconds, "first_call_s": first}
    wholes = _alternating(whole, (state, key), repeats)
    total = sum(out[name]["median_s"] for name in PIECES)
    steps = cfg.batch_size * horizon * n
    return {"preset": preset, "hidden": cfg.hidden, "critic_passes": cfg.critic_passes,
            "n": n, "horizon": horizon, "batch_size": cfg.batch_size, "agent_steps": steps,
            "pieces": out, "pieces_sum_s": total,
            "shares": {name: out[name]["median_s"] / total for name in PIECES},
            "compiler_options": options, "whole": wholes,
            "whole_agent_steps_per_s": {k: steps / v["median_s"] for k, v in wholes.items()}}


def table(report: dict[str, Any]) -> str:
    """The markdown table of docs/neural.md (Speed): a row per piece, per profiled run its
    median milliseconds and share of the pieces' sum."""
    runs = report["runs"]
    heads = [f"{r['preset']}, n = {r['n']:,}" for r in runs]
    lines = ["| piece | " + " | ".join(f"ms {h} | share {h}" for h in heads) + " |",
             "|---|" + "---:|---:|" * len(runs)]
    for name in (*PIECES, "actor_jacobian_fused"):
        cells = []
        for r in runs:
            ms = 1e3 * r["pieces"][name]["median_s"]
            share = r["shares"].get(name)
            cells += [f"{ms:.3g}", "-" if share is None else f"{100 * share:.0f} %"]
        label = name + (" (beside jacrev's)" if name == "actor_jacobian_fused" else "")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    rows = [("sum of the pieces", lambda r: r["pieces_sum_s"]),
            ("whole iteration, LLVM-IR emitters", lambda r: r["whole"]["llvm_ir"]["median_s"]),
            ("whole iteration, MLIR emitters", lambda r: r["whole"]["mlir"]["median_s"])]
    for label, seconds in rows:
        cells = [cell for r in runs for cell in (f"{1e3 * seconds(r):.3g}", "")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", default="100", help="comma-separated platoon sizes (100)")
    parser.add_argument("--preset", default="default,fast")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--table", type=Path, default=None,
                        help="instead: print the docs table of this written JSON")
    args = parser.parse_args(argv)
    if args.table is not None:
        print(table(json.loads(args.table.read_text())))
        return
    try:
        sizes = tuple(int(v) for v in args.n.split(","))
    except ValueError:
        parser.error(f"--n must be comma-separated integers, got {args.n!r}")
    if any(v < 2 for v in sizes) or args.repeats < 1:
        parser.error(f"--n must be >= 2 and --repeats >= 1, got {args.n!r}, {args.repeats}")
    try:
        presets = check_presets(args.preset)
    except ValueError as err:
        parser.error(str(err))
    load_before = list(os.getloadavg())
    runs = [profile(n, name, args.repeats) for name in presets for n in sizes]
    report = {"cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
              "load_average_before": load_before, "load_average_after": list(os.getloadavg()),
              "jax_version": jax.__version__, "jax_backend": jax.default_backend(),
              "repeats": args.repeats, "runs": runs}
    print(table(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
