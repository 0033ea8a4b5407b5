"""The ``netmorl`` command.

::

    netmorl envs                                        registered environments, arguments
    netmorl show robot-paths-v0 --network 3-3-2 --out net.png
    netmorl train --algo gtmoac --network 3-3-2 --kappa 1 --iterations 500 --out runs/a
    netmorl train --out runs/a --resume                 continue from the checkpoint
    netmorl sweep --algo gtmoac --seeds 0-9 --grid kappa=0,1,2 --backend ray --out sweeps/k
    netmorl reproduce paper --quick --out study         the paper's study, report.md + plots
    netmorl reproduce scale --quick --out scale
    netmorl reproduce envs --quick --out envs           every environment, every learner
    netmorl front --network 3-3-2 --preferences 6 --out front
    netmorl plot runs/a                                 plots of a run or a sweep

Every error of the user's making (a bad option value, an unknown environment or algorithm,
a preference of the wrong length, a missing or unreadable run directory) prints one line,
``netmorl <command>: error: ...``, on stderr and exits with status 2; everything is validated
before any results directory is created. ``NETMORL_DEBUG=1`` shows the traceback instead.

The commands that compile (train, sweep, front, reproduce, bench) use JAX's persistent
compilation cache in the user's cache folder (:mod:`netmorl.experiments.cache`), so that a
second run of the same program skips its compilation; ``netmorl --no-cache ...`` turns it
off. The module imports JAX only inside the commands that need it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

from netmorl.cli_config import ConfigOptionsCommand, given

__all__ = ["app", "main"]

_OUT = Console(soft_wrap=True)  # a line in a log file is not cut at 80 columns


# ---- one-line errors ---------------------------------------------------------------------
class _Group(TyperGroup):
    """The root group: any error of the user's making is one line on stderr and status 2."""

    def main(  # type: ignore[override]
        self,
        args: Any = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        try:
            code = super().main(
                args=args,
                prog_name=prog_name,
                complete_var=complete_var,
                standalone_mode=False,
                **extra,
            )
        except typer.Abort:
            _fail("netmorl: aborted", 130, standalone_mode)
            raise
        except Exception as err:
            if _is_usage_error(err) and not err.format_message().strip():  # type: ignore[attr-defined]
                # "no arguments: show the help": the help is printed already.
                _fail("", err.exit_code, standalone_mode)  # type: ignore[attr-defined]
                raise
            if _is_usage_error(err):  # click's: bad option, bad type, missing argument, ...
                ctx = getattr(err, "ctx", None)
                where = ctx.command_path if ctx is not None else "netmorl"
                message = f"{where}: error: {err.format_message()}"  # type: ignore[attr-defined]
                value = _offending_value(err, sys.argv[1:] if args is None else list(args))
                if value is not None and repr(value) not in message:
                    message += f" (got {value!r})"
                _fail(message, err.exit_code, standalone_mode)  # type: ignore[attr-defined]
                raise
            if not isinstance(err, (ValueError, FileNotFoundError, NotADirectoryError)):
                raise  # a bug, not a bad input: keep the traceback
            if os.environ.get("NETMORL_DEBUG"):
                raise
            argv = sys.argv[1:] if args is None else list(args)
            _fail(f"{_command_path(argv)}: error: {err}", 2, standalone_mode)
            raise
        if not standalone_mode:
            return code
        sys.exit(code if isinstance(code, int) else 0)


def _is_usage_error(err: BaseException) -> bool:
    """A click ``ClickException`` (typer may vendor click, so match the interface)."""
    return hasattr(err, "format_message") and isinstance(getattr(err, "exit_code", None), int)


def _offending_value(err: BaseException, argv: list[str]) -> str | None:
    """The text given to the option a usage error is about (click does not always say)."""
    param = getattr(err, "param", None)
    names = set(getattr(param, "opts", []) or [])
    for k, arg in enumerate(argv):
        name, sep, value = str(arg).partition("=")
        if name in names:
            if sep:
                return value
            if k + 1 < len(argv):
                return str(argv[k + 1])
    return None


def _command_path(argv: list[str]) -> str:
    """``netmorl train`` / ``netmorl reproduce paper``: the command words of ``argv``."""
    words = ["netmorl"]
    for arg in argv:
        if str(arg).startswith("-"):
            if len(words) == 1:  # a global flag before the command: netmorl --no-cache train
                continue
            break
        words.append(str(arg))
        if words[-1] != "reproduce":
            break
    return " ".join(words)


def _fail(message: str, code: int, standalone_mode: bool) -> None:
    """Print ``message`` as one line on stderr and exit with ``code`` (standalone mode)."""
    if not standalone_mode:
        return
    if message:
        typer.echo(" ".join(str(message).split()), err=True)
    sys.exit(code)


app = typer.Typer(
    cls=_Group,
    name="netmorl",
    help="Multi-objective multi-agent RL on networks: GT-MOAC, baselines, experiments.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
reproduce_app = typer.Typer(
    help="Reproduce the paper's study, or its extension to wide networks.",
    no_args_is_help=True,
)
app.add_typer(reproduce_app, name="reproduce")


def _show_version(value: bool) -> None:
    if value:
        from netmorl import __version__

        typer.echo(f"netmorl {__version__}")
        raise typer.Exit(0)


#: The commands that compile JAX programs: they run with the persistent compilation cache.
_COMPILING_COMMANDS = ("train", "sweep", "front", "reproduce", "bench")


@app.callback()
def _root(
    ctx: typer.Context,
    version: Annotated[
        bool,
        typer.Option(
            "--version", is_eager=True, callback=_show_version, help="Print the version and exit."
        ),
    ] = False,
    no_cache: Annotated[
        bool,
        typer.Option(
            "--no-cache",
            envvar="NETMORL_NO_CACHE",
            help="Compile without JAX's persistent compilation cache. "
            "It is on by default for train, sweep, front, reproduce and bench, in "
            "$JAX_COMPILATION_CACHE_DIR, else $XDG_CACHE_HOME/netmorl/jax or "
            "~/.cache/netmorl/jax; an unusable folder is a warning and no cache.",
        ),
    ] = False,
) -> None:
    if ctx.invoked_subcommand in _COMPILING_COMMANDS:
        from netmorl.experiments.cache import compilation_cache

        ctx.with_resource(compilation_cache(enabled=not no_cache))


# ---- options shared by several commands --------------------------------------------------
EnvOption = Annotated[str, typer.Option("--env", help="A registered environment id.")]
NetworkOption = Annotated[
    str | None,
    typer.Option("--network", help="Road network layer string (robot-paths): 3-3-2, 5-5-5-3."),
]
EnvArgOption = Annotated[
    list[str] | None,
    typer.Option(
        "--env-arg", "--arg",
        help="An environment argument KEY=VALUE (repeatable; netmorl envs lists them).",
    ),
]
# The help of these two lists the registered algorithms and presets (ConfigOptionsCommand).
AlgoOption = Annotated[str, typer.Option("--algo", help="A registered algorithm.")]
PresetOption = Annotated[str, typer.Option("--preset", help="A preset of --algo.")]
SetOption = Annotated[
    list[str] | None, typer.Option("--set", help="FIELD=VALUE (the fields are listed here).")
]
EvalEveryOption = Annotated[
    int,
    typer.Option("--eval-every", help="Exact J and PS every N iterations (0: start and end)."),
]
CheckpointOption = Annotated[
    int, typer.Option("--checkpoint-every", help="Checkpoint every N iterations (0: at the end).")
]
ProgressOption = Annotated[
    bool,
    typer.Option(
        "--progress/--no-progress",
        help="Show progress on stderr: a bar with an ETA on a terminal, else one line per "
        "finished unit.",
    ),
]
BackendOption = Annotated[str, typer.Option("--backend", help="serial, process or ray.")]
WorkersOption = Annotated[
    int | None, typer.Option("--workers", help="Parallel runs (default: the CPU count).")
]


# ---- shared option parsing ---------------------------------------------------------------
def _env_kwargs(env_id: str, network: str | None, env_args: list[str] | None) -> dict[str, Any]:
    """Environment arguments from ``--network`` and ``--env-arg KEY=VALUE``, each VALUE
    parsed with the type that ``env_id`` declares for KEY."""
    from netmorl.envs import registry
    from netmorl.envs.arguments import parse_value
    from netmorl.experiments.spec import parse_assignment

    constructor = registry().get(env_id) if env_args else None
    kwargs: dict[str, Any] = {}
    for text in env_args or []:
        key, value = parse_assignment(text, "environment argument")
        kwargs[key] = parse_value(constructor, key, value)
    if network is not None:
        if "network" in kwargs:
            raise ValueError("network is given twice (--network and --env-arg network=...)")
        kwargs["network"] = network
    return kwargs


def _overrides(explicit: dict[str, Any], settings: list[str] | None) -> dict[str, Any]:
    """Config overrides from the config options (those given) and ``--set field=value``."""
    from netmorl.experiments.spec import parse_assignment

    overrides = {name: value for name, value in explicit.items() if value is not None}
    for text in settings or []:
        key, value = parse_assignment(text, "--set")
        if key in overrides:
            raise ValueError(f"config field {key} is given twice ({text!r})")
        overrides[key] = value
    return overrides


def _with_implied(
    overrides: dict[str, Any], implied: dict[str, Any], spec: dict[str, Any]
) -> dict[str, Any]:
    """``overrides`` plus the fields that the options given imply (``--preference``:
    ``lambda_mode=fixed``), where not given and not already so in the preset of ``spec``
    (``env_id``, ``algo``, ``preset``)."""
    from netmorl.experiments.spec import RunSpec

    missing = {k: v for k, v in implied.items() if k not in overrides}
    if not missing:
        return overrides
    preset_cfg = RunSpec(env_id=spec["env_id"], algo=spec["algo"], preset=spec["preset"]).config()
    return {**overrides, **{k: v for k, v in missing.items() if getattr(preset_cfg, k, v) != v}}


def _preference(text: str | None) -> tuple[float, ...] | None:
    """``"1,0,0"`` → ``(1.0, 0.0, 0.0)``."""
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(
            f"bad preference {text!r}: expected comma-separated numbers, one per objective"
        ) from None
    if not values:
        raise ValueError(f"bad preference {text!r}: expected comma-separated numbers")
    return values


def _given(ctx: Any, name: str) -> bool:
    """The option was given on the command line (or in the environment), not defaulted."""
    source = ctx.get_parameter_source(name)
    return getattr(source, "name", "") in ("COMMANDLINE", "ENVIRONMENT")


def _num(value: Any) -> str:
    if value is None:
        return "-"
    if value != 0 and (abs(value) < 1e-3 or abs(value) >= 1e4):
        return f"{value:.3e}"
    return f"{value:.4f}"


def _print_summary(summary: dict[str, Any], where: Path) -> None:
    """The end of ``train``: objectives at θ0 and at the end, λ, PS, budget."""
    count = len(summary["objectives"])
    table = Table(title=f"{summary['algo']}/{summary.get('preset', '')} seed {summary['seed']}")
    table.add_column("objective")
    table.add_column("J at θ0", justify="right")
    label = "exact" if summary["J_exact"] else "sampled"
    table.add_column(f"J final ({label})", justify="right")
    table.add_column("λ", justify="right")
    initial = summary.get("J_initial") or [None] * count
    final = summary.get("J") or [None] * count
    lam = summary.get("lambda") or [None] * count
    for name, j0, j, weight in zip(summary["objectives"], initial, final, lam, strict=True):
        table.add_row(name, _num(j0), _num(j), _num(weight))
    _OUT.print(table)
    ps_label = "exact" if summary.get("pareto_stationarity_exact") else "sampled"
    _OUT.print(
        f"Pareto-stationarity ({ps_label}): {_num(summary.get('pareto_stationarity_initial'))}"
        f" → {_num(summary['pareto_stationarity'])}; {summary['iterations']} iterations, "
        f"{summary['agent_steps']} agent-steps"
    )
    _OUT.print(time_line(summary), markup=False)
    typer.echo(f"wrote {where}")


def time_line(summary: dict[str, Any]) -> str:
    """``time: 2.1 s start-up + 8.3 s compile + 5.2 s run = 15.6 s; 33.0 s since the process
    started (Python, imports, JAX)``, from a summary's timing fields (wall time alone for a
    summary written before they existed)."""
    from netmorl.experiments.progress import format_seconds as sec

    if "total_s" not in summary:
        return f"time: {sec(summary['wall_time_s'])} in the iterations"
    text = (
        f"time: {sec(summary['startup_s'])} start-up + {sec(summary['compile_s'])} compile + "
        f"{sec(summary['run_s'])} run = {sec(summary['total_s'])}"
    )
    if summary.get("process_s") is not None:
        text += f"; {sec(summary['process_s'])} since the process started (Python, imports, JAX)"
    return text


# ---- envs, show --------------------------------------------------------------------------
def plain_text(doc: str) -> str:
    """A docstring without its reST markup: ````x```` → ``x``, ``:class:`~a.B``` → ``B``,
    ``**Bold.**`` → ``Bold.``, ``*x*`` → ``x``."""
    import re

    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m[1].rsplit(".", 1)[-1], doc)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    text = re.sub(r"\*\*([^*]+)\*\*", r"\1", text)
    text = re.sub(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])", r"\1", text)
    return text


