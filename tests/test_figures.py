"""The report's figures: panels, shared colour scales, the diagonal outline, readable cell text, PNG and PDF."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.patches import Rectangle

from sb3_meta.adaptation import AdaptationResult
from sb3_meta.consistency.report.figures import (
    CurvePanel,
    CurveSet,
    HeatmapPanel,
    adaptation_figure,
    curves_figure,
    fit_texts,
    heatmap_figure,
    outside_texts,
    text_colour,
)
from sb3_meta.metrics import LearningCurve

ROWS, COLUMNS = ["left", "right"], ["left", "right", "up"]


def _panel(title, values):
    values = np.array(values, dtype=float)
    return HeatmapPanel(title, values, np.full(values.shape, "", dtype=object))


def test_score_panels_share_one_diverging_scale(tmp_path):
    panels = [
        _panel("RL²-GA", [[0.5, -1.5, 0.2], [0.9, 1.0, np.nan]]),
        _panel("VariBAD-GA", [[0.1, 0.3, 2.4], [0, 1, 1]]),
    ]
    figure = heatmap_figure(tmp_path / "score.png", panels, "score", ROWS, COLUMNS, diagonal=[(0, 0), (1, 1)])
    assert (tmp_path / "score.png").stat().st_size > 0 and (tmp_path / "score.pdf").stat().st_size > 0
    images = [axes.images[0] for axes in figure.axes if axes.images]
    assert [axes.get_title() for axes in figure.axes if axes.images] == ["RL²-GA", "VariBAD-GA"]
    # One norm for both panels, symmetric about 0 and wide enough for every value (2.4) and for -1 and 1.
    assert all(image.norm is images[0].norm for image in images)
    assert images[0].norm.vcenter == 0 and images[0].norm.vmin == -2.4 and images[0].norm.vmax == 2.4
    outlines = [patch for patch in figure.axes[0].patches if isinstance(patch, Rectangle)]
    assert sorted(patch.get_xy() for patch in outlines) == [(-0.46, -0.46), (0.54, 0.54)]
    texts = [text.get_text() for text in figure.axes[0].texts]
    assert "-1.50" in texts and "NaN" in texts
    assert outside_texts(figure) == []


def test_rate_panels_are_log_scaled_about_one(tmp_path):
    figure = heatmap_figure(
        tmp_path / "rate.png", [_panel("MAML", [[1, 100, 0.01], [3, 0.5, 1]])], "rate", ROWS, COLUMNS
    )
    norm = figure.axes[0].images[0].norm
    assert (norm.vmin, norm.vmax) == (0.01, 100) and np.sqrt(norm.vmin * norm.vmax) == pytest.approx(1.0)


def test_cell_text_contrasts_with_its_colour():
    assert text_colour((0.05, 0.05, 0.3, 1.0)) == "white" and text_colour((0.95, 0.95, 0.9, 1.0)) == "black"


def test_curves_with_a_band_over_seeds(tmp_path):
    adapted = CurveSet.of(
        [{"frames": [0, 10, 20], "returns": [-10, -5, -1]}, {"frames": [0, 10, 20], "returns": [-12, -7, -3]}]
    )
    baseline = CurveSet.of([{"frames": [0, 20], "returns": [-10, -2]}])
    assert np.allclose(baseline.returns, [[-10, -2]])
    panels = [[CurvePanel("left → right", adapted, baseline, in_context=-8.0)]]
    figure = curves_figure(tmp_path / "curves.png", panels, "RL²-GA", "expert", title="RL²-GA")
    axes = figure.axes[0]
    assert axes.get_xlabel() == "frames" and axes.get_ylabel() == "return per episode"
    assert len(axes.collections) == 1  # the band of the two seeds (one baseline seed: no band)
    labels = [text.get_text() for text in figure.legends[0].get_texts()]
    assert labels == ["expert", "RL²-GA", "in context"]
    assert (tmp_path / "curves.pdf").exists()
    assert outside_texts(figure) == []


def test_long_titles_are_wrapped_to_fit():
    from matplotlib.figure import Figure

    title = "VariBAD-GA: adaptation curves (mean over seeds and test tasks, band: their range over seeds)"
    figure = Figure(figsize=(3, 2), layout="constrained")
    figure.subplots().set_title("a panel title that is longer than its panel and the whole figure are wide", fontsize=8)
    figure.suptitle(title, fontsize=10)
    assert len(outside_texts(figure)) == 2  # the check sees what overflows
    fit_texts(figure)
    assert outside_texts(figure) == [] and "\n" in figure.get_suptitle()
    assert " ".join(figure.get_suptitle().split()) == title  # wrapped, not cut


def test_the_report_curves_title_fits(tmp_path):
    # The report's curves figure of a 2 x 2 study: its title was cut at both edges.
    curve = CurveSet.of([{"frames": [0, 10, 20], "returns": [-10, -5, -1]}])
    panels = [[CurvePanel(f"{a} → {b}", curve, curve) for b in ("right", "up")] for a in ("right", "up")]
    title = "VariBAD-GA: adaptation curves (mean over seeds and test tasks, band: their range)"
    figure = curves_figure(tmp_path / "curves.png", panels, "VariBAD-GA", "expert", title=title)
    assert outside_texts(figure) == []


def _result(mode, returns, switch_frame=None, info=None):
    curve = LearningCurve([0, 50, 100], returns, [1.0, 1.0, 1.0])
    return AdaptationResult(curve, [], mode, 100, "RL2", switch_frame=switch_frame, info=info or {})


def test_adaptation_figure_marks_the_switch_of_auto(tmp_path):
    auto = _result("auto", [-30, -20, -10], switch_frame=20.0, info={"auto": {"switch_trial": 2}})
    results = {"in_context": _result("in_context", [-30, -30, -30]), "auto": auto}
    figure = adaptation_figure(
        tmp_path / "pair.png", results, _result("gradient", [-40, -15, -5]), title="right → left"
    )
    axes = figure.axes[0]
    labels = [text.get_text() for text in axes.get_legend().get_texts()]
    assert labels == ["in_context", "auto", "auto: switch to GA (trial 2)", "expert"]
    switch = [line for line in axes.lines if list(line.get_xdata()) == [20.0, 20.0]]
    assert len(switch) == 1 and switch[0].get_linestyle() == ":"
    assert len(axes.collections) == 3  # a standard-error band per curve
    assert (tmp_path / "pair.pdf").exists()
    assert outside_texts(figure) == []


def test_trajectories_draw_the_arcs_the_goal_and_each_path(tmp_path):
    from sb3_meta.consistency.report.figures import TrajectoryPanel, trajectories_figure

    paths = {"in context": np.zeros((3, 2)), "gradient adaptation": np.array([[0, 0], [0.5, 0.5], [0.7, 0.7]])}
    panel = TrajectoryPanel("right → up", paths, (0.0, 1.0), (-0.78, 0.78), (0.78, 2.36))
    figure = trajectories_figure(tmp_path / "paths.png", [[panel]], title="RL²-GA: paths")
    labels = [line.get_label() for line in figure.axes[0].get_lines()]
    assert {"train split", "test split", "in context", "gradient adaptation", "goal"} <= set(labels)
    goal = next(line for line in figure.axes[0].get_lines() if line.get_label() == "goal")
    assert goal.get_xydata().tolist() == [[0.0, 1.0]]
    assert (tmp_path / "paths.pdf").exists()
    assert outside_texts(figure) == []


def test_shift_panels_give_each_method_one_colour(tmp_path):
    from sb3_meta.consistency.report.figures import ShiftPanel, ShiftSeries, shift_figure

    shift = np.array([0.64, 0.9, 0.64])
    score = [
        ShiftSeries("RL²-default", "RL²-default: rho -0.87, n 3", shift, np.array([0.2, 0.0, 0.3])),
        ShiftSeries("RL²-GA", "RL²-GA: rho -0.87, n 3", shift, np.array([0.9, 0.4, 1.0])),
    ]
    rate = [ShiftSeries("RL²-GA", "RL²-GA: rho 0.87, n 3", shift, np.array([1.5, 3.0, 0.8]))]
    panels = [[ShiftPanel("task-space W1", "score", score)], [ShiftPanel("task-space W1", "rate", rate)]]
    figure = shift_figure(tmp_path / "shift.png", panels, ["RL²-default", "RL²-GA"], title="RL²")
    score_axes, rate_axes = figure.axes
    # RL²-GA has the same colour in both panels, though the rate panel has no in-context series before it.
    assert np.array_equal(score_axes.collections[1].get_facecolor(), rate_axes.collections[0].get_facecolor())
    assert rate_axes.get_yscale() == "log" and rate_axes.get_ylim() == pytest.approx((0.01, 100))
    assert score_axes.get_xlabel() == "task-space W1" and rate_axes.get_ylabel() == "consistency rate"
    assert [text.get_text() for text in score_axes.get_legend().get_texts()][1] == "RL²-GA: rho -0.87, n 3"
    assert (tmp_path / "shift.pdf").exists()
    assert outside_texts(figure) == []
