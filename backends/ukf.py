"""An unscented Kalman filter for static range-only landmarks, on filterpy's ``UnscentedKalmanFilter``.

Same model, defaults and interface as :mod:`backends.ekf` (paper Sec. III-C), with the range
``||s - m_k||`` (eq. 8) propagated through Merwe scaled sigma points instead of the Jacobian of eq. 10.

Sigma-point defaults (``alpha = 1``, ``beta = 0``, ``kappa = 1``): for the 2-D state ``n + kappa = 3``
matches the Gaussian's fourth moment (Julier's rule) and puts the points ``sqrt(3)`` standard deviations
out, so they see the curvature of the range over the prior's extent (the paper's prior is 1 m wide, as
wide as the distances). Every weight is then positive (``Wm = Wc = 1/3, 1/6 x 4``), so the predicted
range variance can never come out negative. ``beta = 2`` (optimal for the prior's own covariance) adds
``2 (h(x) - ẑ)²``, the squared curvature bias, to the innovation variance and makes the first update
with the paper's prior stop well short of the exact linear-MMSE one (Monte Carlo, 1 m prior, 1.8 m
innovation: exact moves 1.34 m, ``beta = 0`` 1.59 m, ``beta = 2`` 0.90 m, the EKF 1.78 m). filterpy's usual
``alpha = 1e-3`` gives a centre weight of about ``-1e6``: the points hug the mean and ``P`` becomes a
difference of numbers a million times larger than itself, the cancellation behind filterpy users'
"not positive definite" errors.

Predicted range (``predicted_range``): by default (``central``) the innovation is taken about ``h(x̂)``,
the range of the current estimate (Merwe's central sigma point), while the innovation variance and the
cross covariance still come from all sigma points about it. The textbook ``weighted`` sigma-point mean
of the range is, from a prior as wide as the distances, larger than ``h(x̂)`` by about half the prior's
spread across the line of sight divided by the distance (0.3 m at the paper's prior); the filter then
under-corrects radially while its covariance shrinks, and on one lap of the paper's circle with exact
ranges it ends 65 mm off (central: 1.9 mm). Measured over 50 seeds of 300 ranges with sigma 0.1 m:
central 0.021 m mean final error, average NEES 2.03 (consistent); weighted 0.068 m, NEES 16.7. With
``central``, ``beta`` has no effect (the central point deviates by zero from itself).

Pseudo-ranges (model in :mod:`backends.clock`) follow :mod:`backends.ekf`: a landmark's first one augments
its state to ``(x, y, b, β, q)`` (``(x, y, b, β)`` with a fixed ``height_difference``; then the latency ``δ``
with ``latency_sigma > 0``) by the same linearised conditioning (:func:`backends.ekf.augment_with_clock`;
earlier ranges keep only their mean), its first range after that appends the range calibration
``(scale, offset)``, a :class:`backends.ekf.ClockFit` re-solves the state until the clock settles, and the
gate applies to such a landmark only once it has settled. Each landmark's ``UnscentedKalmanFilter`` is then
``dim_x = n = 4..8`` with ``2 n + 1`` Merwe points of the same ``alpha``, ``beta`` and ``kappa``: with
``kappa > 0`` every weight stays positive for any ``n`` (``Wm = Wc = kappa / (n + kappa)`` and
``1 / (2 (n + kappa))``), and the predicted measurement is still the central point's image ``h(x̂)``, so the
choices above hold unchanged; the points sit ``sqrt(n + kappa)`` standard deviations out, farther than in
2-D, which only widens the region whose curvature they see. A pseudo-range is ``r + b + β τ`` with
``r = sqrt(|l − m + δ ṁ|² + q)`` (the sensor ``δ`` before the time stamp, ``ṁ`` the measurement's
``sensor_velocity`` or 0, :func:`backends.ekf.pseudorange_offset`) evaluated per point, so no second-order
term is added: the points' spread of ``r`` is the curvature term, in ``δ`` as in the position. The clock fit
is what makes the filter converge from the paper's prior; on its own the 5-D UKF ends 1.1-2.6 m off on one
lap of exact pseudo-ranges to sources A-D (what it accumulates from its sigma points while the position is still
undetermined is not undone by later ones, as for the EKF in :mod:`backends.ekf`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

from mono_ssl.config import Param, non_negative
from mono_ssl.errors import MeasurementError
from mono_ssl.types import PSEUDORANGE, RANGE, Estimate, LandmarkId, RangeMeasurement

from .base import Backend, unknown_landmark
from .clock import CLOCK_PARAMS, SensorSpread, pseudorange_distance
from .consistency import InnovationMonitor
from .ekf import (
    AUTO,
    BETA,
    FILTER_PARAMS,
    NO_VELOCITY,
    RANGE_OFFSET_SIGMA,
    RANGE_SCALE_SIGMA,
    AutoStart,
    B,
    ClockFit,
    ClockSettings,
    Q,
    augment_with_clock,
    clock_read_out,
    gate_threshold,
    pseudorange_offset,
    scale_info,
)

#: Eigenvalue floor (relative to the largest) when a covariance has to be repaired, and the absolute floor (m²).
_EIG_FLOOR_REL = 1e-9
_EIG_FLOOR_ABS = 1e-12


PREDICTED_RANGE_MODES = ("central", "weighted")


def central_transform(sigmas: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, noise_cov: np.ndarray | None = None,
                      mean_fn: object = None, residual_fn: object = None) -> tuple[np.ndarray, np.ndarray]:
    """filterpy's unscented transform, but centred on the central sigma point's image ``h(x̂)``.

    Merwe's first sigma point is the mean itself, so ``sigmas[0]`` is the range of the current estimate
    (eq. 8); the covariance is the weighted spread of the sigma-point ranges about it, plus the noise.
    ``Wm``, ``mean_fn`` and ``residual_fn`` are unused (scalar range residuals) but keep filterpy's signature.
    """
    mean = np.array(sigmas[0], dtype=float)
    d = np.asarray(sigmas, dtype=float) - mean
    cov = (Wc[:, None] * d).T @ d
    if noise_cov is not None:
        cov = cov + noise_cov
    return mean, cov


class NotPositiveDefiniteError(np.linalg.LinAlgError):
    """Raised by the 2x2 Cholesky factor when its argument is not positive definite."""


def cholesky_2x2_upper(a: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``Uᵀ U = a``) of a symmetric 2x2 matrix, in plain floats.

    Same contract as ``scipy.linalg.cholesky`` (filterpy's default ``sqrt_method``), written out for 2x2;
    raises :class:`NotPositiveDefiniteError` instead of returning NaN.
    """
    a00, a01, a11 = float(a[0, 0]), 0.5 * float(a[0, 1] + a[1, 0]), float(a[1, 1])
    if not a00 > 0.0:
        raise NotPositiveDefiniteError(f"matrix is not positive definite: leading entry {a00!r}")
    u00 = math.sqrt(a00)
    u01 = a01 / u00
    rest = a11 - u01 * u01
    if not rest > 0.0:
        raise NotPositiveDefiniteError(f"matrix is not positive definite: Schur complement {rest!r}")
    return np.array(((u00, u01), (0.0, math.sqrt(rest))))


