"""Sweeps: many runs into one store, serially, on local processes, or as Ray tasks.

A sweep directory holds::

    out_dir/sweep.json            the specs of the sweep (and the backend)
    out_dir/runs/<run_name>/      one run directory per spec (netmorl.experiments.run)
    out_dir/sweep.lock            the claim of the driver running the sweep (PID, host)
    out_dir/results.csv           one row per run: run_name, algo, preset, seed, env.<arg>,
                                  the overrides, status (ok|failed|unfinished), error,
                                  attempts, J_<objective>, J_exact, pareto_stationarity,
                                  lambda_<objective>, wall_time_s, agent_steps
    out_dir/report.md             one row per grid point (:func:`write_report`, written by
                                  ``netmorl sweep``)

``results.csv`` is rewritten (atomically) after every finished run, so a killed sweep leaves
a valid table of what it finished. Re-running the sweep **skips finished runs** (their files
agree, :func:`~netmorl.experiments.run.unfinished_reason`; their ``attempts`` is 0), resumes
unfinished ones from their checkpoints and runs the rest. A run that raises is tried once
more (``retries``), from its checkpoint when it has one, and then recorded as ``failed`` with
its error: never silently dropped.

A second sweep into the same directory **merges**: ``sweep.json`` and ``results.csv`` list
the runs of both, one row per run directory, rebuilt from the run directories (a run of the
earlier sweep that did not finish keeps its ``failed`` row, or is ``unfinished``). Two sweeps
at once into one directory are refused (the claim), and a run directory that a live process
trains into is never written by another (the run's own claim): such a run is recorded as
failed, naming the owner.

Backends:

* ``serial``: in this process, one after another;
* ``process``: a :class:`~concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start
  method (JAX is not fork-safe), ``workers`` processes, which end when the driver ends, even
  when it is killed (``PR_SET_PDEATHSIG`` on Linux, a watch on the parent elsewhere);
* ``ray`` (the ``ray`` extra): each run a Ray task with one CPU (``max_retries=1`` covers a
  crashed worker; exceptions are retried by the task itself). ``address`` joins an existing
  cluster (``ray.init(address=...)``, the run directories should then be on a filesystem the
  nodes share; a task also ships its files back and the driver writes those that did not
  arrive); without it a local Ray with ``workers`` CPUs is started and shut down at the end.
  Ray is started before anything is written: when it cannot start, the sweep raises one
  ``ValueError`` saying why and leaves the directory as it was.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import itertools
import json
import multiprocessing
import os
import re
import secrets
import signal
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from netmorl.experiments import store
from netmorl.experiments.run import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    METRICS_FILE,
    SUMMARY_FILE,
    compile_spec,
    describe_row,
    load_summary,
    run,
    unfinished_reason,
)
from netmorl.experiments.run import CLAIM_FILE as RUN_CLAIM_FILE
from netmorl.experiments.spec import RunSpec

if TYPE_CHECKING:
    from netmorl.algos.runner import Compiled

__all__ = [
    "BACKENDS",
    "REPORT_FILE",
    "RESULTS_FILE",
    "SWEEP_FILE",
    "grid_points",
    "grid_specs",
    "load_results",
    "parse_grid",
    "parse_seeds",
    "report_table",
    "results_columns",
    "sweep",
    "write_report",
]

BACKENDS: tuple[str, ...] = ("serial", "process", "ray")
RESULTS_FILE = "results.csv"
SWEEP_FILE = "sweep.json"
RUNS_DIR = "runs"
CLAIM_FILE = "sweep.lock"

Outcome = dict[str, Any]


# ---- building the specs ------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` → 0…9, ``"0,3,7"`` → [0, 3, 7], ``"4"`` → [4]; ranges and lists mix
    (``"0-2,10"``)."""
    seeds: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise ValueError(f"bad seeds {text!r}: expected e.g. 0-9, 0,3,7 or 4")
        lo = int(match.group(1))
        hi = int(match.group(2)) if match.group(2) is not None else lo
        if hi < lo:
            raise ValueError(f"bad seeds {text!r}: range {part} runs backwards")
        seeds.extend(range(lo, hi + 1))
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"bad seeds {text!r}: a seed appears twice")
    return seeds


