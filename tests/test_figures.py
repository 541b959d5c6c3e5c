"""The reports' figures: one colour per response (the replay's), a legend that covers no
data and names the pulse windows, and nothing drawn past the run's end."""

import matplotlib.colors
import numpy as np
import pytest
from conftest import vsa_experiment_for
from matplotlib.legend import Legend
from matplotlib.patches import Rectangle

from cofc_drake import Experiment, Pulse
from cofc_drake.diagrams import ur10_experiment as ur10_module
from cofc_drake.diagrams import vsa_case_study as vsa_module
from cofc_drake.diagrams.ur10_experiment import Ur10Case, Ur10Scenario
from cofc_drake.visualization.style import PULSE_COLOR, controller_color, shade_pulses


def drawn(case_module, monkeypatch, experiment, logs, tmp_path):
    """The matplotlib Figure the case's `plot` builds (its file is written too)."""
    figures = []
    real = case_module.save_figure
    monkeypatch.setattr(case_module, "save_figure", lambda fig, path, **kw: (figures.append(fig),
                                                                           real(fig, path, **kw))[1])
    experiment.case.plot(experiment, logs, tmp_path / "figure.png")
    (fig,) = figures
    fig.canvas.draw()  # lay it out, so that the legend's box is where it is drawn
    return fig


def line_colors(ax) -> dict[str, tuple]:
    return {line.get_label(): matplotlib.colors.to_rgb(line.get_color()) for line in ax.get_lines()}


def pulse_spans(ax) -> list[tuple[float, float]]:
    """The x extents of the axis's shaded pulse windows (patches in the pulse colour)."""
    spans = []
    for patch in ax.patches:
        if matplotlib.colors.to_rgb(patch.get_facecolor()) != pytest.approx(PULSE_COLOR):
            continue
        if isinstance(patch, Rectangle):
            x = np.array([patch.get_x(), patch.get_x() + patch.get_width()])
        else:
            x = np.asarray(patch.get_xy())[:, 0]
        spans.append((float(x.min()), float(x.max())))
    return spans


def overlaps(fig, legend: Legend) -> list:
    box = legend.get_window_extent()
    return [ax for ax in fig.axes if ax.get_visible() and box.overlaps(ax.get_window_extent())]


@pytest.fixture(scope="module")
def vsa_runs(vsa_scenario):
    experiment = vsa_experiment_for(vsa_scenario, horizon=2.0, max_iterations=60)
    return experiment, {name: experiment.simulate(name) for name in ("feedforward", "ci", "cii")}


def test_fig2_gives_each_response_its_colour_and_a_legend_beside_the_data(vsa_runs, monkeypatch, tmp_path):
    experiment, logs = vsa_runs
    fig = drawn(vsa_module, monkeypatch, experiment, logs, tmp_path)
    ax_u = fig.axes[1]
    colors = line_colors(ax_u)
    for name in logs:  # the replay's colours, distinct
        assert colors[experiment.case.label(name)] == pytest.approx(controller_color(name))
    assert len({colors[experiment.case.label(n)] for n in logs}) == len(logs)
    bars = [matplotlib.colors.to_rgb(p.get_facecolor()) for p in fig.axes[0].patches]
    assert len(set(bars)) == len(logs)  # feed-forward and CI were both black
    (legend,) = fig.legends
    assert overlaps(fig, legend) == []  # it covers no panel, so none of the plateaus at u = 1
    assert "pulse acting" in [text.get_text() for text in legend.get_texts()]


def test_fig3_shades_no_pulse_past_the_end_of_the_run(monkeypatch, tmp_path):
    experiment = Experiment(Ur10Case(), Ur10Scenario(cycles=1))  # 4.5 s; the second pulse is at 4.64 s
    experiment.solve()
    assert any(p.start >= experiment.duration for p in experiment.run.perturbations)
    logs = {"feedforward": experiment.simulate("feedforward")}
    fig = drawn(ur10_module, monkeypatch, experiment, logs, tmp_path)
    for ax in fig.axes:
        for lo, hi in pulse_spans(ax):
            assert 0.0 <= lo < hi <= experiment.duration + 1e-9, (lo, hi)
        assert ax.get_xlim()[1] <= experiment.duration + 1e-9
    (legend,) = fig.legends
    assert overlaps(fig, legend) == []
    assert {"pulse acting", "plan (optimum)", experiment.case.label("feedforward")} <= {
        text.get_text() for text in legend.get_texts()}


def test_shade_pulses_cuts_to_the_run_and_leaves_out_a_pulse_after_it():
    fig = matplotlib.figure.Figure()
    ax = fig.subplots()
    handle = shade_pulses([ax], [Pulse(0.5, 0.7, [1.0]), Pulse(4.4, 4.8, [1.0]), Pulse(4.64, 4.84, [1.0])],
                          end=4.5)
    assert pulse_spans(ax) == [(0.5, 0.7), (4.4, 4.5)]
    assert handle.get_label() == "pulse acting"
    assert shade_pulses([ax], [Pulse(5.0, 5.2, [1.0])], end=4.5) is None