def repair_covariance(P: np.ndarray) -> tuple[np.ndarray, bool]:
    """Symmetrise ``P`` and, if it is not positive definite, clip its eigenvalues to a small floor.

    Returns the (possibly new) matrix and whether eigenvalue clipping was needed. Non-finite input is
    returned unchanged with ``False``; callers treat it as a failed update.
    """
    p00, p01, p11 = float(P[0, 0]), 0.5 * float(P[0, 1] + P[1, 0]), float(P[1, 1])
    sym = np.array(((p00, p01), (p01, p11)))
    if p00 > 0.0 and p00 * p11 - p01 * p01 > 0.0:
        return sym, False
    if not (math.isfinite(p00) and math.isfinite(p01) and math.isfinite(p11)):
        return sym, False
    w, v = np.linalg.eigh(sym)
    floor = max(_EIG_FLOOR_REL * float(np.max(np.abs(w))), _EIG_FLOOR_ABS)
    w = np.maximum(w, floor)
    fixed = (v * w) @ v.T
    return 0.5 * (fixed + fixed.T), True


def repair_covariance_nd(P: np.ndarray) -> tuple[np.ndarray, bool]:
    """:func:`repair_covariance` for any size: symmetrise, and clip the eigenvalues if Cholesky fails."""
    sym = 0.5 * (P + P.T)
    if not np.all(np.isfinite(sym)):
        return sym, False
    try:
        np.linalg.cholesky(sym)
        return sym, False
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(sym)
        w = np.maximum(w, max(_EIG_FLOOR_REL * float(np.max(np.abs(w))), _EIG_FLOOR_ABS))
        fixed = (v * w) @ v.T
        return 0.5 * (fixed + fixed.T), True


