"""The paper's extended Kalman filter for static range-only landmarks (Sec. III-C, eqs. 6-10), and its
extension to pseudo-ranges.

State per landmark: its position ``s = (x, y)`` (m) and covariance ``P`` (m²). Every measurement is a
range ``z`` (m) from the sensor at ``m_k = R(theta) p_M + p`` (eq. 2) with standard deviation ``sigma``.

The 2-D algebra is written out in plain floats rather than on numpy 2x2 arrays.

Pseudo-ranges (:data:`~mono_ssl.types.PSEUDORANGE`, model in :mod:`backends.clock`): at its first
pseudo-range a landmark's state grows to ``s = (x, y, b, β, q)`` (``(x, y, b, β)`` with a fixed
``height_difference``), see :func:`augment_with_clock`. That first pseudo-range carries no information
about the position (``b`` is free), so conditioning on it *is* the clock's initialisation. Ranges the
landmark had before only set the mean it starts from: its position covariance restarts from
``initial_covariance``, because those ranges were fused without the range calibration below and their
information cannot be recalibrated afterwards. Every later pseudo-range ``ρ = sqrt(d² + q) + b + β τ``
(``τ = t − t₀``) updates the whole state with the Jacobian ``H = (dx/r, dy/r, 1, τ, 1/(2r))``,
``r = sqrt(d² + q)``.

Latency (``latency_sigma > 0``, the default): the clock state ends with a latency ``δ`` (s) of the
pseudo-ranges' time stamps against the poses, ``δ ~ N(0, latency_sigma²)`` independent of the rest at the
first pseudo-range, and a pseudo-range sees the sensor where it was ``δ`` earlier, ``m − δ ṁ`` with ``ṁ``
the measurement's ``sensor_velocity`` (0 where it has none):

    ρ = sqrt(|e|² + q) + b + β τ,   e = l − m + δ ṁ,   ∂ρ/∂(x, y) = e/r,   ∂ρ/∂δ = e·ṁ / r

(:func:`pseudorange_offset`; ``l = (x, y)``, ``r = sqrt(|e|² + q)``). To first order ``δ`` shifts a
pseudo-range by ``−δ`` times the radial velocity ``d|l − m|/dt``, so it absorbs any error of that shape (a
chirp's range-Doppler coupling, a moving microphone's rendering, a time-stamp latency), which neither
``b`` nor ``β`` nor averaging removes. Where the path does not separate ``δ`` from the position (on a
circle it is confounded with the source's bearing about the centre) the prior holds it, and the position
covariance keeps the share of its variance along the confounded direction instead of collapsing onto a
biased estimate. Ranges have no latency. With ``latency_sigma = 0`` the state has no ``δ`` and the model
is the one above.

Ranges of a landmark with a clock are ``scale d + offset``: its first range after the first pseudo-range
appends ``(scale, offset) ~ N((1, 0 m), diag(RANGE_SCALE_SIGMA², RANGE_OFFSET_SIGMA²))`` to the state, and a
range updates it with ``H = (scale dx/d, scale dy/d, 0, ..., d, 1)`` (the clock follows through its
correlation with the position). Once the pseudo-ranges fix the position, a biased range front-end no
longer pulls it: with learned ranges 27 % short (0.73 d − 0.08 m, claiming sigma 0.3 m) fused with 2 mm
pseudo-ranges over one lap, the joint least-squares optimum without the calibration is 25-57 mm off at
A, C and D, with it 2-4 mm.

Two things make precise pseudo-ranges (sigma of millimetres) from the paper's 1 m prior hard for any
Gaussian filter, and :class:`ClockFit` handles both:

* the linearisation error of ``r`` over the prior's extent is much larger than the noise. Its expected
  size is the second-order term ``½ tr((∇²r P_g)²)`` (``P_g`` the covariance of ``(x, y, q)``; for the 2-D
  range ``∇²h = (I − u uᵀ)/d`` gives ``½ (p⊥/d)²``, ``p⊥ = u⊥ᵀ P u⊥``), which is added to the innovation
  variance of every pseudo-range (:func:`second_order_variance`);
* but that term treats each measurement's linearisation error as independent, while consecutive
  pseudo-ranges from a slowly moving sensor share theirs: summed over hundreds of them the filter still
  becomes confident around a wrong linearisation point. Relinearising only the current measurement (the
  iterated EKF) does not help, because the earlier ones stay linearised where they were. On one lap of the
  paper's circle with exact pseudo-ranges (sources A-D, drift ±60 and ±200 ppm) every variant of the
  filter alone (plain, second-order term, iterated, both; also with the state anchored on the first
  pseudo-range) ends 0.1-3 m off, while the joint least-squares fit of the same measurements is exact.

So until the clock is *settled*, a landmark also keeps its measurements since the first pseudo-range in a
:class:`ClockFit` and, every quarter of their number (at least :data:`MIN_FIT_INTERVAL`, at most
:data:`MAX_FIT_INTERVAL`), replaces the filter's mean and covariance by the Laplace approximation of their
joint posterior (the prior the filter had at the first pseudo-range times every buffered measurement,
maximised by Levenberg-Marquardt). It settles, drops the buffer and leaves the filter alone once the
second-order term of the latest pseudo-range under the fit's covariance is below
:data:`SETTLE_NONLINEARITY` of its noise variance: from then on the linearisation error is negligible and
the filter is the optimal estimator it was meant to be (settling at a looser bound, a fit position sigma of
5 cm, left the final NEES at 8-12 at A, C and D instead of 2-3; 2 mm noise).
Between fits the filter's own update (with the second-order term, not iterated: iterating makes the
filter more confident between fits, see :func:`second_order_variance`) keeps the estimate current. The
innovation gate (``gate``) applies to a landmark with a clock only once it has settled: before, its
covariance is replaced at every fit and may be overconfident in between, and a gate on it can reject
every later measurement (the fit then never gets them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from operator import mul
from typing import Any

import numpy as np

from mono_ssl.config import Param, non_negative
from mono_ssl.errors import MeasurementError
from mono_ssl.geometry import PositionFit, fit_position, multilaterate
from mono_ssl.types import PSEUDORANGE, RANGE, Estimate, LandmarkId, RangeMeasurement

from .base import LANDMARK_PRIOR_PARAMS, Backend
from .clock import (
    CLOCK_PARAMS,
    GEOMETRY_OK,
    SensorSpread,
    clock_info,
    drift_sigma,
    pseudorange_distance,
    spread_geometry,
)
from .consistency import CONSISTENCY_PARAMS, InnovationMonitor
from .pseudorange_init import initialise_pseudoranges

#: Below this sensor-to-estimate distance (m) the Jacobian of eq. 10 has no direction; the correction
#: is skipped (and counted) instead of dividing by zero.
MIN_JACOBIAN_DISTANCE = 1e-9


def _is_probability(p: float) -> bool:
    return 0.0 < p < 1.0


#: ``initial_position: auto``: start each landmark from its first ranges (:class:`AutoStart`).
AUTO = "auto"
#: ``auto``: the sensor positions must spread at least this much (m) along both principal axes, and the linear
#: multilateration's condition number stay below :data:`AUTO_MAX_CONDITION` (the smoothers' defaults).
AUTO_MIN_SPREAD = 0.05
AUTO_MAX_CONDITION = 1e4

_PRIOR_MEAN, _PRIOR_COVARIANCE = LANDMARK_PRIOR_PARAMS["initial_position"], LANDMARK_PRIOR_PARAMS["initial_covariance"]

#: Parameters shared by the Kalman-type backends (ekf, ukf): the landmark prior of
#: :data:`backends.base.LANDMARK_PRIOR_PARAMS` (``initial_position`` also takes ``auto``) and the
#: innovation-consistency check of :mod:`backends.consistency`.
FILTER_PARAMS: dict[str, Param] = {
    "initial_position": replace(_PRIOR_MEAN, keywords=(AUTO,), doc=f"{_PRIOR_MEAN.doc}; auto: each landmark "
                                "starts from the least-squares fit of its first ranges that determine it, with the "
                                "fit's covariance (use it unless the landmarks lie within about a prior sigma of "
                                "the given mean)"),
    "initial_covariance": replace(_PRIOR_COVARIANCE, doc=f"{_PRIOR_COVARIANCE.doc} (with auto: the position "
                                  "covariance at a landmark's first pseudo-range)"),
    "calibration": Param("none", "str", "none: ranges are the distance (the paper); scale: each landmark's ranges "
                         "are k times the distance, k estimated with it (prior N(1, 0.2²)), for a front-end whose "
                         "errors grow with the distance", choices=("none", "scale")),
    "process_noise": Param(0.0, "float", "random-walk rate added to P per second between a landmark's "
                           "measurements, m²/s (0: static source, eq. 6)", check=non_negative, check_doc=">= 0"),
    "gate": Param(None, "float", "chi-square probability of a causal innovation gate, e.g. 0.997 "
                  "(null: off, as in the paper)", nullable=True, check=_is_probability,
                  check_doc="a probability strictly between 0 and 1, or null"),
    **CONSISTENCY_PARAMS,
}


def gate_threshold(gate: float | None) -> float:
    """The squared-Mahalanobis bound of a 1-dof chi-square gate at probability ``gate`` (inf when off)."""
    if gate is None:
        return math.inf
    from scipy.stats import chi2  # only when a gate is configured: scipy.stats is slow to import

    return float(chi2.ppf(gate, df=1))


# -- pseudo-ranges: the clock state, shared with backends.ukf -----------------------------------------------

#: Principal spread (m) of a landmark's sensor positions below which its geometry is not "ok"
#: (:meth:`backends.clock.SensorSpread.geometry`).
MIN_SPREAD = 0.05
#: The clock settles once the second-order term of the latest pseudo-range under the fit's covariance is
#: below this fraction of that pseudo-range's noise variance.
SETTLE_NONLINEARITY = 0.01
#: Fewest new measurements between two clock fits; the interval is a quarter of the buffer once that is larger.
MIN_FIT_INTERVAL = 16
#: Most new measurements between two clock fits: the clock settles only at a fit, so a long interval delays it
#: (a quarter of the buffer is 10-17 s of one lap at 40-70 s, where the fits settle).
MAX_FIT_INTERVAL = 32
#: Most measurements a clock fit buffers: past this it settles whatever its covariance.
MAX_FIT_MEASUREMENTS = 4096
#: Levenberg-Marquardt iterations per start of a clock fit; the fit that settles the clock continues to
#: convergence (up to :data:`SETTLE_FIT_ITERATIONS`).
FIT_ITERATIONS = 10
SETTLE_FIT_ITERATIONS = 100
#: A clock fit has converged when Gauss-Newton predicts a smaller decrease of its cost (a chi-square).
FIT_TOLERANCE = 1e-6
#: Fewest buffered pseudo-ranges for a clock fit's third start, from the pseudo-ranges alone, and the most it
#: reads (evenly spaced over the buffer).
GLOBAL_START_MIN = 32
GLOBAL_START_ROWS = 256

#: Index of each clock quantity in the augmented state ``(x, y, b, β, q)``; the latency ``δ``, when
#: estimated, follows at :attr:`ClockSettings.latency` (5, or 4 with ``q`` fixed).
B, BETA, Q = 2, 3, 4
#: Prior sigmas of a clock landmark's range calibration: the scale around 1 and the offset around 0 m.
RANGE_SCALE_SIGMA = 0.2
RANGE_OFFSET_SIGMA = 1.0


class ClockSettings:
    """The parsed :data:`~backends.clock.CLOCK_PARAMS` of a backend, plus its position random walk.

    ``q_fixed`` is ``height_difference²`` (m²) or None (then ``q`` is estimated); ``drift_sigma`` is in
    m/s, ``q_sigma`` in m², ``latency_sigma`` in s. ``latency`` is the index of the latency ``δ`` in the
    augmented state, the last clock entry (None with ``latency_sigma = 0``: no latency estimated).
    """

    __slots__ = ("drift_sigma", "clock_noise", "q_fixed", "q_sigma", "speed_of_sound", "process_noise",
                 "latency_sigma", "latency", "dim")

    @classmethod
    def configure(cls, backend: Any, clock_drift_sigma_ppm: float, clock_noise: float,
                  height_difference: float | None, height_prior_sigma: float, speed_of_sound: float,
                  process_noise: float, latency_sigma: float) -> ClockSettings:
        """The settings of a filter ``backend``, whose clock parameters also become its attributes."""
        backend.clock_drift_sigma_ppm = float(clock_drift_sigma_ppm)
        backend.clock_noise = float(clock_noise)
        backend.height_difference = None if height_difference is None else float(height_difference)
        backend.height_prior_sigma = float(height_prior_sigma)
        backend.speed_of_sound = float(speed_of_sound)
        backend.latency_sigma = float(latency_sigma)
        return cls(clock_drift_sigma_ppm, clock_noise, height_difference, height_prior_sigma, speed_of_sound,
                   process_noise, latency_sigma)

    def __init__(self, clock_drift_sigma_ppm: float, clock_noise: float, height_difference: float | None,
                 height_prior_sigma: float, speed_of_sound: float, process_noise: float,
                 latency_sigma: float = 0.0) -> None:
        self.drift_sigma = drift_sigma({"clock_drift_sigma_ppm": clock_drift_sigma_ppm,
                                        "speed_of_sound": speed_of_sound})
        self.clock_noise = float(clock_noise)
        self.q_fixed = None if height_difference is None else float(height_difference) ** 2
        self.q_sigma = float(height_prior_sigma)
        self.speed_of_sound = float(speed_of_sound)
        self.process_noise = float(process_noise)
        self.latency_sigma = float(latency_sigma)
        n = 5 if self.q_fixed is None else 4
        self.latency: int | None = n if self.latency_sigma > 0.0 else None
        #: Length of the augmented state: ``(x, y, b, β)``, plus ``q`` when estimated, plus ``δ`` when estimated.
        self.dim = n + (self.latency is not None)


#: The sensor velocity (m/s) of a measurement that has none.
NO_VELOCITY = (0.0, 0.0)


def augment_with_clock(position: tuple[float, float], cov: np.ndarray, sensor: tuple[float, float], rho: float,
                       sigma: float, clock: ClockSettings,
                       velocity: tuple[float, float] = NO_VELOCITY) -> tuple[np.ndarray, np.ndarray]:
    """The augmented mean and covariance after conditioning on a landmark's first pseudo-range ``rho``.

    Before it, ``β ~ N(0, drift_sigma²)``, ``q ~ N(0, height_prior_sigma²)`` and (when estimated) the
    latency ``δ ~ N(0, latency_sigma²)`` are independent of the position ``N(position, cov)`` and the
    offset ``b`` is unknown. Linearising ``ρ = r(x, y, q, δ) + b + ε`` at the mean, ``b = ρ − r̂ − G (g − ĝ)
    − ε`` with ``g = (x, y, q, δ)`` and ``G = ∂r/∂g = (dx/r̂, dy/r̂, 1/(2 r̂), (dx, dy)·ṁ/r̂)`` (``ṁ`` the sensor
    ``velocity``, :func:`pseudorange_offset`), so ``b̂ = ρ − r̂``, ``var(b) = G P_g Gᵀ + σ²`` and
    ``cov(b, g) = −G P_g`` (``cov(b, β) = 0``): the exact joint Gaussian of the linearised model, and the
    measurement's whole information (it says nothing about ``g`` while ``b`` is free).
    """
    n = clock.dim
    q = 0.0 if clock.q_fixed is None else clock.q_fixed
    dx, dy = position[0] - sensor[0], position[1] - sensor[1]  # δ = 0 at the prior
    r = pseudorange_distance(dx * dx + dy * dy, q)
    s = np.zeros(n)
    s[0], s[1], s[B] = position[0], position[1], rho - r
    P = np.zeros((n, n))
    P[:2, :2] = cov
    P[BETA, BETA] = clock.drift_sigma ** 2
    G = np.zeros(n)
    G[0], G[1] = dx / r, dy / r
    if clock.q_fixed is None:
        P[Q, Q] = clock.q_sigma ** 2
        G[Q] = 0.5 / r
    lat = clock.latency
    if lat is not None:
        P[lat, lat] = clock.latency_sigma ** 2
        G[lat] = (dx * velocity[0] + dy * velocity[1]) / r
    PG = P @ G
    P[B, :] = -PG
    P[:, B] = -PG
    P[B, B] = float(G @ PG) + sigma * sigma
    return s, P


def pseudorange_offset(s: Sequence[float], sensor: tuple[float, float], velocity: tuple[float, float],
                       latency: int | None) -> tuple[float, float]:
    """``l − (m − δ ṁ)`` (m): the landmark ``l = (s[0], s[1])`` from the sensor where it was the latency
    ``δ = s[latency]`` (s) before the measurement's time stamp, ``m`` the sensor and ``ṁ`` its ``velocity``
    (m/s) at the stamp; ``l − m`` when no latency is estimated (``latency`` None).

    The pseudo-range of a state with latency is ``ρ = sqrt(|l − m + δ ṁ|² + q) + b + β τ``, so with
    ``e = l − m + δ ṁ`` and ``r = sqrt(|e|² + q)``: ``∂ρ/∂(x, y) = e/r`` and ``∂ρ/∂δ = e·ṁ / r``.
    """
    dx, dy = s[0] - sensor[0], s[1] - sensor[1]
    if latency is not None:
        delta = s[latency]
        dx += delta * velocity[0]
        dy += delta * velocity[1]
    return dx, dy


def second_order_variance(P: Sequence[Sequence[float]], dx: float, dy: float, q: float, r: float,
                          estimate_q: bool, latency: int | None = None,
                          velocity: tuple[float, float] = NO_VELOCITY) -> float:
    """``½ tr((∇²r P_g)²)`` (m²): the variance the second-order term of ``r = sqrt(dx² + dy² + q)`` adds to
    a pseudo-range.

    For ``g = (x, y, q) ~ N(ĝ, P_g)``, ``r(g) ≈ r̂ + G δ + ½ δᵀ ∇²r δ`` and the quadratic term has
    variance ``½ tr((∇²r P_g)²)``, with ``∇²r = [[dy² + q, −dx dy, −dx/2], [·, dx² + q, −dy/2], [·, ·, −1/4]] / r³``
    (its mean, ``½ tr(∇²r P_g)``, is left out: the innovation stays centred on ``r(ĝ)``, the convention of
    the range update and of the UKF's central predicted range). With ``q`` fixed ``g = (x, y)`` and the
    upper-left 2x2 blocks are used; for ``q = 0`` that is ``½ (p⊥/d)²``, ``p⊥ = u⊥ᵀ P u⊥``. ``P`` is the
    full state covariance (rows and columns in the order of the state, ``q`` at index 4).

    With a latency ``δ`` at index ``latency`` of the state, ``(dx, dy)`` is the lagged offset
    ``e = l − m + δ ṁ`` (:func:`pseudorange_offset`) and ``r`` depends on the state only through
    ``(e, q)``, linear in ``(x, y, δ, q)``: ``P_g`` is then the covariance of ``(e, q)``,
    ``T P Tᵀ`` with ``e = (x, y) + δ ṁ``, which makes the term exact in ``δ`` too (``ṁ = velocity``).

    Iterating the update on top (Gauss-Newton relinearisation at the updated mean, the iterated EKF) is
    not done: between clock fits it leaves the filter more often overconfident than this term alone.
    """
    r3 = r * r * r
    m00, m01, m11 = (dy * dy + q) / r3, -dx * dy / r3, (dx * dx + q) / r3
    p0, p1 = P[0], P[1]
    p00, p01, p11 = p0[0], p0[1], p1[1]
    vx, vy = velocity
    lagged = latency is not None and (vx != 0.0 or vy != 0.0)
    if lagged:  # the covariance of e = (x, y) + δ ṁ
        pl = P[latency]
        p0l, p1l, pll = pl[0], pl[1], pl[latency]
        p00 = p00 + 2.0 * vx * p0l + vx * vx * pll
        p01 = p01 + vy * p0l + vx * p1l + vx * vy * pll
        p11 = p11 + 2.0 * vy * p1l + vy * vy * pll
    if not estimate_q:
        a00, a01 = m00 * p00 + m01 * p01, m00 * p01 + m01 * p11  # A = M P_g
        a10, a11 = m01 * p00 + m11 * p01, m01 * p01 + m11 * p11
        return 0.5 * (a00 * a00 + 2.0 * a01 * a10 + a11 * a11)
    m02, m12, m22 = -0.5 * dx / r3, -0.5 * dy / r3, -0.25 / r3
    p02, p12, p22 = p0[Q], p1[Q], P[Q][Q]
    if lagged:
        plq = P[latency][Q]
        p02 = p02 + vx * plq
        p12 = p12 + vy * plq
    a00 = m00 * p00 + m01 * p01 + m02 * p02
    a01 = m00 * p01 + m01 * p11 + m02 * p12
    a02 = m00 * p02 + m01 * p12 + m02 * p22
    a10 = m01 * p00 + m11 * p01 + m12 * p02
    a11 = m01 * p01 + m11 * p11 + m12 * p12
    a12 = m01 * p02 + m11 * p12 + m12 * p22
    a20 = m02 * p00 + m12 * p01 + m22 * p02
    a21 = m02 * p01 + m12 * p11 + m22 * p12
    a22 = m02 * p02 + m12 * p12 + m22 * p22
    return 0.5 * (a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (a01 * a10 + a02 * a20 + a12 * a21))


class ClockFit:
    """A landmark's measurements since its first pseudo-range, fitted jointly until its clock settles.

    The fit maximises ``p(s) Π p(z_k | s)`` over the augmented state ``s`` subject to ``q >= 0`` (``q`` is a
    squared height; below ``−d²`` the model has no real range and the optimiser would stall there): ``p(s)``
    is the filter's prior at the first pseudo-range with ``b`` left free (``N(position, initial_covariance)``,
    ``β ~ N(0, drift²)``, ``q ~ N(0, q_sigma²)``, ``δ ~ N(0, latency_sigma²)``), ``z_k`` every buffered
    pseudo-range (``r + b + β τ``, ``r = sqrt(|l − m + δ ṁ|² + q)`` with the sensor velocity ``ṁ`` it was
    buffered with, :func:`pseudorange_offset`) and range (``d``, without latency), each with its ``sigma``.
    Levenberg-Marquardt (:meth:`fit`) starts from the filter's mean, from the prior's mean and, with enough
    pseudo-ranges, from where the pseudo-ranges alone put the landmark (:meth:`_global_start`), and keeps the
    cheapest; the result is the Laplace approximation ``N(ŝ, (JᵀJ + Π)⁻¹)`` at the optimum (whitened Jacobian
    ``J``, prior information ``Π``). Positions are taken relative to the first pseudo-range's sensor and ``b``
    relative to its value, so the normal equations stay well scaled far from the origin or with a large offset.

    Once the landmark has a range calibration (:meth:`add_calibration`) its ranges are ``scale d + offset``
    and the state ends with ``(scale, offset)``. The model has a static source and a constant drift. With
    ``process_noise`` or ``clock_noise`` the fit still treats them as constant over the buffer and adds the
    random walk over its whole span to the position or offset variance (a conservative approximation).
    """

    __slots__ = ("clock", "anchor", "rho0", "t0", "prior_mean", "prior_info", "pseudo", "xs", "ys", "zs",
                 "weights", "times", "vxs", "vys", "next_fit", "last", "fits", "last_pseudo", "cal", "guess")

    def __init__(self, s: np.ndarray, position_cov: np.ndarray, sensor: tuple[float, float], rho: float,
                 sigma: float, time: float, clock: ClockSettings,
                 velocity: tuple[float, float] = NO_VELOCITY) -> None:
        n = clock.dim
        self.clock = clock
        self.anchor = (float(sensor[0]), float(sensor[1]))
        self.rho0, self.t0 = float(rho), float(time)
        self.prior_mean = self._centre(s)
        info = np.zeros((n, n))
        info[:2, :2] = np.linalg.inv(position_cov)
        info[BETA, BETA] = 1.0 / clock.drift_sigma ** 2
        if clock.q_fixed is None:
            info[Q, Q] = 1.0 / clock.q_sigma ** 2
        if clock.latency is not None:
            info[clock.latency, clock.latency] = 1.0 / clock.latency_sigma ** 2
        self.prior_info = info
        self.pseudo: list[bool] = []
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.zs: list[float] = []
        self.weights: list[float] = []
        self.times: list[float] = []
        self.vxs: list[float] = []  # the sensor velocity of each pseudo-range (m/s), 0 for a range
        self.vys: list[float] = []
        self.next_fit = 1 + MIN_FIT_INTERVAL
        self.last: np.ndarray | None = None
        self.guess: tuple[np.ndarray, np.ndarray] | None = None  # the last global start (position, clock)
        self.fits = 0
        self.last_pseudo = -1
        self.cal: int | None = None
        self.add(True, sensor, rho, sigma, time, velocity)

    def add_calibration(self) -> None:
        """Append the range calibration ``(scale, offset)`` to the state, with its prior."""
        n = len(self.prior_mean)
        self.cal = n
        self.prior_mean = np.append(self.prior_mean, (1.0, 0.0))
        info = np.zeros((n + 2, n + 2))
        info[:n, :n] = self.prior_info
        info[n, n], info[n + 1, n + 1] = 1.0 / RANGE_SCALE_SIGMA ** 2, 1.0 / RANGE_OFFSET_SIGMA ** 2
        self.prior_info = info
        if self.last is not None:
            self.last = np.append(self.last, (1.0, 0.0))

    def _centre(self, s: np.ndarray) -> np.ndarray:
        c = np.array(s, dtype=float)
        c[0] -= self.anchor[0]
        c[1] -= self.anchor[1]
        c[B] -= self.rho0
        return c

    def _uncentre(self, c: np.ndarray) -> np.ndarray:
        s = np.array(c, dtype=float)
        s[0] += self.anchor[0]
        s[1] += self.anchor[1]
        s[B] += self.rho0
        return s

    def __len__(self) -> int:
        return len(self.zs)

    def add(self, pseudo: bool, sensor: tuple[float, float], z: float, sigma: float, time: float,
            velocity: tuple[float, float] | None = None) -> None:
        """Buffer one fused measurement (a pseudo-range if ``pseudo``, else a range), with the sensor's
        velocity (m/s; None: unknown, taken as 0; unused for a range, which has no latency)."""
        if pseudo:
            self.last_pseudo = len(self.zs)
        self.pseudo.append(pseudo)
        self.xs.append(sensor[0] - self.anchor[0])
        self.ys.append(sensor[1] - self.anchor[1])
        self.zs.append(z - self.rho0 if pseudo else z)
        self.weights.append(1.0 / sigma)
        self.times.append(time - self.t0)
        vx, vy = velocity if pseudo and velocity is not None else NO_VELOCITY
        self.vxs.append(vx)
        self.vys.append(vy)

    def due(self) -> bool:
        """True when enough measurements arrived since the last fit."""
        return len(self.zs) >= self.next_fit

    def offer(self, pseudo: bool, m: RangeMeasurement, start: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """Buffer ``m`` (:meth:`add`) and, when a fit is due, fit from ``start``: ``(state, covariance,
        settled)``, or None when no fit was due or it failed (then it is tried again later)."""
        self.add(pseudo, m.sensor_xy, m.range, m.sigma, m.time, m.sensor_velocity)
        if not self.due():
            return None
        result = self.fit(start)
        if result is None:
            self.next_fit = len(self) + MIN_FIT_INTERVAL
        return result

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (np.array(self.pseudo), np.array(self.xs), np.array(self.ys), np.array(self.zs),
                np.array(self.weights), np.array(self.times), np.array(self.vxs), np.array(self.vys))

    def _residuals(self, c: np.ndarray, data: tuple[np.ndarray, ...],
                   jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        pseudo, xs, ys, zs, w, ts, vxs, vys = data
        lat = self.clock.latency
        dx, dy = c[0] - xs, c[1] - ys
        if lat is not None:  # the lagged offset l − m + δ ṁ (ṁ = 0 for ranges)
            dx = dx + c[lat] * vxs
            dy = dy + c[lat] * vys
        d2 = dx * dx + dy * dy
        estimate_q, cal = self.clock.q_fixed is None, self.cal
        q = c[Q] if estimate_q else self.clock.q_fixed
        r = np.sqrt(np.maximum(np.where(pseudo, d2 + q, d2), 1e-18))
        if cal is None:
            gain, predicted = w, r + np.where(pseudo, c[B] + c[BETA] * ts, 0.0)
        else:  # ranges: scale d + offset
            gain = np.where(pseudo, 1.0, c[cal]) * w
            predicted = np.where(pseudo, r + c[B] + c[BETA] * ts, c[cal] * r + c[cal + 1])
        e = (zs - predicted) * w
        if not jacobian:
            return e, None
        J = np.zeros((len(zs), len(c)))
        J[:, 0] = dx / r * gain
        J[:, 1] = dy / r * gain
        J[:, B] = np.where(pseudo, w, 0.0)
        J[:, BETA] = J[:, B] * ts
        if estimate_q:
            J[:, Q] = 0.5 / r * J[:, B]
        if lat is not None:
            J[:, lat] = (dx * vxs + dy * vys) / r * J[:, B]
        if cal is not None:
            J[:, cal + 1] = w - J[:, B]
            J[:, cal] = r * J[:, cal + 1]
        return e, J

    def _evaluate(self, c: np.ndarray, data: tuple[np.ndarray, ...]) -> tuple[float, np.ndarray, np.ndarray]:
        """``(cost, whitened residuals, whitened Jacobian)`` at ``c``; the cost includes the prior."""
        e, J = self._residuals(c, data, jacobian=True)
        d = c - self.prior_mean
        return float(e @ e + d @ self.prior_info @ d), e, J

    def _minimise(self, c: np.ndarray, data: tuple[np.ndarray, ...],
                  iterations: int = FIT_ITERATIONS) -> tuple[float, np.ndarray]:
        """Levenberg-Marquardt from ``c`` (centred), keeping ``q >= 0``: ``(cost, optimum)``.

        Each iteration first tries the Gauss-Newton step (no damping) while the damping is negligible; the
        predicted decrease of that step, ``gᵀ H⁻¹ g``, is the convergence test (:data:`FIT_TOLERANCE`).
        """
        estimate_q = self.clock.q_fixed is None
        if estimate_q and c[Q] < 0.0:
            c = c.copy()
            c[Q] = 0.0
        others = [i for i in range(len(c)) if i != Q]  # the entries re-solved when q is held at its bound
        cost, e, J = self._evaluate(c, data)
        damping = 1e-3
        for _ in range(iterations):
            H = J.T @ J + self.prior_info
            g = J.T @ e - self.prior_info @ (c - self.prior_mean)
            if estimate_q and c[Q] == 0.0 and g[Q] < 0.0:
                newton = np.zeros(len(c))
                newton[others] = np.linalg.solve(H[np.ix_(others, others)], g[others])
            else:
                newton = np.linalg.solve(H, g)
            if float(g @ newton) < FIT_TOLERANCE:
                break
            while True:
                if damping < 1e-6:
                    step = newton.copy()
                else:
                    damped = H + damping * np.diag(np.diag(H))
                    step = np.linalg.solve(damped, g)
                if estimate_q and c[Q] + step[Q] < 0.0:  # onto the bound q = 0, the others re-solved
                    step[Q] = -c[Q]
                    damped = H[np.ix_(others, others)] * (1.0 + damping * np.eye(len(others)))
                    step[others] = np.linalg.solve(damped, g[others] - H[others, Q] * step[Q])
                trial = c + step
                trial_cost, trial_e, trial_J = self._evaluate(trial, data)
                if trial_cost <= cost:
                    c, cost, e, J = trial, trial_cost, trial_e, trial_J
                    damping *= 0.1
                    break
                damping = max(damping * 10.0, 1e-4)
                if damping > 1e12:
                    return cost, c
            if not math.isfinite(cost):
                break
        return cost, c

    def _laplace(self, c: np.ndarray, data: tuple[np.ndarray, ...]) -> tuple[np.ndarray, bool]:
        """The covariance ``(JᵀJ + Π)⁻¹`` at ``c`` (plus the random walks over the buffer's span) and
        whether it settles the clock."""
        _, J = self._residuals(c, data, jacobian=True)
        cov = np.linalg.inv(J.T @ J + self.prior_info)
        cov = 0.5 * (cov + cov.T)
        np.linalg.cholesky(cov)  # LinAlgError unless positive definite
        span = self.times[-1] - self.times[0]
        if span > 0.0:
            cov[0, 0] += self.clock.process_noise * span
            cov[1, 1] += self.clock.process_noise * span
            cov[B, B] += self.clock.clock_noise * span
        k, lat = self.last_pseudo, self.clock.latency
        velocity = (self.vxs[k], self.vys[k])
        dx, dy = pseudorange_offset(c.tolist(), (self.xs[k], self.ys[k]), velocity, lat)
        estimate_q = self.clock.q_fixed is None
        q = float(c[Q]) if estimate_q else self.clock.q_fixed
        nonlinearity = second_order_variance(cov.tolist(), dx, dy, q, pseudorange_distance(dx * dx + dy * dy, q),
                                             estimate_q, lat, velocity)
        settled = (nonlinearity < SETTLE_NONLINEARITY / (self.weights[k] * self.weights[k])
                   or len(self.zs) >= MAX_FIT_MEASUREMENTS)
        return cov, settled

    def _global_start(self, data: tuple[np.ndarray, ...]) -> np.ndarray | None:
        """A start (centred state) from the buffered pseudo-ranges alone, by the smoothers' initialiser
        (:func:`backends.pseudorange_init.initialise_pseudoranges`: linear over a profile of the drift, then
        polished), continued from its previous result; None with too few pseudo-ranges or where it finds
        nothing finite. The latency starts at 0, a calibration where the last fit left it."""
        pseudo, xs, ys, zs, w, ts, _, _ = data
        rows = np.flatnonzero(pseudo)
        if len(rows) < GLOBAL_START_MIN:
            return None
        if len(rows) > GLOBAL_START_ROWS:  # a start needs the path's shape, not every row: the fit polishes it
            rows = rows[np.linspace(0, len(rows) - 1, GLOBAL_START_ROWS).round().astype(int)]
        sensors = np.column_stack([xs[rows] + self.anchor[0], ys[rows] + self.anchor[1]])
        found = initialise_pseudoranges(sensors, zs[rows] + self.rho0, ts[rows], 1.0 / w[rows],
                                        self.clock.drift_sigma, self.clock.q_fixed, self.clock.q_sigma, math.inf,
                                        self.guess)
        if not (np.all(np.isfinite(found.position)) and np.all(np.isfinite(found.clock))):
            return None
        self.guess = (found.position, found.clock)
        s = np.zeros(len(self.prior_mean))
        s[:2] = found.position
        s[B], s[BETA] = found.clock[0], found.clock[-1]
        if self.clock.q_fixed is None:
            s[Q] = max(float(found.clock[1]), 0.0)
        if self.cal is not None:
            s[self.cal:self.cal + 2] = self.last[self.cal:self.cal + 2] if self.last is not None else (1.0, 0.0)
        return self._centre(s)

    def fit(self, start: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """Refit; ``(mean, covariance, settled)`` in absolute coordinates, or None if the fit failed.

        A fit runs :data:`FIT_ITERATIONS` from ``start`` (the filter's mean), from the prior's mean and from
        :meth:`_global_start`, and if the cheapest cost is still implausible for a chi-square with as many
        degrees of freedom as rows (beyond 10 standard deviations) also from the previous fit; it keeps the
        cheapest. Early on, when the posterior is a long curved valley, the filter's mean can be many
        iterations from the optimum that the prior's mean reaches at once (from the filter's mean alone, the
        UKF with a known height once settled 1.9 m from the source), while later the filter's mean is the one
        next to it. Along a flat valley the paper's prior at (1, 1) holds both where a half lap's
        pseudo-ranges already say otherwise; the pseudo-ranges' own solution, which ignores the prior, starts
        the fit there. A fit that would settle the clock is first run to convergence
        (:data:`SETTLE_FIT_ITERATIONS`).
        """
        data = self._arrays()
        try:
            starts = [self._centre(start), self.prior_mean]
            found = self._global_start(data)
            if found is not None:
                starts.append(found)
            cost, c = min((self._minimise(c0, data) for c0 in starts), key=lambda pair: pair[0])
            rows = len(self.zs) + len(c) - 1
            if self.last is not None and not cost < rows + 10.0 * math.sqrt(2.0 * rows):
                cost, c = min((cost, c), self._minimise(self.last, data), key=lambda pair: pair[0])
            cov, settled = self._laplace(c, data)
            if settled:
                cost, c = self._minimise(c, data, SETTLE_FIT_ITERATIONS)
                cov, settled = self._laplace(c, data)
        except np.linalg.LinAlgError:
            return None
        if not (math.isfinite(cost) and np.all(np.isfinite(c)) and np.all(np.isfinite(cov))):
            return None
        self.fits += 1
        self.last = c
        n_buffered = len(self.zs)
        self.next_fit = n_buffered + min(max(MIN_FIT_INTERVAL, n_buffered // 4), MAX_FIT_INTERVAL)
        return self._uncentre(c), cov, settled


def clock_read_out(s: Sequence[float], P: Sequence[Sequence[float]], clock: ClockSettings, t0: float, ranges: int,
                   pseudoranges: int, spread: SensorSpread, prior_covariance: Any, settled: bool,
                   cal: int | None) -> tuple[Any, Any, dict[str, Any]]:
    """Position (2,), the covariance (2, 2) to report and the clock entries of ``Estimate.info``.

    The covariance is the position block of ``P``, except for a landmark with pseudo-ranges only whose
    sensor path is stationary or collinear (:data:`MIN_SPREAD`): there it is
    :meth:`~backends.clock.SensorSpread.honest_covariance`, because the path leaves the position (or its
    mirror image across the line) undetermined whatever the filter's linearised covariance says.
    """
    position = (s[0], s[1])
    cov: Any = ((P[0][0], P[0][1]), (P[1][0], P[1][1]))
    geometry = spread_geometry(spread, MIN_SPREAD)
    if ranges == 0 and geometry != GEOMETRY_OK:
        cov, _ = spread.honest_covariance(np.array(position), np.array(cov), MIN_SPREAD, prior_covariance)
    q_fixed, lat = clock.q_fixed, clock.latency
    info = {"clock": clock_info(s[B], math.sqrt(max(P[B][B], 0.0)), s[BETA], math.sqrt(max(P[BETA][BETA], 0.0)),
                                s[Q] if q_fixed is None else q_fixed,
                                math.sqrt(max(P[Q][Q], 0.0)) if q_fixed is None else None, t0,
                                clock.speed_of_sound, latency_s=None if lat is None else float(s[lat]),
                                latency_sigma_s=None if lat is None else math.sqrt(max(P[lat][lat], 0.0))),
            "measurements_by_kind": {RANGE: ranges, PSEUDORANGE: pseudoranges},
            "geometry": geometry, "observable": geometry == GEOMETRY_OK, "clock_settled": settled}
    if cal is not None:
        info["range_calibration"] = {"scale": float(s[cal]), "scale_sigma": math.sqrt(max(P[cal][cal], 0.0)),
                                     "offset_m": float(s[cal + 1]),
                                     "offset_sigma_m": math.sqrt(max(P[cal + 1][cal + 1], 0.0))}
    return position, cov, info


class AutoStart:
    """A landmark of a filter with ``initial_position: auto``, held until its ranges determine it.

    Its measurements are kept in order. Once at least three ranges spread at least :data:`AUTO_MIN_SPREAD`
    along both principal axes of their sensor positions and their linear multilateration
    (:func:`mono_ssl.geometry.multilaterate`, weights 1/σ²) has a condition number of at most
    :data:`AUTO_MAX_CONDITION`, the Gauss-Newton fit of all of them from there
    (:func:`mono_ssl.geometry.fit_position`: mean ŝ and covariance ``(Jᵀ W J + Π)⁻¹``, scaled by the reduced
    chi-square where that exceeds 1; with ``calibration: scale`` over ``(x, y, k)`` with the scale's prior
    ``k ~ N(1, RANGE_SCALE_SIGMA²)``) is a candidate. It becomes the landmark's first state once the filter can
    linearise about it: the second-order term of the latest range under its covariance,
    ``½ (λ / d)²`` (``λ`` the covariance's largest eigenvalue, ``d`` the distance from ŝ to that range's
    sensor; :func:`second_order_variance` with ``p⊥ <= λ``), is at most :data:`SETTLE_NONLINEARITY` of that
    range's noise variance. (An earlier start, from a short arc, leaves the fit metres off with a covariance
    the filter then shrinks about the wrong point.) The filter starts as if it had fused those ranges from a
    flat prior and does not fuse them again; with ``process_noise`` the random walk over their span is added
    to the position covariance. The pseudo-ranges held meanwhile are then fused in their order. Past 64
    ranges an attempt is made only at every ~3 % growth (each is O(n)).

    Until then the estimate (:meth:`estimate`) is the sensors' mean position with the covariance ``r̄² I``
    (``r̄`` the root-mean-square range: the landmark lies about that far from them) and ``info["initialised"]``
    false. A landmark with pseudo-ranges only is never initialised this way.
    """

    __slots__ = ("measurements", "ranges", "time")

    def __init__(self) -> None:
        self.measurements: list[RangeMeasurement] = []
        self.ranges = 0
        self.time = 0.0

    @staticmethod
    def hold(states: dict[LandmarkId, Any], m: RangeMeasurement, process_noise: float,
             scale: bool) -> tuple[AutoStart, PositionFit | None]:
        """Add ``m`` to its landmark's AutoStart in ``states`` (a new one if there is none) and try to start it:
        ``(the AutoStart, its fit or None)`` (:meth:`start`)."""
        waiting = states.get(m.landmark)
        if waiting is None:
            waiting = states[m.landmark] = AutoStart()
        waiting.add(m)
        return waiting, waiting.start(process_noise, scale)

    def add(self, m: RangeMeasurement) -> None:
        self.measurements.append(m)
        self.ranges += m.kind == RANGE
        self.time = m.time

    def start(self, process_noise: float, scale: bool = False) -> PositionFit | None:
        """The fit of the held ranges (over ``(x, y, k)`` with ``scale``) once they determine the landmark
        (class docstring), else None."""
        n = self.ranges
        if n < (4 if scale else 3) or (n > 64 and n % max(1, n // 32) != 0):
            return None
        rows = np.array([(*m.sensor_xy, m.range, m.sigma, m.time) for m in self.measurements if m.kind == RANGE])
        sensors, ranges, sigmas = rows[:, :2], rows[:, 2], rows[:, 3]
        linear = multilaterate(sensors, ranges, 1.0 / sigmas**2, min_spread=AUTO_MIN_SPREAD,
                               max_condition=AUTO_MAX_CONDITION)
        if not linear.ok:
            return None
        fit = fit_position(sensors, ranges, sigmas, linear.position, RANGE_SCALE_SIGMA if scale else None)
        covariance = fit.covariance.copy()
        covariance[0, 0] += process_noise * float(rows[-1, 4] - rows[0, 4])
        covariance[1, 1] += process_noise * float(rows[-1, 4] - rows[0, 4])
        if not (np.all(np.isfinite(fit.position)) and np.all(np.isfinite(covariance))
                and np.all(np.linalg.eigvalsh(covariance) > 0.0)):
            return None
        largest = float(np.linalg.eigvalsh(covariance[:2, :2])[-1])
        distance = math.hypot(*(fit.position - sensors[-1]))
        if not 0.5 * (largest / max(distance, MIN_JACOBIAN_DISTANCE)) ** 2 <= SETTLE_NONLINEARITY * sigmas[-1] ** 2:
            return None
        return fit._replace(covariance=covariance)

    def pseudoranges(self) -> list[RangeMeasurement]:
        return [m for m in self.measurements if m.kind != RANGE]

    def estimate(self, landmark: LandmarkId) -> Estimate:
        """The estimate while waiting: the sensors' mean position, covariance ``r̄² I`` (class docstring)."""
        sensors = np.array([m.sensor_xy for m in self.measurements])
        rms = math.sqrt(float(np.mean([m.range * m.range for m in self.measurements])))
        spread = max(rms * rms, 1.0)  # pseudo-ranges carry a clock offset: at least 1 m either way
        return Estimate(position=sensors.mean(axis=0), covariance=spread * np.eye(2), time=self.time,
                        landmark=landmark, info={"measurements": len(self.measurements), "initialised": False,
                                                 "status": "waiting for geometry"})