def parse_grid(text: str) -> tuple[str, list[str]]:
    """``"kappa=0,1,2"`` → ``("kappa", ["0", "1", "2"])``.

    Values are separated by ``,``, or by ``;`` when a value itself holds commas
    (``"preference=1,0;0,1"``). The key is a config field, ``preset``, or ``env.<argument>``
    for an environment argument (``env.network=3-3-2,5-5-5-3``).
    """
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_]\w*)?", key):
        raise ValueError(f"bad grid {text!r}: expected key=v1,v2,..., such as kappa=0,1,2")
    separator = ";" if ";" in values else ","
    items = [v.strip() for v in values.split(separator)]
    if not items or any(not v for v in items):
        raise ValueError(f"bad grid {text!r}: an empty value")
    if len(set(items)) != len(items):
        raise ValueError(f"bad grid {text!r}: a value appears twice")
    return key, items


def grid_specs(
    base: RunSpec, grid: Mapping[str, Sequence[Any]], seeds: Sequence[int]
) -> list[RunSpec]:
    """One spec per point of the grid's product and seed (seeds vary fastest).

    Args:
        base: the spec every run starts from.
        grid: key → values; a key is ``preset``, ``env.<argument>`` or a config field
            (values as text are parsed with the field's type, the environment's
            declared one for ``env.<argument>``).
        seeds: the seeds of each grid point.

    Raises:
        ValueError: an unknown key or a bad value (naming it).
    """
    from netmorl.envs import registry
    from netmorl.envs.arguments import parse_value

    if not seeds:
        raise ValueError("a sweep needs at least one seed")
    keys = list(grid)
    specs: list[RunSpec] = []
    for values in itertools.product(*(grid[k] for k in keys)):
        preset = base.preset
        env_kwargs = dict(base.env_kwargs)
        overrides = dict(base.overrides)
        for key, value in zip(keys, values, strict=True):
            if key == "preset":
                preset = str(value)
            elif key.startswith("env."):
                name = key[len("env.") :]
                env_kwargs[name] = (parse_value(registry().get(base.env_id), name, value)
                                    if isinstance(value, str) else value)
            elif key in ("seed", "iterations", "eval_every", "algo"):
                raise ValueError(
                    f"grid key {key!r} is not a config field; use the sweep's own option for it"
                )
            else:
                overrides[key] = value
        for seed in seeds:
            specs.append(
                RunSpec(
                    env_id=base.env_id,
                    env_kwargs=env_kwargs,
                    algo=base.algo,
                    preset=preset,
                    overrides=overrides,
                    iterations=base.iterations,
                    seed=int(seed),
                    eval_every=base.eval_every,
                )
            )
    return specs


# ---- one task ----------------------------------------------------------------------------
class _SharedCompile:
    """The compiled algorithm of the configuration whose seeds run now, handed to each of
    them (:func:`netmorl.experiments.run.run`'s ``compiled``) so that they compile once. The
    serial backend runs the seeds of a configuration one after another (:func:`grid_specs`
    puts seeds fastest), so one configuration is held at a time."""

    def __init__(self) -> None:
        self._point: str | None = None
        self._compiled: Compiled | None = None

    def get(self, spec: RunSpec) -> Compiled:
        point = json.dumps({**spec.to_dict(), "seed": None}, sort_keys=True)
        if self._compiled is None or point != self._point:
            self._compiled = None  # the last configuration's programs go before the next's
            self._compiled, self._point = compile_spec(spec), point
        return self._compiled


