"""The shell around an algorithm's pure ``update``: compile once, iterate in chunks, evaluate.

Any :class:`~netmorl.algos.registry.Algorithm` trains here, one way:

* :class:`Compiled` is the algorithm bound to one environment and config, with its compiled
  programs. Whoever runs the algorithm creates it and keeps it (a run holds one; a sweep hands
  one to every seed of a configuration); nothing is cached anywhere else.
* :func:`iterate` runs ``count`` iterations as one ``lax`` loop, metrics stacked as arrays.
  :func:`train_loop` (what ``netmorl train`` runs) calls it for the chunks between exact
  evaluations and checkpoints, and evaluates exactly between chunks; :func:`make_train` is the
  same loop over a whole run, a pure ``train(key)`` to ``vmap`` over seeds.

The key of iteration ``t`` is ``fold_in(loop_key, t)`` with ``init_key, loop_key =
split(key)``, so a run resumed at iteration ``t`` from its checkpoint continues with exactly
the numbers an uninterrupted run would have produced, whatever the chunks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.algos.registry import Algorithm, Update, check_int
from netmorl.envs.base import NetworkedEnv

__all__ = [
    "Compiled",
    "chunk_ends",
    "compile_first",
    "compile_update",
    "compiler_options",
    "entry_points",
    "exact_metrics",
    "iterate",
    "make_train",
    "make_train_seeds",
    "release_freed_heap",
    "to_row",
    "train",
    "train_loop",
]

Metrics = dict[str, Any]
#: ``callback(rows, state)`` after each chunk: the rows it added (the θ_0 row first, on the
#: first call of a run from the start) and the state after its last row.
Callback = Callable[[list[dict[str, Any]], Any], None]


# ---- compiling -------------------------------------------------------------------------------
#: Up to this many agent-steps per iteration (n · H · B), the runner's programs are compiled
#: by XLA:CPU with its LLVM-IR fusion emitters instead of its default MLIR ones
#: (``xla_cpu_use_fusion_emitters=False``): on a small problem the compile is most of a short
#: run. ``3-3-2``'s ``train`` chunk takes 1.65 s instead of 2.30 s to its first result and
#: runs its later chunks 8 % slower, with the same numbers; at n = 10^3 and 10^4 (above the
#: threshold) iterations would run 31 % and 12 % slower (``python -m benchmarks.emitters``,
#: benchmarks/README.md "Start-up").
SMALL_PROGRAM_AGENT_STEPS = 2**16


def compiler_options(env: NetworkedEnv, cfg: Any) -> dict[str, Any] | None:
    """XLA options for the compiled programs of ``cfg`` on ``env``: the older fusion
    emitters on a CPU at up to :data:`SMALL_PROGRAM_AGENT_STEPS` agent-steps per iteration
    (``batch_size`` episodes of the config, 1 if it has none), else None (XLA's defaults);
    None also for a config whose ``fusion_emitters`` is ``"mlir"`` (neural GT-MOAC's)."""
    if jax.default_backend() != "cpu" or getattr(cfg, "fusion_emitters", "auto") == "mlir":
        return None
    batch = getattr(cfg, "batch_size", 1)
    # An environment with continuous states has no tabular spec, only its observed one.
    spec = env.spec if isinstance(env, NetworkedEnv) else env.observed_spec
    steps = spec.n * spec.horizon * (batch if isinstance(batch, int) else 1)
    if steps > SMALL_PROGRAM_AGENT_STEPS:
        return None
    return {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        return libc.malloc_trim  # type: ignore[no-any-return]
    except (OSError, AttributeError, TypeError):  # not glibc (macOS, musl): nothing to trim
        return None


def release_freed_heap() -> bool:
    """Give the C heap's free pages back to the operating system (glibc ``malloc_trim(0)``).

    XLA's compiler allocates and frees hundreds of MB in small blocks; glibc keeps the freed
    pages mapped, so they stay in the process's resident memory beside the buffers of every
    later run (at 10^5 agents, about 300 MB of a GT-MOAC update's compile: ``benchmarks/
    README.md``). Returns False where the C library has no ``malloc_trim``.
    """
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


def compile_first(jitted: Callable[..., Any]) -> Callable[..., Any]:
    """``jitted`` (a ``jax.jit`` function) that, on its first call, compiles ahead of running
    and then releases the compiler's freed heap (:func:`release_freed_heap`), so that the
    compiler's garbage and the first run's buffers are never resident together. Later calls
    go straight to ``jitted`` (its cache holds the compiled program)."""
    compiled = False

    def call(*args: Any) -> Any:
        nonlocal compiled
        if not compiled:
            jitted.lower(*args).compile()  # type: ignore[attr-defined]
            release_freed_heap()
            compiled = True
        return jitted(*args)

    return call


def iterate(
    update: Update, tables: Any, state: Any, loop_key: jax.Array, start: Any, count: Any,
    length: int,
) -> tuple[Any, Metrics]:
    """Iterations ``start … start + count − 1`` of ``update`` as one ``lax.fori_loop``,
    iteration t with the key ``fold_in(loop_key, t)``.

    Args:
        update: the algorithm's :class:`~netmorl.algos.registry.Update` (its ``apply``).
        tables: the tables ``apply`` reads (``update.tables``, or the traced argument that
            carries them).
        state: the state before iteration ``start``.
        loop_key: the run's loop key.
        start: the first iteration (an int, or a traced int32).
        count: iterations to run, ``≤ length`` (a traced count lets one compiled program run
            chunks of every size up to ``length``; a Python int makes the loop a scan).
        length: the leading size of the metrics arrays.

    Returns:
        ``(state, metrics)``, each metric ``[length, ...]`` with rows ``0 … count − 1`` filled.
    """

    def body(i: jax.Array, carry: tuple[Any, Metrics]) -> tuple[Any, Metrics]:
        current, history = carry
        current, metrics = update.apply(tables, current, jax.random.fold_in(loop_key, start + i))
        return current, jax.tree_util.tree_map(lambda h, m: h.at[i].set(m), history, metrics)

    _, shapes = jax.eval_shape(update.apply, tables, state, loop_key)
    history = jax.tree_util.tree_map(lambda s: jnp.zeros((length, *s.shape), s.dtype), shapes)
    return jax.lax.fori_loop(0, count, body, (state, history))  # type: ignore[no-any-return]


class Compiled:
    """An algorithm bound to one environment and config, with its compiled programs.

    Each program (:meth:`step`, :meth:`chunk` of a given length) is compiled on its first
    call, ahead of running it (:func:`compile_first`), and kept by this object: create one
    per (environment, config) and reuse it for every run of that pair; dropping it drops its
    compiled code. The tables of :attr:`update` are arguments of the programs, not
    constants in them.

    Attributes:
        algorithm, env, cfg: what it was built for.
        update: ``algorithm.bind(env, cfg)``.
        constants: ``update.constants`` as plain Python numbers, added to every metrics row.
        exact: the exact evaluator of ``env`` (None where it has none), built on first use
            and kept for every run of this object.
    """

    def __init__(self, algorithm: Algorithm, env: NetworkedEnv, cfg: Any) -> None:
        self.algorithm = algorithm
        self.env = env
        self.cfg = cfg
        self.update = algorithm.bind(env, cfg)
        self.constants = to_row(dict(self.update.constants))
        self._programs: dict[tuple[str, int], Callable[..., Any]] = {}
        self._options = compiler_options(env, cfg)
        self._exact: tuple[Any] | None = None

    @property
    def exact(self) -> Any:
        """The exact evaluator of ``env`` (``netmorl.exact.Evaluator``), or None."""
        if self._exact is None:
            from netmorl import exact

            self._exact = (exact.optional_evaluator(self.env),)
        return self._exact[0]

    def init(self, key: jax.Array) -> Any:
        """The algorithm's initial state, ``init(key, env, cfg)``."""
        return self.algorithm.init(key, self.env, self.cfg)

    def theta(self, state: Any) -> Any:
        """The ``[n, S, A]`` policy logits of ``state`` (:meth:`Algorithm.theta`)."""
        return self.algorithm.theta(state, self.env)

    def own(self, state: Any) -> Any:
        """A copy of ``state`` for the programs to consume (they donate their input state)."""
        if not self.algorithm.traceable:
            return state
        return jax.tree_util.tree_map(jnp.array, state)

    def step(self, state: Any, key: jax.Array, *, donate: bool = False) -> tuple[Any, Metrics]:
        """One iteration, compiled, with :attr:`constants` among the metrics. With ``donate``
        the input state's buffers are reused for the output (XLA buffer donation): the state
        passed in must not be used again."""
        if self.algorithm.traceable:
            name = "step_donated" if donate else "step"
            if (name, 0) not in self._programs:
                self._programs[name, 0] = compile_first(
                    jax.jit(self.update.apply, donate_argnums=(1,) if donate else (),
                            compiler_options=self._options))
            state, metrics = self._programs[name, 0](self.update.tables, state, key)
        else:
            state, metrics = self.update(state, key)
        return state, {**metrics, **self.constants}

    def chunk(
        self, state: Any, loop_key: jax.Array, start: int, count: int, length: int
    ) -> tuple[Any, Metrics]:
        """Iterations ``start … start + count − 1`` (:func:`iterate`, compiled once per
        ``length ≥ count``), consuming ``state``. Returns the state and the metrics as NumPy
        arrays ``[count, ...]`` (without :attr:`constants`)."""
        if not 0 < count <= length:
            raise ValueError(f"a chunk of {count} iterations does not fit length {length}")
        if not self.algorithm.traceable:  # host code: iteration by iteration
            rows = []
            for t in range(start, start + count):
                state, metrics = self.update(state, jax.random.fold_in(loop_key, t))
                rows.append(metrics)
            return state, {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}
        if ("chunk", length) not in self._programs:
            program = functools.partial(iterate, self.update, length=length)
            self._programs["chunk", length] = compile_first(
                jax.jit(program, donate_argnums=(1,), compiler_options=self._options))
        state, history = self._programs["chunk", length](
            self.update.tables, state, loop_key, jnp.int32(start), jnp.int32(count))
        return state, {k: np.asarray(v)[:count] for k, v in jax.device_get(history).items()}


def compile_update(
    algorithm: Algorithm, env: NetworkedEnv, cfg: Any, *, donate: bool = False
) -> Callable[[Any, jax.Array], tuple[Any, Metrics]]:
    """The compiled iteration ``update(state, key) -> (state, metrics)`` of ``algorithm`` on
    ``env`` (:meth:`Compiled.step`; it lives as long as the function returned)."""
    return functools.partial(Compiled(algorithm, env, cfg).step, donate=donate)


# ---- rows ------------------------------------------------------------------------------------
def to_row(metrics: dict[str, Any]) -> dict[str, Any]:
    """Device metrics → plain Python (floats, ints, lists) for CSV/JSON."""
    row: dict[str, Any] = {}
    for name, value in jax.device_get(metrics).items():
        arr = np.asarray(value)
        if arr.ndim == 0:
            row[name] = arr.item()
        else:
            row[name] = arr.tolist()
    return row


def exact_metrics(evaluator: Any, theta: Any) -> dict[str, Any]:
    """Exact J and Pareto-stationarity at θ from ``evaluator`` (a ``netmorl.exact.Evaluator``,
    e.g. :attr:`Compiled.exact`), or ``{}`` when it is None (no exact evaluator)."""
    if evaluator is None:
        return {}
    result = evaluator.evaluate(np.asarray(theta, dtype=np.float64))
    return {
        "J_exact": result.objectives.tolist(),
        "ps_exact": float(result.pareto_stationarity),
        "lambda_exact": np.asarray(result.weights).tolist(),
    }


def chunk_ends(start: int, iterations: int, every: Sequence[int]) -> list[int]:
    """Where the chunks from ``start`` to ``iterations`` end: at every multiple of each
    non-zero period in ``every`` and at ``iterations``, ascending."""
    ends = {iterations}
    for period in every:
        if period > 0:
            ends.update(range((start // period + 1) * period, iterations, period))
    return sorted(e for e in ends if e > start)


# ---- training --------------------------------------------------------------------------------
def train_loop(
    compiled: Compiled,
    state: Any,
    loop_key: jax.Array,
    iterations: int,
    *,
    evaluate_on: NetworkedEnv | None = None,
    evaluator: Any = None,
    start_iteration: int = 0,
    eval_every: int = 0,
    stop_every: int = 0,
    callback: Callback | None = None,
) -> tuple[Any, list[dict[str, Any]]]:
    """Run iterations ``start_iteration … iterations − 1`` in chunks (:meth:`Compiled.chunk`).

    A chunk ends where an exact evaluation is due, every ``stop_every`` iterations and at
    the end; between chunks nothing but the evaluation runs on the host.

    Args:
        compiled: the algorithm on its environment.
        state: the state before ``start_iteration`` (copied, not consumed).
        loop_key: the run's loop key; iteration t uses ``fold_in(loop_key, t)``.
        iterations: total iterations of the run (the loop stops at this index).
        evaluate_on: the environment of the exact evaluations (default: ``compiled.env``).
        evaluator: the exact evaluator of ``evaluate_on`` where the caller holds one (else
            :attr:`Compiled.exact`, or one built for this call for another environment).
        start_iteration: first iteration to run (a resumed run starts past 0).
        eval_every: compute exact J and PS every this many iterations (and at the first and
            the last); 0 evaluates only at the end.
        stop_every: also end a chunk every this many iterations (a checkpoint's period).
        callback: ``callback(rows, state)`` after each chunk (:data:`Callback`). The next
            chunk reuses ``state``'s buffers (donation): copy what must outlive the call.

    Returns:
        ``(final_state, rows)`` with one dict per iteration run: ``iteration``, the
        algorithm's metrics and constants, ``J_exact`` / ``ps_exact`` / ``lambda_exact`` on
        evaluated iterations, and ``wall_time_s`` (the iteration's share of its chunk's
        seconds, plus the exact evaluation's on an evaluated row); a run from the start
        begins with the θ_0 row (``iteration`` −1, exact values only).
    """
    check_int("iterations", iterations, minimum=0)
    if evaluator is None and (evaluate_on is None or evaluate_on is compiled.env):
        evaluator = compiled.exact
    elif evaluator is None:
        from netmorl import exact

        evaluator = exact.optional_evaluator(evaluate_on)
    def evaluate(current: Any) -> dict[str, Any]:
        # Without an exact evaluator there is no table to read (a network's policy over
        # continuous states has none).
        return {} if evaluator is None else exact_metrics(evaluator, compiled.theta(current))

    added: list[dict[str, Any]] = []
    if start_iteration == 0 and iterations > 0:
        # The θ_0 evaluation that every plot of "improvement from the start" needs.
        added.append({"iteration": -1, "wall_time_s": 0.0, **evaluate(state)})
    ends = chunk_ends(start_iteration, iterations, (eval_every, stop_every))
    length = max((b - a for a, b in zip([start_iteration, *ends], ends, strict=False)),
                 default=0)
    state = compiled.own(state)
    rows: list[dict[str, Any]] = []
    begin = start_iteration
    for end in ends:
        started = time.perf_counter()
        state, history = compiled.chunk(state, loop_key, begin, end - begin, length)
        chunk = [
            {"iteration": t, **to_row({k: v[t - begin] for k, v in history.items()}),
             **compiled.constants}
            for t in range(begin, end)
        ]
        share = (time.perf_counter() - started) / len(chunk)
        evaluated = time.perf_counter()
        if end == iterations or (eval_every > 0 and end % eval_every == 0):
            chunk[-1].update(evaluate(state))
        for row in chunk:
            row["wall_time_s"] = share
        chunk[-1]["wall_time_s"] += time.perf_counter() - evaluated
        added.extend(chunk)
        rows.extend(added)
        if callback is not None:
            callback(added, state)
        added = []
        begin = end
    return state, rows


def train(
    algorithm: Algorithm,
    key: jax.Array,
    env: NetworkedEnv,
    cfg: Any,
    iterations: int,
    *,
    eval_every: int = 0,
    callback: Callback | None = None,
    state: Any = None,
    start_iteration: int = 0,
) -> tuple[Any, list[dict[str, Any]]]:
    """Run ``algorithm`` for ``iterations`` iterations (:func:`train_loop`).

    Args:
        algorithm: what to train.
        key: the run's key; ``split(key)`` gives the init key and the loop key, and
            iteration t uses ``fold_in(loop_key, t)`` (same key, same numbers).
        env, cfg: environment and hyper-parameters.
        iterations: total iterations.
        eval_every: exact J and PS every this many iterations (0: only at the end).
        callback: ``callback(rows, state)`` after each chunk (:func:`train_loop`).
        state, start_iteration: resume from a saved state after ``start_iteration`` (the
            state is copied, not consumed).

    Returns:
        ``(final_state, rows)``, one metrics row per iteration (plus the θ_0 row).
    """
    compiled = Compiled(algorithm, env, cfg)
    init_key, loop_key = jax.random.split(key)
    if state is None:
        state = compiled.init(init_key)
    return train_loop(compiled, state, loop_key, iterations, start_iteration=start_iteration,
                      eval_every=eval_every, callback=callback)


def make_train(
    algorithm: Algorithm, env: NetworkedEnv, cfg: Any, iterations: int
) -> Callable[[jax.Array], tuple[Any, Metrics]]:
    """A pure ``train(key) -> (state, metrics)`` of ``iterations`` iterations: :func:`iterate`
    over the whole run (a ``lax.scan``), with the keys of :func:`train`, so both give the same
    parameters (to float rounding where :func:`compiler_options` compiles :func:`train`'s
    programs with other emitters than the caller's ``jax.jit``; bit for bit on the robot-paths
    networks of the paper's study). Metrics are stacked over iterations (``[iterations, ...]``,
    without the constants). Seeds vmap: ``jax.vmap(make_train(...))(keys)``.
    """
    check_int("iterations", iterations, minimum=0)
    if not algorithm.traceable:
        raise ValueError(f"{algorithm.title} runs host code: it has no traceable train")
    update = algorithm.bind(env, cfg)

    def run(key: jax.Array) -> tuple[Any, Metrics]:
        init_key, loop_key = jax.random.split(key)
        state = algorithm.init(init_key, env, cfg)
        return iterate(update, update.tables, state, loop_key, 0, iterations, iterations)

    return run


def make_train_seeds(
    algorithm: Algorithm, env: NetworkedEnv, cfg: Any, iterations: int, seeds: int
) -> Callable[[jax.Array], tuple[Any, Metrics]]:
    """Several seeds in one program: ``train(keys [seeds]) -> (states, metrics)`` stacked
    over seeds (``[seeds, ...]``), :func:`make_train` vmapped over the keys and, when the
    number of local devices divides ``seeds``, split across them by ``jax.jit`` with the seed
    axis sharded over a one-axis mesh of the devices. Compiled once.

    On a CPU, JAX has one device unless told otherwise; with
    ``XLA_FLAGS=--xla_force_host_platform_device_count=C`` (set before JAX starts) it has C,
    each running on its own thread, so the seeds train on all cores at once instead of one
    (``benchmarks/README.md`` has the measured speed-up). Seed k gets the numbers of
    ``make_train(algorithm, env, cfg, iterations)(keys[k])`` whatever the split.
    """
    check_int("seeds", seeds, minimum=1)
    run = jax.vmap(make_train(algorithm, env, cfg, iterations))
    devices = jax.local_devices()
    if len(devices) == 1 or seeds % len(devices):
        return jax.jit(run)  # type: ignore[no-any-return]
    mesh = jax.sharding.Mesh(np.array(devices), ("seeds",))
    by_seed = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seeds"))
    split_run = jax.jit(run, in_shardings=by_seed, out_shardings=by_seed)

    def train_seeds(keys: jax.Array) -> tuple[Any, Metrics]:
        if keys.shape[0] != seeds:
            raise ValueError(f"expected {seeds} keys, got {keys.shape[0]}")
        return split_run(jax.device_put(keys, by_seed))  # type: ignore[no-any-return]

    return train_seeds


class EntryPoints(NamedTuple):
    """The runner's functions bound to one algorithm (:func:`entry_points`)."""

    preset: Callable[..., Any]
    make_update: Callable[..., Any]
    train: Callable[..., Any]
    make_train: Callable[..., Any]
    make_train_seeds: Callable[..., Any]


def entry_points(algorithm: Algorithm) -> EntryPoints:
    """``algorithm.preset`` and :func:`compile_update`, :func:`train`, :func:`make_train`,
    :func:`make_train_seeds` with ``algorithm`` bound: what an algorithm's module offers its
    users, e.g. ``gtmoac.train(key, env, cfg, iterations)``."""
    return EntryPoints(
        preset=algorithm.preset,
        make_update=functools.partial(compile_update, algorithm),
        train=functools.partial(train, algorithm),
        make_train=functools.partial(make_train, algorithm),
        make_train_seeds=functools.partial(make_train_seeds, algorithm),
    )