def default_notes(doc: str) -> dict[str, str]:
    """What a ``None`` default means, from the docstring's "Arguments." paragraph:
    ``{"horizon": "5·(K−1)"}`` from "``horizon`` (default ``5·(K−1)``)"."""
    import re

    text = plain_text(doc)
    start = text.find("Arguments.")
    if start < 0:
        return {}
    paragraph = text[start:].split("\n\n", 1)[0].replace("\n", " ")
    notes = {}
    # name (… default WHAT): the parenthesis may nest one level, as in "5·(K−1)".
    for match in re.finditer(r"(\w+) \(((?:[^()]|\([^()]*\))*)\)", paragraph):
        default = re.search(r"default (.+)$", match[2])
        if default:
            notes[match[1]] = default[1].strip()
    return notes


@app.command()
def envs(
    env_id: Annotated[
        str | None,
        typer.Argument(help="Print this environment's documentation in full.", metavar="[ENV]"),
    ] = None,
) -> None:
    """List the registered environments with their arguments, defaults and documentation.

    Each argument is given as --env-arg KEY=VALUE, VALUE read with the argument's type. With
    an environment id, print its documentation in full and its arguments.
    """
    import inspect

    from netmorl.envs import registry

    environments = registry()
    if env_id is not None:
        if env_id not in environments:
            raise ValueError(f"unknown environment {env_id!r}; registered: {sorted(environments)}")
        typer.echo(plain_text(inspect.cleandoc(environments[env_id].__doc__ or "")))
        typer.echo("\nArguments (--env-arg KEY=VALUE, default):\n" + arguments_text(env_id))
        return
    table = Table(title="registered environments (netmorl envs ID: the full documentation)")
    table.add_column("id")
    table.add_column("arguments (default)")
    table.add_column("description")
    for name, constructor in sorted(environments.items()):
        doc = inspect.cleandoc(constructor.__doc__ or "")
        first = plain_text(doc).splitlines()
        table.add_row(name, escape(arguments_text(name)), escape(first[0] if first else ""))
    _OUT.print(table)


