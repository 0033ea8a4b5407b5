"""Plots: the aggregation behind the bands, and the PNGs of runs and sweeps."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from netmorl.experiments import plots  # noqa: E402
from netmorl.experiments.plots import curves, figures  # noqa: E402
from netmorl.experiments.run_store.spec import RunSpec  # noqa: E402
from netmorl.experiments.sweeps.sweep import sweep  # noqa: E402

OBJ = ("time", "congestion")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _rows(values: dict[int, tuple[float, float]], ps: dict[int, float]) -> list[dict]:
    """Flat metrics rows as ``load_run`` gives them (None where a row has no value)."""
    rows = []
    for it in sorted(set(values) | set(ps)):
        j = values.get(it, (None, None))
        rows.append(
            {
                "iteration": it,
                "wall_time_s": 0.5,
                "J_exact_time": j[0],
                "J_exact_congestion": j[1],
                "ps_exact": ps.get(it),
                "lambda_time": None if it < 0 else 0.25,
                "lambda_congestion": None if it < 0 else 0.75,
                "agent_steps": None if it < 0 else 10,
            }
        )
    return rows


def _assert_png(path: Path) -> None:
    import matplotlib.image

    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not list(path.parent.glob(f".{path.name}.*.tmp"))  # no half-written leftovers


def test_curves_from_flat_and_list_rows_agree() -> None:
    flat = _rows({-1: (-3.0, -2.0), 1: (-2.0, -1.5)}, {-1: 0.1, 1: 0.01})
    listed = [
        {
            "iteration": r["iteration"],
            "J_exact": None if r["J_exact_time"] is None else [r["J_exact_time"],
                                                             r["J_exact_congestion"]],
            "ps_exact": r["ps_exact"],
            "lambda": None if r["lambda_time"] is None else [0.25, 0.75],
            "wall_time_s": 0.5,
            "agent_steps": r["agent_steps"],
        }
        for r in flat
    ]
    a = plots.curves_from_rows(flat, OBJ)
    b = plots.curves_from_rows(listed, OBJ)
    for attr in ("updates", "J", "ps", "lam"):
        np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))
    np.testing.assert_array_equal(a.updates, [0.0, 2.0])  # θ_0 at 0, row t at t + 1
    assert a.J_is_exact and a.ps_is_exact
    assert a.wall_time_s == pytest.approx(1.0) and a.agent_steps == 10


def test_curves_fall_back_to_sampled_estimates() -> None:
    rows = [{"iteration": 0, "J_sample_time": -1.0, "J_sample_congestion": -2.0,
             "ps_sample": 0.3}]
    c = plots.curves_from_rows(rows, OBJ, {"wall_time_s": 7.0, "agent_steps": 99, "seed": 3})
    assert not c.J_is_exact and not c.ps_is_exact
    np.testing.assert_array_equal(c.J, [[-1.0, -2.0]])
    assert (c.wall_time_s, c.agent_steps, c.seed) == (7.0, 99, 3)


def test_band_statistics_match_numpy_on_misaligned_runs() -> None:
    # Run a is evaluated at updates 0, 2, 4; run b at 0, 4 only: the band at update 2 is a's.
    a = plots.curves_from_rows(_rows({-1: (0, 0), 1: (1, 2), 3: (3, 4)}, {}), OBJ)
    b = plots.curves_from_rows(_rows({-1: (0, 0), 3: (5, 8)}, {}), OBJ)
    updates, values = curves._aligned([a, b], "J")
    np.testing.assert_array_equal(updates, [0, 2, 4])
    mean, std, present = curves._nan_stats(values[:, :, 1])
    expected = np.array([[0.0, 2.0, 4.0], [0.0, np.nan, 8.0]])
    np.testing.assert_allclose(mean, np.nanmean(expected, axis=0))
    np.testing.assert_allclose(std, np.nanstd(expected, axis=0))
    assert present.all()


def test_method_label() -> None:
    assert plots.method_label("central") == "central/default"
    assert plots.method_label("gtmoac", "paper", {"kappa": 1}) == "gtmoac/paper (κ=1)"


def test_method_and_front_figures_are_pngs(tmp_path: Path) -> None:
    curves = [
        plots.curves_from_rows(
            _rows({-1: (-3, -2), 4: (-2 - s, -1), 9: (-1.5, -0.5 - s)},
                  {-1: 0.1, 4: 0.01 * (1 + s), 9: 0.002}),
            OBJ,
            {"wall_time_s": 2.0 + s, "agent_steps": 100, "seed": s},
        )
        for s in range(3)
    ]
    groups = {"method a": curves, "method b": curves[:1]}
    paths = plots.method_figures(groups, tmp_path, prefix="x_", title="test")
    assert [p.name for p in paths] == [
        "x_objectives.png", "x_pareto_stationarity.png", "x_lambda.png", "x_wall_time.png"
    ]
    for p in paths:
        _assert_png(p)
    by_n = {"method a": {4: curves, 8: curves[:2]}}
    for p in plots.plot_scale(by_n, tmp_path):
        _assert_png(p)
    points = np.array([[0.0, 1.0], [1.0, 0.0], [0.2, 0.2]])
    _assert_png(plots.plot_front(points, np.array([True, True, False]), OBJ,
                                 tmp_path / "front.png", reference_point=np.array([-1, -1])))
    with pytest.raises(ValueError, match="share their objectives"):
        other = plots.curves_from_rows(_rows({-1: (0, 0)}, {}), ("a", "b"))
        plots.plot_objectives({"a": curves, "b": [other]}, tmp_path / "bad.png")


def test_missing_matplotlib_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"pip install 'netmorl\[plot\]'"):
        figures._pyplot()


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Exact central MGDA (2 seeds) and GT-MOAC (1 seed) on a 4-robot network, 4 iterations."""
    out = tmp_path_factory.mktemp("sweep")
    env = {"network": "2-2-1", "robots_per_start": 2}
    specs = [
        RunSpec(env_id="robot-paths-v0", env_kwargs=env, algo=algo, iterations=4, seed=seed,
                eval_every=2)
        for algo, seed in (("central", 0), ("central", 1), ("gtmoac", 0))
    ]
    sweep(specs, out, progress=False)
    return out


