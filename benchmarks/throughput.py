"""Throughput and scaling of netmorl: environment steps and GT-MOAC training.

For each number of agents n, in a fresh subprocess (so that peak memory is per n):

* **robot paths** over the wide layered network ``L-L-L-L/2`` with 2 robots per start node
  (n = 2L, H = 15):
  - ``env_agent_steps_per_s``: the jitted batched step, B = 8, a ``lax.scan`` over the H
    steps with random actions drawn beforehand;
  - ``train_agent_steps_per_s``: whole GT-MOAC iterations (sampling, critic passes, actor
    gradients, Pareto weights, update) of the ``default`` preset (κ = 1, ``local``
    features, state baseline, central λ) with B = 8, M = 3; ``iteration_s`` their time;
  - ``loop_agent_steps_per_s``: the same step as a plain per-robot Python loop
    (:mod:`benchmarks.reference_loop`), timed in the same process, and the ratios;
  - ``moac_iteration_s``: one iteration of the centralized MOAC baseline, same batch;
  - the Pareto-weight step (min-norm, and the consensus variant) alone against the whole
    iteration, a per-stage breakdown of the iteration, and several seeds trained at once
    with ``vmap`` over ``gtmoac.make_train``;
  - ``compile_s`` (trace + compile of the GT-MOAC update) apart from the run time, and
    ``peak_rss_mb``, the process's peak resident memory after building the environment and
    training (``peak_rss_total_mb`` at the end of every measurement);
* **ring graph**: ``epidemic-v0`` on a ring of n agents, the same env-only and training
  throughput;
* **start-up** (:mod:`benchmarks.startup`, once, before the sizes; skipped by ``--quick``,
  which reports its fields as null): ``startup_import_s``, ``first_iteration_s``,
  ``cached_first_iteration_s``, ``whole_command_s`` (cold and warm) and
  ``small_n_train_agent_steps_per_s`` at the top level of the JSON, from the CLI run as
  whole processes in a temporary cache folder.
* **devices** (``--devices N`` above 1, after the sizes): the largest n trained with its
  agents split over 1, 2, 4, … up to N devices (:mod:`netmorl.algos.sharding`), each in a
  fresh process; the JSON's ``devices`` lists ``{devices, agents,
  train_agent_steps_per_s, iteration_s}`` per count (null without ``--devices``).

The workers run without the persistent compilation cache (``compile_s`` is a compilation,
never a load from the cache).

Every time is the median over ``--repeats`` repeats; each repeat averages enough calls to
last ``min_time_s``. At the top level: ``scaling_exponent``, the least-squares slope of
log(iteration time) against log(n) over 10^3 ≤ n ≤ 10^5, the benchmark's targets with the
measured value beside each, and the machine.

    python benchmarks/throughput.py                                    # 10^2 .. 10^5 agents
    python benchmarks/throughput.py --agents 1000,10000 --quick --json out.json

An agent-step is one agent taking one step in one episode of the batch: an iteration of
GT-MOAC is B·H·n agent-steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_AGENTS: tuple[int, ...] = (100, 1_000, 10_000, 100_000)
#: The sizes of ``--quick`` (a few minutes on 2 cores).
QUICK_AGENTS: tuple[int, ...] = (100, 1_000)
AGENTS_HELP = "100,1000,10000,100000; 100,1000 with --quick"
QUICK_HELP = ("under 3 minutes on 2 cores: n = 100,1000 unless --agents says "
              "otherwise, fewer and shorter repeats, MOAC up to 10^4, vmap at 10^3 only, no "
              "per-stage timing, no start-up timing (its fields are null)")
BATCH_SIZE = 8
#: The range of n over which the scaling exponent is fitted.
FIT_RANGE: tuple[float, float] = (1e3, 1e5)
#: The worker prints its result on one stdout line after this marker.
RESULT_MARK = "BENCH-RESULT "
#: The benchmark's targets on the 2-core CPU.
TARGETS = {
    "train_agent_steps_per_s_at_1e4": (">=", 1e7),
    "env_agent_steps_per_s_at_1e4": (">=", 5e7),
    "scaling_exponent": ("<=", 1.1),
    "peak_rss_mb_at_1e5": ("<", 1024.0),
    "pareto_share_of_iteration": ("<", 0.01),
}

__all__ = ["DEFAULT_AGENTS", "QUICK_AGENTS", "Settings", "build_report", "fit_exponent",
           "machine_info", "main", "parse_agents", "run_benchmark", "run_size", "settings_for"]


@dataclasses.dataclass(frozen=True)
class Settings:
    """How long and how often each quantity is measured."""

    #: Repeats per measurement; the median is reported.
    repeats: int = 5
    #: Each repeat runs the measured call this long at least (several calls if quick).
    min_time_s: float = 0.5
    #: Stop repeating once a measurement has taken this long (keeping at least 2 repeats).
    max_measure_s: float = 90.0
    #: Seconds of the per-robot Python loop timed per n.
    loop_budget_s: float = 2.0
    #: Largest n at which MOAC is timed.
    moac_max_agents: int = 100_000
    #: Seeds trained at once with vmap, iterations per seed, and the largest n it runs at.
    vmap_seeds: int = 4
    vmap_iterations: int = 3
    vmap_max_agents: int = 10_000
    #: Also measure the ring-graph environment.
    ring: bool = True
    #: Time the stages of a GT-MOAC iteration one by one.
    stages: bool = True
    #: Measure the start-up of the CLI as whole processes (:mod:`benchmarks.startup`).
    startup: bool = True
    #: Also train the largest n with its agents split over 1, 2, 4, … up to this many
    #: devices (:mod:`netmorl.algos.sharding`); 1 measures no split.
    devices: int = 1

    def __post_init__(self) -> None:
        if self.repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {self.repeats}")
        if self.devices < 1:
            raise ValueError(f"devices must be >= 1, got {self.devices}")


QUICK = Settings(
    repeats=3,
    min_time_s=0.05,
    max_measure_s=15.0,
    loop_budget_s=0.3,
    moac_max_agents=10_000,
    vmap_seeds=2,
    vmap_iterations=1,
    vmap_max_agents=1_000,
    stages=False,
    startup=False,
)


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
    """:func:`netmorl.experiments.timing.compile_clock`, imported when first used (a worker
    sets its XLA flags before anything imports JAX)."""
    from netmorl.experiments.timing import compile_clock as clock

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


def robot_network(n: int) -> str:
    """The wide layered network of n robots: ``L-L-L-L/2`` with L = n / 2."""
    if n < 4 or n % 2:
        raise ValueError(f"robot paths needs an even number of agents >= 4 (2 per start), got {n}")
    half = n // 2
    return f"{half}-{half}-{half}-{max(1, half // 2)}"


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

    return gtmoac.preset("default", batch_size=BATCH_SIZE)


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
    from netmorl.algos.policy import rollout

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


def device_scaling(n: int, settings: Settings, note: Callable[[str], None]) -> list[dict[str, Any]]:
    """:func:`split_throughput` at n for every count of :func:`device_counts`, each in a
    fresh process (which inherits ``XLA_FLAGS``: on a CPU the host devices the parent has)."""
    rows = []
    for count in device_counts(settings.devices):
        note(f"  n={n}: GT-MOAC split over {count} device{'s' if count > 1 else ''}")
        rows.append(_run_worker(n, settings, note=note, devices=count))
    return rows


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


# ---- the whole run ---------------------------------------------------------------------------
def fit_exponent(ns: Sequence[float], seconds: Sequence[float | None],
                 lo: float = FIT_RANGE[0], hi: float = FIT_RANGE[1]) -> float | None:
    """Least-squares slope of ``log(seconds)`` against ``log(n)`` over ``lo ≤ n ≤ hi``
    (None with fewer than two usable points)."""
    pairs = [(math.log(n), math.log(s)) for n, s in zip(ns, seconds, strict=True)
             if s is not None and s > 0 and lo <= n <= hi]
    if len(pairs) < 2:
        return None
    mean_x = sum(x for x, _ in pairs) / len(pairs)
    mean_y = sum(y for _, y in pairs) / len(pairs)
    sxx = sum((x - mean_x) ** 2 for x, _ in pairs)
    sxy = sum((x - mean_x) * (y - mean_y) for x, y in pairs)
    return sxy / sxx


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, JAX backend and version, and the load at the time."""
    import jax

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    device = jax.devices()[0]
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "backend": jax.default_backend(),
        "device": getattr(device, "device_kind", str(device)),
        "jax_version": jax.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_average": list(os.getloadavg()),
        "git_commit": _git_commit(),
    }


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _at(results: list[dict[str, Any]], n: int, key: str) -> float | None:
    for row in results:
        if row["n"] == n:
            return row.get(key)
    return None


