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

Every write is atomic (:mod:`netmorl.experiments.run_store.store`). Everything is built and
validated (environment, config, initial state, update) before the directory is created, so
a bad spec leaves nothing behind. A write that fails (a full disk) stops the run with a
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

import contextlib
import dataclasses
import errno
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np

from netmorl.experiments.fronts import measures
from netmorl.experiments.run_store import store
from netmorl.experiments.run_store.progress import Progress, describe_row, run_progress
from netmorl.experiments.run_store.run_files import (
    CHECKPOINT_FILE,
    CLAIM_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    SUMMARY_FIELDS,
    SUMMARY_FILE,
    Checkpoint,
    RunDirectoryError,
    RunResult,
    _checkpoint_rows,
    _key_array,
    _metrics_text,
    _metrics_text_on_disk,
    _save_checkpoint,
    _write_metrics,
    flatten_row,
    load_checkpoint,
    load_run,
    load_summary,
    metrics_columns,
    record_difference,
    remove_leftover_temporaries,
)
from netmorl.experiments.run_store.spec import RunSpec, problem_spec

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
    "describe_row",
    "flatten_row",
    "is_finished",
    "load_checkpoint",
    "load_run",
    "load_summary",
    "metrics_columns",
    "run",
    "run_keys",
    "sampled_measures_of",
    "summarize",
    "unfinished_reason",
    "timing_fields",
]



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
    on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
) -> dict[str, Any]:
    """Train one run into ``out_dir`` (module docstring for the files).

    Args:
        spec: what to run.
        out_dir: the run directory (created, parents too).
        resume: continue from ``out_dir/checkpoint.npz`` (from the start when a run was
            killed before its first checkpoint), taking over the claim of a killed run. A
            finished run returns its summary without training, after rebuilding a damaged
            ``metrics.csv`` or summary from the checkpoint. The temporary files that killed
            writes left (``.checkpoint.npz.*.tmp``, ...) are removed first.
        progress: ``True`` for a rich progress bar on stderr (iteration, objectives, PS),
            ``False`` for none, or a callable ``progress(iteration, row)``.
        checkpoint_every: write the checkpoint and ``metrics.csv`` every this many
            iterations (0: only at the end).
        compiled: the algorithm compiled for the spec's environment and config
            (:func:`compile_spec`), to share between the runs of one configuration (their
            seeds); by default the run compiles its own.
        on_rows: called with the new metrics rows as each chunk of iterations ends, after
            they are checked (the θ₀ row ``iteration = −1`` first, when the run starts from
            θ₀): what a tracker logs (:mod:`netmorl.experiments.run_store.track`).

    Returns:
        The summary (the contents of ``summary.json``).

    Raises:
        ValueError: a bad spec, a directory that already holds a run (without ``resume``),
            a corrupt checkpoint or one of another spec (saying how to recover), a
            ``config.json`` whose ``config`` or ``env`` block was edited (naming the field),
            a diverged run (non-finite
            objectives); :class:`~netmorl.experiments.run_store.store.ClaimError` when another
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
                entered, on_rows,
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
    on_rows: Callable[[list[dict[str, Any]]], None] | None = None,
) -> dict[str, Any]:
    """The body of :func:`run`, with ``path`` claimed by this process (``entered``: the
    :func:`time.perf_counter` at which :func:`run` was called)."""
    from netmorl.algos import runner
    from netmorl.experiments.run_store.timing import compile_clock, process_seconds

    env, cfg = compiled.env, compiled.cfg
    objectives = tuple(problem_spec(env).objectives)
    if resume:  # the claim is ours: no live writer owns a temporary file here
        remove_leftover_temporaries(path)
        _check_config_record(path, spec, env, cfg)
    if resume and (path / CHECKPOINT_FILE).is_file():
        try:
            ckpt = load_checkpoint(path, spec, template=initial)
        except ValueError as err:
            raise _unusable_checkpoint(path, err) from None
        if not np.array_equal(ckpt.key, _key_array(loop_key)):
            raise ValueError(f"{path / CHECKPOINT_FILE} holds another key than seed {spec.seed}")
        state, prior_rows, start = ckpt.state, ckpt.rows, ckpt.iteration
        if start >= spec.iterations:
            return _repair_finished(path, spec, env, prior_rows, compiled, state)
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
        if on_rows is not None:
            on_rows(list(new_rows))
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
    with compile_clock() as compile_seconds, run_progress(progress, spec, start) as notify:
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
    summary = summarize(spec, env, rows, compiled.exact,
                        sampled=sampled_measures_of(compiled, state))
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
    ``compile_s`` JAX compilation during the iterations
    (:func:`~netmorl.experiments.run_store.timing.compile_clock`), ``run_s`` the rest of the
    iterations and their exact evaluations,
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
    from netmorl.algos import host_runner
    from netmorl.algos.runner import Compiled

    env, cfg = spec.validate()
    algorithm = algos.get(spec.algo)
    if host_runner.is_host(env):  # an outside simulator: host iterations around collect
        algorithm = host_runner.for_host(algorithm, env)
    return Compiled(algorithm, env, cfg)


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
            "n": problem_spec(env).n,
            "objectives": list(problem_spec(env).objectives),
            "horizon": problem_spec(env).horizon,
            "gamma": np.asarray(problem_spec(env).gamma).tolist(),
        },
        "checkpoint_every": checkpoint_every,
        "netmorl_version": __version__,
    }


def summarize(
    spec: RunSpec, env: Any, rows: Sequence[dict[str, Any]], evaluator: Any = None,
    sampled: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The summary of a finished run's rows (``evaluator``: the env's exact evaluator where
    the caller holds one, :attr:`~netmorl.algos.runner.Compiled.exact`; ``sampled``: the
    final policy's Monte Carlo measures, :func:`sampled_measures_of`, kept as ``sampled``).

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
        "n_agents": problem_spec(env).n,
        "objectives": list(problem_spec(env).objectives),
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
        **({"J_stderr": steps[-1]["J_heldout_stderr"]} if "J_heldout_stderr" in
           (steps[-1] if steps else {}) else {}),
        **({} if sampled is None else {"sampled": sampled}),
        "status": "ok",
        "netmorl_version": __version__,
    }


#: Held-out evaluation seeds and episodes per seed of a summary's Monte Carlo J.
SAMPLED_SEEDS, SAMPLED_EPISODES_PER_SEED = 4, 16


def sampled_measures_of(compiled: Compiled, state: Any) -> dict[str, Any] | None:
    """The final policy's sampled measures (:func:`netmorl.experiments.fronts.sampled.
    sampled_measures`: Monte Carlo J on :data:`SAMPLED_SEEDS` held-out seeds with its
    bootstrap interval, the hypervolume to the environment's reference point, and the
    additive ε to its shipped sampled reference front where one is of these arguments), for
    an environment without an exact evaluator and an algorithm that acts on observations
    (:attr:`~netmorl.algos.registry.Algorithm.sampled_policy`, as neural GT-MOAC's); else
    None."""
    from netmorl.experiments.fronts import sampled

    env = compiled.env
    make_policy = compiled.algorithm.sampled_policy
    if compiled.exact is not None or make_policy is None or not hasattr(env, "observed_spec"):
        return None
    policy = make_policy(state, env, compiled.cfg)
    front = sampled.shipped_front(env)
    return sampled.sampled_measures(
        env, policy, front=front, seeds=sampled.evaluation_seeds(SAMPLED_SEEDS),
        episodes_per_seed=SAMPLED_EPISODES_PER_SEED)


def _results_of_rows(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary's results that follow from the metrics rows alone (exact where the last
    row has exact values), as JSON gives them back: what a summary must agree with."""
    steps = [r for r in rows if r["iteration"] >= 0]
    last = steps[-1] if steps else {}
    exact = "J_exact" in last
    ps_exact = "ps_exact" in last
    results = {
        "iterations_recorded": len(steps),
        # A host run's J is its Monte Carlo estimate on held-out episodes (host_runner).
        "J": last.get("J_exact") if exact else last.get("J_heldout", last.get("J_sample")),
        "J_exact": exact,
        "pareto_stationarity": last.get("ps_exact") if ps_exact else last.get("ps_sample"),
        "pareto_stationarity_exact": ps_exact,
        "lambda": last.get("lambda", last.get("lambda_exact")),
        "agent_steps": int(sum(r.get("agent_steps", 0) for r in steps)),
    }
    return dict(json.loads(json.dumps(store.json_safe(results))))


def _repair_finished(
    path: Path, spec: RunSpec, env: Any, rows: Sequence[dict[str, Any]], compiled: Compiled,
    state: Any,
) -> dict[str, Any]:
    """A finished run resumed: ``metrics.csv`` and the summary rebuilt from the checkpoint's
    ``rows`` (and its final ``state``) where they do not hold exactly what the rows say; the
    summary returned."""
    objectives = tuple(problem_spec(env).objectives)
    if _metrics_text_on_disk(path) != _metrics_text(rows, objectives):
        _write_metrics(path, rows, objectives)
    try:
        summary = load_summary(path)
        if _summary_disagrees(summary, rows) is None and summary["seed"] == spec.seed:
            return summary
    except (FileNotFoundError, ValueError):
        pass
    summary = summarize(spec, env, rows, sampled=sampled_measures_of(compiled, state))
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


def _unusable_checkpoint(path: Path, err: ValueError) -> ValueError:
    """``err`` of a checkpoint that cannot be resumed (corrupt, of another spec or shape),
    with how to go on: the state it held is lost, so the run trains again from the start."""
    kept = ""
    with contextlib.suppress(FileNotFoundError, ValueError):
        load_summary(path)
        kept = f"; until then its {SUMMARY_FILE} and {METRICS_FILE} stay as they are"
    return ValueError(
        f"{err}; to recover, delete {path / CHECKPOINT_FILE} (or move it away), then resume "
        f"the run (netmorl train --resume --out {path}) or re-run the sweep: it trains again "
        f"from the start with the same seed{kept}"
    )


def _check_config_record(path: Path, spec: RunSpec, env: Any, cfg: Any) -> None:
    """The ``config`` and ``env`` blocks of a resumed run's ``config.json`` are those its spec
    rebuilds: a value edited by hand is a ``ValueError`` naming the field, never kept while
    the run trains with another. Whose run the file is, is checked with the checkpoint
    (:func:`_check_config_spec`); an unreadable file is rewritten."""
    try:
        saved = store.read_json(path / CONFIG_FILE)
    except (FileNotFoundError, ValueError):
        return
    if not isinstance(saved, dict):
        return
    record = json.loads(json.dumps(store.json_safe(_config_record(spec, env, cfg, 0))))
    rebuilt = {block: record[block] for block in ("config", "env")}
    found = record_difference(saved, rebuilt)
    if found is not None:
        field, was, wanted = found
        raise ValueError(
            f"{path / CONFIG_FILE}: {field} is {json.dumps(was)}, but the spec of "
            f"{spec.run_name()} gives {json.dumps(wanted)} (edited by hand, or another "
            "netmorl's default?); put it back, or train the changed run into a new directory"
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
    if spec is not None:  # a preset that changed since the run: the same spec, another config
        try:
            wanted = json.loads(json.dumps(store.json_safe(dataclasses.asdict(spec.config()))))
        except ValueError as err:
            return str(err)
        found = record_difference(config.get("config"), wanted, "config")
        if found is not None:
            where, was, now = found
            return (f"{CONFIG_FILE} has {where} {json.dumps(was)}, where the spec now gives "
                    f"{json.dumps(now)}")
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


def is_finished(out_dir: str | Path, spec: RunSpec | None = None) -> bool:
    """``out_dir`` holds a finished run (of ``spec``, when given) whose files agree
    (:func:`unfinished_reason`)."""
    return unfinished_reason(out_dir, spec) is None
