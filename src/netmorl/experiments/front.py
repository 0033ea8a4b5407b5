"""Tracing a Pareto front with GT-MOAC.

:func:`trace_front` runs GT-MOAC from several random starts θ₀ with a set of preference
vectors ``w`` (points of the simplex Δ_M, :func:`netmorl.mo.simplex_grid`) in two weighting
modes:

* ``scalarized`` — fixed-weight linear scalarization: λ = w for the whole run (the
  ``scalarized`` preset with ``preference = w``, the ``fixed`` λ mode), ascending
  ``Σ_m w_m J^m``;
* ``scaled_min_norm`` — preference-scaled min-norm weights: every objective's gradient is
  scaled by ``w_m`` before the min-norm problem, ``λ̂ = argmin_λ ‖Σ_m λ_m w_m g^m‖²``, and θ
  moves along ``Σ_m λ̂_m w_m g^m``. Such a run still stops only at Pareto-stationary points
  (0 lies in the convex hull of the ``w_m g^m`` iff it lies in that of the ``g^m``, for
  ``w > 0``), and the scaling decides which one. It is run as GT-MOAC's ``central`` mode on
  the environment with reward ``m`` multiplied by ``w_m`` (:class:`ScaledRewards`): the
  TD critic is linear in the rewards and starts at 0, so the critic, the sampled
  gradients and hence the whole run are exactly those of scaling the gradients. Note the
  direction of the emphasis: the min-norm point leans towards short vectors, so for nearly
  orthogonal gradients a *small* ``w_m`` ends up with a *large* weight (λ̂_m ∝ 1/w_m²).
  A weight of 0 would put the zero vector in the hull and stop the run, so this mode uses
  the preferences pulled into the interior, ``(1 − δ) w + δ/M`` with δ = 0.2.

Starts: θ₀ = ``init_scale`` · N(0, 1) logits, one draw per start from ``seed``; each
(start, preference, mode) is one run with its own key. Every run's final θ is evaluated
exactly where the environment has an exact evaluator (:mod:`netmorl.exact`), else by the
last sampled estimate.

Front and hypervolume: the non-dominated final points (:func:`netmorl.mo.non_dominated`,
maximisation) and their hypervolume (:func:`netmorl.mo.hypervolume`, moocore) against the
reference point ``nadir − 0.1 · range``: per objective the worst value over every final point
and every start, minus 10 % of that objective's range over the same points (1 where the range
is 0). It is stored with the result.

Files in ``out_dir``: ``front.json`` (everything), ``front.csv`` (one row per run) and
``front.png`` (or ``.svg``, ``.pdf``: a 2-D scatter, or pairwise panels for M ≥ 3 that ring
the points non-dominated in each projection; dominated points faded).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from netmorl.envs.base import EnvState, NetworkedEnv
from netmorl.experiments import store

__all__ = [
    "MODES",
    "FrontResult",
    "ScaledRewards",
    "preference_vectors",
    "reference_point",
    "trace_front",
]

#: The weighting modes of :func:`trace_front`.
MODES: tuple[str, ...] = ("scalarized", "scaled_min_norm")
#: What each mode is, in a few words (the plot's legend).
MODE_NOTES = {
    "scalarized": "λ = w fixed (linear scalarization)",
    "scaled_min_norm": "min-norm λ of w-scaled gradients",
}
#: Mixing weight δ that pulls the preferences of ``scaled_min_norm`` into the interior.
INTERIOR_MIX = 0.2
#: Reference point margin, as a fraction of each objective's range.
REFERENCE_MARGIN = 0.1


# ---- preference-scaled rewards ---------------------------------------------------------------
class ScaledRewards(NetworkedEnv):
    """``env`` with reward ``m`` multiplied by ``scale[m]``: ``r_i^m ↦ scale_m · r_i^m``.

    Dynamics, spec and observations are ``env``'s; only the reward vectors change, so every
    objective becomes ``scale_m · J^m`` and its gradient ``scale_m · ∇J^m``.

    Args:
        env: the environment to wrap.
        scale: ``[M]`` positive factors.
    """

    def __init__(self, env: NetworkedEnv, scale: Sequence[float]) -> None:
        factors = np.asarray(scale, dtype=np.float64)
        if factors.shape != (env.spec.num_objectives,) or not np.all(
            np.isfinite(factors) & (factors > 0)
        ):
            raise ValueError(
                f"scale must be {env.spec.num_objectives} finite numbers > 0, "
                f"got {np.asarray(scale).tolist()}"
            )
        super().__init__(env.spec, **env.kwargs)
        self.inner = env
        self.env_id = env.env_id
        self.idle_action = env.idle_action  # an out-of-range action means what it means there
        self.scale = factors
        self._scale = jnp.asarray(factors, jnp.float32)

    def initial_distribution(self) -> np.ndarray:
        return self.inner.initial_distribution()

    def transition_probs(self, states: jax.Array, actions: jax.Array) -> jax.Array:
        return self.inner.transition_probs(states, actions)

    def reward(self, states: jax.Array, actions: jax.Array, next_states: jax.Array) -> jax.Array:
        return self.inner.reward(states, actions, next_states) * self._scale

    def terminal(self, states: jax.Array) -> jax.Array:
        return self.inner.terminal(states)

    def observation(self, states: jax.Array) -> jax.Array:
        return self.inner.observation(states)

    @property
    def num_observations(self) -> int:
        return self.inner.num_observations

    def reset(self, key: jax.Array, batch_size: int) -> EnvState:
        return self.inner.reset(key, batch_size)

    def step(
        self, key: jax.Array, state: EnvState, actions: jax.Array
    ) -> tuple[EnvState, jax.Array, jax.Array]:
        nxt, rewards, done = self.inner.step(key, state, actions)
        return nxt, rewards * self._scale, done


# ---- preferences and the reference point -----------------------------------------------------
def preference_vectors(count: int, num_objectives: int) -> np.ndarray:
    """``count`` preference vectors spread over the simplex Δ_M, ``[count, M]``.

    The rows of the coarsest :func:`netmorl.mo.simplex_grid` with at least ``count`` points;
    when it has more, a deterministic farthest-point subset that starts from the vertices
    (so 3 vectors for M = 2 are (1, 0), (½, ½), (0, 1)), in the grid's order.
    """
    from netmorl.mo import simplex_grid

    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"the number of preferences must be a positive integer, got {count!r}")
    if num_objectives == 1:
        return np.ones((1, 1))
    divisions = 1
    while math.comb(divisions + num_objectives - 1, num_objectives - 1) < count:
        divisions += 1
    grid = simplex_grid(num_objectives, divisions)
    if len(grid) == count:
        return grid
    vertices = [int(np.flatnonzero(np.all(np.isclose(grid, e), axis=1))[0])
                for e in np.eye(num_objectives)]
    chosen = vertices[:count]
    while len(chosen) < count:
        dist = np.min(np.linalg.norm(grid[:, None] - grid[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(dist)))
    return grid[sorted(chosen)]


def reference_point(points: np.ndarray, margin: float = REFERENCE_MARGIN) -> np.ndarray:
    """``nadir − margin · range`` per objective (maximisation), ``[M]``: worse than every
    point of ``points [P, M]`` (a range of 0 counts as 1)."""
    points = np.asarray(points, dtype=np.float64)
    low, high = points.min(axis=0), points.max(axis=0)
    spread = np.where(high - low > 0, high - low, 1.0)
    return low - margin * spread


# ---- the result ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrontResult:
    """What :func:`trace_front` found.

    Attributes:
        objectives: the ``M`` objective names.
        points: ``[P, M]`` final objectives of every run (maximised).
        is_nondominated: ``[P]`` bool, the run's point is on the traced front.
        nondominated: ``[K, M]`` the non-dominated points (``points[is_nondominated]``).
        hypervolume: hypervolume of ``nondominated`` against ``reference_point``.
        reference_point: ``[M]`` the hypervolume reference (module docstring).
        modes: ``[P]`` weighting mode of each run.
        preferences: ``[P, M]`` preference vector ``w`` of each run (as given; the scaled
            mode uses its interior version, ``scales``).
        scales: ``[P, M]`` the factors applied: λ for ``scalarized``, gradient scales for
            ``scaled_min_norm``.
        starts: ``[P]`` start index of each run.
        start_points: ``[R, M]`` objectives at the starts θ₀.
        pareto_stationarity: ``[P]`` Pareto-stationarity at each final θ.
        exact: the objectives are exact (else sampled estimates).
        out_dir: where the files are.
    """

    objectives: tuple[str, ...]
    points: np.ndarray
    is_nondominated: np.ndarray
    nondominated: np.ndarray
    hypervolume: float
    reference_point: np.ndarray
    modes: tuple[str, ...]
    preferences: np.ndarray
    scales: np.ndarray
    starts: np.ndarray
    start_points: np.ndarray
    pareto_stationarity: np.ndarray
    exact: bool
    out_dir: Path

    def to_json(self) -> dict[str, Any]:
        """JSON-able form (what ``front.json`` holds)."""
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return store.json_safe({**data, "out_dir": str(self.out_dir)})


# ---- tracing ---------------------------------------------------------------------------------
def _random_starts(env: NetworkedEnv, starts: int, seed: int, init_scale: float) -> np.ndarray:
    """``[R, n, S, A]`` float32 logits ``init_scale · N(0, 1)``, from ``seed``."""
    spec = env.spec
    key = jax.random.fold_in(jax.random.key(seed), 10_000)  # apart from the runs' keys
    shape = (starts, spec.n, spec.num_states, spec.num_actions)
    return np.asarray(init_scale * jax.random.normal(key, shape, jnp.float32))


def _evaluate(env: NetworkedEnv, theta: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Exact ``(J [M], PS)`` at θ, or None without an exact evaluator."""
    from netmorl import exact

    if not exact.supports(env):
        return None
    theta64 = np.asarray(theta, dtype=np.float64)
    return exact.objectives(env, theta64), float(exact.pareto_stationarity(env, theta64))


