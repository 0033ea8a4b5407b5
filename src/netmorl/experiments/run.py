"""One run, start to finish, in one directory that survives crashes.

:func:`run` trains ``spec.algo`` on ``spec.make_env()`` and writes ``out_dir/``:

* ``config.json``: the spec, the full algorithm config, the environment's arguments;
* ``metrics.csv``: one row per iteration (row ``-1`` is θ_0), columns ``iteration``,
  ``wall_time_s``, ``J_sample_<objective>``, ``J_exact_<objective>``, ``ps_sample``,
  ``ps_exact``, ``lambda_<objective>``, ``lambda_exact_<objective>``, ``td_error``,
  ``agent_steps``, ``lambda_disagreement``, ``comm_*`` (empty where a row has no value:
  exact values exist on evaluated rows only);
* ``checkpoint.npz``: the algorithm state's arrays, the next iteration, the loop key, the spec
  and every metrics row so far, written every ``checkpoint_every`` iterations and at the end;
* ``summary.json``: written last (fields below);
* ``run.lock``: the claim of the process training into the directory (its PID and host),
  there while it trains.

A run is **finished** when its files agree (:func:`unfinished_reason`): the summary is valid
and of this spec, the checkpoint holds every iteration, ``metrics.csv`` holds exactly the
checkpoint's rows and the summary's results are those of the rows. A second run into a
directory that a live process trains into is refused, naming that process; the claim of a
killed run is taken over only by ``resume=True``. Resuming a finished run repairs a damaged
``metrics.csv`` or summary from the checkpoint.

Every write is atomic (:mod:`netmorl.experiments.store`). Everything is built and validated
(environment, config, initial state, update) before the directory is created, so a bad spec
leaves nothing behind. A write that fails (a full disk) stops the run with a
:class:`RunDirectoryError`; the directory keeps its last complete checkpoint, from which
``resume=True`` continues. The key of iteration ``t`` is ``fold_in(key, t)``
(:func:`netmorl.algos.runner.train_loop`), so ``resume=True`` continues from the checkpoint
with exactly the numbers of an uninterrupted run; only ``wall_time_s`` differs. The
iterations run as chunks of one compiled loop (:class:`netmorl.algos.runner.Compiled`)
that end at every checkpoint and exact evaluation.

The run's keys are those of the algorithms' own ``train``: ``init_key, loop_key =
split(PRNGKey(seed))``, so ``run`` and ``netmorl.algos.<algo>.train(PRNGKey(seed), ...)``
give the same θ.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from netmorl.experiments import measures, store
from netmorl.experiments.spec import RunSpec

if TYPE_CHECKING:
    from netmorl.algos.runner import Compiled

__all__ = [
    "CHECKPOINT_FILE",
    "CONFIG_FILE",
    "CLAIM_FILE",
    "METRICS_FILE",
    "SUMMARY_FIELDS",
    "SUMMARY_FILE",
    "Checkpoint",
    "RunDirectoryError",
    "RunResult",
    "compile_spec",
    "flatten_row",
    "is_finished",
    "load_checkpoint",
    "load_run",
    "load_summary",
    "metrics_columns",
    "run",
    "run_keys",
    "summarize",
    "unfinished_reason",
    "timing_fields",
]

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
CHECKPOINT_FILE = "checkpoint.npz"
CLAIM_FILE = "run.lock"
_CHECKPOINT_FORMAT = "netmorl-checkpoint-v1"

#: The fields every ``summary.json`` holds.
SUMMARY_FIELDS: tuple[str, ...] = (
    "algo",
    "env",
    "seed",
    "iterations",
    "objectives",
    "J",
    "J_exact",
    "pareto_stationarity",
    "lambda",
    "wall_time_s",
    "agent_steps",
    "netmorl_version",
)

#: Metrics with one entry per objective: flattened to ``<name>_<objective>`` columns.
_PER_OBJECTIVE = ("J_sample", "J_exact", "lambda", "lambda_exact", "td_error")
#: Column order of ``metrics.csv``; other metrics follow in the order they first appear.
_LEADING = (
    "iteration",
    "wall_time_s",
    "J_sample",
    "J_exact",
    "ps_sample",
    "ps_exact",
    "lambda",
    "lambda_exact",
    "td_error",
    "agent_steps",
    "lambda_disagreement",
)

Progress = Callable[[int, dict[str, Any]], None]


class RunDirectoryError(ValueError):
    """The run directory cannot be written (unwritable, or the disk is full)."""


# ---- results -----------------------------------------------------------------------------
@dataclass(frozen=True)
class RunResult:
    """A run directory read back (:func:`load_run`).

    Attributes:
        spec: the run's spec.
        rows: the rows of ``metrics.csv``, one dict per iteration: ``iteration`` an int, each
            other column a number, or ``None`` where the row has no value.
        summary: ``summary.json``, or ``None`` while the run is unfinished.
        path: the run directory.
        objectives: the objective names, in reward order.
    """

    spec: RunSpec
    rows: list[dict[str, Any]]
    summary: dict[str, Any] | None
    path: Path
    objectives: tuple[str, ...]

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(iterations [T'], values [T'])`` of one ``metrics.csv`` column, over the rows
        that have a value."""
        pairs = [(r["iteration"], r[name]) for r in self.rows if r.get(name) is not None]
        its = np.array([p[0] for p in pairs], dtype=np.int64)
        return its, np.array([p[1] for p in pairs], dtype=np.float64)

    def per_objective(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(iterations [T'], values [T', M])`` of a per-objective metric (``J_exact``,
        ``J_sample``, ``lambda``, ...) over the rows that have all M values."""
        keys = [f"{name}_{o}" for o in self.objectives]
        kept = [r for r in self.rows if all(r.get(k) is not None for k in keys)]
        its = np.array([r["iteration"] for r in kept], dtype=np.int64)
        values = np.array([[r[k] for k in keys] for r in kept], dtype=np.float64)
        return its, values.reshape(len(kept), len(keys))


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint read back (:func:`load_checkpoint`).

    Attributes:
        state: the algorithm state (same tree, shapes and dtypes as ``init`` gives).
        iteration: the next iteration to run (the number done).
        key: the loop key (``[2]`` uint32).
        rows: the metrics rows so far, as :func:`netmorl.algos.runner.train_loop` made them.
    """

    state: Any
    iteration: int
    key: np.ndarray
    rows: list[dict[str, Any]]


# ---- the run -----------------------------------------------------------------------------
def run_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """``(init_key, loop_key) = split(PRNGKey(seed))``, as the algorithms' ``train`` does."""
    init_key, loop_key = jax.random.split(jax.random.PRNGKey(seed))
    return init_key, loop_key


def run(
    spec: RunSpec,
    out_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool | Progress = True,
    checkpoint_every: int = 50,
    compiled: Compiled | None = None,
) -> dict[str, Any]:
    """Train one run into ``out_dir`` (module docstring for the files).

    Args:
        spec: what to run.
        out_dir: the run directory (created, parents too).
        resume: continue from ``out_dir/checkpoint.npz`` (from the start when a run was
            killed before its first checkpoint), taking over the claim of a killed run. A
            finished run returns its summary without training, after rebuilding a damaged
            ``metrics.csv`` or summary from the checkpoint.
        progress: ``True`` for a rich progress bar on stderr (iteration, objectives, PS),
            ``False`` for none, or a callable ``progress(iteration, row)``.
        checkpoint_every: write the checkpoint and ``metrics.csv`` every this many
            iterations (0: only at the end).
        compiled: the algorithm compiled for the spec's environment and config
            (:func:`compile_spec`), to share between the runs of one configuration (their
            seeds); by default the run compiles its own.

    Returns:
        The summary (the contents of ``summary.json``).

    Raises:
        ValueError: a bad spec, a directory that already holds a run (without ``resume``),
            a corrupt checkpoint or one of another spec, a diverged run (non-finite
            objectives); :class:`~netmorl.experiments.store.ClaimError` when another
            process trains into ``out_dir`` (or a killed one did, without ``resume``);
            :class:`RunDirectoryError` when a write fails (a full disk).
        FileNotFoundError: ``resume`` and no checkpoint (nor config) in ``out_dir``.
    """
    entered = time.perf_counter()
    if (
        isinstance(checkpoint_every, bool)
        or not isinstance(checkpoint_every, int)
        or (checkpoint_every < 0)
    ):
        raise ValueError(f"checkpoint_every must be an integer >= 0, got {checkpoint_every!r}")
    path = Path(out_dir)
    if compiled is None:
        compiled = compile_spec(spec)
    elif (compiled.algorithm.name, compiled.env, compiled.cfg) != (spec.algo, *spec.validate()):
        raise ValueError(f"the compiled algorithm given is not of the run {spec.run_name()}")
    init_key, loop_key = run_keys(spec.seed)
    initial = compiled.init(init_key)

    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} exists and is not a directory")
    if resume and not path.is_dir():
        raise FileNotFoundError(f"run directory {path} does not exist")
    if resume and not any(
        (path / name).is_file() for name in (CHECKPOINT_FILE, CONFIG_FILE, CLAIM_FILE)
    ):
        raise FileNotFoundError(f"no checkpoint to resume in {path} (no {CHECKPOINT_FILE})")
    # Everything that can be checked has been: only now does anything touch the disk.
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunDirectoryError(
            f"cannot create the run directory {path} ({err.strerror or err})"
        ) from None
    try:
        with store.claim(path, CLAIM_FILE, take_over_stale=resume, what="run directory"):
            return _run_claimed(
                spec, path, compiled, initial, loop_key, resume, progress, checkpoint_every,
                entered,
            )  # fmt: skip
    except OSError as err:
        raise _write_error(path, err) from None


