"""Localisation metrics for a run: final error, time-averaged error, convergence time, cost per update.

Pure functions on arrays (no I/O). Errors are 2-D Euclidean distances in metres, times in seconds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import MeasurementError

#: A run is ``consistent`` when its final NEES is within the chi-square quantile at this probability (2 dof).
NEES_PROBABILITY = 0.99
#: That quantile: for 2 degrees of freedom the chi-square quantile at p is exactly ``-2 ln(1 - p)`` (9.21).
NEES_BOUND = -2.0 * math.log(1.0 - NEES_PROBABILITY)


@dataclass(frozen=True)
class RunScore:
    """The metrics of one backend on one run.

    ``final_error_m``: error of the last estimate; ``mean_error_m``: error averaged over time
    (trapezoidal, over the span of the estimates); ``convergence_time_s``: time from ``start_time``
    after which the error stays within ``radius_m`` until the end (None if the last estimate is outside);
    ``update_cost_us``: mean wall time of one backend update (µs; None when not measured);
    ``final_nees``: the final error's squared Mahalanobis distance under the final covariance (2 dof:
    below 5.99 in 95 % of consistent runs; None without a covariance or truth); ``consistent``: whether it is
    within :data:`NEES_BOUND` (the 99 % quantile, 9.21), False meaning the reported covariance is too small for
    the error ("inconsistent"; None without a NEES). The backend's own, truth-free verdict is in its
    ``Estimate.info["consistency"]`` (:mod:`backends.consistency`).
    """

    final_error_m: float
    mean_error_m: float
    median_error_m: float
    convergence_time_s: float | None
    radius_m: float
    final_position: tuple[float, float]
    final_sigma_m: float | None
    final_nees: float | None
    update_cost_us: float | None
    updates: int
    consistent: bool | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def errors_over_time(positions: np.ndarray, truth: Any) -> np.ndarray:
    """Euclidean error (m) of each estimate (N, 2) to the true ``(x, y)``."""
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    t = np.asarray(truth, dtype=float)[:2]
    return np.hypot(pos[:, 0] - t[0], pos[:, 1] - t[1])


def time_average(times: np.ndarray, values: np.ndarray) -> float:
    """Trapezoidal time average of ``values`` over ``times`` (the single value for one sample)."""
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return math.nan
    if len(v) == 1 or t[-1] <= t[0]:
        return float(np.mean(v))
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def convergence_time(times: np.ndarray, errors: np.ndarray, radius: float = 0.5,
                     start_time: float = 0.0) -> float | None:
    """Seconds from ``start_time`` to the first estimate after which every error is <= ``radius`` (m);
    None if the last estimate is outside the radius."""
    t = np.asarray(times, dtype=float)
    e = np.asarray(errors, dtype=float)
    if len(e) == 0 or not e[-1] <= radius:
        return None
    outside = np.flatnonzero(~(e <= radius))
    k = 0 if len(outside) == 0 else int(outside[-1]) + 1
    return float(t[k] - start_time)


def score_run(times: Any, positions: Any, truth: Any, covariances: Any = None, update_seconds: Any = None,
              radius: float = 0.5, start_time: float = 0.0) -> RunScore:
    """Score a run: estimate ``times`` (N,), ``positions`` (N, 2), the true source ``(x, y)``,
    optional ``covariances`` (N, 2, 2) and per-update wall times ``update_seconds`` (s)."""
    t = np.asarray(times, dtype=float).reshape(-1)
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(t) == 0:
        raise MeasurementError("cannot score a run without estimates")
    if len(pos) != len(t):
        raise MeasurementError(f"times ({len(t)}) and positions ({len(pos)}) differ in length")
    err = errors_over_time(pos, truth)
    nees = sigma = None
    if covariances is not None:
        cov = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)[-1]
        sigma = float(math.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
        d = pos[-1] - np.asarray(truth, dtype=float)[:2]
        try:
            nees = float(d @ np.linalg.solve(cov, d))
        except np.linalg.LinAlgError:
            nees = None
    cost = None
    if update_seconds is not None and len(update_seconds):
        cost = float(np.mean(update_seconds) * 1e6)
    return RunScore(
        final_error_m=float(err[-1]),
        mean_error_m=time_average(t, err),
        median_error_m=float(np.median(err)),
        convergence_time_s=convergence_time(t, err, radius, start_time),
        radius_m=float(radius),
        final_position=(float(pos[-1, 0]), float(pos[-1, 1])),
        final_sigma_m=sigma,
        final_nees=nees,
        update_cost_us=cost,
        updates=len(t),
        consistent=None if nees is None else bool(nees <= NEES_BOUND),
    )


def summarise_run(times: Any, positions: Any, covariances: Any = None, update_seconds: Any = None) -> dict[str, Any]:
    """The truth-free part of a score (for real recordings): final position and sigma, cost per update."""
    t = np.asarray(times, dtype=float).reshape(-1)
    pos = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(t) == 0:
        raise MeasurementError("cannot summarise a run without estimates")
    out: dict[str, Any] = {"final_position": (float(pos[-1, 0]), float(pos[-1, 1])), "updates": len(t),
                           "final_time_s": float(t[-1]), "final_sigma_m": None, "update_cost_us": None}
    if covariances is not None:
        cov = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)[-1]
        out["final_sigma_m"] = float(math.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
    if update_seconds is not None and len(update_seconds):
        out["update_cost_us"] = float(np.mean(update_seconds) * 1e6)
    return out