def _execute(
    spec_data: dict[str, Any],
    run_dir: str,
    retries: int,
    checkpoint_every: int,
    ship_files: bool = False,
    shared: _SharedCompile | None = None,
) -> Outcome:
    """Run one spec into ``run_dir`` (in whichever process or node the backend chose),
    trying ``1 + retries`` times; never raises. ``shared`` hands the run the compiled
    algorithm of its configuration (serial backend).

    Returns:
        ``{"run_name", "status": "ok"|"failed", "error", "attempts", "summary", "files"}``
        with ``files`` the run's files as bytes when ``ship_files`` (for Ray clusters whose
        nodes do not share the driver's filesystem).
    """
    spec = RunSpec.from_dict(spec_data)
    path = Path(run_dir)
    error = ""
    for attempt in range(1, retries + 2):
        try:
            # A directory a run was started in is resumed: from its checkpoint, or from the
            # start when it was killed before one (its stale claim is taken over).
            resume = any((path / name).is_file() for name in (CHECKPOINT_FILE, CONFIG_FILE))
            resume = resume or (path / RUN_CLAIM_FILE).is_file()
            compiled = shared.get(spec) if shared is not None else None
            summary = run(spec, path, resume=resume, progress=False,
                          checkpoint_every=checkpoint_every, compiled=compiled)
        except Exception as err:  # any failure of a run is recorded, not raised
            error = f"{type(err).__name__}: {err}".splitlines()[0]
            continue
        files: dict[str, bytes] = {}
        if ship_files:
            for name in (CONFIG_FILE, METRICS_FILE, CHECKPOINT_FILE, SUMMARY_FILE):
                files[name] = (path / name).read_bytes()
        return {
            "run_name": spec.run_name(),
            "status": "ok",
            "error": "",
            "attempts": attempt,
            "summary": summary,
            "files": files,
        }
    return {
        "run_name": spec.run_name(),
        "status": "failed",
        "error": error,
        "attempts": retries + 1,
        "summary": None,
        "files": {},
    }


