"""Every figure of every command, checked as a reader would: drawn by the commands' own
figure functions from small made-up results of the real result types (no run, so the whole
file stays in the default tier), then inspected on the rendered canvas: every text inside
it, units in every axis label and in every legend entry that gives a value, a log axis only
over a wide range, unstable points drawn apart and never joined, an unstable run saying so."""

import re
import types

import matplotlib
import numpy as np
import pytest

from wormjax._app import cli
from wormjax._app import common
from wormjax._app import design_commands
from wormjax._app import drive_commands
from wormjax._app import plots
from wormjax._design.speed import ContactSpeedResponse, SpeedResponse
from wormjax._design.tune import TuneResult
from wormjax._model.params import field_info

UNITS = {info["name"]: info["unit"] for info in field_info()}
MU = [0.05, 0.055, 0.06, 0.065, 0.07]
MU_RADIUS = [0.99, 0.995, 1.02, 0.998, 1.05]   # the third and fifth points unstable


def _config(*argv, sweep=None, tune=None):
    return common.build_config(cli.build_parser().parse_args(list(argv)), sweep=sweep, tune=tune)


def _simulate_figures(radius):
    cfg = _config("simulate", "--t-end", "0.05", "--param", "mu=0.07")
    t = np.arange(0.0, 0.05, 1e-4)
    growth = np.exp(np.log(radius) * 500.0 * t)   # 500 mesh periods a second
    series = {d: a * growth * np.sin(2 * np.pi * 500.0 * t) for d, a in
              (("theta_wy", 2e-3), ("theta_gx", 3e-6), ("theta_gy", 5e-5), ("y1", 1e-6))}
    envelopes = {d: (s - 0.1 * abs(s), s + 0.1 * abs(s)) for d, s in series.items()}
    stable = radius <= 1.0
    summary = dict(mesh_frequency=500.0, natural_frequencies_mean_f=[310.0, 950.0, 2100.0], settle_time=0.0125,
                   floquet=dict(radius=radius, stable=stable, growth_over_run=radius ** 25,
                                message=("stable" if stable else "unstable") + f": Floquet radius {radius:.9g}"))
    return drive_commands.history_figures(cfg, t, series, summary, envelopes=envelopes)


def _sweep_rows(values, radii, metrics):
    rows = []
    for i, (point, radius) in enumerate(zip(values, radii)):
        row = dict(point, floquet_radius=radius)
        for j, metric in enumerate(metrics):
            if metric != "floquet_radius":
                row[metric] = (1.0 + 0.02 * i + 0.01 * j) * (1e-5 if metric.startswith("peak") else 0.8)
        rows.append(row)
    return rows


def _speed_response():
    rpm = np.linspace(300.0, 3000.0, 28)
    radius = np.where((rpm > 1100) & (rpm < 1300), 1.03, 0.995)
    wide = np.where(radius > 1.0, np.nan, 1e-6 * (1.0 + 300.0 * np.exp(-((rpm - 2000.0) / 80.0) ** 2)))
    narrow = np.where(radius > 1.0, np.nan, 2e-5 * (1.0 + 0.05 * rpm / 3000.0))
    force = np.where(radius > 1.0, np.nan, 5000.0 * (1.0 + 0.1 * rpm / 3000.0))
    return SpeedResponse(rpm=rpm, peaks=dict(theta_gy=wide, theta_wy=narrow, theta_gx=narrow * 0.1),
                         max_mesh_force=force, static_mesh_force=4800.0, dynamic_factor=force / 4800.0,
                         floquet_radius=radius,
                         resonances=[dict(mode=3, frequency=1020.0, harmonic=1, resonant_rpm=2000.0)], settings={})


def _contact_response():
    rpm = np.linspace(700.0, 760.0, 9)
    stable = rpm < 740.0
    peaks = dict(theta_gy=1e-5 * (1.0 + 0.03 * (rpm - 700.0) / 60.0))
    sweep = {d: dict(peaks={c: v * (1.0 + 0.01 * k) for c, v in peaks.items()}, max_mesh_force=5e3 + rpm,
                     dynamic_factor=(5e3 + rpm) / 4.8e3, separated=0.1 + 0 * rpm, back_reach=1e-4 + 0 * rpm)
             for k, d in enumerate(("up", "down"))}
    return ContactSpeedResponse(
        contact="one_sided", rpm=rpm, peaks=peaks, max_mesh_force=5e3 + rpm, static_mesh_force=4.8e3,
        dynamic_factor=(5e3 + rpm) / 4.8e3, floquet_radius=np.where(stable, 0.99, 1.01), stable=stable,
        separated=0.1 + 0 * rpm, back_reach=1e-4 + 0 * rpm, backlash=1.1e-4, residual=1e-10 + 0 * rpm, folds=[],
        sweep_rpm=rpm, sweep=sweep, jumps={}, resonances=[], branch=types.SimpleNamespace(message="reached stop",
                                                                                          complete=True),
        settings=dict(steps_per_period=40))


