"""Distance metrics, sigma calibration and the error-distribution figure (mono_ssl.evaluation)."""

from __future__ import annotations

import numpy as np
import pytest

from mono_ssl.errors import MeasurementError
from mono_ssl.evaluation import (
    GAUSSIAN_COVERAGE,
    SigmaCalibration,
    distance_metrics,
    fit_sigma_calibration,
    format_metrics,
    plot_error_distribution,
    sigma_coverage,
)


def test_metrics_on_known_arrays():
    truth = np.array([0.5, 1.5, 1.6, 2.5, 3.0])
    pred = np.array([0.6, 1.2, 1.6, 3.0, 2.0])  # errors +0.1, -0.3, 0, +0.5, -1.0
    m = distance_metrics(pred, truth, bin_edges=[0, 1, 2, 3, 4])
    assert m.n == 5
    assert m.mae == pytest.approx((0.1 + 0.3 + 0.0 + 0.5 + 1.0) / 5)
    assert m.median == pytest.approx(0.3)
    # linear interpolation between the two largest absolute errors: 0.5 + 0.6 * (1.0 - 0.5)
    assert m.p90 == pytest.approx(0.8)
    assert m.bias == pytest.approx((0.1 - 0.3 + 0.5 - 1.0) / 5)
    assert m.rmse == pytest.approx(np.sqrt((0.01 + 0.09 + 0.25 + 1.0) / 5))
    assert [(b.lo, b.hi, b.n) for b in m.bins] == [(0, 1, 1), (1, 2, 2), (2, 3, 1), (3, 4, 1)]
    assert [b.mae for b in m.bins] == pytest.approx([0.1, 0.15, 0.5, 1.0])
    assert [b.bias for b in m.bins] == pytest.approx([0.1, -0.15, 0.5, -1.0])
    assert m.coverage_1sigma is None
    summary = m.summary()
    assert summary["bins"][1] == {"lo": 1.0, "hi": 2.0, "n": 2, "mae": pytest.approx(0.15),
                                  "median": pytest.approx(0.15), "bias": pytest.approx(-0.15)}
    text = format_metrics(m, "known")
    assert "MAE 0.380 m" in text and "1.0-2.0" in text


def test_default_bins_cover_every_sample():
    rng = np.random.default_rng(1)
    truth = rng.uniform(0.1, 6.0, 500)
    m = distance_metrics(truth + rng.normal(0, 0.1, 500), truth)
    assert sum(b.n for b in m.bins) == 500
    assert m.bins[0].lo == 0.0 and m.bins[-1].hi >= truth.max()


def test_sigma_calibration_recovers_affine_sigma_and_covers():
    rng = np.random.default_rng(0)
    pred = rng.uniform(0.3, 6.0, 20000)
    true_sigma = 0.05 + 0.04 * pred
    truth = pred + rng.normal(0.0, true_sigma)
    calib = fit_sigma_calibration(pred, truth, min_sigma=0.02)
    assert calib.intercept == pytest.approx(0.05, abs=0.01)
    assert calib.slope == pytest.approx(0.04, abs=0.004)
    # fresh samples from the same distribution: coverage near the Gaussian 68.3 % / 95.4 %
    pred2 = rng.uniform(0.3, 6.0, 20000)
    truth2 = pred2 + rng.normal(0.0, 0.05 + 0.04 * pred2)
    c1, c2 = sigma_coverage(pred2, truth2, calib.sigma(pred2))
    assert c1 == pytest.approx(GAUSSIAN_COVERAGE[0], abs=0.015)
    assert c2 == pytest.approx(GAUSSIAN_COVERAGE[1], abs=0.01)


def test_sigma_calibration_never_below_min_nor_shrinking():
    rng = np.random.default_rng(2)
    pred = rng.uniform(0.5, 5.0, 2000)
    truth = pred + rng.normal(0.0, 0.001, 2000)  # almost perfect: the floor must hold
    calib = fit_sigma_calibration(pred, truth, min_sigma=0.05)
    assert np.all(calib.sigma(pred) >= 0.05)
    assert calib.slope >= 0.0
    assert SigmaCalibration.from_dict(calib.to_dict()) == calib


def test_metrics_with_sigma_report_coverage():
    truth = np.zeros(4) + 2.0
    pred = truth + np.array([0.05, -0.15, 0.25, 0.5])
    m = distance_metrics(pred, truth, sigma=0.1)
    assert (m.coverage_1sigma, m.coverage_2sigma) == (0.25, 0.5)


@pytest.mark.parametrize(
    ("pred", "truth", "message"),
    [
        ([], [], "pred is empty"),
        ([1.0, np.nan], [1.0, 2.0], "pred must be finite, got nan at index 1"),
        ([1.0, 2.0], [1.0], "pred and truth must have the same length, got 2 and 1"),
    ],
)
def test_bad_arrays_are_clear_errors(pred, truth, message):
    with pytest.raises(MeasurementError, match=message):
        distance_metrics(pred, truth)


def test_bad_calibration_dict_is_a_clear_error():
    with pytest.raises(MeasurementError, match="kind 'affine'"):
        SigmaCalibration.from_dict({"kind": "table"})
    with pytest.raises(MeasurementError, match="min must be > 0 m, got 0.0"):
        SigmaCalibration(0.1, 0.0, 0.0)


def test_error_distribution_png(tmp_path):
    rng = np.random.default_rng(3)
    truth = rng.uniform(0.1, 6.0, 300)
    m = distance_metrics(truth + rng.normal(0, 0.2, 300), truth)
    path = plot_error_distribution(m, tmp_path / "fig" / "errors.png", "sim1 test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
