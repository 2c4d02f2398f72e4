"""The figures: every backend told apart, the zoom shows the ellipses, tracks start where estimates begin."""

from __future__ import annotations

import numpy as np

from mono_ssl import plots
from mono_ssl.pipeline import BackendTrace, RecordingResult, StreamReport, StreamStats
from mono_ssl.scene import plot_inputs
from mono_ssl.trajectories import circle

TRUTH = (2.0, 2.5)
ESTIMATES = {
    "ekf": (np.array([1.9, 2.3]), np.diag([0.01, 0.02])),
    "isam2": (np.array([2.01, 2.51]), np.diag([1e-4, 1e-4])),
    "batch": (np.array([2.01, 2.51]), np.diag([1e-4, 1e-4])),  # on top of isam2
    "toa-isam2": (np.array([2.0, 2.5]), np.diag([1e-5, 1e-5])),
}


def _lines(ax, label):
    return [line for line in ax.get_lines() if line.get_label().startswith(label)]


def test_each_backend_has_its_own_marker_and_ellipse_style_and_its_two_sigma_in_the_legend():
    fig = plots.trajectory_figure(circle().poses[:, :2], ESTIMATES, truth=TRUTH)
    overview, zoom = fig.axes
    styles = set()
    for name, (_, cov) in ESTIMATES.items():
        (marker_line,) = [ln for ln in _lines(overview, name) if ln.get_label().split(" (")[0] == name]
        two_sigma = 2 * np.sqrt(np.linalg.eigvalsh(cov)[-1])
        assert marker_line.get_label() == f"{name} (2σ {two_sigma:.3g} m)"
        styles.add(marker_line.get_marker())
    assert len(styles) == len(ESTIMATES)  # isam2 and batch at the same place stay visible
    ellipses = [ln for ln in zoom.get_lines() if len(ln.get_xdata()) == 100]
    assert len({ln.get_linestyle() for ln in ellipses}) == len(ESTIMATES)
    legend = [t.get_text() for t in overview.get_legend().get_texts()]
    assert "robot start" in legend and "true source" in legend


def test_the_zoom_panel_holds_every_estimate_and_the_truth_and_shows_centimetre_ellipses():
    fig = plots.trajectory_figure(circle().poses[:, :2], ESTIMATES, truth=TRUTH)
    zoom = fig.axes[1]
    (x0, x1), (y0, y1) = zoom.get_xlim(), zoom.get_ylim()
    for pos, _ in ESTIMATES.values():
        assert x0 < pos[0] < x1 and y0 < pos[1] < y1
    # isam2's 2-sigma ellipse (2 cm) spans a visible part of the zoom, not a pixel.
    assert 0.02 * 2 / (x1 - x0) > 0.05


def test_boxes_of_one_run_are_drawn_as_points_and_the_title_says_so():
    groups = {"0.2 s": {"ekf": [1.0], "isam2": [0.5]}, "0.4 s": {"ekf": [0.8], "isam2": [0.3]}}
    ax = plots.boxes_figure(groups, title="final error").axes[0]
    assert "points, not boxes: 1 run per box at the fewest" in ax.get_title()
    assert not ax.patches  # no box drawn
    many = {"0.2 s": {"ekf": list(np.linspace(0.5, 1.0, 8))}}
    ax = plots.boxes_figure(many, title="final error").axes[0]
    assert ax.get_title() == "final error" and ax.patches


def test_plots_start_each_track_at_its_first_estimate_from_measurements_and_skip_a_backend_at_its_prior():
    waiting = BackendTrace("isam2", times=[1.0, 2.0, 3.0, 4.0], positions=[np.ones(2), np.ones(2),
                           np.array([1.9, 2.4]), np.array([2.0, 2.5])], covariances=[np.eye(2)] * 4,
                           initialised=[False, False, True, True])
    never = BackendTrace("batch", times=[1.0, 2.0], positions=[np.ones(2)] * 2, covariances=[np.eye(2)] * 2,
                         initialised=[False, False])
    result = RecordingResult({"isam2": waiting, "batch": never}, [], StreamReport(StreamStats(), ()), 4.0)
    scores = {"isam2": {"initialised": True}, "batch": {"initialised": False}}
    finals, tracks, series = plot_inputs(result, scores, TRUTH)
    assert list(finals) == list(tracks) == list(series) == ["isam2"]
    np.testing.assert_allclose(tracks["isam2"], [[1.9, 2.4], [2.0, 2.5]])
    np.testing.assert_allclose(series["isam2"][0], [3.0, 4.0])
    assert waiting.first_initialised() == 2 and never.first_initialised() is None


def test_the_error_distribution_figure_has_a_colourbar_of_segments():
    from mono_ssl.evaluation import distance_metrics, error_distribution_figure

    rng = np.random.default_rng(0)
    truth = rng.uniform(0.5, 5.0, 400)
    metrics = distance_metrics(truth + rng.normal(0.0, 0.3, 400), truth)
    fig = error_distribution_figure(metrics, "sim1 test")
    assert len(fig.axes) == 3  # the 2-D histogram, its colourbar, the error histogram
    assert fig.axes[2].get_ylabel() == "segments per cell"