def arguments_text(env_id: str) -> str:
    """An environment's arguments with their defaults, one a line: ``network='3-3-2':
    Layer sizes …`` from its declared ``Arguments``; for a constructor that declares none,
    ``objectives=None (all three), …`` with what its docstring says each None means."""
    import inspect

    from netmorl.envs import arguments, env_arguments, registry

    constructor = registry()[env_id]
    declared = arguments.arguments_class(constructor)
    if declared is not None:
        return "\n".join(f"{name}={f.default!r}: {f.doc}"
                         for name, f in arguments.fields(declared).items())
    notes = default_notes(inspect.cleandoc(constructor.__doc__ or ""))
    return ", ".join(
        f"{k}={v!r}" + (f" ({notes[k]})" if v is None and k in notes else "")
        for k, v in env_arguments(env_id).items()
    )


FormatOption = Annotated[
    str, typer.Option("--format", help="File format of the plots: png, svg or pdf.")
]


@app.command()
def show(
    env: Annotated[str, typer.Argument(help="A registered environment id (netmorl envs).")],
    out: Annotated[
        Path, typer.Option("--out", help="The picture to write: a .png, .svg or .pdf file.")
    ],
    network: NetworkOption = None,
    env_arg: EnvArgOption = None,
    states: Annotated[
        str | None,
        typer.Option("--states", help="Each agent's local state, comma-separated (default: ρ)."),
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="png, svg or pdf (default: the suffix of --out)."),
    ] = None,
) -> None:
    """Draw an environment (its network and agents, with a legend) to a picture file."""
    from netmorl.envs import make
    from netmorl.envs.render import save_picture
    from netmorl.experiments.plots import FORMATS

    suffix = out.suffix.lower().lstrip(".")
    if fmt is not None and fmt not in FORMATS:
        raise ValueError(f"unknown --format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if fmt is None and suffix not in FORMATS:
        raise ValueError(f"--out {str(out)!r} must be a .png, .svg or .pdf file")
    if fmt is not None and suffix != fmt:
        raise ValueError(f"--out {str(out)!r} does not end in .{fmt} (--format {fmt})")
    environment = make(env, **_env_kwargs(env, network, env_arg))
    state_values = None
    if states is not None:
        try:
            state_values = [int(v) for v in states.split(",")]
        except ValueError:
            raise ValueError(
                f"bad --states {states!r}: expected comma-separated integers"
            ) from None
        if len(state_values) != environment.spec.n:
            raise ValueError(
                f"--states {states!r} has {len(state_values)} entries, the environment has "
                f"{environment.spec.n} agents"
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    save_picture(environment, out, state_values)
    typer.echo(f"wrote {out}")


# ---- train -------------------------------------------------------------------------------
@app.command(cls=ConfigOptionsCommand)
def train(
    ctx: typer.Context,
    env: EnvOption = "robot-paths-v0",
    network: NetworkOption = None,
    env_arg: EnvArgOption = None,
    algo: AlgoOption = "gtmoac",
    preset: PresetOption = "default",
    set_: SetOption = None,
    iterations: Annotated[int, typer.Option("--iterations", help="Updates in the run.")] = 500,
    seed: Annotated[int, typer.Option("--seed", help="The run's seed.")] = 0,
    eval_every: EvalEveryOption = 10,
    checkpoint_every: CheckpointOption = 50,
    out: Annotated[
        Path | None, typer.Option("--out", help="The run directory (default runs/<run name>).")
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint.")
    ] = False,
    progress: ProgressOption = True,
    track: Annotated[
        str | None,
        typer.Option(
            "--track",
            help="Also log to tensorboard (every metrics column, the config as "
            "hyper-parameters, the plots; in DIR/tensorboard, the track extra) or wandb "
            "(where installed; offline unless WANDB_MODE is set).",
        ),
    ] = None,
    devices: Annotated[
        int, typer.Option("--devices", help="Split GT-MOAC's agents over this many devices "
                          "(at most those JAX sees; docs: devices).")
    ] = 1,
) -> None:
    """Train one algorithm on one environment into a run directory.

    The config options (--kappa, ...: one per field of every algorithm's Config,
    listed below) and --set FIELD=VALUE override the preset; a field the algorithm
    does not have is an error.

    --resume --out DIR continues DIR from its checkpoint with the spec saved in
    DIR/config.json (options repeated from the first command must agree).
    """
    from netmorl.experiments.run import CONFIG_FILE, RunDirectoryError, run
    from netmorl.experiments.spec import RunSpec
    from netmorl.experiments.store import read_json

    values, implied = given(ctx)

    def spec_from_options(base: dict[str, Any] | None) -> RunSpec:
        """The spec of the options; on top of ``base`` only those given explicitly."""
        data = dict(base or {})

        def use(name: str) -> bool:
            return base is None or _given(ctx, name)

        scalars = {"env_id": ("env", env), "algo": ("algo", algo), "preset": ("preset", preset),
                   "iterations": ("iterations", iterations), "seed": ("seed", seed),
                   "eval_every": ("eval_every", eval_every)}  # fmt: skip
        for key, (option, value) in scalars.items():
            if use(option):
                data[key] = value
        given_env = _env_kwargs(data.get("env_id", env), network, env_arg)
        data["env_kwargs"] = {**data.get("env_kwargs", {}), **given_env}
        overrides = {**data.get("overrides", {}), **_overrides(values, set_)}
        data["overrides"] = _with_implied(overrides, implied, data)
        return RunSpec.from_dict(data)

    if resume and out is not None:
        if not out.is_dir():
            raise FileNotFoundError(f"run directory {out} does not exist")
        config = read_json(out / CONFIG_FILE)
        if not isinstance(config, dict) or "spec" not in config:
            raise ValueError(f"{out / CONFIG_FILE} is not a run config")
        saved = RunSpec.from_dict(config["spec"])
        spec = spec_from_options(saved.to_dict())
        if spec != saved:
            raise ValueError(
                f"--resume continues {out} as it was started ({saved.run_name()}); the options "
                f"given describe another run ({spec.run_name()})"
            )
    else:
        spec = spec_from_options(None)
    target = out if out is not None else Path("runs") / spec.run_name()
    compiled = None
    if devices != 1:
        from netmorl.algos.sharding import compile_spec_sharded

        compiled = compile_spec_sharded(spec, devices)
    try:
        if track is None:
            summary = run(
                spec, target, resume=resume, progress=progress, checkpoint_every=checkpoint_every,
                compiled=compiled,
            )
        else:
            summary = _tracked_run(spec, target, track, resume, progress, checkpoint_every,
                                   compiled)
    except RunDirectoryError as err:
        raise ValueError(f"--out: {err}") from None
    _print_summary(summary, target)


def _tracked_run(
    spec: Any, target: Path, track: str, resume: bool, progress: bool, checkpoint_every: int,
    compiled: Any = None,
) -> dict[str, Any]:
    """:func:`~netmorl.experiments.run.run` with each iteration also given to the tracker
    (and to the progress display, opened at the first iteration this process runs)."""
    from netmorl.experiments.progress import UnitProgress
    from netmorl.experiments.run import describe_row, run
    from netmorl.experiments.track import make_tracker

    tracker = make_tracker(track, target, spec)
    bars: list[UnitProgress] = []

    def on_iteration(iteration: int, row: dict[str, Any]) -> None:
        tracker.log(iteration, row)
        if progress:
            if not bars:
                bars.append(UnitProgress(
                    "iterations", spec.iterations, done=iteration,
                    title=f"{spec.algo}/{spec.preset} s{spec.seed}",
                    every=max(1, spec.iterations // 20),
                ).__enter__())
            bars[0].update(iteration + 1, describe_row(row))

    try:
        summary = run(
            spec, target, resume=resume, progress=on_iteration, checkpoint_every=checkpoint_every,
            compiled=compiled,
        )
    finally:
        for bar in bars:
            bar.__exit__(None, None, None)
    tracker.finish(summary)
    return summary


# ---- sweep -------------------------------------------------------------------------------
@app.command(cls=ConfigOptionsCommand)
def sweep(
    ctx: typer.Context,
    out: Annotated[Path, typer.Option("--out", help="The sweep directory.")],
    env: EnvOption = "robot-paths-v0",
    network: NetworkOption = None,
    env_arg: EnvArgOption = None,
    algo: AlgoOption = "gtmoac",
    preset: PresetOption = "default",
    set_: SetOption = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            "--grid",
            help="KEY=V1,V2,... (repeatable; the runs are the product). KEY is a config "
            "field, preset, or env.ARG; separate values with ';' when they hold commas.",
        ),
    ] = None,
    seeds: Annotated[
        str, typer.Option("--seeds", help="Seeds of each grid point: 0-9, 0,3,7, 0-2,10.")
    ] = "0",
    iterations: Annotated[int, typer.Option("--iterations", help="Updates per run.")] = 500,
    eval_every: EvalEveryOption = 10,
    checkpoint_every: CheckpointOption = 50,
    backend: BackendOption = "serial",
    workers: WorkersOption = None,
    address: Annotated[
        str | None,
        typer.Option("--address", help="Join this Ray cluster (ray backend; else a local Ray)."),
    ] = None,
    progress: ProgressOption = True,
) -> None:
    """Run a grid of configs × seeds into one store, skipping finished runs.

    Writes DIR/runs/<run name>/ per run and DIR/results.csv, one row per run.
    A run that fails is retried once, then recorded as failed with its error
    (exit status 1). A re-run completes only what is missing.
    """
    from netmorl.experiments import sweep as sweeps
    from netmorl.experiments.spec import RunSpec

    options, implied = given(ctx)
    overrides = _overrides(options, set_)
    base = RunSpec(
        env_id=env,
        env_kwargs=_env_kwargs(env, network, env_arg),
        algo=algo,
        preset=preset,
        overrides=_with_implied(overrides, implied, {"env_id": env, "algo": algo,
                                                     "preset": preset}),  # fmt: skip
        iterations=iterations,
        seed=0,
        eval_every=eval_every,
    )
    axes: dict[str, list[str]] = {}
    for text in grid or []:
        key, values = sweeps.parse_grid(text)
        if key in axes:
            raise ValueError(f"grid key {key} is given twice")
        axes[key] = values
    specs = sweeps.grid_specs(base, axes, sweeps.parse_seeds(seeds))
    rows = sweeps.sweep(
        specs,
        out,
        backend=backend,
        workers=workers,
        address=address,
        progress=progress,
        checkpoint_every=checkpoint_every,
    )
    table = Table(title=f"{len(rows)} runs in {out}")
    for column in ("run", "status", "pareto_stationarity"):
        table.add_column(column)
    for row in rows:
        table.add_row(row["run_name"], row["status"], _num(row.get("pareto_stationarity")))
    _OUT.print(table)
    typer.echo(f"wrote {sweeps.write_report(out, specs)}")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        typer.echo(
            f"netmorl sweep: {len(failed)} of {len(rows)} runs failed; their errors are in "
            f"{out / sweeps.RESULTS_FILE}",
            err=True,
        )
        raise typer.Exit(1)


# ---- reproduce ---------------------------------------------------------------------------
StudyOutOption = Annotated[
    Path, typer.Option("--out", help="The study directory (report.md, plots, runs).")
]


def _reproduce(
    which: str,
    out: Path,
    quick: bool,
    backend: str,
    workers: int | None,
    progress: bool,
    fmt: str = "png",
) -> None:
    """Run a study (it prints its tables) and say where the report is."""
    from netmorl.experiments import study  # type: ignore[attr-defined]
    from netmorl.experiments.plots import check_format

    check_format(fmt)
    function = study.reproduce_paper if which == "paper" else study.reproduce_scale
    try:
        report = function(
            out, quick=quick, backend=backend, workers=workers, progress=progress, fmt=fmt
        )
    except RuntimeError as err:  # runs of the study failed; the errors are in results.csv
        typer.echo(f"netmorl reproduce {which}: {' '.join(str(err).split())}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote {report}")


@reproduce_app.command("paper")
def reproduce_paper(
    out: StudyOutOption,
    quick: Annotated[
        bool, typer.Option("--quick", help="3 seeds and short runs: minutes, not hours.")
    ] = False,
    backend: BackendOption = "serial",
    workers: WorkersOption = None,
    fmt: FormatOption = "png",
    progress: ProgressOption = True,
) -> None:
    """GT-MOAC against exact central MGDA (3-3-2) and MOAC (5-5-5-3): report.md and plots."""
    _reproduce("paper", out, quick, backend, workers, progress, fmt)


@reproduce_app.command("scale")
def reproduce_scale(
    out: StudyOutOption,
    quick: Annotated[bool, typer.Option("--quick", help="2 seeds and short runs.")] = False,
    backend: BackendOption = "serial",
    workers: WorkersOption = None,
    fmt: FormatOption = "png",
    progress: ProgressOption = True,
) -> None:
    """GT-MOAC against MOAC on wide networks (n = 20 … 400 robots): report.md and plots."""
    _reproduce("scale", out, quick, backend, workers, progress, fmt)


@reproduce_app.command("truncation")
def reproduce_truncation(
    out: StudyOutOption,
    quick: Annotated[
        bool, typer.Option("--quick", help="θ = 0 and one random θ, 2048 episodes, the "
                           "pairwise-t estimate only, training on 3-3-2 only: minutes.")
    ] = False,
    progress: ProgressOption = True,
) -> None:
    """The κ study: gradient and critic error against κ for every feature map (exact and
    sampled), and training's distance to exact central MGDA: report.md and plots."""
    from netmorl.experiments import truncation_study
    from netmorl.experiments.progress import UnitProgress

    total = truncation_study.count_units(truncation_study.truncation_budget(quick))
    with UnitProgress("units", total, title="reproduce truncation",
                      terminal=None if progress else False) as bar:
        report = truncation_study.reproduce_truncation(out, quick=quick, log=bar.advance)
    typer.echo(f"wrote {report}")


@reproduce_app.command("envs")
def reproduce_envs(
    out: StudyOutOption,
    quick: Annotated[
        bool,
        typer.Option("--quick", help="5 seeds (MOMAPPO 2) and short runs: minutes, not hours."),
    ] = False,
    backend: BackendOption = "serial",
    workers: WorkersOption = None,
    fmt: FormatOption = "png",
    progress: ProgressOption = True,
) -> None:
    """Every environment, every learner: GT-MOAC, independent learners, fixed-weight
    scalarization and MOAC on equal agent-step budgets, MOMAland's MOMAPPO on a smaller one
    where every learner is compared again, and a κ sweep: report.md and plots."""
    from netmorl.experiments import envs_study

    try:
        report = envs_study.reproduce_envs(out, quick=quick, backend=backend, workers=workers,
                                           progress=progress, fmt=fmt)
    except RuntimeError as err:  # runs of the study failed; the errors are in results.csv
        typer.echo(f"netmorl reproduce envs: {' '.join(str(err).split())}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote {report}")


# ---- front -------------------------------------------------------------------------------
def _preferences(text: str) -> int | list[tuple[float, ...]]:
    """``"6"`` → 6 (that many, spread over the simplex); ``"1,0;0.5,0.5;0,1"`` → vectors."""
    text = text.strip()
    if text.isdigit():
        if int(text) < 1:
            raise ValueError(f"bad --preferences {text!r}: need at least one")
        return int(text)
    vectors = [_preference(part) for part in text.split(";")]
    if any(v is None for v in vectors) or len({len(v or ()) for v in vectors}) != 1:
        raise ValueError(f"bad --preferences {text!r}: the vectors differ in length")
    return [v for v in vectors if v is not None]


@app.command()
def front(
    out: Annotated[Path, typer.Option("--out", help="The front directory.")],
    env: EnvOption = "robot-paths-v0",
    network: NetworkOption = None,
    env_arg: EnvArgOption = None,
    preferences: Annotated[
        str,
        typer.Option(
            "--preferences",
            help="How many preference vectors (spread over the simplex), or explicit ones "
            "separated by ';': 1,0,0;0,1,0.",
        ),
    ] = "6",
    starts: Annotated[int, typer.Option("--starts", help="Random starts per preference.")] = 2,
    iterations: Annotated[int, typer.Option("--iterations", help="Updates per run.")] = 300,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the starts and the runs.")] = 0,
    fmt: FormatOption = "png",
    progress: ProgressOption = True,
) -> None:
    """Trace a Pareto front with GT-MOAC over preferences and random starts.

    Keeps the non-dominated points, reports their hypervolume and plots them.
    """
    from netmorl.envs import make
    from netmorl.experiments import front as fronts  # type: ignore[attr-defined]

    kwargs = _env_kwargs(env, network, env_arg)
    chosen = _preferences(preferences)
    count = make(env, **kwargs).spec.num_objectives
    if not isinstance(chosen, int) and len(chosen[0]) != count:
        raise ValueError(
            f"preference {list(chosen[0])} has {len(chosen[0])} entries but {env} has "
            f"{count} objectives"
        )
    from netmorl.experiments.plots import check_format

    check_format(fmt)
    if starts < 1 or iterations < 1 or not 0 <= seed < 2**32:
        raise ValueError(
            f"need --starts >= 1, --iterations >= 1, 0 <= --seed < 2**32; got {starts}, "
            f"{iterations}, {seed}"
        )
    result = fronts.trace_front(
        env,
        kwargs,
        preferences=chosen,
        starts=starts,
        iterations=iterations,
        seed=seed,
        out_dir=out,
        progress=progress,
        fmt=fmt,
    )
    points = len(result.nondominated)
    _OUT.print(
        f"{points} non-dominated points; hypervolume {result.hypervolume:.6g} against the "
        f"reference point ({', '.join(f'{v:.4g}' for v in result.reference_point)}), "
        f"{result.reference_rule}",
        markup=False,
    )
    if result.reference_gap is not None:
        import statistics

        gaps = [float(g) for g, keep in zip(result.reference_gap, result.is_nondominated,
                                            strict=True) if keep]
        _OUT.print(f"gap to the exact reference front of the non-dominated points (> 0: "
                   f"dominated by it): median {statistics.median(gaps):.3g}, largest "
                   f"{max(gaps):.3g}", markup=False)
    typer.echo(f"wrote {out}")


# ---- plot --------------------------------------------------------------------------------
@app.command("reference-front")
def reference_front(
    network: Annotated[
        list[str] | None,
        typer.Option("--network", help="A robot-paths network (repeatable); default: "
                     "3-3-2, 4-3-1 and 5-5-5-3, the fronts that ship with netmorl."),
    ] = None,
    env: EnvOption = "robot-paths-v0",
    env_arg: EnvArgOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Folder of the front files (default: the user's cache "
                     "folder, $XDG_CACHE_HOME/netmorl/fronts, where run summaries look first)."),
    ] = None,
    preferences: Annotated[int, typer.Option("--preferences", help="Preference vectors.")] = 45,
    starts: Annotated[int, typer.Option("--starts", help="Starts: θ = 0 and random ones.")] = 3,
    iterations: Annotated[int, typer.Option("--iterations", help="Exact steps per ascent.")] = 1000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the random starts.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing front file.")] = False,
    progress: ProgressOption = True,
) -> None:
    """Build the exact reference front of small networks (exact central MGDA and
    exact-gradient scalarizations from many starts), against which every run's final J is
    measured: its gap to the front, and whether exact MGDA dominates it.
    """
    from netmorl.envs import make
    from netmorl.experiments import reference as refs

    settings = refs.ReferenceSettings(preferences=preferences, starts=starts,
                                      iterations=iterations, seed=seed)
    folder = out if out is not None else refs.user_dir()
    networks: list[str | None] = list(network or [])
    if not networks:
        networks = list(refs.REFERENCE_NETWORKS) if env == "robot-paths-v0" else [None]
    jobs = []
    for net in networks:
        kwargs = _env_kwargs(env, net, env_arg)
        resolved = make(env, **kwargs).kwargs
        path = folder / refs.reference_filename(env, resolved)
        if path.exists() and not force:
            raise ValueError(f"{path} exists; give --force to replace it")
        jobs.append((net, kwargs, path))
    for net, kwargs, _ in jobs:
        name = net or env
        if progress:
            from netmorl.experiments.progress import UnitProgress

            total = refs.ascent_count(settings, make(env, **kwargs).spec.num_objectives)
            with UnitProgress("ascents", total, title=f"reference {name}",
                              every=max(1, total // 10)) as bar:
                front_ = refs.build_reference(
                    env, kwargs, settings, progress=lambda done, _: bar.update(done)
                )
        else:
            front_ = refs.build_reference(env, kwargs, settings)
        written = refs.write_reference(front_, folder)
        mgda = ", ".join(f"{v:.4g}" for v in front_.mgda_point)
        _OUT.print(f"{name}: {len(front_.points)} non-dominated of {front_.candidates} exact "
                   f"points; exact MGDA from θ = 0 at ({mgda})", markup=False)
        typer.echo(f"wrote {written}")


@app.command()
def plot(
    directory: Annotated[Path, typer.Argument(help="A run directory or a sweep directory.")],
    fmt: FormatOption = "png",
) -> None:
    """Draw the plots of a run (metrics.csv) or of a sweep (results.csv) into it."""
    from netmorl.experiments import plots
    from netmorl.experiments.run import CONFIG_FILE
    from netmorl.experiments.sweep import RESULTS_FILE, RUNS_DIR

    plots.check_format(fmt)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory} does not exist or is not a directory")
    if (directory / CONFIG_FILE).is_file():
        written = plots.plot_run(directory, fmt)
    elif (directory / RESULTS_FILE).is_file() or (directory / RUNS_DIR).is_dir():
        written = plots.plot_sweep(directory, fmt)
    else:
        raise FileNotFoundError(
            f"{directory} is neither a run directory (no {CONFIG_FILE}) nor a sweep directory "
            f"(no {RESULTS_FILE})"
        )
    for path in written:
        typer.echo(f"wrote {path}")


# ---- bench -------------------------------------------------------------------------------
def _throughput() -> Any:
    """``benchmarks/throughput.py`` of the source checkout this netmorl runs from."""
    import importlib

    root = Path(__file__).resolve().parents[2]
    if not (root / "benchmarks" / "throughput.py").is_file():
        raise FileNotFoundError(
            f"netmorl bench needs the source checkout's benchmarks/ folder; none at {root}"
        )
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module("benchmarks.throughput")


@app.command()
def bench(
    agents: Annotated[
        str | None,
        typer.Option(
            "--agents",
            help="Comma-separated numbers of agents, even, >= 4 (default 100,1000,10000,100000; "
            "100,1000 with --quick).",
        ),
    ] = None,
    quick: Annotated[
        bool,
        typer.Option(
            "--quick",
            help="Under 3 minutes on 2 cores: n = 100,1000 (not up to 10^5) unless --agents is "
            "given, fewer and shorter repeats, MOAC up to 10^4, vmap at 10^3 only, no "
            "per-stage timing, no start-up timing (its JSON fields are null).",
        ),
    ] = False,
    json_file: Annotated[
        Path | None,
        typer.Option("--json", help="Write the results here, rewritten after each n."),
    ] = None,
    repeats: Annotated[
        int | None,
        typer.Option("--repeats", help="Repeats per measurement; the median is reported "
                     "(default 5, 3 with --quick)."),
    ] = None,
    ring: Annotated[
        bool, typer.Option("--ring/--no-ring", help="Also measure the ring-graph environment.")
    ] = True,
    progress: ProgressOption = True,
    devices: Annotated[
        int, typer.Option("--devices", help="Also train the largest n with its agents split over "
                          "1, 2, 4, ... up to N devices (at most those JAX sees).")
    ] = 1,
) -> None:
    """Throughput and scaling of environment steps and GT-MOAC training against n.

    Per n, in a fresh process: agent-steps per second of the environment and of GT-MOAC
    training, against a per-robot Python loop; MOAC; compile time; peak memory. First, the
    start-up of netmorl train as whole processes (import time, first iteration with a cold
    and a warm compilation cache, whole command, training at n = 6). Needs the source
    checkout's benchmarks/ folder.
    """
    throughput = _throughput()
    sizes = throughput.parse_agents(agents) if agents is not None else list(
        throughput.QUICK_AGENTS if quick else throughput.DEFAULT_AGENTS
    )
    from netmorl.algos.sharding import check_devices

    settings = throughput.settings_for(quick, repeats, ring=ring, devices=check_devices(devices))
    if json_file is not None and json_file.is_dir():
        raise ValueError(f"--json {str(json_file)!r} is a directory")
    command = "netmorl bench " + " ".join(sys.argv[2:] if sys.argv[1:2] == ["bench"] else [])
    report = throughput.run_benchmark(
        sizes, settings, json_path=json_file, command=command.strip(), progress=progress
    )
    throughput.print_report(report)
    if json_file is not None:
        typer.echo(f"wrote {json_file}")


def main(argv: list[str] | None = None) -> None:
    """The ``netmorl`` entry point (``python -m netmorl`` too)."""
    app(args=argv, prog_name="netmorl")


if __name__ == "__main__":  # pragma: no cover
    main()