def trace_front(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    *,
    preferences: int | Sequence[Sequence[float]] = 6,
    starts: int = 2,
    iterations: int = 300,
    seed: int = 0,
    out_dir: str | os.PathLike[str],
    modes: Sequence[str] = MODES,
    preset: str = "default",
    overrides: dict[str, Any] | None = None,
    init_scale: float = 1.0,
    progress: bool | Callable[[int, int, str], None] = False,
    fmt: str = "png",
) -> FrontResult:
    """Trace a Pareto front of ``env_id`` with GT-MOAC (module docstring for the method).

    Args:
        env_id: a registered environment id.
        env_kwargs: its arguments.
        preferences: how many preference vectors (:func:`preference_vectors`), or the
            vectors themselves (``[P, M]``, non-negative, not all zero; normalised).
        starts: random starts θ₀ per (preference, mode).
        iterations: GT-MOAC iterations per run.
        seed: seed of the starts and of the runs (run k uses ``fold_in(key(seed), k)``).
        out_dir: where ``front.json``, ``front.csv`` and ``front.<fmt>`` go.
        modes: a subset of :data:`MODES`.
        preset: the GT-MOAC preset the runs start from (``lambda_mode`` is set per mode).
        overrides: GT-MOAC config fields set on top of the preset.
        init_scale: standard deviation of the random start logits.
        progress: show the runs done (a bar with an ETA on a terminal, else one line per
            run), or a callable ``progress(done, total, text)``.
        fmt: the plot's file format: ``png``, ``svg`` or ``pdf``.

    Returns:
        The :class:`FrontResult`.

    Raises:
        ValueError: a bad environment, preference, mode, count or config value.
    """
    from netmorl.algos import gtmoac
    from netmorl.algos.runner import Compiled, train_loop
    from netmorl.envs import make
    from netmorl.experiments.plots import check_format
    from netmorl.mo import hypervolume, non_dominated

    check_format(fmt)
    env = make(env_id, **(env_kwargs or {}))
    num_obj = env.spec.num_objectives
    if num_obj < 2:
        raise ValueError(f"a Pareto front needs >= 2 objectives; {env_id} has {num_obj}")
    weights = _preference_matrix(preferences, num_obj)
    for name, value, low in (("starts", starts, 1), ("iterations", iterations, 1),
                             ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ValueError(f"unknown front mode(s) {unknown or list(modes)}; choose from {MODES}")
    if not (np.isfinite(init_scale) and init_scale >= 0):
        raise ValueError(f"init_scale must be a finite number >= 0, got {init_scale!r}")
    base = gtmoac.preset(preset, **(overrides or {}))
    if base.critic_init_scale != 0 and "scaled_min_norm" in modes:
        raise ValueError(
            "scaled_min_norm needs critic_init_scale = 0 (the reward scaling is then exactly a "
            f"gradient scaling), got {base.critic_init_scale}"
        )

    thetas = _random_starts(env, int(starts), int(seed), float(init_scale))
    start_eval = [_evaluate(env, th) for th in thetas]
    exact_available = all(e is not None for e in start_eval)

    # One (config, environment) per (mode, preference); all starts share its compiled update.
    jobs: list[tuple[str, np.ndarray, np.ndarray, Any, NetworkedEnv]] = []
    for mode in modes:
        for w in weights:
            if mode == "scalarized":
                pref = tuple(float(v) for v in w)
                cfg = dataclasses.replace(base, lambda_mode="fixed", preference=pref)
                jobs.append((mode, w, w, cfg, env))
            else:
                scale = (1.0 - INTERIOR_MIX) * w + INTERIOR_MIX / num_obj
                cfg = dataclasses.replace(base, lambda_mode="central", preference=None)
                jobs.append((mode, w, scale, cfg, ScaledRewards(env, scale)))

    total = len(jobs) * len(thetas)
    records: list[dict[str, Any]] = []
    run_key = jax.random.key(seed)
    with _front_progress(progress, total) as notify:
        for mode, w, scale, cfg, train_env in jobs:
            compiled = Compiled(gtmoac.ALGORITHM, train_env, cfg)
            for r, theta0 in enumerate(thetas):
                k = len(records)
                state = gtmoac.init(jax.random.fold_in(run_key, 2 * k), train_env, cfg)
                state = state._replace(theta=jnp.asarray(theta0))
                # Evaluate on the unscaled environment: train_loop's exact metrics are of env.
                state, rows = train_loop(
                    compiled, state, jax.random.fold_in(run_key, 2 * k + 1), iterations,
                    evaluate_on=env,
                )
                last = rows[-1]  # train_loop evaluates the last iteration exactly where it can
                if "J_exact" in last:
                    J, ps = np.asarray(last["J_exact"]), float(last["ps_exact"])
                else:  # sampled estimates are of the scaled rewards in the scaled mode
                    unscale = scale if mode == "scaled_min_norm" else np.ones(num_obj)
                    J, ps = np.asarray(last["J_sample"]) / unscale, math.nan
                records.append({"mode": mode, "preference": w, "scale": scale, "start": r,
                                "J": np.asarray(J, dtype=np.float64), "ps": ps})
                notify(k + 1, total, f"{mode} w={np.round(w, 3).tolist()} start {r}: "
                       f"J={np.round(J, 4).tolist()} PS={ps:.2e}")

    points = np.stack([rec["J"] for rec in records])
    if exact_available:
        start_points = np.stack([e[0] for e in start_eval if e is not None])
    else:
        start_points = np.zeros((0, num_obj))
    mask = non_dominated(points)
    ref = reference_point(np.concatenate([points, start_points]))
    result = FrontResult(
        objectives=tuple(env.spec.objectives),
        points=points,
        is_nondominated=mask,
        nondominated=points[mask],
        hypervolume=hypervolume(points[mask], ref),
        reference_point=ref,
        modes=tuple(rec["mode"] for rec in records),
        preferences=np.stack([rec["preference"] for rec in records]),
        scales=np.stack([rec["scale"] for rec in records]),
        starts=np.asarray([rec["start"] for rec in records]),
        start_points=start_points,
        pareto_stationarity=np.asarray([rec["ps"] for rec in records]),
        exact=exact_available,
        out_dir=Path(out_dir),
    )
    _write(result, env_id, env_kwargs or {}, iterations, seed, init_scale, fmt)
    return result


def _preference_matrix(preferences: int | Sequence[Sequence[float]], num_obj: int) -> np.ndarray:
    if isinstance(preferences, (int, np.integer)) and not isinstance(preferences, bool):
        return preference_vectors(int(preferences), num_obj)
    weights = np.asarray(preferences, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[1] != num_obj or len(weights) == 0:
        raise ValueError(
            f"preferences must be a count or a list of vectors of length {num_obj}, got "
            f"{np.asarray(preferences).tolist()}"
        )
    if not np.all(np.isfinite(weights)) or np.any(weights < 0) or np.any(weights.sum(1) <= 0):
        raise ValueError(
            f"each preference must be finite, non-negative and not all zero, got "
            f"{weights.tolist()}"
        )
    return weights / weights.sum(axis=1, keepdims=True)


@contextlib.contextmanager
def _front_progress(
    progress: bool | Callable[[int, int, str], None], total: int
) -> Iterator[Callable[[int, int, str], None]]:
    """The callable given each finished run: ``progress`` itself, nothing, or a
    :class:`~netmorl.experiments.progress.UnitProgress` (bar on a terminal, else a line)."""
    if callable(progress):
        yield progress
        return
    if not progress:
        yield lambda done, total, text: None
        return
    from netmorl.experiments.progress import UnitProgress

    with UnitProgress("runs", total, title="front") as bar:
        yield lambda done, total, text: bar.update(done, text)


def _write(
    result: FrontResult,
    env_id: str,
    env_kwargs: dict[str, Any],
    iterations: int,
    seed: int,
    init_scale: float,
    fmt: str = "png",
) -> None:
    """``front.json``, ``front.csv`` and ``front.<fmt>`` (atomic writes)."""
    from netmorl.experiments import plots

    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    names = result.objectives
    store.atomic_write_json(
        out / "front.json",
        {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "iterations": iterations,
            "seed": seed,
            "init_scale": init_scale,
            "reference_point_rule": (
                f"nadir - {REFERENCE_MARGIN} * range over final points and starts"
            ),
            **result.to_json(),
        },
    )
    rows = []
    for k in range(len(result.points)):
        row: dict[str, Any] = {"mode": result.modes[k], "start": int(result.starts[k])}
        row.update({f"preference_{m}": float(result.preferences[k, j])
                    for j, m in enumerate(names)})
        row.update({f"scale_{m}": float(result.scales[k, j]) for j, m in enumerate(names)})
        row.update({f"J_{m}": float(result.points[k, j]) for j, m in enumerate(names)})
        row["pareto_stationarity"] = float(result.pareto_stationarity[k])
        row["nondominated"] = bool(result.is_nondominated[k])
        rows.append(row)
    store.atomic_write_csv(out / "front.csv", rows, list(rows[0]))
    kind = "exact J" if result.exact else "sampled J"
    plots.plot_front(
        result.points,
        result.is_nondominated,
        names,
        out / f"front.{fmt}",
        modes=result.modes,
        mode_notes=MODE_NOTES,
        reference_point=result.reference_point,
        start_points=result.start_points,
        title=f"{plots.env_label(env_id, env_kwargs)}: {kind}, hypervolume "
        f"{result.hypervolume:.4g}",
    )