def _write_error(path: Path, err: OSError) -> RunDirectoryError:
    """The one-line error of a write that failed: a full disk says how to go on."""
    reason = err.strerror or str(err)
    if err.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC), errno.EFBIG):
        kept = "its last complete checkpoint" if (path / CHECKPOINT_FILE).is_file() else "nothing"
        return RunDirectoryError(
            f"no space left on the disk of {path} ({reason}); the run directory keeps {kept}: "
            "free space, then resume the run (--resume)"
        )
    return RunDirectoryError(f"cannot write the run directory {path} ({reason})")


def _run_claimed(
    spec: RunSpec,
    path: Path,
    compiled: Compiled,
    initial: Any,
    loop_key: jax.Array,
    resume: bool,
    progress: bool | Progress,
    checkpoint_every: int,
    entered: float,
) -> dict[str, Any]:
    """The body of :func:`run`, with ``path`` claimed by this process (``entered``: the
    :func:`time.perf_counter` at which :func:`run` was called)."""
    from netmorl.algos import runner
    from netmorl.experiments.timing import compile_clock, process_seconds

    env, cfg = compiled.env, compiled.cfg
    objectives = tuple(env.spec.objectives)
    if resume and (path / CHECKPOINT_FILE).is_file():
        ckpt = load_checkpoint(path, spec, template=initial)
        if not np.array_equal(ckpt.key, _key_array(loop_key)):
            raise ValueError(f"{path / CHECKPOINT_FILE} holds another key than seed {spec.seed}")
        state, prior_rows, start = ckpt.state, ckpt.rows, ckpt.iteration
        if start >= spec.iterations:
            return _repair_finished(path, spec, env, prior_rows)
    elif resume:  # killed before its first checkpoint: nothing to keep, start again
        if (path / CONFIG_FILE).is_file():
            _check_config_spec(path, spec)
        state, prior_rows, start = initial, [], 0
    else:
        held = [name for name in (SUMMARY_FILE, CHECKPOINT_FILE) if (path / name).exists()]
        if held:
            raise ValueError(
                f"{path} already holds a run ({', '.join(held)}); resume it or choose another "
                "directory"
            )
        state, prior_rows, start = initial, [], 0

    store.atomic_write_json(path / CONFIG_FILE, _config_record(spec, env, cfg, checkpoint_every))

    rows = list(prior_rows)

    def on_chunk(new_rows: list[dict[str, Any]], current: Any) -> None:
        """Rows checked and shown as each chunk of iterations ends; a checkpoint at the
        chunks that end on its period (the runner ends chunks there)."""
        for row in new_rows:
            if row["iteration"] >= 0:
                _check_finite(row["iteration"], row)
        rows.extend(new_rows)
        for row in new_rows:
            if row["iteration"] >= 0:
                notify(row["iteration"], row)
        done = rows[-1]["iteration"] + 1
        if checkpoint_every and done % checkpoint_every == 0 and done < spec.iterations:
            _save_checkpoint(path, spec, current, loop_key, done, rows)
            _write_metrics(path, rows, objectives)

    loop_started = time.perf_counter()
    # An algorithm whose updates run inside a peer library's own loop brings its own driver.
    drive = compiled.algorithm.driver or runner.train_loop
    with compile_clock() as compile_seconds, _progress(progress, spec, start) as notify:
        state, _ = drive(
            compiled,
            state,
            loop_key,
            spec.iterations,
            start_iteration=start,
            eval_every=spec.eval_every,
            stop_every=checkpoint_every,
            callback=on_chunk,
        )
    loop_s = time.perf_counter() - loop_started
    _save_checkpoint(path, spec, state, loop_key, spec.iterations, rows)
    _write_metrics(path, rows, objectives)
    summary = summarize(spec, env, rows, compiled.exact)
    summary.update(
        timing_fields(loop_started - entered, sum(compile_seconds), loop_s, process_seconds())
    )
    store.atomic_write_json(path / SUMMARY_FILE, summary)
    return summary