# ---- the sweep ---------------------------------------------------------------------------
def sweep(
    specs: Sequence[RunSpec],
    out_dir: str | Path,
    *,
    backend: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    progress: bool | Callable[[Outcome], None] = True,
    retries: int = 1,
    checkpoint_every: int = 50,
) -> list[dict[str, Any]]:
    """Run every spec into ``out_dir/runs/<run_name>`` (module docstring for the store).

    Args:
        specs: the runs (distinct).
        out_dir: the sweep directory.
        backend: ``serial``, ``process`` or ``ray``.
        workers: parallel runs (default: the CPU count); ignored by ``serial``.
        address: a Ray cluster to join (``ray`` only).
        progress: ``True`` for a rich bar of runs done, ``False`` for none, or a callable
            given each run's outcome.
        retries: extra attempts of a run that raises.
        checkpoint_every: checkpoint interval of each run.

    Returns:
        The rows of ``results.csv``, in the order of ``specs``.

    Raises:
        ValueError: no specs, duplicate specs, a bad spec (every spec is validated before
            anything is written), a bad backend or worker count.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {list(BACKENDS)}")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if address is not None and backend != "ray":
        raise ValueError(f"address {address!r} needs the ray backend, not {backend!r}")
    if not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
    specs = list(specs)
    if not specs:
        raise ValueError("a sweep needs at least one run spec")
    names = [s.run_name() for s in specs]
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"the sweep lists the same run twice: {twice}")
    objectives: dict[str, tuple[str, ...]] = {}
    for spec in specs:
        env, _ = spec.validate()
        objectives[spec.run_name()] = tuple(env.spec.objectives)
    if backend == "ray":
        _import_ray()  # a missing extra is reported before anything is written

    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"{root} exists and is not a directory")
    created = [d for d in (root, root / RUNS_DIR) if not d.exists()]
    try:
        root.mkdir(parents=True, exist_ok=True)
        with store.claim(root, CLAIM_FILE, take_over_stale=True, what="sweep directory"):
            (root / RUNS_DIR).mkdir(exist_ok=True)
            return _sweep_claimed(
                specs, objectives, root, backend, workers, address, progress, retries,
                checkpoint_every,
            )  # fmt: skip
    except _NoRay:
        for directory in reversed(created):  # leave the directory as it was
            with contextlib.suppress(OSError):
                directory.rmdir()
        raise
    except OSError as err:
        raise ValueError(
            f"cannot write the sweep directory {root} ({err.strerror or err}); free space "
            "or choose another directory, then run the sweep again (finished runs are kept)"
        ) from None


def _sweep_claimed(
    specs: list[RunSpec],
    objectives: dict[str, tuple[str, ...]],
    root: Path,
    backend: str,
    workers: int | None,
    address: str | None,
    progress: bool | Callable[[Outcome], None],
    retries: int,
    checkpoint_every: int,
) -> list[dict[str, Any]]:
    """The body of :func:`sweep`, with ``root`` claimed by this process."""
    from netmorl import __version__

    earlier = _earlier_specs(root)
    names = {s.run_name() for s in specs}
    everything = [s for s in earlier if s.run_name() not in names] + specs
    for spec in everything:
        if spec.run_name() not in objectives:
            env, _ = spec.validate()
            objectives[spec.run_name()] = tuple(env.spec.objectives)
    earlier_rows = _earlier_rows(root)

    outcomes: dict[str, Outcome] = {}
    pending: list[RunSpec] = []
    for spec in everything:
        run_dir = root / RUNS_DIR / spec.run_name()
        reason = unfinished_reason(run_dir, spec)
        if reason is None:
            outcomes[spec.run_name()] = {
                "run_name": spec.run_name(),
                "status": "ok",
                "error": "",
                "attempts": 0,
                "summary": load_summary(run_dir),
            }
        elif spec.run_name() in names:
            pending.append(spec)
        else:  # a run of an earlier sweep into this directory, not asked for now
            old = earlier_rows.get(spec.run_name(), {})
            failed = old.get("status") == "failed"
            outcomes[spec.run_name()] = {
                "run_name": spec.run_name(),
                "status": "failed" if failed else "unfinished",
                "error": old.get("error", "") if failed else reason,
                "attempts": _number(old.get("attempts", "")) or 0,
                "summary": None,
            }

    started_ray = _start_ray(workers, address) if backend == "ray" and pending else False
    try:
        store.atomic_write_json(
            root / SWEEP_FILE,
            {
                "specs": [s.to_dict() for s in everything],
                "backend": backend,
                "netmorl_version": __version__,
            },
        )
        columns = results_columns(everything, objectives)

        def write_results() -> None:
            rows = [
                _result_row(s, outcomes[s.run_name()], objectives[s.run_name()])
                for s in everything
                if s.run_name() in outcomes
            ]
            store.atomic_write_csv(root / RESULTS_FILE, rows, columns)

        with _sweep_progress(progress, len(specs), len(specs) - len(pending)) as notify:
            write_results()
            for outcome in _dispatch(
                backend, pending, root, workers, address, retries, checkpoint_every
            ):
                outcomes[outcome["run_name"]] = outcome
                write_results()
                notify(outcome)
    finally:
        if started_ray:
            _import_ray().shutdown()
    return [_result_row(s, outcomes[s.run_name()], objectives[s.run_name()]) for s in specs]


def _earlier_specs(root: Path) -> list[RunSpec]:
    """The specs of an earlier sweep into ``root`` (its ``sweep.json``), in its order."""
    if not (root / SWEEP_FILE).is_file():
        return []
    data = store.read_json(root / SWEEP_FILE)
    try:
        return [RunSpec.from_dict(d) for d in data["specs"]]
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(
            f"{root / SWEEP_FILE} is not a sweep's record ({err}); choose another directory"
        ) from None


def _earlier_rows(root: Path) -> dict[str, dict[str, str]]:
    """The rows of an earlier ``results.csv`` by run name (none where it is unreadable)."""
    try:
        return {row.get("run_name") or "": row for row in store.read_csv(root / RESULTS_FILE)}
    except (FileNotFoundError, ValueError):
        return {}


def _dispatch(
    backend: str,
    specs: Sequence[RunSpec],
    root: Path,
    workers: int | None,
    address: str | None,
    retries: int,
    checkpoint_every: int,
) -> Iterator[Outcome]:
    """The outcome of each spec, as each finishes."""
    if not specs:
        return
    jobs = [(s.to_dict(), str((root / RUNS_DIR / s.run_name()).resolve())) for s in specs]
    if backend == "serial":
        shared = _SharedCompile()
        for data, run_dir in jobs:
            yield _execute(data, run_dir, retries, checkpoint_every, shared=shared)
    elif backend == "process":
        yield from _dispatch_processes(jobs, workers, retries, checkpoint_every)
    else:
        yield from _dispatch_ray(jobs, workers, address, retries, checkpoint_every)


def _dispatch_processes(
    jobs: Sequence[tuple[dict[str, Any], str]],
    workers: int | None,
    retries: int,
    checkpoint_every: int,
) -> Iterator[Outcome]:
    context = multiprocessing.get_context("spawn")  # JAX's threads do not survive a fork
    count = min(workers or os.cpu_count() or 1, len(jobs))
    with ProcessPoolExecutor(
        max_workers=count,
        mp_context=context,
        initializer=_end_with_driver,
        initargs=(os.getpid(),),
    ) as pool:
        futures = {
            pool.submit(_execute, data, run_dir, retries, checkpoint_every): data
            for data, run_dir in jobs
        }
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as err:  # the worker process died (BrokenProcessPool, ...)
                yield _crashed(futures[future], err)


def _end_with_driver(driver_pid: int) -> None:
    """Initializer of a worker process: end it when the driver ends, even by ``SIGKILL``, so
    that no orphan goes on writing into the run directories that a rerun uses."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            pr_set_pdeathsig = 1
            if ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL) == 0:
                if os.getppid() != driver_pid:  # the driver died before the prctl
                    os._exit(1)
                return
    threading.Thread(target=_watch_driver, args=(driver_pid,), daemon=True).start()