def _tune_result():
    path = [dict(loss=1.0 - 0.05 * i, peak=5.0e-5 * (1.0 - 0.02 * i), floquet_radius=0.999 - 1e-4 * i, feasible=True,
                 k_w=1.0e8 * (1.0 + 0.01 * i), k_g=3.5e7 * (1.0 - 0.01 * i)) for i in range(6)]
    return TuneResult(parameters=("k_w", "k_g"), channel="theta_gy", bounds={}, path=path, best=path[-1], params=None,
                      settings={})


@pytest.fixture(scope="module")
def figures():
    """Every figure of every command, by a name that says which."""
    out = {}
    for name, fig in _simulate_figures(0.9995).items():
        out[f"simulate {name}"] = fig
    for name, fig in _simulate_figures(1.0963).items():
        out[f"simulate unstable {name}"] = fig
    modes = dict(natural=[310.0, 950.0, 2100.0, 4800.0], per_rpm=500.0 / 1500.0, harmonics=4, operating_rpm=1500.0,
                 rpm=np.linspace(150.0, 3000.0, 200))
    out["modes campbell.png"] = drive_commands.campbell_figure(modes)
    metrics = ["peak:theta_gy", "peak:theta_wy", "efficiency", "floquet_radius"]
    one = _config("sweep", "--t-end", "0.05", sweep=dict(values=dict(mu=MU), response="transient"))
    out["sweep 1-D sweep.png"] = design_commands.sweep_figure(
        one, _sweep_rows([dict(mu=m) for m in MU], MU_RADIUS, metrics), metrics)
    grid = [dict(mu=m, k_g=k) for m in MU[:3] for k in (3.5e7, 5e7)]
    two = _config("sweep", sweep=dict(values=dict(mu=MU[:3], k_g=[3.5e7, 5e7])))
    out["sweep 2-D sweep.png"] = design_commands.sweep_figure(two, _sweep_rows(grid, [0.99] * 6, metrics), metrics)
    out["tune path.png"] = design_commands.tune_figure(
        _config("tune", tune=dict(channel="theta_gy", parameters=["k_w", "k_g"])), _tune_result())
    out["response speed_response.png"] = design_commands.response_figure(_config("response"), _speed_response())
    out["response --contact speed_response.png"] = design_commands.contact_figure(
        _config("response", "--contact", "one_sided"), _contact_response())
    yield out
    for fig in out.values():
        plots.close(fig)


NAMES = ["simulate time_histories.png", "simulate spectra.png", "simulate unstable time_histories.png",
         "modes campbell.png", "sweep 1-D sweep.png", "sweep 2-D sweep.png", "tune path.png",
         "response speed_response.png", "response --contact speed_response.png"]


def _drawn_texts(fig):
    """Every text the canvas draws: (text, its extent in pixels): the figure's (titles
    included), and of each axes its title, axis labels, texts, legend and the tick labels
    inside its view."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    texts = list(fig.texts) + [t for legend in fig.legends for t in legend.get_texts()]
    for ax in fig.axes:
        texts += [ax.title, ax.xaxis.label, ax.yaxis.label, *ax.texts]
        if ax.get_legend() is not None:
            texts += [*ax.get_legend().get_texts(), ax.get_legend().get_title()]
        for axis, (low, high) in ((ax.xaxis, sorted(ax.get_xlim())), (ax.yaxis, sorted(ax.get_ylim()))):
            texts += [tick.label1 for tick, at in zip(axis.get_major_ticks(), axis.get_majorticklocs())
                      if low <= at <= high]
    return [(t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_visible() and t.get_text().strip()]


@pytest.mark.parametrize("name", NAMES)
def test_every_text_fits_the_canvas(figures, name):
    fig = figures[name]
    box = fig.bbox
    outside = [text for text, ext in _drawn_texts(fig)
               if ext.x0 < box.x0 - 0.5 or ext.x1 > box.x1 + 0.5 or ext.y0 < box.y0 - 0.5 or ext.y1 > box.y1 + 0.5]
    assert not outside, f"{name}: clipped {outside}"


@pytest.mark.parametrize("name", NAMES)
def test_every_axis_label_carries_its_unit(figures, name):
    for ax in figures[name].axes:
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            if label:
                assert re.search(r"\[[^\]]+\]", label), f"{name}: {label!r} has no [unit]"


@pytest.mark.parametrize("name", NAMES)
def test_a_value_in_a_legend_carries_its_unit(figures, name):
    for ax in figures[name].axes:
        legend = ax.get_legend()
        for entry in [] if legend is None else [t.get_text() for t in legend.get_texts()]:
            assert entry.strip() not in ("", "all"), f"{name}: legend entry {entry!r} says nothing"
            for field, rest in re.findall(r"\b(\w+) ?= ?[-+0-9.eE]+(.*?)(?:,|$)", entry):
                unit = UNITS.get(field)
                if unit and unit != "-":
                    assert rest.strip().startswith(unit), f"{name}: {entry!r} gives {field} without {unit}"


def _data(ax):
    """The finite y values of an axes' lines with more than two points (not the marker lines)."""
    values = [np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines() if len(line.get_ydata()) > 2]
    values = np.concatenate(values) if values else np.array([])
    return values[np.isfinite(values)]