def evaluate_targets(results: list[dict[str, Any]], exponent: float | None) -> dict[str, Any]:
    """Each target of the benchmark with its measured value and whether it is met (None when
    the benchmark did not measure it). The Pareto share is the largest over n ≥ 10^3."""
    shares = [row["pareto"]["pareto_consensus_share"] for row in results
              if row["n"] >= 1e3 and row.get("pareto")]
    values = {
        "train_agent_steps_per_s_at_1e4": _at(results, 10_000, "train_agent_steps_per_s"),
        "env_agent_steps_per_s_at_1e4": _at(results, 10_000, "env_agent_steps_per_s"),
        "scaling_exponent": exponent,
        "peak_rss_mb_at_1e5": _at(results, 100_000, "peak_rss_mb"),
        "pareto_share_of_iteration": max(shares) if shares else None,
    }
    out = {}
    for name, (op, threshold) in TARGETS.items():
        value = values[name]
        met = None
        if value is not None:
            met = {">=": value >= threshold, "<=": value <= threshold, "<": value < threshold}[op]
        out[name] = {"value": value, "target": f"{op} {threshold:g}", "met": met}
    return out


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def parse_agents(text: str) -> list[int]:
    """``"100,1000"`` → ``[100, 1000]``; a bad size is a ``ValueError`` naming it."""
    try:
        agents = [int(float(part)) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(
            f"--agents must be comma-separated integers such as 100,1000, got {text!r}"
        ) from None
    if not agents:
        raise ValueError(f"--agents names no size: {text!r}")
    for n in agents:
        robot_network(n)
    return agents


def _parse_agents(text: str) -> list[int]:
    try:
        return parse_agents(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def settings_for(quick: bool, repeats: int | None = None, ring: bool = True,
                 devices: int = 1) -> Settings:
    """:data:`QUICK` or the full :class:`Settings`, with ``repeats``, ``ring`` and
    ``devices`` applied."""
    if repeats is not None and (isinstance(repeats, bool) or repeats < 1):
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    base = QUICK if quick else Settings()
    if repeats is not None:
        base = dataclasses.replace(base, repeats=repeats)
    return dataclasses.replace(base, ring=ring, devices=devices)


#: First and last lines of a slow-operation alarm of XLA's C++ log.
_ALARM_START = ("Constant folding an instruction is taking", "slow_operation_alarm",
                "Very slow compile?")
_ALARM_END = ("If you'd like to file a bug", "The operation took")


def drop_xla_alarms(lines: Iterable[str]) -> Iterator[str]:
    """``lines`` without XLA's slow-operation alarms ("Constant folding an instruction is
    taking > 1s", "Very slow compile?"): each is a block of lines from its first line to the
    one that says how to file a bug (or to the benchmark's next own line, which starts with
    ``"  n="``). They fire when XLA folds a large constant at compile time (at n ≥ 10^3 in
    the vmap measurement) and tell a benchmark's reader nothing."""
    in_alarm = False
    for line in lines:
        if any(mark in line for mark in _ALARM_START):
            in_alarm = not any(mark in line for mark in _ALARM_END)
            continue
        if in_alarm and not line.startswith("  n="):
            in_alarm = not any(mark in line for mark in _ALARM_END)
            continue
        in_alarm = False
        yield line


def _run_worker(n: int, settings: Settings, cores: bool = False,
                note: Callable[[str], None] = print, devices: int = 0) -> dict[str, Any]:
    """Run :func:`run_size` (or, with ``cores``, :func:`seeds_across_cores`; with
    ``devices``, :func:`split_throughput` on that many) in a fresh Python process and read
    its result; its stage lines go to ``note`` (XLA's noise dropped)."""
    import tempfile

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"  # compile_s is a compilation, not a load
    flag = "--worker"
    if cores:
        flag = "--seeds-worker"
        count = os.cpu_count() or 1
        env["XLA_FLAGS"] = " ".join(filter(None, [
            env.get("XLA_FLAGS"), f"--xla_force_host_platform_device_count={count}"]))
    if devices:
        flag = "--devices-worker"
    cmd = [sys.executable, "-m", "benchmarks.throughput", flag, str(n),
           "--settings", json.dumps(dataclasses.asdict(settings))]
    if devices:
        cmd += ["--count", str(devices)]
    with tempfile.TemporaryFile("w+") as stdout:
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=stdout,
                                stderr=subprocess.PIPE, text=True)
        assert proc.stderr is not None
        for line in drop_xla_alarms(proc.stderr):
            if line.strip():
                note(line.rstrip("\n"))
        returncode = proc.wait()
        stdout.seek(0)
        lines = stdout.read().splitlines()
    for line in reversed(lines):
        if line.startswith(RESULT_MARK):
            return json.loads(line[len(RESULT_MARK):])  # type: ignore[no-any-return]
    raise RuntimeError(f"the benchmark worker for n={n} exited with status {returncode} "
                       "without a result")


def _measure(n: int, settings: Settings, note: Callable[[str], None]) -> dict[str, Any]:
    """Every number at one n (fresh processes), seeds over the cores included."""
    import jax

    row = _run_worker(n, settings, note=note)
    cores = os.cpu_count() or 1
    if (cores > 1 and jax.default_backend() == "cpu" and n <= settings.vmap_max_agents
            and settings.vmap_seeds % cores == 0):
        note(f"  n={n}: {settings.vmap_seeds} seeds over {cores} host devices (one per core)")
        try:
            split = _run_worker(n, settings, cores=True, note=note)
            one = row.get("train_agent_steps_per_s")
            split["speedup_vs_one_seed"] = (split["agent_steps_per_s"] / one) if one else None
            row["vmap_cores"] = split
        except RuntimeError as exc:
            row.setdefault("errors", {})["vmap_cores"] = str(exc)
    return row


def build_report(results: list[dict[str, Any]], settings: Settings, agents: Sequence[int],
                 command: str, checked: int, wall_time_s: float,
                 startup: dict[str, Any] | None = None,
                 devices: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The JSON of the sizes measured so far: ``complete`` says whether every size of
    ``agents`` is in ``results``; the start-up fields of :mod:`benchmarks.startup` come from
    ``startup`` (null where it is None: not measured yet, or ``--quick``); ``devices`` is the
    list of :func:`split_throughput` rows, one per device count (null unless ``--devices``
    is above 1)."""
    from benchmarks.startup import empty_fields

    ns = [row["n"] for row in results]
    exponent = fit_exponent(ns, [row.get("iteration_s") for row in results])
    report: dict[str, Any] = {
        "command": command,
        "complete": len(results) == len(agents),
        "agents": list(agents),
        "machine": machine_info(),
        "settings": dataclasses.asdict(settings),
        "batch_size": BATCH_SIZE,
        "loop_check": {"networks": ["5-5-5-3", "20-20-20-10"], "agent_steps": checked,
                       "identical": True},
        "scaling_exponent": exponent,
        "scaling_exponent_env": fit_exponent(ns, [_inverse(r.get("env_agent_steps_per_s"), r)
                                                  for r in results]),
        "scaling_exponent_ring": fit_exponent(ns, [(r.get("ring") or {}).get("iteration_s")
                                                   for r in results]),
        "fit_range": list(FIT_RANGE),
        "wall_time_s": wall_time_s,
        **empty_fields(),
        **(startup or {}),
        "devices": devices,
        "results": results,
    }
    report["targets"] = evaluate_targets(results, exponent)
    return report


def _write_json(path: Path, report: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(path)


def describe_size(row: dict[str, Any]) -> str:
    """One line of the numbers of one n: ``n=1,000: env 3.1e+07, GT-MOAC 2.2e+06 agent-steps/s,
    iteration 0.054 s, compile 4.1 s``."""
    def num(key: str, fmt: str) -> str:
        value = row.get(key)
        return "—" if value is None else format(value, fmt)

    text = (f"n={row['n']:,}: env {num('env_agent_steps_per_s', '.2e')}, GT-MOAC "
            f"{num('train_agent_steps_per_s', '.2e')} agent-steps/s, iteration "
            f"{num('iteration_s', '.3g')} s, compile {num('compile_s', '.1f')} s")
    if row.get("errors"):
        text += f"; failed: {', '.join(row['errors'])}"
    return text


def run_benchmark(agents: Sequence[int], settings: Settings, *, json_path: Path | None = None,
                  command: str = "netmorl bench", progress: bool = True) -> dict[str, Any]:
    """Measure every n of ``agents`` in turn; after each, print its line and rewrite
    ``json_path`` with the sizes done so far (``"complete": false`` until the last), so an
    interrupted benchmark keeps what it measured. Returns the final report."""
    from benchmarks.reference_loop import check_against_jax
    from benchmarks.startup import describe as describe_startup
    from benchmarks.startup import measure as measure_startup
    from netmorl.envs import RobotPaths
    from netmorl.experiments.progress import UnitProgress

    checked = sum(check_against_jax(RobotPaths(network=net)) for net in ("5-5-5-3", "20-20-20-10"))
    _log(f"reference loop = JAX step on {checked} agent-steps (5-5-5-3, 20-20-20-10)")
    started = time.perf_counter()
    results: list[dict[str, Any]] = []
    startup: dict[str, Any] | None = None
    if settings.startup:
        _log(f"start-up: the CLI as whole processes, {settings.repeats} repeats")
        startup = measure_startup(settings.repeats, log=_log if progress else None)
        _log("start-up: " + describe_startup(startup))
    report = build_report(results, settings, agents, command, checked,
                          time.perf_counter() - started, startup)
    if json_path is not None and startup is not None:
        _write_json(json_path, report)
    bar = UnitProgress("sizes", len(agents), title="bench",
                       terminal=None if progress else False)
    with bar:
        for n in agents:
            bar.note(f"n = {n:,} ({robot_network(n)})")
            row = _measure(n, settings, bar.note if progress else (lambda text: None))
            results.append(row)
            report = build_report(results, settings, agents, command, checked,
                                  time.perf_counter() - started, startup)
            if json_path is not None:
                _write_json(json_path, report)
            bar.advance(describe_size(row) + (f"; wrote {json_path}" if json_path else ""))
    if settings.devices > 1 and agents:
        split = device_scaling(max(agents), settings, _log if progress else (lambda text: None))
        report = build_report(results, settings, agents, command, checked,
                              time.perf_counter() - started, startup, split)
        if json_path is not None:
            _write_json(json_path, report)
    return report


def format_table(report: dict[str, Any]) -> str:
    """The per-n numbers as a Markdown table."""
    def num(value: float | None, fmt: str) -> str:
        return "—" if value is None else format(value, fmt)

    lines = [
        "| n | env agent-steps/s | GT-MOAC agent-steps/s | iteration (s) | Python loop "
        "agent-steps/s | env / loop | MOAC iteration (s) | compile (s) | peak RSS (MB) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in report["results"]:
        lines.append(
            f"| {row['n']:,} | {num(row.get('env_agent_steps_per_s'), '.3g')} "
            f"| {num(row.get('train_agent_steps_per_s'), '.3g')} "
            f"| {num(row.get('iteration_s'), '.3g')} "
            f"| {num(row.get('loop_agent_steps_per_s'), '.3g')} "
            f"| {num(row.get('env_vs_loop'), '.0f')} "
            f"| {num(row.get('moac_iteration_s'), '.3g')} "
            f"| {num(row.get('compile_s'), '.1f')} | {num(row.get('peak_rss_mb'), '.0f')} |"
        )
    return "\n".join(lines)


def format_devices(rows: Sequence[dict[str, Any]]) -> str:
    """The :func:`device_scaling` rows as a Markdown table."""
    lines = ["| n | devices | device | GT-MOAC agent-steps/s | iteration (s) |",
             "|---:|---:|---|---:|---:|"]
    for row in rows:
        lines.append(f"| {row['agents']:,} | {row['devices']} | {row['device_kind']} "
                     f"| {row['train_agent_steps_per_s']:.3g} | {row['iteration_s']:.3g} |")
    return "\n".join(lines)


def print_report(report: dict[str, Any]) -> None:
    """The table and each target with its measured value, on stdout."""
    print(format_table(report))
    if report.get("devices"):
        print(format_devices(report["devices"]))
    for name, target in report["targets"].items():
        value = target["value"]
        shown = "not measured" if value is None else f"{value:.4g}"
        print(f"{name}: {shown} (target {target['target']}, met: {target['met']})")


def main(argv: Sequence[str] | None = None) -> int:
    """``python benchmarks/throughput.py``: as ``netmorl bench`` (and the workers' entry)."""
    parser = argparse.ArgumentParser(
        prog="python benchmarks/throughput.py",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    parser.add_argument("--agents", type=_parse_agents, default=None,
                        help=f"comma-separated numbers of agents (default {AGENTS_HELP})")
    parser.add_argument("--quick", action="store_true", help=QUICK_HELP)
    parser.add_argument("--json", type=Path, default=None,
                        help="write the results here, after each n")
    parser.add_argument("--repeats", type=int, default=None,
                        help="repeats per measurement, the median is reported (default 5, 3 "
                        "with --quick)")
    parser.add_argument("--no-ring", action="store_true", help="skip the ring-graph environment")
    parser.add_argument("--devices", type=int, default=1,
                        help="also train the largest n split over 1, 2, 4, ... up to this many "
                        "devices (at most those JAX sees)")
    parser.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--seeds-worker", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--settings", type=str, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--devices-worker", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker is not None:  # inside the fresh process of one n
        settings = Settings(**json.loads(args.settings)) if args.settings else Settings()
        result = run_size(args.worker, settings)
        print(RESULT_MARK + json.dumps(result), flush=True)
        return 0
    if args.seeds_worker is not None:  # one JAX device per core
        settings = Settings(**json.loads(args.settings)) if args.settings else Settings()
        print(RESULT_MARK + json.dumps(seeds_across_cores(args.seeds_worker, settings)),
              flush=True)
        return 0
    if args.devices_worker is not None:  # the agents split over --count devices
        settings = Settings(**json.loads(args.settings)) if args.settings else Settings()
        print(RESULT_MARK + json.dumps(split_throughput(args.devices_worker, args.count,
                                                        settings)), flush=True)
        return 0
    try:
        from netmorl.algos.sharding import check_devices

        check_devices(args.devices)
        settings = settings_for(args.quick, args.repeats, ring=not args.no_ring,
                                devices=args.devices)
    except ValueError as exc:
        parser.error(str(exc))
    agents = args.agents or list(QUICK_AGENTS if args.quick else DEFAULT_AGENTS)
    command = "python benchmarks/throughput.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    print_report(run_benchmark(agents, settings, json_path=args.json, command=command))
    return 0


def _inverse(per_s: float | None, row: dict[str, Any]) -> float | None:
    """Seconds of one batched env episode from its agent-steps per second."""
    if per_s is None:
        return None
    return row["horizon"] * BATCH_SIZE * row["n"] / per_s


if __name__ == "__main__":
    sys.exit(main())