def timing_fields(
    startup_s: float, compile_s: float, loop_s: float, process_s: float
) -> dict[str, float]:
    """The seconds of this invocation of :func:`run` (a resumed run counts its last part):
    ``startup_s`` building and checking everything before the first iteration,
    ``compile_s`` JAX compilation during the iterations (:func:`~netmorl.experiments.timing.
    compile_clock`), ``run_s`` the rest of the iterations and their exact evaluations,
    ``total_s = startup_s + compile_s + run_s``, and ``process_s`` the process's age when
    the run ended (interpreter start-up and imports included)."""
    compile_s = min(max(0.0, compile_s), loop_s)
    return {
        "startup_s": float(startup_s),
        "compile_s": float(compile_s),
        "run_s": float(loop_s - compile_s),
        "total_s": float(startup_s + loop_s),
        "process_s": float(process_s),
    }


def compile_spec(spec: RunSpec) -> Compiled:
    """The algorithm of ``spec`` bound to its environment and config
    (:class:`~netmorl.algos.runner.Compiled`; ``ValueError`` for a bad spec)."""
    from netmorl import algos
    from netmorl.algos.runner import Compiled

    env, cfg = spec.validate()
    return Compiled(algos.get(spec.algo), env, cfg)


def _check_finite(iteration: int, row: dict[str, Any]) -> None:
    """A diverged run stops with a clear error instead of writing NaN results."""
    for name in ("J_sample", "J_exact", "ps_sample", "ps_exact"):
        value = row.get(name)
        if value is not None and not np.all(np.isfinite(np.asarray(value, dtype=np.float64))):
            raise ValueError(
                f"iteration {iteration}: {name} = {value} is not finite (the run diverged; "
                "try a smaller actor_lr)"
            )