class _LandmarkState:
    """One landmark's EKF state: position (m), covariance entries (m²), last time (s) and counters."""

    __slots__ = ("x", "y", "p00", "p01", "p11", "time", "measurements", "gated", "zero_jacobian")

    def __init__(self, position: tuple[float, float], cov: tuple[tuple[float, ...], ...], time: float) -> None:
        self.x, self.y = position
        self.p00, self.p01, self.p11 = cov[0][0], 0.5 * (cov[0][1] + cov[1][0]), cov[1][1]
        self.time = time
        self.measurements = 0
        self.gated = 0
        self.zero_jacobian = 0


class _ClockState:
    """One landmark's EKF state once it has a clock: mean ``s`` (x, y, b, β[, q]), covariance ``P``, the time
    ``t0`` of its first pseudo-range, its sensor-path spread, the clock fit (None once settled) and counters."""

    __slots__ = ("s", "P", "t0", "time", "measurements", "ranges", "pseudoranges", "gated", "zero_jacobian",
                 "spread", "fit", "fits", "cal")

    def __init__(self, s: list[float], P: list[list[float]], t0: float, base: _LandmarkState, fit: ClockFit) -> None:
        self.s, self.P, self.t0, self.time = s, P, t0, t0
        self.measurements = base.measurements + 1
        self.ranges = base.measurements
        self.pseudoranges = 1
        self.gated = base.gated
        self.zero_jacobian = base.zero_jacobian
        self.spread = SensorSpread()
        self.fit: ClockFit | None = fit
        self.fits = 0
        self.cal: int | None = None  # index of the range scale (then offset) once the landmark has a calibration


