"""``netmorl envs`` (the registered environments and their arguments), ``netmorl show`` (a
picture of one), ``netmorl plot`` (the plots of a run or a sweep) and ``netmorl bench``
(throughput and scaling)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from netmorl.cli.common import (
    _OUT,
    EnvArgOption,
    FormatOption,
    NetworkOption,
    ProgressOption,
    _env_kwargs,
    check_output,
    require_plot_extra,
)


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

    environments = registry(include_host=True)
    if env_id is not None:
        if env_id not in environments:
            raise ValueError(f"unknown environment {env_id!r}; registered: {sorted(environments)}")
        typer.echo(plain_text(inspect.cleandoc(environments[env_id].__doc__ or "")))
        typer.echo("\nArguments (--env-arg KEY=VALUE, default):\n" + arguments_text(env_id))
        return
    table = Table(title="registered environments (netmorl envs ID: the full documentation)")
    # Wrapped, never cut with an ellipsis: an id or a default cut short is of no use.
    table.add_column("id", no_wrap=True, min_width=max(map(len, environments)))
    table.add_column("arguments (default)", overflow="fold")
    table.add_column("description", overflow="fold")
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

    constructor = registry(include_host=True)[env_id]
    declared = arguments.arguments_class(constructor)
    if declared is not None:
        return "\n".join(f"{name}={f.default!r}: {f.doc}"
                         for name, f in arguments.fields(declared).items())
    notes = default_notes(inspect.cleandoc(constructor.__doc__ or ""))
    return ", ".join(
        f"{k}={v!r}" + (f" ({notes[k]})" if v is None and k in notes else "")
        for k, v in env_arguments(env_id).items()
    )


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
    require_plot_extra("netmorl show")
    check_output("--out", out, directory=False)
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


# ---- plot --------------------------------------------------------------------------------
def plot(
    directory: Annotated[Path, typer.Argument(help="A run directory or a sweep directory.")],
    fmt: FormatOption = "png",
    x: Annotated[
        str,
        typer.Option("--x", help="The x axis: updates (of θ) or agent-steps (sampled so far; "
                     "runs with different batch sizes compare)."),
    ] = "updates",
) -> None:
    """Draw the plots of a run (metrics.csv) or of a sweep (results.csv) into it."""
    from netmorl.experiments import plots
    from netmorl.experiments.run_store.run import CONFIG_FILE
    from netmorl.experiments.sweeps.sweep import RESULTS_FILE, RUNS_DIR

    plots.check_format(fmt)
    require_plot_extra("netmorl plot")
    if x not in plots.X_AXES:
        raise ValueError(f"unknown --x {x!r}; choose one of {', '.join(plots.X_AXES)}")
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory} does not exist or is not a directory")
    check_output("DIRECTORY", directory, directory=True)
    if (directory / CONFIG_FILE).is_file():
        written = plots.plot_run(directory, fmt, x)
    elif (directory / RESULTS_FILE).is_file() or (directory / RUNS_DIR).is_dir():
        written = plots.plot_sweep(directory, fmt, x)
    else:
        raise FileNotFoundError(
            f"{directory} is neither a run directory (no {CONFIG_FILE}) nor a sweep directory "
            f"(no {RESULTS_FILE})"
        )
    for path in written:
        typer.echo(f"wrote {path}")


# ---- bench -------------------------------------------------------------------------------
def _throughput(name: str = "throughput") -> Any:
    """``benchmarks/<name>.py`` of the source checkout this netmorl runs from."""
    import importlib

    root = Path(__file__).resolve().parents[3]
    if not (root / "benchmarks" / f"{name}.py").is_file():
        raise FileNotFoundError(
            f"netmorl bench needs the source checkout's benchmarks/ folder; none at {root}"
        )
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module(f"benchmarks.{name}")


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
                          "1, 2, 4, ... up to N devices (at most those JAX sees; with "
                          "--neural: neural GT-MOAC).")
    ] = 1,
    neural: Annotated[
        bool, typer.Option("--neural", help="Instead: neural GT-MOAC's agent-steps/s on cacc-v0 "
                           "at n = 8, 100, 10^4 (--agents to choose) and MOMAland's MOMAPPO's "
                           "on the same environment's view (benchmarks/neural_throughput.py).")
    ] = False,
    preset: Annotated[
        str | None,
        typer.Option("--preset", help="With --neural: comma-separated neural GT-MOAC presets, "
                     "each measured at every n in the same run (default: default; fast: 32 "
                     "wide, 2 critic passes).")
    ] = None,
) -> None:
    """Throughput and scaling of environment steps and GT-MOAC training against n.

    Per n, in a fresh process: agent-steps per second of the environment and of GT-MOAC
    training, against a per-robot Python loop; MOAC; compile time; peak memory. First, the
    start-up of netmorl train as whole processes (import time, first iteration with a cold
    and a warm compilation cache, whole command, training at n = 6). Needs the source
    checkout's benchmarks/ folder.
    """
    if json_file is not None:
        check_output("--json", json_file, directory=False)
    if preset is not None and not neural:
        raise ValueError(f"--preset {preset!r} is an option of --neural only")
    if neural:
        if agents is not None and not all(a.strip().isdigit() and int(a) >= 1
                                          for a in agents.split(",")):
            raise ValueError(f"--agents must be positive integers, got {agents!r}")
        if repeats is not None and repeats < 1:
            raise ValueError(f"--repeats must be >= 1, got {repeats}")
        from netmorl.algos.sharding import check_devices

        check_devices(devices)
        module = _throughput("neural_throughput")
        if preset is not None:
            module.check_presets(preset)
        options = [*(["--quick"] if quick else []), *(["--agents", agents] if agents else []),
                   *(["--repeats", str(repeats)] if repeats else []),
                   *(["--json", str(json_file)] if json_file is not None else []),
                   *(["--devices", str(devices)] if devices != 1 else []),
                   *(["--preset", preset] if preset is not None else [])]
        module.main(options)
        return
    throughput = _throughput()
    sizes = throughput.parse_agents(agents) if agents is not None else list(
        throughput.QUICK_AGENTS if quick else throughput.DEFAULT_AGENTS
    )
    from netmorl.algos.sharding import check_devices

    settings = throughput.settings_for(quick, repeats, ring=ring, devices=check_devices(devices))
    command = "netmorl bench " + " ".join(sys.argv[2:] if sys.argv[1:2] == ["bench"] else [])
    report = throughput.run_benchmark(
        sizes, settings, json_path=json_file, command=command.strip(), progress=progress
    )
    throughput.print_report(report)
    if json_file is not None:
        typer.echo(f"wrote {json_file}")
