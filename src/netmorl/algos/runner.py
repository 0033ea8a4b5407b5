"""The thin shell around an algorithm's pure ``update``: iterate, evaluate exactly, time.

Every algorithm (``gtmoac``, ``moac``, ``central``) exposes::

    init(key, env, cfg) -> State                      # State: NamedTuple, State.theta [n, S, A]
    make_update(env, cfg) -> update                   # jitted, pure
    update(state, key) -> (state, metrics)            # metrics: dict of arrays

and :func:`train_loop` drives it. The key of iteration ``t`` is ``fold_in(key, t)``, so a run
resumed at iteration ``t`` from its checkpoint continues with exactly the numbers an
uninterrupted run would have produced.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.envs.base import NetworkedEnv

__all__ = [
    "compile_first",
    "exact_metrics",
    "release_freed_heap",
    "scan_train",
    "to_row",
    "train_from_key",
    "train_loop",
]

Update = Callable[[Any, jax.Array], tuple[Any, dict[str, jax.Array]]]
Callback = Callable[[int, dict[str, Any], Any], None]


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


def exact_metrics(env: NetworkedEnv, theta: Any) -> dict[str, Any]:
    """Exact J and Pareto-stationarity at θ, or ``{}`` when ``env`` has no exact evaluator."""
    from netmorl import exact

    if not exact.supports(env):
        return {}
    theta_np = np.asarray(theta, dtype=np.float64)
    ps, lam = exact.pareto_stationarity(env, theta_np, return_weights=True)
    return {
        "J_exact": exact.objectives(env, theta_np).tolist(),
        "ps_exact": float(ps),
        "lambda_exact": np.asarray(lam).tolist(),
    }


def train_loop(
    update: Update,
    state: Any,
    key: jax.Array,
    iterations: int,
    env: NetworkedEnv,
    *,
    start_iteration: int = 0,
    eval_every: int = 0,
    callback: Callback | None = None,
) -> tuple[Any, list[dict[str, Any]]]:
    """Run ``iterations`` updates from ``start_iteration``.

    Args:
        update: the algorithm's jitted ``update(state, key) -> (state, metrics)``.
        state: the algorithm state (``state.theta`` is the policy).
        key: the run's base key; iteration t uses ``fold_in(key, t)``.
        iterations: total iterations of the run (the loop stops at this index).
        env: the environment, for exact evaluation.
        start_iteration: first iteration to run (a resumed run starts past 0).
        eval_every: compute exact J and PS every this many iterations (and at the first and
            the last); 0 evaluates only at the end.
        callback: called as ``callback(iteration, row, state)`` after each iteration.

    Returns:
        ``(final_state, rows)`` with one dict per iteration run: ``iteration``,
        ``wall_time_s`` (seconds of this iteration, including exact evaluation), the
        algorithm's metrics, and ``J_exact`` / ``ps_exact`` on evaluated iterations.
    """
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    rows: list[dict[str, Any]] = []
    if start_iteration == 0 and iterations > 0:
        # The θ_0 evaluation that every plot of "improvement from the start" needs.
        rows.append({"iteration": -1, "wall_time_s": 0.0, **exact_metrics(env, state.theta)})
    for it in range(start_iteration, iterations):
        started = time.perf_counter()
        state, metrics = update(state, jax.random.fold_in(key, it))
        row = {"iteration": it, **to_row(metrics)}
        last = it == iterations - 1
        if last or (eval_every > 0 and (it + 1) % eval_every == 0):
            row.update(exact_metrics(env, state.theta))
        row["wall_time_s"] = time.perf_counter() - started
        rows.append(row)
        if callback is not None:
            callback(it, row, state)
    return state, rows


def train_from_key(
    key: jax.Array,
    init_state: Callable[[jax.Array], Any],
    update: Update,
    env: NetworkedEnv,
    iterations: int,
    *,
    state: Any = None,
    copy_state: bool = False,
    start_iteration: int = 0,
    eval_every: int = 0,
    callback: Callback | None = None,
) -> tuple[Any, list[dict[str, Any]]]:
    """The algorithms' common ``train``: ``split(key)`` gives the init key and the loop key;
    the run starts from ``init_state(init_key)`` or, when resuming, from ``state`` (copied
    first with ``copy_state``, for an ``update`` that donates its input), then
    :func:`train_loop`."""
    init_key, run_key = jax.random.split(key)
    if state is None:
        state = init_state(init_key)
    elif copy_state:  # the loop donates its state to each update: keep the caller's arrays
        state = jax.tree_util.tree_map(jnp.array, state)
    return train_loop(update, state, run_key, iterations, env, start_iteration=start_iteration,
                      eval_every=eval_every, callback=callback)


def scan_train(
    init_state: Callable[[jax.Array], Any], step: Update, iterations: int
) -> Callable[[jax.Array], tuple[Any, dict[str, jax.Array]]]:
    """A pure ``train(key) -> (state, metrics)`` by ``lax.scan`` with the keys of
    :func:`train_from_key` (iteration t uses ``fold_in(loop_key, t)``), metrics stacked over
    iterations."""
    def run(key: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
        init_key, run_key = jax.random.split(key)

        def body(carry: Any, it: jax.Array) -> tuple[Any, dict[str, jax.Array]]:
            return step(carry, jax.random.fold_in(run_key, it))

        return jax.lax.scan(body, init_state(init_key), jnp.arange(iterations))

    return run