def joseph_update(s: list[float], P: list[list[float]], a: list[float], innov: float, innov_var: float
                  ) -> tuple[list[float], list[float], list[list[float]]]:
    """The scalar Kalman correction of the n-D state ``s``, ``P`` in plain floats: ``(gain k, mean, covariance)``.

    ``a = P Hᵀ``, ``innov`` the innovation and ``innov_var = H a + W`` its variance; ``k = a / innov_var``,
    ``s + k innov`` and the Joseph form ``(I - k H) P (I - k H)ᵀ + W k kᵀ``, expanded as
    ``P - k aᵀ - a kᵀ + innov_var k kᵀ`` (symmetric by construction).
    """
    n = len(s)
    k = [v / innov_var for v in a]
    s_new = [v + g * innov for v, g in zip(s, k)]
    P_new = [[0.0] * n for _ in range(n)]
    for i in range(n):
        ki, ai, row, new_row = k[i], a[i], P[i], P_new[i]
        for j in range(i, n):
            v = row[j] - ki * a[j] - ai * k[j] + innov_var * ki * k[j]
            new_row[j] = v
            P_new[j][i] = v
    return k, s_new, P_new


class _ScaledState:
    """One landmark's EKF state with ``calibration: scale``: mean ``s = (x, y, k)`` (m, m, 1), covariance ``P``
    (3x3 lists), last time (s) and counters. Its ranges are ``k d``."""

    __slots__ = ("s", "P", "time", "measurements", "gated", "zero_jacobian")

    def __init__(self, s: Sequence[float], P: Sequence[Sequence[float]], time: float) -> None:
        self.s = [float(v) for v in s]
        self.P = [[float(v) for v in row] for row in P]
        self.time = time
        self.measurements = 0
        self.gated = 0
        self.zero_jacobian = 0

    @classmethod
    def from_prior(cls, position: tuple[float, float], cov: Any, time: float) -> _ScaledState:
        """At ``position``, ``cov`` with the scale ``k ~ N(1, RANGE_SCALE_SIGMA²)`` independent of them."""
        (c00, c01), (c10, c11) = cov
        return cls((position[0], position[1], 1.0), ((c00, c01, 0.0), (c10, c11, 0.0),
                                                    (0.0, 0.0, RANGE_SCALE_SIGMA ** 2)), time)

    @property
    def x(self) -> float:
        return self.s[0]

    @property
    def y(self) -> float:
        return self.s[1]