def _watch_driver(driver_pid: int) -> None:
    """Where there is no parent-death signal: end this process once its parent is gone."""
    while os.getppid() == driver_pid:
        time.sleep(0.5)
    os._exit(1)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ValueError("the ray backend needs Ray: pip install 'netmorl[ray]'") from None
    return ray


def _dispatch_ray(
    jobs: Sequence[tuple[dict[str, Any], str]],
    workers: int | None,
    address: str | None,
    retries: int,
    checkpoint_every: int,
) -> Iterator[Outcome]:
    ray = _import_ray()  # sweep() has started it
    # max_retries: a crashed worker process; exceptions are retried inside _execute.
    task = ray.remote(num_cpus=1, max_retries=1)(_execute)
    refs = {
        task.remote(data, run_dir, retries, checkpoint_every, True): (data, run_dir)
        for data, run_dir in jobs
    }
    waiting = list(refs)
    while waiting:
        done, waiting = ray.wait(waiting, num_returns=1)
        for ref in done:
            data, run_dir = refs[ref]
            try:
                outcome = ray.get(ref)
            except Exception as err:  # the task's worker died twice, or Ray failed
                yield _crashed(data, err)
                continue
            _receive_files(Path(run_dir), outcome.pop("files", {}))
            yield outcome


class _NoRay(ValueError):
    """Ray could not start: nothing of the sweep has been written."""


