"""``netmorl reproduce paper|scale|truncation|envs|momaland|cacc`` (the studies, each into a
report), ``netmorl front`` (a Pareto front traced by GT-MOAC) and ``netmorl reference-front`` (the
exact reference fronts of small networks)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from netmorl.cli.common import (
    _OUT,
    BackendOption,
    EnvArgOption,
    EnvOption,
    FormatOption,
    NetworkOption,
    ProgressOption,
    WorkersOption,
    _env_kwargs,
    _preference,
    check_output,
    check_parallel,
    require_plot_extra,
)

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
    from netmorl.experiments.plots import check_format
    from netmorl.experiments.studies import paper as study  # type: ignore[attr-defined]

    check_format(fmt)
    _check_study(which, out, backend, workers)
    function = study.reproduce_paper if which == "paper" else study.reproduce_scale
    try:
        report = function(
            out, quick=quick, backend=backend, workers=workers, progress=progress, fmt=fmt
        )
    except RuntimeError as err:  # runs of the study failed; the errors are in results.csv
        typer.echo(f"netmorl reproduce {which}: {' '.join(str(err).split())}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote {report}")


def _check_study(which: str, out: Path, backend: str, workers: int | None) -> None:
    """What a study needs, checked before it computes anything: the plot extra (the report
    has figures), a writable ``--out``, a known backend and ``--workers >= 1``."""
    require_plot_extra(f"netmorl reproduce {which}")
    check_parallel(backend, workers)
    check_output("--out", out, directory=True)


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
    from netmorl.experiments.run_store.progress import UnitProgress
    from netmorl.experiments.studies import truncation as truncation_study

    _check_study("truncation", out, "serial", None)
    total = truncation_study.count_units(truncation_study.truncation_budget(quick))
    with UnitProgress("units", total, title="reproduce truncation",
                      terminal=None if progress else False) as bar:
        report = truncation_study.reproduce_truncation(out, quick=quick, log=bar.advance)
    typer.echo(f"wrote {report}")


def reproduce_momaland(
    out: StudyOutOption,
    quick: Annotated[
        bool, typer.Option("--quick", help="2 iterations of 2 episodes, 2 MOMAPPO weights, "
                           "short multiwalker episodes: minutes.")
    ] = False,
) -> None:
    """MOMAland's MOMAPPO against the neural GT-MOAC (κ = 1, 0, n − 1) on surround, escort
    and multiwalker stability at equal agent-steps, beside the uniform random and
    zero-action policies: HV, EUM, report.md."""
    from netmorl.experiments.studies import momaland as momaland_study

    try:
        report = momaland_study.reproduce_momaland(out, quick=quick)
    except ValueError as err:
        typer.echo(f"netmorl reproduce momaland: {' '.join(str(err).split())}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {report}")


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
    from netmorl.experiments.plots import check_format
    from netmorl.experiments.studies.envs import study as envs_study

    check_format(fmt)
    _check_study("envs", out, backend, workers)
    try:
        report = envs_study.reproduce_envs(out, quick=quick, backend=backend, workers=workers,
                                           progress=progress, fmt=fmt)
    except RuntimeError as err:  # runs of the study failed; the errors are in results.csv
        typer.echo(f"netmorl reproduce envs: {' '.join(str(err).split())}", err=True)
        raise typer.Exit(1) from None
    typer.echo(f"wrote {report}")


def reproduce_cacc(
    out: StudyOutOption,
    quick: Annotated[
        bool,
        typer.Option("--quick", help="2 seeds, 20 iterations of 8 episodes of 100 steps "
                     "(not the paper's 600), smaller networks: minutes, not hours."),
    ] = False,
    preset: Annotated[
        str | None,
        typer.Option("--preset", help="Run neural GT-MOAC from this preset (e.g. fast), its "
                     "hidden width and critic passes replacing the study's (quick: 32 wide, 4 "
                     "passes; full: 64, 8); the agent-steps stay the same."),
    ] = None,
    fmt: FormatOption = "png",
    progress: ProgressOption = True,
) -> None:
    """cacc-v0 (8 vehicles, catch-up and slow-down): neural GT-MOAC's κ sweep (κ = 0
    independent, 1, 2, 7 centralized), fixed paper-weight scalarization and MOMAland's
    MOMAPPO at equal agent-steps, measured by Monte Carlo J on held-out seeds, hypervolume and
    ε to the shipped reference front: report.md, cacc.json and plots."""
    from netmorl.experiments.plots import check_format
    from netmorl.experiments.studies import cacc as cacc_study

    check_format(fmt)
    budget = cacc_study.cacc_budget(quick)
    if preset is not None:
        budget = cacc_study.with_preset(budget, preset)
    log = (lambda line: typer.echo(line, err=True)) if progress else None
    report = cacc_study.reproduce_cacc(out, quick=quick, budget=budget, log=log, fmt=fmt)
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
    repeated = [v for k, v in enumerate(vectors) if v in vectors[:k]]
    if repeated:
        twice = ",".join(f"{x:g}" for x in repeated[0] or ())
        raise ValueError(f"bad --preferences {text!r}: the vector {twice} appears twice")
    return [v for v in vectors if v is not None]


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
    from netmorl.experiments.fronts import front as fronts  # type: ignore[attr-defined]

    require_plot_extra("netmorl front")
    check_output("--out", out, directory=True)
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


# ---- reference front ---------------------------------------------------------------------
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
    from netmorl.experiments.fronts import reference as refs

    if not 0 <= seed < 2**32:
        raise ValueError(f"need 0 <= --seed < 2**32; got {seed}")
    settings = refs.ReferenceSettings(preferences=preferences, starts=starts,
                                      iterations=iterations, seed=seed)
    folder = out if out is not None else refs.user_dir()
    check_output("--out", folder, directory=True)
    networks: list[str | None] = list(network or [])
    repeated = [net for k, net in enumerate(networks) if net in networks[:k]]
    if repeated:
        raise ValueError(f"--network {repeated[0]!r} is given twice")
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
            from netmorl.experiments.run_store.progress import UnitProgress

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