def scale_info(scale: float, variance: float) -> dict[str, float]:
    """``info["range_calibration"]`` of a landmark with ``calibration: scale`` (no offset)."""
    return {"scale": float(scale), "scale_sigma": math.sqrt(max(variance, 0.0)), "offset_m": 0.0, "offset_sigma_m": 0.0}


def with_calibration(s: list[float], P: list[list[float]]) -> tuple[list[float], list[list[float]]]:
    """``s`` and ``P`` with the range calibration ``(scale, offset)`` appended: prior ``N((1, 0 m),
    diag(RANGE_SCALE_SIGMA², RANGE_OFFSET_SIGMA²))``, independent of the rest."""
    n = len(s)
    P = [row + [0.0, 0.0] for row in P] + [[0.0] * (n + 2), [0.0] * (n + 2)]
    P[n][n], P[n + 1][n + 1] = RANGE_SCALE_SIGMA ** 2, RANGE_OFFSET_SIGMA ** 2
    return s + [1.0, 0.0], P


class ExtendedKalmanBackend(Backend):
    """EKF of Sec. III-C: a static landmark, prediction eq. 6, correction eqs. 7-10, one state per landmark.

    The covariance update uses the Joseph form ``(I - K G) P (I - K G)ᵀ + K W Kᵀ``, equal to eq. 7's
    ``(I - K G) P`` in exact arithmetic but symmetric and positive definite in floating point.

    Safe behaviour on degenerate input: a sensor within ``MIN_JACOBIAN_DISTANCE`` of the estimate has no
    Jacobian direction (eq. 10 divides by zero), so the correction is skipped and counted in
    ``Estimate.info["zero_jacobian"]``; measurements rejected by the gate are counted in ``info["gated"]``.

    After each update the last innovation ``y`` (m), its variance ``S`` (m²), the gain ``K`` (2,; zero when
    the correction was gated or skipped) and the normalised innovation squared ``nis`` are plain
    attributes (filterpy style), as are the updated landmark's ``x`` (2,) and ``P`` (2, 2).

    Pseudo-ranges need no configuration (:data:`~backends.clock.CLOCK_PARAMS` set the clock's priors): a
    landmark's first one augments its state (module docstring), later ones and ranges update it (the
    Joseph form, expanded for the scalar update as ``P − K aᵀ − a Kᵀ + S K Kᵀ`` with ``a = P Hᵀ``, and ``W``
    the noise variance plus, for pseudo-ranges, :func:`second_order_variance`), and a :class:`ClockFit`
    re-solves it until the clock settles. Such a landmark's ``Estimate`` keeps the position block as
    ``position``/``covariance`` (see :func:`clock_read_out`) and adds to ``info``: ``clock``
    (:func:`backends.clock.clock_info`; ``latency_s`` and ``latency_sigma_s`` None with ``latency_sigma = 0``),
    ``measurements_by_kind`` (received, gated ones included), ``geometry``, ``observable`` (geometry ``ok``),
    ``clock_settled``, ``clock_fits`` and, once it has one, ``range_calibration``. ``x``, ``P`` and ``K`` stay
    the position parts; :meth:`state` has the whole state. A landmark that never received a pseudo-range is
    the paper's filter, number for number, as long as the consistency check below finds nothing.

    Initial state: the paper's ``N((1, 1), I)`` suits its room, a source within about a metre of (1, 1). A
    landmark several prior sigmas away from the prior mean (beacons tens of metres off, another room's
    frame) is linearised about the wrong point from the first update on, and the filter can settle in a wrong
    basin with a confident covariance. There give ``initial_position: auto`` (:class:`AutoStart`: each
    landmark waits until its ranges determine it and starts from their least-squares fit and its
    covariance), or a prior of your own.

    Range scale (``calibration: scale``): a landmark's state is ``(x, y, k)`` with ``k ~ N(1, RANGE_SCALE_SIGMA²)``
    independent of the position prior, its ranges ``k d`` (``H = (k dx/d, k dy/d, d)``, the n-D Joseph update
    of :func:`joseph_update`), and ``info["range_calibration"]`` reports ``k`` (offset 0). It absorbs a
    front-end whose errors grow with the distance, one scale per landmark. A pseudo-range restarts the
    landmark as above (its clock state brings its own ``(scale, offset)``).

    Consistency (``consistency``, :mod:`backends.consistency`): every fused measurement's innovation and its
    variance ``S`` (of a landmark with a clock: once the clock has settled) enter a windowed test per
    landmark; ``info["consistency"]`` reports it (``consistent`` false once a window was rejected). With
    ``consistency_inflation`` the reported ``covariance`` is ``P + b² I``, ``b²`` the largest excess innovation
    variance of a rejected window so far; the filter itself (its mean, ``P``, ``x``, gains) is unchanged.

    Measurements must come in time order (a filter's state is the posterior given the past): sort a log by
    time first. One earlier than the previous one is refused with a MeasurementError, the state unchanged.
    ``info["initialised"]`` is true once a landmark has a state (false only while ``auto`` waits).
    """

    type_name = "ekf"
    params = {**FILTER_PARAMS, **CLOCK_PARAMS}
    _states: dict[LandmarkId, _LandmarkState | _ScaledState | _ClockState | AutoStart]

    def __init__(self, *, initial_position: tuple[float, float] | str,
                 initial_covariance: tuple[tuple[float, float], tuple[float, float]], calibration: str,
                 process_noise: float, gate: float | None, clock_drift_sigma_ppm: float, clock_noise: float,
                 height_difference: float | None, height_prior_sigma: float, speed_of_sound: float,
                 latency_sigma: float, consistency: float | None, consistency_window: int,
                 consistency_inflation: bool) -> None:
        super().__init__()
        self.auto = initial_position == AUTO
        #: the prior mean of a new landmark; None with ``auto``
        self.initial_position = None if self.auto else (float(initial_position[0]), float(initial_position[1]))
        self.initial_covariance = tuple(tuple(float(v) for v in row) for row in initial_covariance)
        self.calibration = calibration
        self.process_noise = float(process_noise)
        self.gate = gate
        self._gate_threshold = gate_threshold(gate)
        self.clock = ClockSettings.configure(self, clock_drift_sigma_ppm, clock_noise, height_difference,
                                             height_prior_sigma, speed_of_sound, process_noise, latency_sigma)
        self.consistency, self.consistency_window = consistency, consistency_window
        self.consistency_inflation = consistency_inflation
        self.monitor = InnovationMonitor(consistency, consistency_window, consistency_inflation)
        self._last: _LandmarkState | None = None
        self.y = 0.0
        self.S = 0.0
        self.nis = 0.0
        self._gain = (0.0, 0.0)

    # -- filterpy-style inspection -------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """The last correction's Kalman gain (eq. 9), shape (2,), m per m of innovation."""
        return np.array(self._gain)

    @property
    def x(self) -> np.ndarray:
        """Position (2,) of the landmark updated last (the prior mean before any update; NaN with auto), m."""
        st = self._last
        if type(st) is _ClockState or type(st) is _ScaledState:
            return np.array(st.s[:2])
        if st is None:
            return np.full(2, np.nan) if self.initial_position is None else np.array(self.initial_position)
        return np.array((st.x, st.y))

    @property
    def P(self) -> np.ndarray:
        """Covariance (2, 2) of the landmark updated last (the prior before any update), m²."""
        st = self._last
        if st is None:
            return np.array(self.initial_covariance)
        if type(st) is _ClockState or type(st) is _ScaledState:
            return np.array(st.P)[:2, :2]
        return np.array(((st.p00, st.p01), (st.p01, st.p11)))

    def state(self, landmark: LandmarkId = 0) -> tuple[np.ndarray, np.ndarray]:
        """The full mean and covariance of ``landmark``: (x, y), (x, y, k) with ``calibration: scale``, or
        (x, y, b, β[, q][, δ]) in m, m/s, m² and s (then the range calibration once it has one)."""
        st = self._state(landmark)
        if type(st) is AutoStart:
            estimate = st.estimate(landmark)
            return np.asarray(estimate.position), np.asarray(estimate.covariance)
        if type(st) is _ClockState or type(st) is _ScaledState:
            return np.array(st.s), np.array(st.P)
        return np.array((st.x, st.y)), np.array(((st.p00, st.p01), (st.p01, st.p11)))

    # -- Backend interface ----------------------------------------------------------------------
    def _update(self, measurement: RangeMeasurement) -> Estimate:
        m = measurement
        st = self._states.get(m.landmark)
        if self.auto and (st is None or type(st) is AutoStart):
            return self._auto_start(m)
        if m.kind != RANGE or type(st) is _ClockState:
            return self._update_clock(m, st)
        if self.calibration == "scale":
            return self._update_scaled(m, st)
        if st is None:
            st = _LandmarkState(self.initial_position, self.initial_covariance, m.time)
            self._states[m.landmark] = st
        # Prediction (eq. 6): a static source keeps s and P; optional random walk q * dt.
        p00, p01, p11 = st.p00, st.p01, st.p11
        if self.process_noise > 0.0:
            q = self.process_noise * (m.time - st.time)
            p00 += q
            p11 += q
        # Sensor position m_k = R(theta) p_M + p (eq. 2).
        px, py, th = m.robot_pose
        ox, oy = m.sensor_offset
        c, s = math.cos(th), math.sin(th)
        dx = st.x - (px + c * ox - s * oy)
        dy = st.y - (py + s * ox + c * oy)
        dist = math.hypot(dx, dy)  # eq. 8
        if dist < MIN_JACOBIAN_DISTANCE:
            st.p00, st.p01, st.p11, st.time = p00, p01, p11, m.time
            st.measurements += 1
            st.zero_jacobian += 1
            self._gain = (0.0, 0.0)  # no correction: y, S and nis keep the last computed innovation
            self._last = st
            return self._estimate(m.landmark, st)
        gx, gy = dx / dist, dy / dist  # Jacobian G (eq. 10)
        a = p00 * gx + p01 * gy  # P Gᵀ
        b = p01 * gx + p11 * gy
        r = m.sigma * m.sigma  # W_k
        innov_var = gx * a + gy * b + r
        innov = m.range - dist
        nis = innov * innov / innov_var
        if nis > self._gate_threshold:  # causal gate: only the current state and measurement
            st.p00, st.p01, st.p11, st.time = p00, p01, p11, m.time
            st.measurements += 1
            st.gated += 1
            self.y, self.S, self.nis, self._gain = innov, innov_var, nis, (0.0, 0.0)
            self._last = st
            return self._estimate(m.landmark, st)
        k0, k1 = a / innov_var, b / innov_var  # gain (eq. 9)
        x_new = st.x + k0 * innov  # eq. 7
        y_new = st.y + k1 * innov
        # Joseph form: A P Aᵀ + K W Kᵀ with A = I - K G.
        a00, a01 = 1.0 - k0 * gx, -k0 * gy
        a10, a11 = -k1 * gx, 1.0 - k1 * gy
        b00, b01 = a00 * p00 + a01 * p01, a00 * p01 + a01 * p11  # rows of A P
        b10, b11 = a10 * p00 + a11 * p01, a10 * p01 + a11 * p11
        n00 = b00 * a00 + b01 * a01 + r * k0 * k0
        n01 = b00 * a10 + b01 * a11 + r * k0 * k1
        n11 = b10 * a10 + b11 * a11 + r * k1 * k1
        self.monitor.observe(m.landmark, innov, innov_var)  # the consistency check
        if not (math.isfinite(x_new) and math.isfinite(y_new) and math.isfinite(n00) and math.isfinite(n01)
                and math.isfinite(n11)):
            if st.measurements == 0:  # the landmark was created for this measurement: forget it again
                del self._states[m.landmark]
            raise MeasurementError(f"range {m.range!r} m from pose {m.robot_pose!r} made the EKF state "
                                   f"non-finite; the measurement was not fused and the state is unchanged")
        st.x, st.y, st.p00, st.p01, st.p11, st.time = x_new, y_new, n00, n01, n11, m.time
        st.measurements += 1
        self.y, self.S, self.nis, self._gain = innov, innov_var, nis, (k0, k1)
        self._last = st
        return self._estimate(m.landmark, st)

    def _auto_start(self, m: RangeMeasurement) -> Estimate:
        """``initial_position: auto``: hold ``m`` until the landmark's ranges determine it (:class:`AutoStart`),
        then start its state from their fit and fuse the pseudo-ranges held meanwhile."""
        scaled = self.calibration == "scale"
        waiting, fit = AutoStart.hold(self._states, m, self.process_noise, scaled)
        if fit is None:
            return waiting.estimate(m.landmark)
        cov = fit.covariance.tolist()
        st = (_ScaledState((*fit.position, fit.scale), cov, waiting.time) if scaled else
              _LandmarkState((float(fit.position[0]), float(fit.position[1])), cov, waiting.time))
        st.measurements = waiting.ranges
        self._states[m.landmark] = self._last = st
        self._gain = (0.0, 0.0)
        for held in waiting.pseudoranges():
            self._update_clock(held, self._states[m.landmark])
        st = self._states[m.landmark]
        st.time = waiting.time
        return self._estimate(m.landmark, st)

    def _update_scaled(self, m: RangeMeasurement, st: _ScaledState | None) -> Estimate:
        """``calibration: scale``: the range ``k d`` updates ``(x, y, k)`` with ``H = (k dx/d, k dy/d, d)``; a
        sensor on the estimate or a gated range only runs the prediction (counted as for the 2-D state)."""
        if st is None:
            st = _ScaledState.from_prior(self.initial_position, self.initial_covariance, m.time)
        P, s = st.P, st.s
        if self.process_noise > 0.0:  # prediction (eq. 6)
            P = [row[:] for row in P]
            P[0][0] += self.process_noise * (m.time - st.time)
            P[1][1] += self.process_noise * (m.time - st.time)
        sensor = m.sensor_xy
        dx, dy = s[0] - sensor[0], s[1] - sensor[1]
        dist = math.hypot(dx, dy)
        self._gain = (0.0, 0.0)
        if dist < MIN_JACOBIAN_DISTANCE:
            st.zero_jacobian += 1
        else:
            H = (s[2] * dx / dist, s[2] * dy / dist, dist)
            a = [sum(map(mul, row, H)) for row in P]  # P Hᵀ
            innov_var = sum(map(mul, H, a)) + m.sigma * m.sigma
            innov = m.range - s[2] * dist
            self.y, self.S, self.nis = innov, innov_var, innov * innov / innov_var
            if self.nis > self._gate_threshold:
                st.gated += 1
            else:
                k, s, P = joseph_update(s, P, a, innov, innov_var)
                if not math.isfinite(sum(s) + sum(map(sum, P))):
                    raise MeasurementError(f"range {m.range!r} m from pose {m.robot_pose!r} made the EKF state "
                                           f"non-finite; the measurement was not fused and the state is unchanged")
                self.monitor.observe(m.landmark, innov, innov_var)
                self._gain = (k[0], k[1])
        st.s, st.P, st.time = s, P, m.time
        st.measurements += 1
        self._states[m.landmark] = self._last = st
        return self._estimate(m.landmark, st)

    # -- pseudo-ranges ---------------------------------------------------------------------------
    def _augment(self, m: RangeMeasurement, st: _LandmarkState | _ScaledState | None) -> Estimate:
        """A landmark's first pseudo-range: condition on it (:func:`augment_with_clock`)."""
        base = st if st is not None else _LandmarkState(self.initial_position, self.initial_covariance, m.time)
        cov = np.array(self.initial_covariance)  # earlier ranges only move the mean (class docstring)
        sensor, velocity = m.sensor_xy, m.sensor_velocity or NO_VELOCITY
        s, P = augment_with_clock((base.x, base.y), cov, sensor, m.range, m.sigma, self.clock, velocity)
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(P))):
            raise MeasurementError(f"pseudo-range {m.range!r} m from pose {m.robot_pose!r} made the EKF state "
                                   f"non-finite; the measurement was not fused and the state is unchanged")
        fit = ClockFit(s, cov, sensor, m.range, m.sigma, m.time, self.clock, velocity)
        cs = _ClockState(s.tolist(), P.tolist(), m.time, base, fit)
        cs.spread.add(*sensor)
        self._states[m.landmark] = cs
        self.y, self.S, self.nis, self._gain = 0.0, float(P[B, B]), 0.0, (0.0, 0.0)
        self._last = cs
        return self._estimate(m.landmark, cs)

    def _update_clock(self, m: RangeMeasurement, st: _LandmarkState | _ClockState | None) -> Estimate:
        """Fuse a pseudo-range, or any measurement of a landmark with a clock (the n-D EKF, plain floats)."""
        if type(st) is not _ClockState:
            return self._augment(m, st)
        pseudo = m.kind == PSEUDORANGE
        new_cal = not pseudo and st.cal is None  # the first range since the clock: append its calibration
        s, P = with_calibration(st.s, st.P) if new_cal else (st.s, st.P)
        cal = len(st.s) if new_cal else st.cal
        n = len(s)
        dt = m.time - st.time
        if dt > 0.0 and (self.process_noise > 0.0 or self.clock.clock_noise > 0.0):  # prediction (eq. 6)
            P = [row[:] for row in P]
            P[0][0] += self.process_noise * dt
            P[1][1] += self.process_noise * dt
            P[B][B] += self.clock.clock_noise * dt
        sensor = m.sensor_xy
        dx, dy = s[0] - sensor[0], s[1] - sensor[1]
        r = m.sigma * m.sigma
        H = [0.0] * n
        if pseudo:
            tau = m.time - st.t0
            estimate_q = self.clock.q_fixed is None
            q = s[Q] if estimate_q else self.clock.q_fixed
            lat = self.clock.latency
            velocity = m.sensor_velocity or NO_VELOCITY
            if lat is not None:  # the lagged offset l − m + δ ṁ (pseudorange_offset)
                dx += s[lat] * velocity[0]
                dy += s[lat] * velocity[1]
            dist = pseudorange_distance(dx * dx + dy * dy, q)
            H[0], H[1], H[B], H[BETA] = dx / dist, dy / dist, 1.0, tau
            if estimate_q:
                H[Q] = 0.5 / dist
            if lat is not None:
                H[lat] = (dx * velocity[0] + dy * velocity[1]) / dist
            r += second_order_variance(P, dx, dy, q, dist, estimate_q, lat, velocity)
            innov = m.range - (dist + s[B] + s[BETA] * tau)
        else:
            dist = math.hypot(dx, dy)
            if dist < MIN_JACOBIAN_DISTANCE:
                self._commit(st, s, P, m, new_cal)
                st.zero_jacobian += 1
                st.spread.add(*sensor)
                self._buffer(st, m, pseudo)
                self._gain = (0.0, 0.0)
                self._last = st
                return self._estimate(m.landmark, st)
            scale = s[cal]
            H[0], H[1], H[cal], H[cal + 1] = scale * dx / dist, scale * dy / dist, dist, 1.0
            innov = m.range - (scale * dist + s[cal + 1])
        a = [sum(map(mul, row, H)) for row in P]  # P Hᵀ
        innov_var = sum(map(mul, H, a)) + r
        nis = innov * innov / innov_var
        if nis > self._gate_threshold and st.fit is None:  # gate only a settled clock (class docstring)
            self._commit(st, s, P, m, new_cal)
            st.gated += 1
            self.y, self.S, self.nis, self._gain = innov, innov_var, nis, (0.0, 0.0)
            self._last = st
            return self._estimate(m.landmark, st)
        k, s_new, P_new = joseph_update(s, P, a, innov, innov_var)
        if not math.isfinite(sum(s_new) + sum(map(sum, P_new))):  # inf or nan anywhere (or beyond 1e308 in all)
            raise MeasurementError(f"{m.kind} {m.range!r} m from pose {m.robot_pose!r} made the EKF state "
                                   f"non-finite; the measurement was not fused and the state is unchanged")
        if st.fit is None:  # the consistency check, once the clock has settled
            self.monitor.observe(m.landmark, innov, innov_var)
        self._commit(st, s_new, P_new, m, new_cal)
        st.spread.add(*sensor)
        self.y, self.S, self.nis, self._gain = innov, innov_var, nis, (k[0], k[1])
        self._buffer(st, m, pseudo)
        self._last = st
        return self._estimate(m.landmark, st)

    @staticmethod
    def _commit(st: _ClockState, s: list[float], P: list[list[float]], m: RangeMeasurement, new_cal: bool) -> None:
        """Store the state after ``m`` (fused, gated or skipped) and count it."""
        if new_cal:
            st.cal = len(st.s)
            if st.fit is not None:
                st.fit.add_calibration()
        st.s, st.P, st.time = s, P, m.time
        st.measurements += 1
        if m.kind == PSEUDORANGE:
            st.pseudoranges += 1
        else:
            st.ranges += 1

    def _buffer(self, st: _ClockState, m: RangeMeasurement, pseudo: bool) -> None:
        """Add a fused measurement to the clock fit and refit when due (module docstring)."""
        fit = st.fit
        result = None if fit is None else fit.offer(pseudo, m, np.array(st.s))
        if result is None:  # no fit due, or it failed: the filter's state stands
            return
        s, P, settled = result
        st.s, st.P, st.fits = s.tolist(), P.tolist(), fit.fits
        if settled:
            st.fit = None

    def _estimate(self, landmark: LandmarkId, st: _LandmarkState | _ClockState | AutoStart) -> Estimate:
        if type(st) is AutoStart:
            return st.estimate(landmark)
        if type(st) is _ClockState:
            position, cov, info = clock_read_out(st.s, st.P, self.clock, st.t0, st.ranges, st.pseudoranges,
                                                 st.spread, self.initial_covariance, st.fit is None, st.cal)
            info = {"measurements": st.measurements, "gated": st.gated, "zero_jacobian": st.zero_jacobian, **info,
                    "clock_fits": st.fits}
        elif type(st) is _ScaledState:
            P = st.P
            position, cov = (st.s[0], st.s[1]), ((P[0][0], P[0][1]), (P[1][0], P[1][1]))
            info = {"measurements": st.measurements, "gated": st.gated, "zero_jacobian": st.zero_jacobian,
                    "range_calibration": scale_info(st.s[2], P[2][2])}
        else:
            position, cov = (st.x, st.y), ((st.p00, st.p01), (st.p01, st.p11))
            info = {"measurements": st.measurements, "gated": st.gated, "zero_jacobian": st.zero_jacobian}
        info["initialised"] = True
        cov = self.monitor.report(landmark, cov, info)
        return Estimate(position=position, covariance=cov, time=st.time, landmark=landmark, info=info)