def _start_ray(workers: int | None, address: str | None) -> bool:
    """Start (or join, with ``address``) Ray unless it runs already; whether it was started.

    Raises:
        ValueError: Ray cannot start or the cluster cannot be joined (one line saying why).
    """
    ray = _import_ray()
    if ray.is_initialized():
        return False
    with warnings.catch_warnings():
        # Ray starts its daemons with subprocess (fork and exec at once), which JAX's
        # fork warning cannot tell from a bare fork.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        where = f"join the Ray cluster at {address}" if address else "start a local Ray"
        if address is None:
            try:
                _local_ray_token()
            except OSError as err:  # before Ray is touched: a failed shutdown would leave
                # Ray's driver holding "no token" for the rest of the process
                raise _NoRay(f"could not {where} (cannot write its token: {err}); nothing was "
                             "written") from None
        try:
            if address is not None:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(
                    num_cpus=workers or os.cpu_count() or 1,
                    include_dashboard=False,
                    log_to_driver=False,
                )
        except Exception as err:  # Ray raises many kinds; all mean "no cluster"
            with contextlib.suppress(Exception):
                ray.shutdown()
            reason = " ".join(f"{type(err).__name__}: {err}".split())[:300]
            raise _NoRay(f"could not {where} ({reason}); nothing was written") from None
    return True


def _local_ray_token() -> None:
    """Keep a local Ray's authentication token out of the home directory.

    A bare ``ray.init()`` writes ``~/.ray/auth_token`` when no token exists. Unless the user
    has one (``RAY_AUTH_TOKEN_PATH``, or that file), the token of the throwaway local
    cluster goes to Ray's own temporary folder (``$RAY_TMPDIR`` or the system's, then
    ``ray/``), readable by the user only, and ``RAY_AUTH_TOKEN_PATH`` points there.
    The token is made once per process: Ray's driver keeps the first token it read, so a
    second local cluster of the same process must be started with that same token.
    """
    if "RAY_AUTH_TOKEN_PATH" in os.environ or (Path.home() / ".ray" / "auth_token").exists():
        return
    folder = Path(os.environ.get("RAY_TMPDIR") or tempfile.gettempdir()) / "ray"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"netmorl-auth-token-{os.getpid()}"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(_process_token())
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(path)


@functools.cache
def _process_token() -> str:
    """This process's token for the local Ray clusters it starts (made on first use)."""
    return secrets.token_hex(32)


def _receive_files(run_dir: Path, files: Mapping[str, bytes]) -> None:
    """Write the files a remote task shipped back where they did not arrive (a node that
    does not share the driver's filesystem); on a shared filesystem there is nothing to do."""
    if not files or (run_dir / SUMMARY_FILE).is_file():
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in (CONFIG_FILE, METRICS_FILE, CHECKPOINT_FILE, SUMMARY_FILE):  # summary last
        if name in files:
            store.atomic_write_bytes(run_dir / name, files[name])


def _crashed(spec_data: dict[str, Any], err: BaseException) -> Outcome:
    spec = RunSpec.from_dict(spec_data)
    message = f"{type(err).__name__}: {err}".splitlines()[0]
    return {
        "run_name": spec.run_name(),
        "status": "failed",
        "error": message,
        "attempts": 0,
        "summary": None,
    }


# ---- results.csv -------------------------------------------------------------------------
def results_columns(specs: Sequence[RunSpec], objectives: Mapping[str, Sequence[str]]) -> list[str]:
    """The header of ``results.csv`` for these specs (module docstring)."""
    env_keys = sorted({k for s in specs for k in s.env_kwargs})
    override_keys = sorted({k for s in specs for k in s.overrides})
    names: dict[str, None] = {}
    for spec in specs:
        names.update(dict.fromkeys(objectives[spec.run_name()]))
    return [
        "run_name",
        "algo",
        "preset",
        "seed",
        "iterations",
        *(f"env.{k}" for k in env_keys),
        *override_keys,
        "status",
        "error",
        "attempts",
        *(f"J_{o}" for o in names),
        "J_exact",
        "pareto_stationarity",
        *(f"lambda_{o}" for o in names),
        "wall_time_s",
        "agent_steps",
    ]


def _cell(value: Any) -> Any:
    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return value