def cholesky_upper(a: np.ndarray) -> np.ndarray:
    """Upper Cholesky factor ``U`` (``Uᵀ U = a``) of any size; LinAlgError unless positive definite."""
    return np.linalg.cholesky(a).T


def _identity(x: np.ndarray, dt: float) -> np.ndarray:
    """State transition of a static source (eq. 6)."""
    return x


def _range(s: np.ndarray, sensor: tuple[float, float]) -> tuple[float]:
    """Measurement function d(m_k, s) = ||s - m_k|| (eq. 8), as a 1-vector (m)."""
    return (math.hypot(s[0] - sensor[0], s[1] - sensor[1]),)


def _scaled_range(s: np.ndarray, sensor: tuple[float, float]) -> tuple[float]:
    """The range ``k d`` (m) of a state ``(x, y, k)`` (``calibration: scale``)."""
    return (s[2] * math.hypot(s[0] - sensor[0], s[1] - sensor[1]),)


def _calibrated_range(s: np.ndarray, sensor: tuple[float, float], cal: int) -> tuple[float]:
    """A clock landmark's range ``scale d + offset`` (m), the calibration at ``s[cal]``, ``s[cal + 1]``."""
    return (s[cal] * math.hypot(s[0] - sensor[0], s[1] - sensor[1]) + s[cal + 1],)


def _pseudorange(s: np.ndarray, sensor: tuple[float, float], tau: float, q_fixed: float | None,
                 latency: int | None = None, velocity: tuple[float, float] = NO_VELOCITY) -> tuple[float]:
    """A pseudo-range ``sqrt(|l − m + δ ṁ|² + q) + b + β τ`` (m) of the augmented state ``s``
    (:func:`backends.ekf.pseudorange_offset`; ``δ = s[latency]``, none when ``latency`` is None)."""
    dx, dy = pseudorange_offset(s, sensor, velocity, latency)
    q = s[Q] if q_fixed is None else q_fixed
    return (pseudorange_distance(dx * dx + dy * dy, q) + s[B] + s[BETA] * tau,)


class _UKF(UnscentedKalmanFilter):
    """filterpy's filter, with the cross covariance ``Σ Wc_i (χ_i − x)(γ_i − z)ᵀ`` as one matrix product (filterpy
    sums it point by point; these filters keep its default residuals, plain differences)."""

    def cross_variance(self, x: np.ndarray, z: np.ndarray, sigmas_f: np.ndarray, sigmas_h: np.ndarray) -> np.ndarray:
        return ((sigmas_f - x) * self.Wc[:, None]).T @ (sigmas_h - z)


class _Clock:
    """A UKF landmark's clock bookkeeping: first pseudo-range time, counts per kind, sensor-path spread,
    the clock fit (None once settled), the number of fits and the calibration index."""

    __slots__ = ("t0", "ranges", "pseudoranges", "spread", "fit", "fits", "cal")

    def __init__(self, t0: float, ranges: int, fit: ClockFit) -> None:
        self.t0 = t0
        self.ranges = ranges
        self.pseudoranges = 1
        self.spread = SensorSpread()
        self.fit: ClockFit | None = fit
        self.fits = 0
        self.cal: int | None = None


def _not_fused(m: RangeMeasurement, exc: Exception) -> MeasurementError:
    """The error for a measurement the UKF's linear algebra refused."""
    return MeasurementError(f"the UKF could not fuse {m.kind} {m.range!r} m from pose {m.robot_pose!r}: {exc}; "
                            f"the state is unchanged")


