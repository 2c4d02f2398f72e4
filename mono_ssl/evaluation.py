"""Distance-estimation metrics, sigma calibration and the error-distribution figure.

Pure functions on arrays (metres) returning self-describing result objects; no data loading and no
printing here (the ``evaluate`` command line does that). The figure follows the paper's Fig. 3:
estimated against true distance, plus the distribution of the absolute error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import MeasurementError

#: Fractions of a Gaussian within 1 and 2 standard deviations: what an honest sigma covers.
GAUSSIAN_COVERAGE = (math.erf(1 / math.sqrt(2)), math.erf(2 / math.sqrt(2)))


def _as_1d(name: str, values: Any) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        arr = arr.reshape(-1)
    if arr.size == 0:
        raise MeasurementError(f"{name} is empty: need at least one distance")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise MeasurementError(f"{name} must be finite, got {float(arr[bad])!r} at index {bad}")
    return arr


def _pair(pred: Any, truth: Any) -> tuple[np.ndarray, np.ndarray]:
    p, t = _as_1d("pred", pred), _as_1d("truth", truth)
    if p.shape != t.shape:
        raise MeasurementError(f"pred and truth must have the same length, got {p.size} and {t.size}")
    return p, t


# --------------------------------------------------------------------------------------------- sigma


@dataclass(frozen=True)
class SigmaCalibration:
    """An affine sigma as a function of the predicted distance: ``max(min, intercept + slope * d)`` (m)."""

    intercept: float
    slope: float
    min: float

    def __post_init__(self) -> None:
        for name in ("intercept", "slope", "min"):
            value = getattr(self, name)
            if not math.isfinite(float(value)):
                raise MeasurementError(f"sigma calibration {name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.min <= 0:
            raise MeasurementError(f"sigma calibration min must be > 0 m, got {self.min!r}")

    def sigma(self, pred: Any) -> np.ndarray:
        """Sigma (m) for predicted distances ``pred`` (m); never below ``min``."""
        return np.maximum(self.min, self.intercept + self.slope * np.asarray(pred, dtype=float))

    def to_dict(self) -> dict[str, Any]:
        """The checkpoint form: ``{"kind": "affine", "intercept", "slope", "min"}``."""
        return {"kind": "affine", "intercept": self.intercept, "slope": self.slope, "min": self.min}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SigmaCalibration:
        if not isinstance(data, Mapping) or data.get("kind") != "affine":
            raise MeasurementError(f"sigma calibration must be a mapping with kind 'affine', got {data!r}")
        try:
            return cls(float(data["intercept"]), float(data["slope"]), float(data["min"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise MeasurementError(f"sigma calibration {dict(data)!r} is malformed: {exc}") from None


def _affine_nll(theta: np.ndarray, pred: np.ndarray, err2: np.ndarray, min_sigma: float) -> float:
    sigma = np.maximum(min_sigma, theta[0] + theta[1] * pred)
    return float(np.sum(np.log(sigma) + 0.5 * err2 / sigma**2))


def binned_rms(pred: Any, truth: Any, n_bins: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMS error (m) in ``n_bins`` equal-count bins of the predicted distance.

    Returns ``(bin centre = mean prediction, rms, count)``, each ``(n_bins,)`` (fewer when samples are few).
    """
    p, t = _pair(pred, truth)
    n_bins = max(1, min(int(n_bins), p.size // 2 or 1))
    order = np.argsort(p, kind="stable")
    centres, rms, counts = [], [], []
    for chunk in np.array_split(order, n_bins):
        if chunk.size == 0:
            continue
        centres.append(p[chunk].mean())
        rms.append(math.sqrt(float(np.mean((p[chunk] - t[chunk]) ** 2))))
        counts.append(chunk.size)
    return np.array(centres), np.array(rms), np.array(counts)


def fit_sigma_calibration(pred: Any, truth: Any, min_sigma: float = 0.02, n_bins: int = 10) -> SigmaCalibration:
    """Fit ``sigma(d̂) = max(min_sigma, intercept + slope·d̂)`` to validation errors (m).

    Maximum likelihood of ``truth - pred ~ N(0, sigma(pred)²)``, started from a weighted line through the
    binned RMS error; the slope is kept >= 0 so sigma never shrinks as the predicted distance grows (a
    negative slope fitted to a few far samples would promise sub-centimetre errors there).
    """
    from scipy.optimize import minimize

    p, t = _pair(pred, truth)
    if not (math.isfinite(min_sigma) and min_sigma > 0):
        raise MeasurementError(f"min_sigma must be > 0 m, got {min_sigma!r}")
    err2 = (p - t) ** 2
    centres, rms, counts = binned_rms(p, t, n_bins)
    if centres.size >= 2 and np.ptp(centres) > 0:
        slope0, intercept0 = np.polyfit(centres, rms, 1, w=np.sqrt(counts))
    else:
        slope0, intercept0 = 0.0, float(np.sqrt(err2.mean()))
    slope0 = max(float(slope0), 0.0)
    intercept0 = max(float(intercept0), min_sigma)
    # Nelder-Mead on (intercept, slope); the slope is clamped at 0 inside the objective.
    objective = lambda th: _affine_nll(np.array([th[0], max(th[1], 0.0)]), p, err2, min_sigma)  # noqa: E731
    res = minimize(objective, x0=np.array([intercept0, slope0]), method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
    intercept, slope = float(res.x[0]), max(float(res.x[1]), 0.0)
    if not objective(res.x) <= objective(np.array([intercept0, slope0])):
        intercept, slope = intercept0, slope0
    return SigmaCalibration(intercept=intercept, slope=slope, min=float(min_sigma))


def sigma_coverage(pred: Any, truth: Any, sigma: Any) -> tuple[float, float]:
    """Fractions of ``|pred - truth| <= 1·sigma`` and ``<= 2·sigma`` (ideal: 0.683 and 0.954)."""
    p, t = _pair(pred, truth)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), p.shape)
    if not np.all(np.isfinite(s) & (s > 0)):
        raise MeasurementError("sigma must be finite and > 0 m for every sample")
    err = np.abs(p - t)
    return float(np.mean(err <= s)), float(np.mean(err <= 2 * s))


# ------------------------------------------------------------------------------------------- metrics


@dataclass(frozen=True)
class DistanceBin:
    """Errors of the samples whose true distance is in ``[lo, hi)`` (m)."""

    lo: float
    hi: float
    n: int
    mae: float
    median: float
    bias: float


@dataclass(frozen=True)
class DistanceMetrics:
    """Distance-estimation errors (m) of ``n`` samples, with the arrays they came from.

    ``bias`` is the mean of ``pred - truth``; ``coverage_1sigma`` / ``coverage_2sigma`` are the fractions of
    absolute errors within 1 and 2 stated sigmas (``None`` when no sigma was given).
    """

    n: int
    mae: float
    median: float
    p90: float
    rmse: float
    bias: float
    bins: tuple[DistanceBin, ...]
    coverage_1sigma: float | None = None
    coverage_2sigma: float | None = None
    pred: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    truth: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    sigma: np.ndarray | None = field(repr=False, default=None)

    @property
    def abs_error(self) -> np.ndarray:
        return np.abs(self.pred - self.truth)

    def summary(self) -> dict[str, Any]:
        """The scalar figures and the bin table as plain JSON-ready values (no arrays)."""
        out = {k: getattr(self, k) for k in ("n", "mae", "median", "p90", "rmse", "bias",
                                             "coverage_1sigma", "coverage_2sigma")}
        out["bins"] = [asdict(b) for b in self.bins]
        return out


def default_bin_edges(truth: np.ndarray, width: float = 1.0) -> np.ndarray:
    """Edges every ``width`` metres from 0 up to past the largest true distance."""
    top = max(width, math.ceil(float(np.max(truth)) / width + 1e-9) * width)
    if top <= float(np.max(truth)):
        top += width
    return np.arange(0.0, top + width / 2, width)


def distance_metrics(pred: Any, truth: Any, sigma: Any | None = None,
                     bin_edges: Sequence[float] | None = None) -> DistanceMetrics:
    """MAE, median and 90th-percentile absolute error (linear interpolation), RMSE, bias and errors by
    true-distance bin (half-open ``[lo, hi)``; empty bins are left out) of predictions against the truth (m)."""
    p, t = _pair(pred, truth)
    err = p - t
    abs_err = np.abs(err)
    edges = np.asarray(bin_edges if bin_edges is not None else default_bin_edges(t), dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise MeasurementError(f"bin_edges must be at least two increasing numbers, got {edges.tolist()!r}")
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        mask = (t >= lo) & (t < hi)
        if mask.any():
            bins.append(DistanceBin(float(lo), float(hi), int(mask.sum()), float(abs_err[mask].mean()),
                                    float(np.median(abs_err[mask])), float(err[mask].mean())))
    cov1 = cov2 = None
    s = None
    if sigma is not None:
        s = np.broadcast_to(np.asarray(sigma, dtype=float), p.shape).copy()
        cov1, cov2 = sigma_coverage(p, t, s)
    return DistanceMetrics(n=int(p.size), mae=float(abs_err.mean()), median=float(np.median(abs_err)),
                           p90=float(np.percentile(abs_err, 90)), rmse=float(np.sqrt(np.mean(err**2))),
                           bias=float(err.mean()), bins=tuple(bins), coverage_1sigma=cov1, coverage_2sigma=cov2,
                           pred=p, truth=t, sigma=s)


@dataclass(frozen=True)
class GroupErrors:
    """Distance errors (m) of the ``n`` samples of one group (a room, or ``all``), beside a constant predictor's.

    ``ratio`` is the mean of ``pred / truth`` (1: unbiased in scale); ``coverage_*`` the fractions of absolute
    errors within 1 and 2 stated sigmas; ``constant_mae`` the MAE of predicting ``constant`` for every sample.
    """

    name: str
    n: int
    mae: float
    median: float
    ratio: float
    coverage_1sigma: float
    coverage_2sigma: float
    constant: float
    constant_mae: float


def grouped_errors(pred: Any, truth: Any, sigma: Any, groups: Sequence[str],
                   constant: float | None = None) -> list[GroupErrors]:
    """:class:`GroupErrors` of each group (in order of first appearance), then of all samples (``all``).

    The constant predictor says ``constant`` for every sample (default: the mean true distance over all
    samples, the constant of least squared error: what a predictor that hears nothing could say).
    """
    p, t = _pair(pred, truth)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), p.shape)
    names = [str(g) for g in groups]
    if len(names) != p.size:
        raise MeasurementError(f"groups must name every sample: got {len(names)} names for {p.size} samples")
    if np.any(t <= 0):
        raise MeasurementError("truth must be > 0 m for the ratio pred / truth")
    c = float(np.mean(t)) if constant is None else float(constant)
    labels = np.array(names, dtype=object)
    out = []
    for name in [*dict.fromkeys(names), "all"]:
        mask = np.ones(p.size, bool) if name == "all" else labels == name
        err = np.abs(p[mask] - t[mask])
        cov1, cov2 = sigma_coverage(p[mask], t[mask], s[mask])
        out.append(GroupErrors(name, int(mask.sum()), float(err.mean()), float(np.median(err)),
                               float(np.mean(p[mask] / t[mask])), cov1, cov2, c, float(np.mean(np.abs(c - t[mask])))))
    return out