def _result_row(spec: RunSpec, outcome: Outcome, objectives: Sequence[str]) -> dict[str, Any]:
    row: dict[str, Any] = {
        "run_name": spec.run_name(),
        "algo": spec.algo,
        "preset": spec.preset,
        "seed": spec.seed,
        "iterations": spec.iterations,
        **{f"env.{k}": _cell(v) for k, v in spec.env_kwargs.items()},
        **{k: _cell(v) for k, v in spec.overrides.items()},
        "status": outcome["status"],
        "error": outcome["error"],
        "attempts": outcome["attempts"],
    }
    summary = outcome.get("summary")
    if summary:
        for name, value in zip(objectives, summary.get("J") or [], strict=False):
            row[f"J_{name}"] = value
        for name, value in zip(objectives, summary.get("lambda") or [], strict=False):
            row[f"lambda_{name}"] = value
        row["J_exact"] = summary.get("J_exact")
        row["pareto_stationarity"] = summary.get("pareto_stationarity")
        row["wall_time_s"] = summary.get("wall_time_s")
        row["agent_steps"] = summary.get("agent_steps")
    return row


def load_results(out_dir: str | Path) -> list[dict[str, Any]]:
    """The rows of ``out_dir/results.csv``: numbers as numbers, empty cells as ``None``.

    Raises:
        FileNotFoundError: no such sweep directory or no results.csv in it.
        ValueError: an unreadable results.csv.
    """
    root = Path(out_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"sweep directory {root} does not exist")
    rows = store.read_csv(root / RESULTS_FILE)
    return [{k: _number(v) for k, v in row.items()} for row in rows]


def _number(text: str) -> Any:
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            continue
    return text


# ---- report.md ---------------------------------------------------------------------------
REPORT_FILE = "report.md"


def grid_points(specs: Sequence[RunSpec]) -> dict[str, list[RunSpec]]:
    """The specs grouped by grid point (all but the seed), in first-seen order, each keyed
    by a short label: ``algo/preset`` and the environment arguments and overrides that
    differ between grid points."""
    def key(spec: RunSpec) -> str:
        data = spec.to_dict()
        data.pop("seed")
        return json.dumps(data, sort_keys=True)

    groups: dict[str, list[RunSpec]] = {}
    for spec in specs:
        groups.setdefault(key(spec), []).append(spec)
    firsts = [group[0] for group in groups.values()]
    settings = [{**{f"env.{k}": v for k, v in s.env_kwargs.items()}, **s.overrides}
                for s in firsts]
    names = sorted({k for entry in settings for k in entry})
    varying = [k for k in names if len({json.dumps(e.get(k)) for e in settings}) > 1]
    out: dict[str, list[RunSpec]] = {}
    for first, entry, group in zip(firsts, settings, groups.values(), strict=True):
        parts = [f"{k}={_cell(entry[k])}" for k in varying if k in entry]
        label = f"{first.algo}/{first.preset}" + (f" {' '.join(parts)}" if parts else "")
        out[label] = group
    return out


def _spread(values: Sequence[float], fmt: str) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return "—"
    if arr.size == 1:
        return format(float(arr[0]), fmt)
    return f"{format(float(arr.mean()), fmt)} ± {format(float(arr.std()), fmt)}"