class _LandmarkFilter:
    """One landmark's filterpy UKF with its last time (s), counters and (once it has one) its clock."""

    __slots__ = ("ukf", "time", "measurements", "gated", "repairs", "clock")

    def __init__(self, ukf: UnscentedKalmanFilter, time: float) -> None:
        self.ukf = ukf
        self.time = time
        self.measurements = 0
        self.gated = 0
        self.repairs = 0
        self.clock: _Clock | None = None


def _sigma_ok(alpha: float) -> bool:
    return 0.0 < alpha <= 1.0


class UnscentedKalmanBackend(Backend):
    """UKF for static landmarks on filterpy's ``UnscentedKalmanFilter`` + ``MerweScaledSigmaPoints``.

    The static model's prediction (eq. 6) is the identity, for which filterpy's ``predict()`` reduces
    exactly to ``P += Q`` followed by redrawing the sigma points; that is done directly (``Q = q dt I``),
    then ``update(z, R=sigma², hx=..., sensor=m_k)`` is filterpy's. ``P`` is symmetrised after every
    update; if it is not positive definite (or the sigma-point Cholesky factor fails) its eigenvalues
    are clipped to a small floor and the repair counted in ``Estimate.info["repairs"]``. Gated
    measurements are rolled back and counted in ``info["gated"]``.

    The last updated landmark's filterpy attributes are mirrored here: ``x``, ``P``, ``y``, ``S``, ``K``;
    :meth:`filter` returns a landmark's ``UnscentedKalmanFilter`` itself.

    Pseudo-ranges need no configuration (module docstring; :data:`~backends.clock.CLOCK_PARAMS` set the
    clock's priors). A landmark with a clock reports its position block as ``position``/``covariance``
    (:func:`backends.ekf.clock_read_out`) and adds ``clock``, ``measurements_by_kind``, ``geometry``,
    ``observable``, ``clock_settled`` and ``clock_fits`` (and ``range_calibration`` once it has one) to
    ``info``; ``x``, ``P`` and ``K`` stay the position parts, :meth:`filter` holds the whole state.

    As in :class:`backends.ekf.ExtendedKalmanBackend`: ``calibration: scale`` makes a landmark's state
    ``(x, y, k)`` with ranges ``k d`` (3-D Merwe points), ``initial_position: auto`` starts each landmark from the
    fit of its first ranges that determine it (:class:`backends.ekf.AutoStart`; the paper's ``N((1, 1), I)``
    is the wrong choice for a landmark several metres from (1, 1)), the consistency check
    (:mod:`backends.consistency`) tests the innovations ``y`` with their variances ``S`` of every fused
    measurement (of a landmark with a clock: once settled), reports ``info["consistency"]`` and inflates the
    reported covariance, and measurements must come in time order: sort a log by time first (one earlier
    than the previous is refused with a MeasurementError, the state unchanged).
    """

    type_name = "ukf"
    params = {
        **FILTER_PARAMS,
        "alpha": Param(1.0, "float", "Merwe sigma-point spread alpha (0 < alpha <= 1)", check=_sigma_ok,
                       check_doc="in (0, 1]"),
        "beta": Param(0.0, "float", "Merwe centre covariance weight beta (0: see the module docstring)",
                      check=non_negative, check_doc=">= 0"),
        "kappa": Param(1.0, "float", "Merwe secondary scaling kappa (n + kappa = 3 for the 2-D state)",
                       check=lambda k: k > -2.0, check_doc="> -2 (so that n + kappa > 0 for the 2-D state)"),
        "predicted_range": Param("central", "str", "predicted range: 'central' = h(x̂), the central sigma point's "
                                 "image; 'weighted' = the textbook weighted sigma-point mean",
                                 choices=PREDICTED_RANGE_MODES),
        **CLOCK_PARAMS,
    }
    _states: dict[LandmarkId, _LandmarkFilter | AutoStart]

    def __init__(self, *, initial_position: tuple[float, float] | str,
                 initial_covariance: tuple[tuple[float, float], tuple[float, float]], calibration: str,
                 process_noise: float, gate: float | None, alpha: float, beta: float, kappa: float,
                 predicted_range: str, clock_drift_sigma_ppm: float, clock_noise: float,
                 height_difference: float | None, height_prior_sigma: float, speed_of_sound: float,
                 latency_sigma: float, consistency: float | None, consistency_window: int,
                 consistency_inflation: bool) -> None:
        super().__init__()
        self.clock = ClockSettings.configure(self, clock_drift_sigma_ppm, clock_noise, height_difference,
                                             height_prior_sigma, speed_of_sound, process_noise, latency_sigma)
        self.consistency, self.consistency_window = consistency, consistency_window
        self.consistency_inflation = consistency_inflation
        self.monitor = InnovationMonitor(consistency, consistency_window, consistency_inflation)
        self._points_nd: dict[int, MerweScaledSigmaPoints] = {}
        self.auto = initial_position == AUTO
        #: the prior mean of a new landmark; NaN with ``auto``
        self.initial_position = np.full(2, np.nan) if self.auto else np.array(initial_position, dtype=float)
        self.initial_covariance = np.array(initial_covariance, dtype=float)
        self.calibration = calibration
        self.process_noise = float(process_noise)
        self.gate = gate
        self._gate_threshold = gate_threshold(gate)
        self.alpha, self.beta, self.kappa = float(alpha), float(beta), float(kappa)
        self.predicted_range = predicted_range
        self._transform = central_transform if predicted_range == "central" else unscented_transform
        self.points = MerweScaledSigmaPoints(2, alpha=alpha, beta=beta, kappa=kappa, sqrt_method=cholesky_2x2_upper)
        self._last: _LandmarkFilter | None = None

    # -- filterpy-style inspection -------------------------------------------------------------
    def filter(self, landmark: LandmarkId = 0) -> UnscentedKalmanFilter:
        """The filterpy ``UnscentedKalmanFilter`` of ``landmark`` (for inspection)."""
        lf = self._states.get(landmark)
        if lf is None or type(lf) is AutoStart:
            raise unknown_landmark(landmark, [k for k, v in self._states.items() if type(v) is not AutoStart])
        return lf.ukf

    @property
    def x(self) -> np.ndarray:
        """Position (2,) of the landmark updated last (the prior mean before any update), m."""
        return self.initial_position.copy() if self._last is None else self._last.ukf.x[:2].copy()

    @property
    def P(self) -> np.ndarray:
        """Covariance (2, 2) of the landmark updated last (the prior before any update), m²."""
        return self.initial_covariance.copy() if self._last is None else self._last.ukf.P[:2, :2].copy()

    @property
    def y(self) -> float:
        """Last innovation z - ẑ, m."""
        return 0.0 if self._last is None else float(self._last.ukf.y[0])

    @property
    def S(self) -> float:
        """Last innovation variance, m²."""
        return 0.0 if self._last is None else float(self._last.ukf.S[0, 0])

    @property
    def K(self) -> np.ndarray:
        """Last Kalman gain, shape (2,)."""
        return np.zeros(2) if self._last is None else self._last.ukf.K[:2, 0].copy()

    # -- Backend interface ----------------------------------------------------------------------
    def _new_filter(self, time: float, mean: np.ndarray | None = None, cov: np.ndarray | None = None
                    ) -> _LandmarkFilter:
        """A landmark's filter at ``mean`` and ``cov`` (the prior when None; with ``calibration: scale`` the
        state is ``(x, y, k)``, the prior's scale ``k ~ N(1, RANGE_SCALE_SIGMA²)`` independent of the position)."""
        x = np.array(self.initial_position if mean is None else mean, dtype=float)
        P = np.array(self.initial_covariance if cov is None else cov, dtype=float)
        if self.calibration == "scale" and len(x) == 2:
            x = np.append(x, 1.0)
            P = np.pad(P, ((0, 1), (0, 1)))
            P[2, 2] = RANGE_SCALE_SIGMA ** 2
        n = len(x)
        ukf = _UKF(dim_x=n, dim_z=1, dt=0.0, hx=_range if n == 2 else _scaled_range, fx=_identity,
                                    points=self.points if n == 2 else self._points_for(n))
        ukf.x, ukf.P = x, P
        ukf.Q = np.zeros((n, n))
        return _LandmarkFilter(ukf, time)

    def _draw_sigmas(self, lf: _LandmarkFilter) -> None:
        """The end of filterpy's predict(): sigma points of (x, P), repairing P if Cholesky fails."""
        ukf = lf.ukf
        points = ukf.points_fn
        try:
            ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)
        except np.linalg.LinAlgError:
            ukf.P, _ = repair_covariance(ukf.P) if len(ukf.x) == 2 else repair_covariance_nd(ukf.P)
            lf.repairs += 1
            ukf.sigmas_f = points.sigma_points(ukf.x, ukf.P)

    def _update(self, measurement: RangeMeasurement) -> Estimate:
        m = measurement
        lf = self._states.get(m.landmark)
        if self.auto and (lf is None or type(lf) is AutoStart):
            return self._auto_start(m)
        if m.kind != RANGE or (lf is not None and lf.clock is not None):
            return self._update_clock(m, lf)
        new = lf is None
        if lf is None:
            lf = self._new_filter(m.time)
        ukf = lf.ukf
        x_before, P_before, repairs_before = ukf.x.copy(), ukf.P.copy(), lf.repairs
        if self.process_noise > 0.0:  # prediction (eq. 6) with an optional random walk of the position
            ukf.P = ukf.P.copy()
            ukf.P[0, 0] += self.process_noise * (m.time - lf.time)
            ukf.P[1, 1] += self.process_noise * (m.time - lf.time)
        px, py, th = m.robot_pose
        ox, oy = m.sensor_offset
        c, s = math.cos(th), math.sin(th)
        sensor = (px + c * ox - s * oy, py + s * ox + c * oy)  # eq. 2
        try:
            self._draw_sigmas(lf)
            x_prior, P_prior = ukf.x, ukf.P
            ukf.update(m.range, R=m.sigma * m.sigma, UT=self._transform, sensor=sensor)
            gated = self._settle(ukf, lf, m, x_prior, P_prior, True,
                                 repair_covariance if len(ukf.x) == 2 else repair_covariance_nd)
        except (MeasurementError, np.linalg.LinAlgError) as exc:
            ukf.x, ukf.P, lf.repairs = x_before, P_before, repairs_before
            if isinstance(exc, MeasurementError):
                raise
            raise _not_fused(m, exc) from exc
        if not gated:  # the consistency check
            self.monitor.observe(m.landmark, float(ukf.y[0]), float(ukf.S[0, 0]))
        return self._kept(m, lf, new)

    def _kept(self, m: RangeMeasurement, lf: _LandmarkFilter, new: bool) -> Estimate:
        """Count the fused ``m`` on ``lf`` (registering a ``new`` landmark) and return its estimate."""
        lf.time = m.time
        lf.measurements += 1
        if new:
            self._states[m.landmark] = lf
        self._last = lf
        return self._estimate(m.landmark, lf)

    def _auto_start(self, m: RangeMeasurement) -> Estimate:
        """``initial_position: auto``: hold ``m`` until the landmark's ranges determine it
        (:class:`backends.ekf.AutoStart`), then start its filter from their fit and fuse the pseudo-ranges held
        meanwhile."""
        scaled = self.calibration == "scale"
        waiting, fit = AutoStart.hold(self._states, m, self.process_noise, scaled)
        if fit is None:
            return waiting.estimate(m.landmark)
        mean = np.append(fit.position, fit.scale) if scaled else fit.position
        lf = self._states[m.landmark] = self._last = self._new_filter(waiting.time, mean, fit.covariance)
        lf.measurements = waiting.ranges
        for held in waiting.pseudoranges():
            self._update_clock(held, lf)
        lf.time = waiting.time
        return self._estimate(m.landmark, lf)

    # -- pseudo-ranges ---------------------------------------------------------------------------
    def _points_for(self, n: int) -> MerweScaledSigmaPoints:
        points = self._points_nd.get(n)
        if points is None:
            points = MerweScaledSigmaPoints(n, alpha=self.alpha, beta=self.beta, kappa=self.kappa,
                                            sqrt_method=cholesky_upper)
            self._points_nd[n] = points
        return points

    def _clock_ukf(self, s: np.ndarray, P: np.ndarray) -> UnscentedKalmanFilter:
        n = len(s)
        ukf = _UKF(dim_x=n, dim_z=1, dt=0.0, hx=_pseudorange, fx=_identity, points=self._points_for(n))
        ukf.x = np.array(s, dtype=float)
        ukf.P = np.array(P, dtype=float)
        ukf.Q = np.zeros((n, n))
        return ukf

    def _augment(self, m: RangeMeasurement, lf: _LandmarkFilter | None) -> Estimate:
        """A landmark's first pseudo-range: condition on it (:func:`backends.ekf.augment_with_clock`); earlier
        ranges only move the mean, the covariance restarts from the prior (as in :mod:`backends.ekf`)."""
        position = self.initial_position if lf is None else lf.ukf.x
        cov = self.initial_covariance
        sensor, velocity = m.sensor_xy, m.sensor_velocity or NO_VELOCITY
        s, P = augment_with_clock((float(position[0]), float(position[1])), cov, sensor, m.range, m.sigma, self.clock,
                                  velocity)
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(P))):
            raise MeasurementError(f"pseudo-range {m.range!r} m from pose {m.robot_pose!r} made the UKF state "
                                   f"non-finite; the measurement was not fused and the state is unchanged")
        fit = ClockFit(s, cov, sensor, m.range, m.sigma, m.time, self.clock, velocity)
        ranges = 0 if lf is None else lf.measurements
        new = lf is None
        if new:
            lf = _LandmarkFilter(self._clock_ukf(s, P), m.time)
        else:
            lf.ukf = self._clock_ukf(s, P)
        lf.clock = _Clock(m.time, ranges, fit)
        lf.clock.spread.add(*sensor)
        return self._kept(m, lf, new)

    def _add_calibration(self, lf: _LandmarkFilter) -> None:
        """Append the range calibration ``(scale, offset)`` (prior as in :mod:`backends.ekf`) to the state."""
        clock = lf.clock
        n = len(lf.ukf.x)
        s = np.append(lf.ukf.x, (1.0, 0.0))
        P = np.zeros((n + 2, n + 2))
        P[:n, :n] = lf.ukf.P
        P[n, n], P[n + 1, n + 1] = RANGE_SCALE_SIGMA ** 2, RANGE_OFFSET_SIGMA ** 2
        lf.ukf = self._clock_ukf(s, P)
        clock.cal = n  # the clock fit gets its calibration once the range is fused

    def _settle(self, ukf: UnscentedKalmanFilter, lf: _LandmarkFilter, m: RangeMeasurement, x_prior: np.ndarray,
                P_prior: np.ndarray, gate: bool, repair: Any) -> bool:
        """After ``ukf.update``: undo a correction the causal gate rejects (when ``gate``), else repair the
        covariance with ``repair``; MeasurementError if the state came out non-finite. True if gated."""
        innov, innov_var = float(ukf.y[0]), float(ukf.S[0, 0])
        gated = gate and innov * innov > self._gate_threshold * innov_var
        if gated:
            ukf.x, ukf.P = x_prior, P_prior
            lf.gated += 1
        else:
            ukf.P, repaired = repair(ukf.P)
            lf.repairs += repaired
        if not (np.all(np.isfinite(ukf.x)) and np.all(np.isfinite(ukf.P))):
            raise MeasurementError(f"{m.kind} {m.range!r} m from pose {m.robot_pose!r} made the UKF state "
                                   f"non-finite; the measurement was not fused and the state is unchanged")
        return gated

    def _update_clock(self, m: RangeMeasurement, lf: _LandmarkFilter | None) -> Estimate:
        """Fuse a pseudo-range, or any measurement of a landmark with a clock (the n-D UKF)."""
        if lf is None or lf.clock is None:
            return self._augment(m, lf)
        clock = lf.clock
        pseudo = m.kind == PSEUDORANGE
        ukf_before, cal_before = lf.ukf, clock.cal
        if not pseudo and clock.cal is None:
            self._add_calibration(lf)
        ukf = lf.ukf
        x_before, P_before, repairs_before = ukf.x.copy(), ukf.P.copy(), lf.repairs
        dt = m.time - lf.time
        if dt > 0.0 and (self.process_noise > 0.0 or self.clock.clock_noise > 0.0):  # prediction (eq. 6)
            ukf.P = ukf.P.copy()
            ukf.P[0, 0] += self.process_noise * dt
            ukf.P[1, 1] += self.process_noise * dt
            ukf.P[B, B] += self.clock.clock_noise * dt
        sensor = m.sensor_xy
        try:
            self._draw_sigmas(lf)
            x_prior, P_prior = ukf.x, ukf.P
            if pseudo:
                ukf.update(m.range, R=m.sigma * m.sigma, UT=self._transform, hx=_pseudorange, sensor=sensor,
                           tau=m.time - clock.t0, q_fixed=self.clock.q_fixed, latency=self.clock.latency,
                           velocity=m.sensor_velocity or NO_VELOCITY)
            else:
                ukf.update(m.range, R=m.sigma * m.sigma, UT=self._transform, hx=_calibrated_range, sensor=sensor,
                           cal=clock.cal)
            # the gate applies once the clock has settled
            gated = self._settle(ukf, lf, m, x_prior, P_prior, clock.fit is None, repair_covariance_nd)
        except (MeasurementError, np.linalg.LinAlgError) as exc:
            ukf.x, ukf.P, lf.repairs = x_before, P_before, repairs_before
            lf.ukf, clock.cal = ukf_before, cal_before  # a calibration appended for this range goes too
            if isinstance(exc, MeasurementError):
                raise
            raise _not_fused(m, exc) from exc
        if clock.cal is not None and cal_before is None and clock.fit is not None:
            clock.fit.add_calibration()
        lf.time = m.time
        lf.measurements += 1
        if pseudo:
            clock.pseudoranges += 1
        else:
            clock.ranges += 1
        if not gated:
            if clock.fit is None:  # the consistency check, once the clock has settled
                self.monitor.observe(m.landmark, float(ukf.y[0]), float(ukf.S[0, 0]))
            clock.spread.add(*sensor)
            self._refit(lf, m, pseudo)
        self._last = lf
        return self._estimate(m.landmark, lf)

    def _refit(self, lf: _LandmarkFilter, m: RangeMeasurement, pseudo: bool) -> None:
        """Add a fused measurement to the clock fit and refit when due (:mod:`backends.ekf`)."""
        clock = lf.clock
        fit = clock.fit
        result = None if fit is None else fit.offer(pseudo, m, lf.ukf.x)
        if result is None:  # no fit due, or it failed: the filter's state stands
            return
        lf.ukf.x, lf.ukf.P, settled = result
        clock.fits = fit.fits
        if settled:
            clock.fit = None

    def _estimate(self, landmark: LandmarkId, lf: _LandmarkFilter | AutoStart) -> Estimate:
        if type(lf) is AutoStart:
            return lf.estimate(landmark)
        clock = lf.clock
        info: dict[str, Any] = {"measurements": lf.measurements, "gated": lf.gated, "repairs": lf.repairs}
        if clock is not None:
            position, cov, clock_entries = clock_read_out(lf.ukf.x, lf.ukf.P, self.clock, clock.t0, clock.ranges,
                                                          clock.pseudoranges, clock.spread, self.initial_covariance,
                                                          clock.fit is None, clock.cal)
            info.update(clock_entries, clock_fits=clock.fits)
        else:
            position, cov = lf.ukf.x[:2], lf.ukf.P[:2, :2]
            if len(lf.ukf.x) == 3:
                info["range_calibration"] = scale_info(lf.ukf.x[2], lf.ukf.P[2, 2])
        info["initialised"] = True
        cov = self.monitor.report(landmark, cov, info)
        return Estimate(position=position, covariance=cov, time=lf.time, landmark=landmark, info=info)
