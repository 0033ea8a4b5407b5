"""What the throughput benchmark measures at one n, inside one process: the timing helpers,
the environment step, GT-MOAC iterations and their stages, MOAC, seeds with vmap, the agents
split over devices, and :func:`run_size`, every number of one n
(:mod:`benchmarks.throughput` runs each n in a fresh process)."""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from benchmarks.throughput_settings import BATCH_SIZE, Settings, robot_network


# ---- timing ----------------------------------------------------------------------------------
def time_calls(fn: Callable[[], Any], settings: Settings) -> list[float]:
    """Seconds per call of ``fn`` (which must block until its work is done), one sample per
    repeat. One untimed call sets how many calls fill ``min_time_s``."""
    started = time.perf_counter()
    fn()
    first = time.perf_counter() - started
    calls = max(1, math.ceil(settings.min_time_s / max(first, 1e-9)))
    samples = []
    for _ in range(settings.repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls)
        if time.perf_counter() - started > settings.max_measure_s and len(samples) >= 2:
            break
    return samples


def compile_clock() -> Any:
    """:func:`netmorl.experiments.run_store.timing.compile_clock`, imported when first used
    (a worker sets its XLA flags before anything imports JAX)."""
    from netmorl.experiments.run_store.timing import compile_clock as clock

    return clock()


def _make_update(module: Any, env: Any, cfg: Any) -> Any:
    """``module.make_update`` with buffer donation where it offers it (as its ``train``
    does: the benchmark never reuses a state it has passed on)."""
    if "donate" in inspect.signature(module.make_update).parameters:
        return module.make_update(env, cfg, donate=True)
    return module.make_update(env, cfg)


def _summary(samples: list[float], work: float) -> dict[str, Any]:
    """Median seconds per call, the samples, and ``work`` per median second."""
    median = statistics.median(samples)
    return {"seconds": median, "runs": samples, "per_s": work / median}


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