def report_table(specs: Sequence[RunSpec], summaries: Mapping[str, dict[str, Any]]) -> str:
    """The Markdown table of a sweep: one row per grid point. Columns: the grid point; the
    seeds finished of those asked for; per objective the final ``J`` as mean ± std over
    seeds, then every seed's value in seed order; PS (mean ± std); seconds per run (the
    summary's ``total_s``, else ``wall_time_s``) as median [min–max].

    Args:
        specs: the sweep's specs.
        summaries: run name → ``summary.json`` of each finished run.
    """
    points = grid_points(specs)
    objectives: list[str] = []
    for summary in summaries.values():
        objectives += [o for o in summary.get("objectives", []) if o not in objectives]
    header = ["grid point", "seeds done", *(f"J[{o}]" for o in objectives), "PS",
              "time / run (s)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, group in points.items():
        done = [summaries[s.run_name()] for s in group if s.run_name() in summaries]
        cells = [label.replace("|", "\\|"), f"{len(done)} of {len(group)}"]
        for name in objectives:
            values = [d["J"][d["objectives"].index(name)] for d in done
                      if name in d.get("objectives", []) and d.get("J")]
            per_seed = ", ".join(f"{v:.3f}" for v in values)
            cells.append(f"{_spread(values, '.3f')} ({per_seed})" if len(values) > 1
                         else _spread(values, ".3f"))
        ps = [d["pareto_stationarity"] for d in done if d.get("pareto_stationarity") is not None]
        cells.append(_spread(ps, ".2e"))
        times = np.asarray([d.get("total_s", d.get("wall_time_s")) for d in done], dtype=float)
        cells.append("—" if times.size == 0 else format(float(np.median(times)), ".3g")
                     + ("" if times.size == 1 else
                        f" [{float(times.min()):.3g}–{float(times.max()):.3g}]"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(out_dir: str | Path, specs: Sequence[RunSpec]) -> Path:
    """``out_dir/report.md``: :func:`report_table`, what its columns are, and the full run
    names of each grid point (those that failed or are unfinished marked)."""
    root = Path(out_dir)
    summaries: dict[str, dict[str, Any]] = {}
    for spec in specs:
        try:
            summaries[spec.run_name()] = load_summary(root / RUNS_DIR / spec.run_name())
        except (FileNotFoundError, ValueError):
            continue
    exact = all(s.get("J_exact") for s in summaries.values())
    lines = [
        f"# Sweep `{root.name}`: {len(summaries)} of {len(specs)} runs finished",
        "",
        report_table(specs, summaries),
        "",
        f"`J[m]`: the {'exact' if exact else 'sampled (where not exact)'} objective at the "
        "final θ, the expected discounted sum of the rewards (negative costs: closer to 0 is "
        "better), mean ± std over the finished seeds and, in brackets, each seed's value in "
        "seed order. `PS`: Pareto-stationarity at the final θ (mean ± std); a small PS says "
        "the run stopped near some Pareto-stationary point, not that it is a good one: read "
        "it with the J columns. `time / run`: seconds of a whole run (start-up, JAX "
        "compilation, iterations), median [min–max] over seeds.",
        "",
        "## Runs",
        "",
    ]
    for label, group in grid_points(specs).items():
        names = ", ".join(
            f"`{s.run_name()}`" + ("" if s.run_name() in summaries else " (not finished)")
            for s in group
        )
        lines.append(f"* {label}: {names}")
    return store.atomic_write_text(root / REPORT_FILE, "\n".join(lines) + "\n")


# ---- progress ----------------------------------------------------------------------------
@contextlib.contextmanager
def _sweep_progress(
    progress: bool | Callable[[Outcome], None], total: int, done: int
) -> Iterator[Callable[[Outcome], None]]:
    if callable(progress):
        yield progress
        return
    if not progress:
        yield lambda outcome: None
        return
    from netmorl.experiments.progress import UnitProgress, format_seconds

    bar = UnitProgress("runs", total, done=done, title="sweep")
    failed = 0

    def notify(outcome: Outcome) -> None:
        nonlocal failed
        failed += outcome["status"] != "ok"
        summary = outcome.get("summary") or {}
        exact = summary.get("J_exact", False)
        info = describe_row(
            {
                "J_exact" if exact else "J_sample": summary.get("J"),
                "ps_exact" if exact else "ps_sample": summary.get("pareto_stationarity"),
            }
        )
        took = summary.get("total_s", summary.get("wall_time_s"))
        if took is not None and outcome.get("attempts"):
            info += f" in {format_seconds(float(took))}"
        text = (
            f"{outcome['run_name']} {info}"
            if outcome["status"] == "ok"
            else f"{outcome['run_name']} FAILED: {outcome.get('error', '')}"
        )
        if failed:
            text += f" ({failed} failed)"
        bar.advance(text)

    with bar:
        yield notify
