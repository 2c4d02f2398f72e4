"""A causal innovation-consistency check per landmark, and covariance inflation on a persistent bias.

Shared by every backend (``consistency``, ``consistency_window``, ``consistency_inflation`` in
:data:`CONSISTENCY_PARAMS`).

The check. A measurement's innovation ``ν = z - h(x̂)`` against the estimate before it has the predicted
variance ``S = H P Hᵀ + σ²`` (``H`` the range's Jacobian, ``P`` the landmark's covariance, ``σ`` the
measurement's sigma). For a consistent estimator ``ν² / S`` is χ²(1), and the sum over ``W`` measurements
is χ²(W). The monitor adds each landmark's ``ν² / S`` into consecutive windows of ``W = consistency_window``
measurements and rejects a window whose sum exceeds the χ²(W) quantile at probability ``consistency``
(the Wilson-Hilferty approximation ``W (1 - 2/(9W) + z √(2/(9W)))³``, ``z`` the normal quantile: at
``p = 0.999`` it is 0.2 % above the exact quantile for ``W = 25`` and 0.1 % for ``W = 50``). Only the past and
the current measurement enter (causal), and non-overlapping windows keep the false-alarm rate per window
at ``1 - consistency``.

A rejected window means that the innovations are larger than the estimator claims: the measurements carry an
error the model does not have, typically a bias that the estimate has partly absorbed. The landmark is then
reported inconsistent (``Estimate.info["consistency"]["consistent"]`` false) from that window on: a bias
once absorbed stays in the estimate even when later innovations look white, because the estimate fits it.
An error the model can absorb whole (a constant range offset seen from all around, a distance-proportional
one under ``calibration: scale``) leaves white innovations and is not detected.

Inflation (``consistency_inflation``). The excess innovation power of a rejected window,
``b² = mean(ν²) - mean(S)`` (m²), estimates the variance of that unmodelled error. A range error of size
``b`` moves a landmark by up to about as much along the lines of sight, so the reported position covariance
becomes ``P + b² I``, with ``b²`` the largest of any rejected window so far (the inflation only grows). Only
the report changes: the estimator's own state (mean, covariance, gains, linearisation) is left as it is, so
the estimates are the same with the check on or off, and ``P`` itself, without ``b² I``, is what the next
windows are tested against. A filter's own covariance is not inflated because that changes its gains: a
biased filter's estimate then moves by metres in either direction, with no consistent gain in accuracy.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Any

from mono_ssl.config import Param


def _probability_or_null(p: Any) -> bool:
    return p is None or 0.0 < p < 1.0


def _window(n: Any) -> bool:
    return n >= 2


#: The parameters of the check, shared by every backend.
CONSISTENCY_PARAMS: dict[str, Param] = {
    "consistency": Param(0.999, "float", "probability of the causal innovation-consistency test: a landmark is "
                         "inconsistent once the normalised innovations squared of a window of "
                         "consistency_window measurements exceed their chi-square quantile; null: off",
                         nullable=True, check=_probability_or_null,
                         check_doc="a probability strictly between 0 and 1, or null"),
    "consistency_window": Param(50, "int", "measurements per window of the consistency test", check=_window,
                                check_doc=">= 2"),
    "consistency_inflation": Param(True, "bool", "on a rejected window, add its excess innovation variance to the "
                                   "landmark's covariance (see backends/consistency.py); false: flag only"),
}


def chi2_quantile(probability: float, dof: int) -> float:
    """The Wilson-Hilferty approximation of the chi-square quantile at ``probability`` with ``dof`` degrees."""
    z = NormalDist().inv_cdf(probability)
    k = 2.0 / (9.0 * dof)
    return dof * (1.0 - k + z * math.sqrt(k)) ** 3


class _Window:
    """One landmark's current window (count, sums of ν²/S, ν² and S) and what the earlier ones found."""

    __slots__ = ("count", "nis", "power", "predicted", "windows", "rejected", "last_nis", "inflation")

    def __init__(self) -> None:
        self.count = 0
        self.nis = self.power = self.predicted = 0.0
        self.windows = self.rejected = 0
        self.last_nis: float | None = None  # mean ν²/S of the last complete window
        self.inflation = 0.0  # b², m²


class InnovationMonitor:
    """The windowed innovation test and the inflation of every landmark of one backend (module docstring)."""

    __slots__ = ("probability", "window", "inflate", "bound", "_windows")

    def __init__(self, consistency: float | None, consistency_window: int, consistency_inflation: bool) -> None:
        self.probability = consistency
        self.window = int(consistency_window)
        self.inflate = bool(consistency_inflation)
        self.bound = math.inf if consistency is None else chi2_quantile(consistency, self.window)
        self._windows: dict[Any, _Window] = {}

    @property
    def enabled(self) -> bool:
        return self.probability is not None

    def observe(self, landmark: Any, innovation: float, variance: float) -> None:
        """Add one fused measurement's innovation (m) and its predicted variance (m²)."""
        if self.probability is None or not (variance > 0.0 and math.isfinite(innovation)):
            return
        w = self._windows.get(landmark)
        if w is None:
            w = self._windows[landmark] = _Window()
        square = innovation * innovation
        w.count += 1
        w.nis += square / variance
        w.power += square
        w.predicted += variance
        if w.count < self.window:
            return
        w.windows += 1
        w.last_nis = w.nis / w.count
        if w.nis > self.bound:
            w.rejected += 1
            if self.inflate:
                w.inflation = max(w.inflation, (w.power - w.predicted) / w.count)
        w.count = 0
        w.nis = w.power = w.predicted = 0.0

    def inflation(self, landmark: Any) -> float:
        """The landmark's inflation ``b²`` (m²): 0 until a rejected window."""
        w = self._windows.get(landmark)
        return 0.0 if w is None else w.inflation

    def info(self, landmark: Any) -> dict[str, Any]:
        """``Estimate.info["consistency"]``: ``consistent`` (no window rejected yet), ``windows`` tested,
        ``rejected``, ``last_window_nis`` (mean ν²/S of the last complete window, None before one),
        ``bound`` (the mean ν²/S a window may reach) and ``inflation_m2`` (b²)."""
        w = self._windows.get(landmark) or _Window()
        return {"consistent": w.rejected == 0, "windows": w.windows, "rejected": w.rejected,
                "last_window_nis": w.last_nis, "bound": self.bound / self.window, "inflation_m2": w.inflation}

    def report(self, landmark: Any, covariance: Any, info: dict[str, Any]) -> Any:
        """The landmark's covariance to report (2x2, m²): ``covariance`` plus its inflation ``b² I``; adds
        ``info["consistency"]`` (:meth:`info`) when the check is on."""
        if self.probability is not None:
            info["consistency"] = self.info(landmark)
        inflation = self.inflation(landmark)
        if inflation > 0.0:
            (c00, c01), (c10, c11) = covariance
            covariance = ((c00 + inflation, c01), (c10, c11 + inflation))
        return covariance