# ---- what is measured ------------------------------------------------------------------------
def env_throughput(env: Any, settings: Settings, seed: int = 0) -> dict[str, Any]:
    """Agent-steps per second of the jitted batched step: one episode of H steps for a batch
    of B, a ``lax.scan`` over random actions drawn beforehand, returns summed in the carry."""
    import jax
    import jax.numpy as jnp

    spec = env.spec
    horizon, n = spec.horizon, spec.n
    key_actions, key_steps = jax.random.split(jax.random.key(seed))
    actions = jax.random.randint(
        key_actions, (horizon, BATCH_SIZE, n), 0, spec.num_actions, dtype=jnp.int32
    )
    step_keys = jax.random.split(key_steps, horizon)

    def episode(actions: jax.Array, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        start = env.reset(keys[0], BATCH_SIZE)

        def one_step(carry: Any, xs: tuple[jax.Array, jax.Array]) -> tuple[Any, None]:
            state, returns = carry
            state, rewards, _ = env.step(xs[1], state, xs[0])
            return (state, returns + rewards), None

        zeros = jnp.zeros((BATCH_SIZE, n, spec.num_objectives), jnp.float32)
        (last, returns), _ = jax.lax.scan(one_step, (start, zeros), (actions, keys))
        return last.states, returns

    started = time.perf_counter()
    compiled = jax.jit(episode).lower(actions, step_keys).compile()
    compile_s = time.perf_counter() - started
    samples = time_calls(lambda: jax.block_until_ready(compiled(actions, step_keys)), settings)
    out = _summary(samples, horizon * BATCH_SIZE * n)
    return {"agent_steps_per_s": out["per_s"], "episode_s": out["seconds"],
            "episode_runs": out["runs"], "compile_s": compile_s}


def gtmoac_config() -> Any:
    """The measured configuration: the ``default`` preset with B = 8."""
    from netmorl.algos import gtmoac

    return gtmoac.preset("plain", batch_size=BATCH_SIZE)


def train_throughput(env: Any, settings: Settings, seed: int = 0) -> tuple[dict[str, Any], Any]:
    """Whole GT-MOAC iterations through ``gtmoac.make_update`` (with buffer donation, as
    ``gtmoac.train`` runs them).

    ``compile_s`` is the tracing, lowering and XLA compilation of the first call.

    Returns:
        ``(numbers, state)``, the state after the timed iterations (for the stage timings).
    """
    import jax

    from netmorl.algos import gtmoac

    cfg = gtmoac_config()
    key = jax.random.key(seed)
    state = gtmoac.init(key, env, cfg)
    update = _make_update(gtmoac, env, cfg)
    iteration = 0

    def one_iteration() -> None:
        nonlocal state, iteration
        state, _ = update(state, jax.random.fold_in(key, iteration))
        jax.block_until_ready(state)
        iteration += 1

    started = time.perf_counter()
    with compile_clock() as compiles:
        one_iteration()
    first_s = time.perf_counter() - started
    samples = time_calls(one_iteration, settings)
    out = _summary(samples, BATCH_SIZE * env.spec.horizon * env.spec.n)
    numbers = {
        "agent_steps_per_s": out["per_s"],
        "iteration_s": out["seconds"],
        "iteration_runs": out["runs"],
        "compile_s": sum(compiles),
        "first_call_s": first_s,
        "config": dataclasses.asdict(cfg),
    }
    return numbers, state


def _time_jitted(fn: Callable[..., Any], args: Sequence[Any], settings: Settings) -> float:
    """Median seconds of a jitted ``fn(*args)``, compiled beforehand."""
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    return statistics.median(time_calls(lambda: jax.block_until_ready(compiled(*args)), settings))


#: Pareto steps run back to back in one compiled program by :func:`_time_in_program`.
PROGRAM_STEPS = 20


def _time_in_program(step: Callable[..., Any], grads: Any, lam: Any, settings: Settings,
                     steps: int = PROGRAM_STEPS) -> float:
    """Median seconds per Pareto step when ``steps`` of them run back to back in one
    compiled program, each on the previous one's λ, as the step runs inside an iteration.

    Timed alone, one call of a ~1 ms program pays the call's dispatch and the wake-up of
    XLA's worker threads, which on this VM cost 0.1–1 ms per call and vary from run to run
    (measured: the same central step took 0.15–1.25 ms per call at 10^3 agents); inside an
    iteration the step follows the actor with the threads already running. An optimization
    barrier passes the gradients from one step to the next, so XLA cannot hoist the Gram
    matrix out of the loop as loop-invariant.
    """
    import jax

    def program(grads: Any, lam: Any) -> Any:
        def body(_: Any, carry: Any) -> Any:
            g, lam, _ = carry
            lam, ps, _ = step(g, lam)
            return jax.lax.optimization_barrier((g, lam, ps))

        return jax.lax.fori_loop(0, steps, body, (grads, lam, jax.numpy.zeros(())))[1:]

    return _time_jitted(program, (grads, lam), settings) / steps


def iteration_stages(
    env: Any, state: Any, iteration_s: float, settings: Settings, seed: int = 1
) -> dict[str, Any]:
    """Each stage of a GT-MOAC iteration jitted and timed alone (inputs from a real batch),
    and the Pareto-weight step's share of the iteration.

    The Pareto-weight step (G.12)–(G.14) is ``gtmoac.pareto_weights``: the Gram matrix, min-norm
    weights and momentum; in ``consensus`` mode also K rounds of Metropolis averaging and n
    local M×M solves. The consensus iteration time is estimated as the measured iteration
    with its central Pareto step replaced by the consensus one (the other stages are the
    same code). With ``settings.stages`` false only the Pareto steps are timed.
    """
    import jax
    import jax.numpy as jnp

    from netmorl.algos import features, gtmoac
    from netmorl.rollout import rollout

    cfg = gtmoac_config()
    spec = env.spec
    fmap = features.make_feature_map(spec, cfg.kappa, cfg.features, cfg.step_features)
    reward_nbh = spec.graph.neighbourhoods(cfg.reward_radius)
    gamma = jnp.asarray(spec.gamma, jnp.float32)
    key = jax.random.key(seed)

    def sample(theta: jax.Array, key: jax.Array) -> Any:  # as the update samples
        def reward_map(rewards: jax.Array) -> Any:
            bar = gtmoac.truncated_rewards(rewards, reward_nbh.index, reward_nbh.mask)
            return bar, rewards.mean(axis=-2)

        return rollout(env, theta, key, cfg.batch_size, reward_map, compact=True)

    def indices(states: jax.Array, actions: jax.Array) -> jax.Array:
        return features.batch_indices(fmap, states, actions)

    def critic(weights: jax.Array, states: jax.Array, actions: jax.Array, rbar: jax.Array,
               idx: jax.Array) -> Any:
        return gtmoac.fit_critic(weights, fmap, states, actions, rbar, gamma, cfg, idx)

    def actor(theta: jax.Array, weights: jax.Array, states: jax.Array, actions: jax.Array,
              idx: jax.Array) -> Any:
        return gtmoac.actor_gradients(theta, weights, fmap, states, actions, gamma, cfg.baseline,
                                      idx)

    traj = jax.jit(sample)(state.theta, key)
    rbar = traj.rewards[0]
    states, actions = traj.states[:-1], traj.actions
    idx = jax.jit(indices)(states, actions)
    weights, _ = jax.jit(critic)(state.critic, states, actions, rbar, idx)
    grads = jax.jit(actor)(state.theta, weights, states, actions, idx)

    preference = jnp.full((spec.num_objectives,), 1.0 / spec.num_objectives, jnp.float32)
    consensus_cfg = dataclasses.replace(cfg, lambda_mode="consensus")
    consensus = gtmoac.metropolis_weights(spec.graph)

    def pareto_central(grads: jax.Array, lam: jax.Array) -> Any:
        return gtmoac.pareto_weights(grads, lam, cfg, None, preference)

    def pareto_consensus(grads: jax.Array, lam: jax.Array) -> Any:
        return gtmoac.pareto_weights(grads, lam, consensus_cfg, consensus, preference)

    central_s = _time_in_program(pareto_central, grads, state.lam, settings)
    consensus_s = _time_in_program(pareto_consensus, grads, state.lam, settings)
    consensus_iteration_s = iteration_s - central_s + consensus_s
    out: dict[str, Any] = {
        "pareto_central_s": central_s,
        "pareto_central_share": central_s / iteration_s,
        "pareto_consensus_s": consensus_s,
        "consensus_rounds": consensus_cfg.consensus_rounds,
        "pareto_consensus_share": consensus_s / consensus_iteration_s,
        # One call of each, jitted alone (dispatch and thread wake-up included).
        "pareto_central_call_s": _time_jitted(pareto_central, (grads, state.lam), settings),
        "pareto_consensus_call_s": _time_jitted(pareto_consensus, (grads, state.lam), settings),
    }
    if settings.stages:
        out["stages_s"] = {
            "rollout_and_truncated_rewards": _time_jitted(sample, (state.theta, key), settings),
            "batch_indices": _time_jitted(indices, (states, actions), settings),
            "critic_fit": _time_jitted(critic, (state.critic, states, actions, rbar, idx),
                                       settings),
            "actor_gradients": _time_jitted(actor, (state.theta, weights, states, actions, idx),
                                            settings),
            "pareto_weights": out["pareto_central_call_s"],
        }
    return out


def moac_iteration(env: Any, settings: Settings, seed: int = 0) -> dict[str, Any]:
    """Iterations of the centralized MOAC baseline with B = 8 (its other settings default)."""
    import jax

    from netmorl.algos import moac

    cfg = dataclasses.replace(moac.PRESETS["default"], batch_size=BATCH_SIZE)
    key = jax.random.key(seed)
    state = moac.init(key, env, cfg)
    update = _make_update(moac, env, cfg)
    iteration = 0

    def one_iteration() -> None:
        nonlocal state, iteration
        state, _ = update(state, jax.random.fold_in(key, iteration))
        jax.block_until_ready(state)
        iteration += 1

    with compile_clock() as compiles:
        one_iteration()
    out = _summary(time_calls(one_iteration, settings), BATCH_SIZE * env.spec.horizon * env.spec.n)
    return {"iteration_s": out["seconds"], "agent_steps_per_s": out["per_s"],
            "compile_s": sum(compiles)}


def vmap_seeds(
    env: Any, settings: Settings, single_seed_agent_steps_per_s: float | None, seed: int = 0
) -> dict[str, Any]:
    """``settings.vmap_seeds`` seeds trained at once by ``gtmoac.make_train_seeds`` (vmap on
    one device; split over the devices by pmap when JAX has several, e.g. one per core with
    ``--xla_force_host_platform_device_count``): agent-steps per second of all seeds
    together, and the speed-up over one seed's training throughput
    (``single_seed_agent_steps_per_s``, from :func:`train_throughput`)."""
    import jax

    from netmorl.algos import gtmoac

    cfg = gtmoac_config()
    iterations, seeds = settings.vmap_iterations, settings.vmap_seeds
    train = gtmoac.make_train_seeds(env, cfg, iterations, seeds)
    keys = jax.random.split(jax.random.key(seed), seeds)
    work = seeds * BATCH_SIZE * env.spec.horizon * env.spec.n * iterations
    started = time.perf_counter()
    with compile_clock() as compiles:
        jax.block_until_ready(train(keys))
    first_s = time.perf_counter() - started
    samples = time_calls(lambda: jax.block_until_ready(train(keys)), settings)
    seconds = statistics.median(samples)
    out = {
        "seeds": seeds,
        "iterations": iterations,
        "devices": jax.local_device_count(),
        "compile_s": sum(compiles),
        "first_call_s": first_s,
        "seconds": seconds,
        "agent_steps_per_s": work / seconds,
        "speedup_vs_one_seed": None,
    }
    if single_seed_agent_steps_per_s:
        out["speedup_vs_one_seed"] = out["agent_steps_per_s"] / single_seed_agent_steps_per_s
    return out


def seeds_across_cores(n: int, settings: Settings) -> dict[str, Any]:
    """:func:`vmap_seeds` with one JAX host device per core (a fresh process: the XLA flag
    must be set before JAX starts); its speed-up is against one seed on one device, as
    measured in the main worker."""
    from netmorl.envs import RobotPaths

    env = RobotPaths(network=robot_network(n))
    return vmap_seeds(env, settings, None)


def device_counts(devices: int) -> list[int]:
    """The device counts measured up to ``devices``: 1, 2, 4, … below it, and itself."""
    counts = [1]
    while counts[-1] * 2 < devices:
        counts.append(counts[-1] * 2)
    return sorted({*counts, devices})


def split_throughput(n: int, devices: int, settings: Settings, seed: int = 0) -> dict[str, Any]:
    """Whole GT-MOAC iterations at n with the agents split over ``devices`` devices, as
    ``netmorl train --devices`` runs them (:func:`netmorl.algos.sharding.compile_sharded`,
    one compiled iteration with buffer donation; on 1 device the plain runner)."""
    import jax

    from netmorl.algos import gtmoac, sharding
    from netmorl.envs import RobotPaths

    env, cfg = RobotPaths(network=robot_network(n)), gtmoac_config()
    compiled = sharding.compile_sharded(gtmoac.ALGORITHM, env, cfg, devices)
    key = jax.random.key(seed)
    state = compiled.own(compiled.init(key))
    iteration = 0

    def one_iteration() -> None:
        nonlocal state, iteration
        state, _ = compiled.step(state, jax.random.fold_in(key, iteration), donate=True)
        jax.block_until_ready(state)
        iteration += 1

    started = time.perf_counter()
    one_iteration()
    first_s = time.perf_counter() - started
    out = _summary(time_calls(one_iteration, settings), BATCH_SIZE * env.spec.horizon * n)
    return {"devices": devices, "agents": n, "train_agent_steps_per_s": out["per_s"],
            "iteration_s": out["seconds"], "first_call_s": first_s,
            "device_kind": jax.devices()[0].device_kind, "load_average": os.getloadavg()[0]}


def _device_peak_mb() -> float | None:
    """Peak accelerator memory in MiB where the backend reports it (GPUs), else None."""
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**20


def run_size(n: int, settings: Settings) -> dict[str, Any]:
    """Every measurement at one n (run it in a fresh process: ``peak_rss_mb`` is the
    process's peak). A measurement that fails leaves None and its error in ``errors``."""
    import netmorl
    from benchmarks.reference_loop import time_loop
    from netmorl.envs import RobotPaths

    errors: dict[str, str] = {}

    def attempt(name: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except Exception as exc:  # a benchmark reports what broke and goes on
            errors[name] = f"{type(exc).__name__}: {exc}"
            _log(f"  n={n}: {name} failed: {errors[name]}")
            return None

    network = robot_network(n)
    started = time.perf_counter()
    env = RobotPaths(network=network)
    build_s = time.perf_counter() - started
    out: dict[str, Any] = {"n": n, "network": network, "horizon": env.spec.horizon,
                           "batch_size": BATCH_SIZE, "env_build_s": build_s,
                           "load_average_start": os.getloadavg()[0]}

    _log(f"  n={n}: GT-MOAC training")
    trained = attempt("train", lambda: train_throughput(env, settings))
    train, state = trained if trained is not None else (None, None)
    out["peak_rss_mb"] = peak_rss_mb()
    out["train_agent_steps_per_s"] = None if train is None else train["agent_steps_per_s"]
    out["iteration_s"] = None if train is None else train["iteration_s"]
    out["compile_s"] = None if train is None else train["compile_s"]
    out["train"] = train
    if train is not None:
        _log(f"  n={n}: Pareto step and stages")
        out["pareto"] = attempt(
            "pareto", lambda: iteration_stages(env, state, train["iteration_s"], settings)
        )
    _log(f"  n={n}: env step and Python loop")
    env_numbers = attempt("env", lambda: env_throughput(env, settings))
    out["env_agent_steps_per_s"] = None if env_numbers is None else env_numbers["agent_steps_per_s"]
    out["env"] = env_numbers
    loop = attempt("loop", lambda: time_loop(env, BATCH_SIZE, settings.loop_budget_s))
    out["loop_agent_steps_per_s"] = None if loop is None else loop.agent_steps_per_s
    out["loop_agent_steps_timed"] = None if loop is None else loop.agent_steps
    out["env_vs_loop"] = _ratio(out["env_agent_steps_per_s"], out["loop_agent_steps_per_s"])
    out["train_vs_loop"] = _ratio(out["train_agent_steps_per_s"], out["loop_agent_steps_per_s"])
    out["moac_iteration_s"] = None
    if n <= settings.moac_max_agents:
        _log(f"  n={n}: MOAC")
        out["moac"] = attempt("moac", lambda: moac_iteration(env, settings))
        out["moac_iteration_s"] = None if out["moac"] is None else out["moac"]["iteration_s"]
    if n <= settings.vmap_max_agents and settings.vmap_seeds > 1:
        _log(f"  n={n}: {settings.vmap_seeds} seeds with vmap")
        out["vmap"] = attempt(
            "vmap", lambda: vmap_seeds(env, settings, out["train_agent_steps_per_s"])
        )
    if settings.ring:
        _log(f"  n={n}: ring graph (epidemic-v0)")
        ring = netmorl.make("epidemic-v0", n=n, topology="ring")
        ring_env = attempt("ring_env", lambda: env_throughput(ring, settings))
        ring_train = attempt("ring_train", lambda: train_throughput(ring, settings)[0])
        out["ring"] = {
            "env_agent_steps_per_s": None if ring_env is None else ring_env["agent_steps_per_s"],
            "train_agent_steps_per_s": (None if ring_train is None
                                        else ring_train["agent_steps_per_s"]),
            "iteration_s": None if ring_train is None else ring_train["iteration_s"],
            "compile_s": None if ring_train is None else ring_train["compile_s"],
            "horizon": ring.spec.horizon,
        }
    out["peak_rss_total_mb"] = peak_rss_mb()
    out["device_peak_mb"] = _device_peak_mb()
    out["load_average_end"] = os.getloadavg()[0]
    out["errors"] = errors
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)