def test_plot_sweep_groups_seeds_into_methods(tiny_sweep: Path) -> None:
    run_dirs = plots.finished_run_dirs(tiny_sweep)
    grouped = plots.group_runs(run_dirs)
    assert list(grouped) == ["robot-paths-v0 network=2-2-1 robots_per_start=2"]
    methods = grouped["robot-paths-v0 network=2-2-1 robots_per_start=2"]
    assert sorted((k, len(v)) for k, v in methods.items()) == [("central/default", 2),
                                                               ("gtmoac/default", 1)]
    # Exact values at θ_0 and every 2 iterations: updates 0, 2, 4.
    central = methods["central/default"][0]
    np.testing.assert_array_equal(central.updates[np.isfinite(central.ps)], [0, 2, 4])
    (reference,) = plots.central_references(methods).values()
    np.testing.assert_array_equal(reference, central.J[-1])  # its final exact objectives
    assert plots.central_references({"gtmoac/default": methods["gtmoac/default"]}) == {}
    # Without a central run in the sweep, the plot computes the same reference itself.
    spec, _ = plots.load_curves(next(d for d in run_dirs if "central" in d.name))
    (computed,) = plots.computed_central_reference(spec).values()
    np.testing.assert_allclose(computed, reference, rtol=1e-12)
    paths = plots.plot_sweep(tiny_sweep)
    assert {p.name for p in paths} == {
        "objectives.png", "pareto_stationarity.png", "lambda.png", "wall_time.png"
    }
    for p in paths:
        assert p.parent == tiny_sweep / "plots"
        _assert_png(p)


def test_plot_run(tiny_sweep: Path) -> None:
    run_dir = plots.finished_run_dirs(tiny_sweep)[0]
    paths = plots.plot_run(run_dir)
    assert [p.name for p in paths] == ["objectives.png", "pareto_stationarity.png", "lambda.png"]
    for p in paths:
        _assert_png(p)
    spec, curves = plots.load_curves(run_dir)
    assert spec.algo == "central" and curves.J_is_exact
    assert np.nanmin(curves.ps) > 0  # a network with congestion: PS(θ_0) > 0, drawable on log
    assert math.isfinite(curves.wall_time_s)