def format_grouped_errors(rows: Sequence[GroupErrors], title: str = "") -> str:
    """A markdown table of :func:`grouped_errors`: one row per group, the constant predictor's MAE beside."""
    lines = [title, ""] if title else []
    lines.append("| room | segments | MAE (m) | median (m) | predicted/true | within 1σ | within 2σ | "
                 f"constant {rows[0].constant:.2f} m: MAE (m) |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for r in rows:
        lines.append(f"| {r.name} | {r.n} | {r.mae:.3f} | {r.median:.3f} | {r.ratio:.2f} | "
                     f"{100 * r.coverage_1sigma:.0f} % | {100 * r.coverage_2sigma:.0f} % | {r.constant_mae:.3f} |")
    return "\n".join(lines)


def format_metrics(metrics: DistanceMetrics, title: str = "") -> str:
    """A plain-text report: the scalar figures, then the error-by-distance-bin table."""
    lines = [title] if title else []
    lines.append(f"samples {metrics.n}   MAE {metrics.mae:.3f} m   median {metrics.median:.3f} m   "
                 f"p90 {metrics.p90:.3f} m   RMSE {metrics.rmse:.3f} m   bias {metrics.bias:+.3f} m")
    if metrics.coverage_1sigma is not None:
        lines.append(f"sigma coverage: |error| <= 1 sigma {100 * metrics.coverage_1sigma:.1f} % (ideal 68.3 %), "
                     f"<= 2 sigma {100 * metrics.coverage_2sigma:.1f} % (ideal 95.4 %)")
    lines.append(f"{'true distance (m)':>18} {'n':>6} {'MAE (m)':>8} {'median':>8} {'bias':>8}")
    for b in metrics.bins:
        lines.append(f"{f'{b.lo:.1f}-{b.hi:.1f}':>18} {b.n:>6} {b.mae:>8.3f} {b.median:>8.3f} {b.bias:>+8.3f}")
    return "\n".join(lines)


def plot_error_distribution(metrics: DistanceMetrics, path: str | Path, title: str = "") -> Path:
    """Write the paper's Fig. 3-style figure (PNG, :func:`error_distribution_figure`); returns its path."""
    from .plots import save_figure

    return save_figure(error_distribution_figure(metrics, title), path)


def error_distribution_figure(metrics: DistanceMetrics, title: str = "") -> Any:
    """Estimated against true distance (a 2-D histogram with a colourbar of segments per cell, and the
    identity line), and the histogram of the absolute error with its MAE, median and p90 marked."""
    from .plots import new_figure

    fig = new_figure(11.0, 4.2)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    top = float(max(metrics.truth.max(), metrics.pred.max())) * 1.02 + 1e-6
    *_, image = ax1.hist2d(metrics.truth, metrics.pred, bins=60, range=[[0, top], [0, top]], cmap="viridis", cmin=1)
    fig.colorbar(image, ax=ax1, label="segments per cell")
    ax1.plot([0, top], [0, top], "r--", lw=1, label="estimate = truth")
    ax1.legend(loc="upper left")
    ax1.set_xlabel("true distance (m)")
    ax1.set_ylabel("estimated distance (m)")
    ax1.set_title(f"{title}  MAE {metrics.mae:.3f} m".strip())
    ax1.set_aspect("equal")
    err = metrics.abs_error
    ax2.hist(err, bins=60, range=(0, max(float(np.percentile(err, 99.5)), 1e-3)), color="tab:blue")
    for value, label, style in ((metrics.mae, "MAE", "-"), (metrics.median, "median", "--"),
                                (metrics.p90, "p90", ":")):
        ax2.axvline(value, color="k", ls=style, lw=1, label=f"{label} {value:.3f} m")
    ax2.set_xlabel("absolute error (m)")
    ax2.set_ylabel("segments")
    ax2.legend()
    fig.tight_layout()
    return fig