def _config_record(spec: RunSpec, env: Any, cfg: Any, checkpoint_every: int) -> dict[str, Any]:
    from netmorl import __version__

    return {
        "run_name": spec.run_name(),
        "spec": spec.to_dict(),
        "config": dataclasses.asdict(cfg),
        "env": {
            "id": spec.env_id,
            "kwargs": env.kwargs,
            "n": env.spec.n,
            "objectives": list(env.spec.objectives),
            "horizon": env.spec.horizon,
            "gamma": env.spec.gamma.tolist(),
        },
        "checkpoint_every": checkpoint_every,
        "netmorl_version": __version__,
    }


def summarize(
    spec: RunSpec, env: Any, rows: Sequence[dict[str, Any]], evaluator: Any = None
) -> dict[str, Any]:
    """The summary of a finished run's rows (``evaluator``: the env's exact evaluator where
    the caller holds one, :attr:`~netmorl.algos.runner.Compiled.exact`).

    ``J`` and ``pareto_stationarity`` are exact where the last row has exact values (the
    environment has an exact evaluator), else the sampled estimates; ``J_exact`` and
    ``pareto_stationarity_exact`` say which. ``wall_time_s`` and ``agent_steps`` are totals
    over the iterations (over every resumed part, too); ``wall_time_first_s`` is iteration 0's
    share of its chunk of iterations, which includes the compilation.
    """
    from netmorl import __version__

    steps = [r for r in rows if r["iteration"] >= 0]
    first = next((r for r in rows if r["iteration"] == -1), {})
    results = _results_of_rows(rows)
    return {
        "run_name": spec.run_name(),
        "algo": spec.algo,
        "preset": spec.preset,
        "overrides": dict(spec.overrides),
        "env": spec.env_id,
        "env_kwargs": env.kwargs,
        "seed": spec.seed,
        "iterations": spec.iterations,
        "n_agents": env.spec.n,
        "objectives": list(env.spec.objectives),
        **{name: results[name] for name in ("J", "J_exact", "pareto_stationarity")},
        "pareto_stationarity_exact": results["pareto_stationarity_exact"],
        "lambda": results["lambda"],
        "J_initial": first.get("J_exact"),
        "pareto_stationarity_initial": first.get("ps_exact"),
        **measures.run_measures(env, spec.env_id, results["J"] if results["J_exact"] else None,
                                evaluator=evaluator),
        "wall_time_s": float(sum(r.get("wall_time_s", 0.0) for r in steps)),
        # Iteration 0 includes compiling the update and the exact evaluator.
        "wall_time_first_s": float(steps[0].get("wall_time_s", 0.0)) if steps else 0.0,
        "agent_steps": results["agent_steps"],
        "status": "ok",
        "netmorl_version": __version__,
    }