def test_plot_sweep_rejects_a_non_sweep(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no results.csv"):
        plots.plot_sweep(tmp_path)


def test_figures_in_svg_and_pdf_are_reproducible(tmp_path: Path) -> None:
    curves = [plots.curves_from_rows(_rows({-1: (-3, -2), 9: (-1.5, -0.5)}, {-1: 0.1, 9: 0.002}),
                                     OBJ, {"wall_time_s": 2.0, "compile_s": 1.5, "seed": 0})]
    assert curves[0].compile_or_first_s() == 1.5  # measured compile time wins over row 0
    for fmt, magic in (("svg", b"<?xml"), ("pdf", b"%PDF-")):
        first = plots.method_figures({"m": curves}, tmp_path / "a", fmt=fmt)
        again = plots.method_figures({"m": curves}, tmp_path / "b", fmt=fmt)
        assert [p.suffix for p in first] == [f".{fmt}"] * 4
        for p, q in zip(first, again, strict=True):
            assert p.read_bytes()[:5] == magic and p.read_bytes() == q.read_bytes()
    with pytest.raises(ValueError, match="'gif'"):
        plots.method_figures({"m": curves}, tmp_path, fmt="gif")


def test_front_in_three_objectives_rings_the_projection_front(tmp_path: Path) -> None:
    # (0, 0, 1) is non-dominated in 3-D yet dominated in the (a, b) projection by (1, 1, 0).
    points = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, -1.0]])
    mask = np.array([True, True, False])
    calls = []
    original = plots.save_figure

    def keep(fig, path, **kw):  # type: ignore[no-untyped-def]
        axes = fig.axes
        rings = [c for c in axes[0].collections if (c.get_facecolor().size == 0)]
        calls.append((len(axes), rings[0].get_offsets().tolist(),
                      [t.get_text() for t in fig.legends[0].get_texts()]))
        return original(fig, path, **kw)

    import netmorl.experiments.plots.front_figure as module  # where plot_front looks save_figure up

    module.save_figure = keep
    try:
        plots.plot_front(points, mask, ("a", "b", "c"), tmp_path / "f.svg",
                         modes=["scalarized", "scaled_min_norm", "scalarized"],
                         mode_notes={"scalarized": "λ = w"})
    finally:
        module.save_figure = original
    (panels, ringed, legend), = calls
    assert panels == 3 and ringed == [[1.0, 1.0]]  # only (1, 1) is undominated in (a, b)
    assert "scalarized: λ = w, 3-D non-dominated" in legend
    assert "scalarized: λ = w, 3-D dominated" in legend
    assert "non-dominated in this panel's 2 objectives" in legend
    assert (tmp_path / "f.svg").read_bytes()[:5] == b"<?xml"


def _timed(total: float, compiled: float, seed: int):
    return plots.curves_from_rows(_rows({-1: (-3, -2), 4: (-2, -1)}, {-1: 0.1, 4: 0.01}), OBJ,
                                  {"wall_time_s": total, "compile_s": compiled, "seed": seed,
                                   "agent_steps": 10})  # fmt: skip


def test_the_first_runs_compilation_has_a_bar_of_its_own() -> None:
    from netmorl.experiments.plots.figures import wall_time_bars

    runs = [_timed(9.0, 1.0, 0), _timed(24.0, 15.0, 1), _timed(7.0, 0.0, 2),
            _timed(8.0, 0.5, 3)]  # fmt: skip
    first, others = wall_time_bars(runs)
    assert first == ("first run", 24.0, 15.0, 24.0, 24.0)  # the run that compiled most
    assert others == ("median of the other 3", 8.0, 0.5, 7.0, 9.0)
    assert wall_time_bars(runs[:1]) == [("run", 9.0, 1.0, 9.0, 9.0)]


@pytest.mark.parametrize("fmt", ["png", "pdf"])
def test_no_legend_covers_a_tick_label(fmt, tmp_path, monkeypatch) -> None:
    """Drawn as the format draws it, no legend's box meets a tick label's box."""
    from netmorl.experiments.plots import figures

    drawn = []
    real_save = figures.save_figure

    def keep(fig, path, **kwargs):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
        ticks = [label for ax in fig.axes
                 for label in [*ax.get_xticklabels(), *ax.get_yticklabels()]
                 if label.get_visible() and label.get_text()]  # fmt: skip
        for legend in legends:
            box = legend.get_window_extent(renderer)
            drawn.append(Path(path).name)
            assert not any(box.overlaps(t.get_window_extent(renderer)) for t in ticks), (
                Path(path).name, [t.get_text() for t in ticks
                                  if box.overlaps(t.get_window_extent(renderer))])
        return real_save(fig, path, **kwargs)

    monkeypatch.setattr(figures, "save_figure", keep)
    long = "GT-MOAC κ=1 (paper: plain, no baseline)"
    groups = {long: [_timed(24.0, 15.0, 0), _timed(7.0, 0.0, 1)],
              "exact central MGDA": [_timed(8.0, 0.0, 0)]}
    paths = plots.method_figures(groups, tmp_path, fmt=fmt, title="robot-paths-v0 3-3-2",
                                 references={"exact central MGDA, final": np.array([-1, -1])})
    assert len(paths) == 4 and {"wall_time." + fmt, "objectives." + fmt} <= set(drawn)