@pytest.mark.parametrize("name", NAMES)
def test_a_log_axis_only_over_a_wide_range(figures, name):
    for ax in figures[name].axes:
        y = _data(ax)
        wide = y.size and np.all(y > 0) and y.max() / y.min() > 10.0
        if ax.get_yscale() == "log":
            assert wide, f"{name}: log axis {ax.get_ylabel()!r} over {y.min():.3g} to {y.max():.3g}"
        elif y.size and np.all(y > 0) and y.max() / y.min() > 1e3:
            pytest.fail(f"{name}: linear axis {ax.get_ylabel()!r} over three decades")


def test_the_narrow_and_wide_panels_of_the_speed_response(figures):
    axes = {ax.get_ylabel(): ax for ax in figures["response speed_response.png"].axes}
    assert axes["peak theta_gy [rad]"].get_yscale() == "log"     # 300x its floor
    assert axes["peak theta_wy [rad]"].get_yscale() == "linear"  # 5 % over the range


def test_unstable_sweep_points_are_hollow_and_never_joined(figures):
    unstable = {m for m, r in zip(MU, MU_RADIUS) if r > 1.0}
    for ax in figures["sweep 1-D sweep.png"].axes:
        for line in ax.get_lines():
            x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
            if line.get_linestyle() not in ("None", "", " ") and x.size > 2:
                at = np.isin(x, list(unstable))
                assert np.all(np.isnan(y[at])), f"a line runs through an unstable point of {ax.get_ylabel()!r}"
        hollow = [line for line in ax.get_lines() if line.get_markerfacecolor() == "none"]
        assert hollow and set(np.concatenate([h.get_xdata() for h in hollow])) == unstable, ax.get_ylabel()


def test_an_unstable_run_says_so_on_its_figure(figures):
    def words(fig):
        return " ".join(t.get_text() for t in fig.findobj(matplotlib.text.Text))

    assert "unstable" in words(figures["simulate unstable time_histories.png"])
    assert "1.096" in words(figures["simulate unstable time_histories.png"])
    assert "unstable" not in words(figures["simulate time_histories.png"])


def test_a_swept_speed_is_shown_in_rpm():
    # the rows of a sweep carry SI (rad/s); the table, CSV and figure say rpm, as --set worm_speed_rpm= takes it
    speeds_rpm = [1000.0, 1500.0]
    rows = [dict(worm_speed=n * 2.0 * np.pi / 60.0, floquet_radius=0.99, efficiency=0.5) for n in speeds_rpm]
    shown = [design_commands.in_rpm(row) for row in rows]
    assert [row["worm_speed_rpm"] for row in shown] == pytest.approx(speeds_rpm, rel=1e-12)
    assert shown[0]["efficiency"] == 0.5 and "worm_speed" not in shown[0]
    cfg = _config("sweep", sweep=dict(values=dict(worm_speed_rpm=speeds_rpm)))
    fig = design_commands.sweep_figure(cfg, shown, ["efficiency", "floquet_radius"])
    assert fig.axes[-1].get_xlabel() == "worm_speed_rpm [rpm]"
    assert list(fig.axes[0].get_lines()[0].get_xdata()) == pytest.approx(speeds_rpm)
    plots.close(fig)