def _results_of_rows(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary's results that follow from the metrics rows alone (exact where the last
    row has exact values), as JSON gives them back: what a summary must agree with."""
    steps = [r for r in rows if r["iteration"] >= 0]
    last = steps[-1] if steps else {}
    exact = "J_exact" in last
    ps_exact = "ps_exact" in last
    results = {
        "iterations_recorded": len(steps),
        "J": last.get("J_exact") if exact else last.get("J_sample"),
        "J_exact": exact,
        "pareto_stationarity": last.get("ps_exact") if ps_exact else last.get("ps_sample"),
        "pareto_stationarity_exact": ps_exact,
        "lambda": last.get("lambda", last.get("lambda_exact")),
        "agent_steps": int(sum(r.get("agent_steps", 0) for r in steps)),
    }
    return dict(json.loads(json.dumps(store.json_safe(results))))


def _repair_finished(
    path: Path, spec: RunSpec, env: Any, rows: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """A finished run resumed: ``metrics.csv`` and the summary rebuilt from the checkpoint's
    ``rows`` where they do not hold exactly what the rows say; the summary returned."""
    objectives = tuple(env.spec.objectives)
    if _metrics_text_on_disk(path) != _metrics_text(rows, objectives):
        _write_metrics(path, rows, objectives)
    try:
        summary = load_summary(path)
        if _summary_disagrees(summary, rows) is None and summary["seed"] == spec.seed:
            return summary
    except (FileNotFoundError, ValueError):
        pass
    summary = summarize(spec, env, rows)
    store.atomic_write_json(path / SUMMARY_FILE, summary)
    return summary


def _summary_disagrees(summary: dict[str, Any], rows: Sequence[dict[str, Any]]) -> str | None:
    """The first summary field that the rows contradict, or ``None``."""
    results = _results_of_rows(rows)
    for name, value in results.items():
        if name != "iterations_recorded" and summary.get(name) != value:
            return name
    return None


def _check_config_spec(path: Path, spec: RunSpec) -> None:
    """``path/config.json`` is of ``spec`` (a ``ValueError`` naming the file otherwise)."""
    config = store.read_json(path / CONFIG_FILE)
    saved = config.get("spec") if isinstance(config, dict) else None
    if saved != spec.to_dict():
        name = RunSpec.from_dict(saved).run_name() if isinstance(saved, dict) else "unreadable"
        raise ValueError(
            f"{path / CONFIG_FILE} belongs to another run ({name}), not {spec.run_name()}"
        )


def unfinished_reason(out_dir: str | Path, spec: RunSpec | None = None) -> str | None:
    """``None`` when ``out_dir`` holds a finished run (of ``spec``, when given), else what is
    missing or damaged, in a few words.

    Finished means the files agree: a valid ``summary.json``, a ``config.json`` of the spec,
    a checkpoint of every iteration, a ``metrics.csv`` with exactly the checkpoint's rows,
    and a summary whose results are those of the rows.
    """
    path = Path(out_dir)
    try:
        summary = load_summary(path)
        config = store.read_json(path / CONFIG_FILE)
        if not isinstance(config, dict) or not isinstance(config.get("spec"), dict):
            return f"{CONFIG_FILE} is not a run config"
        saved = RunSpec.from_dict(config["spec"])
        objectives = tuple(config["env"]["objectives"])
    except (FileNotFoundError, ValueError, KeyError, TypeError) as err:
        return str(err) or type(err).__name__
    if spec is not None and saved != spec:
        return f"{CONFIG_FILE} is of another run ({saved.run_name()})"
    try:
        iteration, rows = _checkpoint_rows(path / CHECKPOINT_FILE, saved)
    except (FileNotFoundError, ValueError) as err:
        return str(err)
    if iteration != saved.iterations or summary.get("iterations") != saved.iterations:
        return f"the checkpoint holds {iteration} of {saved.iterations} iterations"
    recorded = _results_of_rows(rows)["iterations_recorded"]
    if recorded != saved.iterations:
        return f"the checkpoint records {recorded} rows for {saved.iterations} iterations"
    if _metrics_text_on_disk(path) != _metrics_text(rows, objectives):
        return f"{METRICS_FILE} does not hold the checkpoint's {recorded} rows (damaged)"
    field = _summary_disagrees(summary, rows)
    if field is not None:
        return f"{SUMMARY_FILE} disagrees with the checkpoint on {field}"
    return None


# ---- metrics.csv -------------------------------------------------------------------------
def flatten_row(row: dict[str, Any], objectives: Sequence[str]) -> dict[str, Any]:
    """A metrics row as ``metrics.csv`` columns: a per-objective vector ``J_exact [M]``
    becomes ``J_exact_<objective>``; any other vector ``x [k]`` becomes ``x_0 … x_{k-1}``."""
    flat: dict[str, Any] = {}
    for name, value in row.items():
        if isinstance(value, (list, tuple, np.ndarray)):
            values = np.asarray(value).reshape(-1).tolist()
            if name in _PER_OBJECTIVE and len(values) == len(objectives):
                labels = list(objectives)
            else:
                labels = [str(k) for k in range(len(values))]
            for label, item in zip(labels, values, strict=True):
                flat[f"{name}_{label}"] = item
        else:
            flat[name] = value
    return flat


def metrics_columns(flat_rows: Sequence[dict[str, Any]], objectives: Sequence[str]) -> list[str]:
    """The ``metrics.csv`` header: the documented leading columns that occur, then the rest
    in the order they first appear."""
    seen: dict[str, None] = {}
    for row in flat_rows:
        seen.update(dict.fromkeys(row))
    ordered: list[str] = []
    for name in _LEADING:
        names = [f"{name}_{o}" for o in objectives] if name in _PER_OBJECTIVE else [name]
        ordered.extend(n for n in names if n in seen)
    ordered.extend(n for n in seen if n not in ordered)
    return ordered


def _write_metrics(path: Path, rows: Sequence[dict[str, Any]], objectives: Sequence[str]) -> None:
    store.atomic_write_text(path / METRICS_FILE, _metrics_text(rows, objectives))


def _metrics_text(rows: Sequence[dict[str, Any]], objectives: Sequence[str]) -> str:
    """The text of ``metrics.csv`` for these rows."""
    flat = [flatten_row(r, objectives) for r in rows]
    return store.csv_text(flat, metrics_columns(flat, objectives))


def _metrics_text_on_disk(path: Path) -> str | None:
    try:
        return (path / METRICS_FILE).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None


def _parse_cell(text: str | None) -> int | float | None:
    if text is None:
        raise ValueError("the row is cut short")
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None


# ---- checkpoint --------------------------------------------------------------------------
def _save_checkpoint(
    path: Path, spec: RunSpec, state: Any, key: jax.Array, iteration: int, rows: Sequence[Any]
) -> None:
    leaves_with_paths, _ = jax.tree_util.tree_flatten_with_path(state)
    arrays: dict[str, Any] = {
        "format": np.array(_CHECKPOINT_FORMAT),
        "spec": np.array(spec.to_json()),
        "iteration": np.array(iteration, dtype=np.int64),
        "key": _key_array(key),
        "rows": np.array(json.dumps(list(rows))),
        "state_paths": np.array(
            json.dumps([jax.tree_util.keystr(p) for p, _ in leaves_with_paths])
        ),
    }
    for k, (_, leaf) in enumerate(leaves_with_paths):
        arrays[f"state_{k}"] = _key_array(leaf)
    store.atomic_save_npz(path / CHECKPOINT_FILE, arrays)


def _is_typed_key(value: Any) -> bool:
    dtype = getattr(value, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _key_array(value: Any) -> np.ndarray:
    """``value`` as a NumPy array; a typed JAX key (``jax.random.key``) as its raw data
    (``jax.random.key_data``), which :func:`_like` wraps back."""
    if _is_typed_key(value):
        return np.asarray(jax.random.key_data(value))
    return np.asarray(value)


def _checkpoint_rows(file: Path, spec: RunSpec) -> tuple[int, list[dict[str, Any]]]:
    """``(iteration, rows)`` of a checkpoint of ``spec``, without loading its state arrays."""
    if not file.is_file():
        raise FileNotFoundError(f"no {CHECKPOINT_FILE}")
    try:
        with np.load(file, allow_pickle=False) as data:
            if str(data["format"]) != _CHECKPOINT_FORMAT or str(data["spec"]) != spec.to_json():
                raise ValueError("of another format or run")
            iteration = int(data["iteration"])
            rows = json.loads(str(data["rows"]))
    except Exception as err:  # zipfile, OSError, KeyError, ...: all mean damaged
        raise ValueError(f"{CHECKPOINT_FILE} is corrupt ({type(err).__name__}: {err})") from None
    if not isinstance(rows, list) or not all(
        isinstance(r, dict) and isinstance(r.get("iteration"), int) for r in rows
    ):
        raise ValueError(f"{CHECKPOINT_FILE} is corrupt (its rows are not metrics rows)")
    return iteration, rows


def load_checkpoint(out_dir: str | Path, spec: RunSpec, *, template: Any) -> Checkpoint:
    """Read ``out_dir/checkpoint.npz`` of a run of ``spec``.

    Args:
        out_dir: the run directory.
        spec: the spec the checkpoint must have been written for.
        template: an initial state of the algorithm (``init``), whose tree, shapes and
            dtypes the saved state must have.

    Raises:
        FileNotFoundError: no run directory or no checkpoint in it.
        ValueError: the checkpoint is corrupt, of another format, or of another spec.
    """
    path = Path(out_dir)
    if not path.is_dir():
        raise FileNotFoundError(f"run directory {path} does not exist")
    file = path / CHECKPOINT_FILE
    if not file.is_file():
        raise FileNotFoundError(f"no checkpoint to resume in {path} (no {CHECKPOINT_FILE})")
    data = store.read_npz(file)
    try:
        if str(data["format"]) != _CHECKPOINT_FORMAT:
            raise ValueError(f"format {str(data['format'])!r}, expected {_CHECKPOINT_FORMAT!r}")
        saved = RunSpec.from_json(str(data["spec"]))
        iteration = int(data["iteration"])
        rows = json.loads(str(data["rows"]))
        paths = json.loads(str(data["state_paths"]))
        key = np.asarray(data["key"])
        loaded = [data[f"state_{k}"] for k in range(len(paths))]
    except (KeyError, ValueError, TypeError) as err:
        raise ValueError(f"{file} is corrupt ({type(err).__name__}: {err})") from None
    if saved != spec:
        raise ValueError(
            f"{file} belongs to another run ({saved.run_name()}), not {spec.run_name()}"
        )
    if not 0 <= iteration <= spec.iterations or not isinstance(rows, list):
        raise ValueError(f"{file} is corrupt (iteration {iteration} of {spec.iterations})")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(leaves) != len(loaded):
        raise ValueError(f"{file} holds {len(loaded)} state arrays, the algorithm {len(leaves)}")
    for name, want, got in zip(paths, leaves, loaded, strict=True):
        want = _key_array(want)
        if want.shape != got.shape or want.dtype != got.dtype:
            raise ValueError(
                f"{file}: state{name} is {got.dtype}{list(got.shape)}, the algorithm expects "
                f"{want.dtype}{list(want.shape)}"
            )
    restored = [_like(want, got) for want, got in zip(leaves, loaded, strict=True)]
    state = jax.tree_util.tree_unflatten(treedef, restored)
    return Checkpoint(state=state, iteration=iteration, key=key, rows=rows)


def _like(template: Any, saved: np.ndarray) -> Any:
    """A saved leaf as the kind of value the algorithm keeps there: NumPy stays NumPy (and
    float64 stays float64, which ``jnp.asarray`` would narrow), JAX arrays become JAX arrays,
    Python scalars Python scalars, typed keys typed keys of the same implementation."""
    if _is_typed_key(template):
        impl = jax.random.key_impl(template)
        return jax.random.wrap_key_data(jax.numpy.asarray(saved), impl=impl)
    if isinstance(template, np.ndarray):
        return saved
    if isinstance(template, np.generic):
        return saved[()]
    if isinstance(template, (bool, int, float)):
        return type(template)(saved.item())
    return jax.numpy.asarray(saved)


# ---- reading runs back -------------------------------------------------------------------
def load_summary(out_dir: str | Path) -> dict[str, Any]:
    """``out_dir/summary.json``, checked to hold the fields of :data:`SUMMARY_FIELDS`.

    Raises:
        FileNotFoundError: no summary (the run is unfinished or the directory is no run).
        ValueError: the summary is unreadable or lacks fields.
    """
    file = Path(out_dir) / SUMMARY_FILE
    summary = store.read_json(file)
    if not isinstance(summary, dict):
        raise ValueError(f"{file} is not a JSON object")
    missing = [name for name in SUMMARY_FIELDS if name not in summary]
    if missing:
        raise ValueError(f"{file} lacks {missing}")
    return summary


def is_finished(out_dir: str | Path, spec: RunSpec | None = None) -> bool:
    """``out_dir`` holds a finished run (of ``spec``, when given) whose files agree
    (:func:`unfinished_reason`)."""
    return unfinished_reason(out_dir, spec) is None


def load_run(out_dir: str | Path) -> RunResult:
    """Read a run directory (finished or not) back.

    Raises:
        FileNotFoundError: ``out_dir`` does not exist or holds no ``config.json``.
        ValueError: a file of the run is unreadable.
    """
    path = Path(out_dir)
    if not path.is_dir():
        raise FileNotFoundError(f"run directory {path} does not exist")
    if not (path / CONFIG_FILE).is_file():
        raise FileNotFoundError(f"{path} is not a run directory (no {CONFIG_FILE})")
    config = store.read_json(path / CONFIG_FILE)
    try:
        spec = RunSpec.from_dict(config["spec"])
        objectives = tuple(config["env"]["objectives"])
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path / CONFIG_FILE} is not a run config (missing {err})") from None
    rows: list[dict[str, Any]] = []
    if (path / METRICS_FILE).is_file():
        table = store.read_csv(path / METRICS_FILE)
        text = _metrics_text_on_disk(path) or ""
        for line, row in enumerate(table, start=2):
            try:
                if line == len(table) + 1 and not text.endswith("\n"):
                    raise ValueError("the file ends inside this row: it is cut short")
                if None in row:
                    raise ValueError("the row has more cells than the header")
                rows.append({name: _parse_cell(text) for name, text in row.items()})
                if not isinstance(rows[-1].get("iteration"), int):
                    raise ValueError("no iteration number")
            except (ValueError, TypeError) as err:
                raise ValueError(
                    f"{path / METRICS_FILE} is damaged at line {line} ({err}); resuming the run "
                    "(--resume) rebuilds it from the checkpoint"
                ) from None
    summary = load_summary(path) if (path / SUMMARY_FILE).exists() else None
    recorded = sum(1 for r in rows if r["iteration"] >= 0)
    if summary is not None and recorded != summary["iterations"]:
        raise ValueError(
            f"{path / METRICS_FILE} is damaged: {recorded} rows for the "
            f"{summary['iterations']} iterations of the finished run; resuming the run "
            "(--resume) rebuilds it from the checkpoint"
        )
    return RunResult(spec=spec, rows=rows, summary=summary, path=path, objectives=objectives)


# ---- progress ----------------------------------------------------------------------------
class _NoProgress:
    def __enter__(self) -> Progress:
        return lambda it, row: None

    def __exit__(self, *exc: object) -> None:
        return None


class _CallbackProgress(_NoProgress):
    def __init__(self, callback: Progress) -> None:
        self.callback = callback

    def __enter__(self) -> Progress:
        return self.callback


class _RichProgress:
    """Iterations done, with the objectives (exact where evaluated) and PS: a rich bar with
    an ETA on a terminal, else a plain line every 5 % of the run
    (:class:`netmorl.experiments.progress.UnitProgress`)."""

    def __init__(self, spec: RunSpec, start: int) -> None:
        from netmorl.experiments.progress import UnitProgress

        self.bar = UnitProgress(
            "iterations",
            spec.iterations,
            done=start,
            title=f"{spec.algo}/{spec.preset} s{spec.seed}",
            every=max(1, spec.iterations // 20),
        )

    def __enter__(self) -> Progress:
        self.bar.__enter__()
        return self.update

    def __exit__(self, *exc: object) -> None:
        self.bar.__exit__(*exc)

    def update(self, iteration: int, row: dict[str, Any]) -> None:
        self.bar.update(iteration + 1, describe_row(row))


def describe_row(row: dict[str, Any]) -> str:
    """``J=[-3.21 -1.02] PS=1.2e-03`` (exact), or ``J≈… PS≈…`` from the sampled estimates."""
    parts = []
    for name, exact in (("J_exact", True), ("J_sample", False)):
        if row.get(name) is not None:
            values = " ".join(f"{v:.3f}" for v in np.atleast_1d(row[name]))
            parts.append(f"J{'=' if exact else '≈'}[{values}]")
            break
    for name, exact in (("ps_exact", True), ("ps_sample", False)):
        value = row.get(name)
        if value is not None and math.isfinite(value):
            parts.append(f"PS{'=' if exact else '≈'}{value:.2e}")
            break
    return " ".join(parts)


def _progress(progress: bool | Progress, spec: RunSpec, start: int) -> Any:
    if callable(progress):
        return _CallbackProgress(progress)
    if progress:
        return _RichProgress(spec, start)
    return _NoProgress()
