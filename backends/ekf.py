"""The paper's extended Kalman filter for static range-only landmarks (Sec. III-C, eqs. 6-10).

State per landmark: its position ``s = (x, y)`` (m) and covariance ``P`` (m²). Every measurement is a
range ``z`` (m) from the sensor at ``m_k = R(theta) p_M + p`` (eq. 2) with standard deviation ``sigma``.

The 2-D algebra is written out in plain floats: numpy's per-call overhead on 2x2 arrays costs more
than the arithmetic itself, and the per-update budget is a few microseconds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mono_ssl.config import Param, non_negative
from mono_ssl.errors import MeasurementError, UnknownLandmarkError
from mono_ssl.types import Estimate, LandmarkId, RangeMeasurement

from .base import Backend

#: Below this sensor-to-estimate distance (m) the Jacobian of eq. 10 has no direction; the correction
#: is skipped (and counted) instead of dividing by zero.
MIN_JACOBIAN_DISTANCE = 1e-9


def _is_spd_2x2(m: Any) -> bool:
    """True for a finite, symmetric, positive definite 2x2 matrix (tuple of tuples)."""
    (a, b), (c, d) = m
    if not all(math.isfinite(v) for v in (a, b, c, d)):
        return False
    symmetric = abs(b - c) <= 1e-9 * max(abs(a), abs(d), 1e-300)
    return symmetric and a > 0.0 and a * d - b * c > 0.0


def _is_probability(p: float) -> bool:
    return 0.0 < p < 1.0


#: Parameters shared by the Kalman-type backends (ekf, ukf); the defaults are the paper's (Sec. IV-A:
#: "initialized with the sound source at (1,1) and the covariance matrix as the identity matrix").
FILTER_PARAMS: dict[str, Param] = {
    "initial_position": Param((1.0, 1.0), "vector", "prior mean (x, y) of a new landmark, m", length=2),
    "initial_covariance": Param(((1.0, 0.0), (0.0, 1.0)), "matrix", "prior covariance of a new landmark, m²",
                                length=2, check=_is_spd_2x2,
                                check_doc="a finite symmetric positive definite 2x2 matrix"),
    "process_noise": Param(0.0, "float", "random-walk rate added to P per second between a landmark's "
                           "measurements, m²/s (0: static source, eq. 6)", check=non_negative, check_doc=">= 0"),
    "gate": Param(None, "float", "chi-square probability of a causal innovation gate, e.g. 0.997 "
                  "(null: off, as in the paper)", nullable=True, check=_is_probability,
                  check_doc="a probability strictly between 0 and 1, or null"),
}


def gate_threshold(gate: float | None) -> float:
    """The squared-Mahalanobis bound of a 1-dof chi-square gate at probability ``gate`` (inf when off)."""
    if gate is None:
        return math.inf
    from scipy.stats import chi2  # only when a gate is configured: scipy.stats is slow to import

    return float(chi2.ppf(gate, df=1))


def unknown_landmark(landmark: Any, known: list[LandmarkId]) -> UnknownLandmarkError:
    """The error for ``estimate()`` of a landmark that was never measured."""
    seen = ", ".join(repr(k) for k in known) or "(none yet)"
    return UnknownLandmarkError(f"unknown landmark {landmark!r}; landmarks seen so far: {seen}")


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
    """

    type_name = "ekf"
    params = FILTER_PARAMS

    def __init__(self, initial_position: tuple[float, float] = (1.0, 1.0),
                 initial_covariance: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.0), (0.0, 1.0)),
                 process_noise: float = 0.0, gate: float | None = None) -> None:
        super().__init__()
        self.initial_position = (float(initial_position[0]), float(initial_position[1]))
        self.initial_covariance = tuple(tuple(float(v) for v in row) for row in initial_covariance)
        self.process_noise = float(process_noise)
        self.gate = gate
        self._gate_threshold = gate_threshold(gate)
        self._states: dict[LandmarkId, _LandmarkState] = {}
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
        """Position (2,) of the landmark updated last (the prior mean before any update), m."""
        st = self._last
        return np.array(self.initial_position if st is None else (st.x, st.y))

    @property
    def P(self) -> np.ndarray:
        """Covariance (2, 2) of the landmark updated last (the prior before any update), m²."""
        st = self._last
        if st is None:
            return np.array(self.initial_covariance)
        return np.array(((st.p00, st.p01), (st.p01, st.p11)))

    # -- Backend interface ----------------------------------------------------------------------
    def _update(self, measurement: RangeMeasurement) -> Estimate:
        m = measurement
        st = self._states.get(m.landmark)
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

    def _estimate(self, landmark: LandmarkId, st: _LandmarkState) -> Estimate:
        return Estimate(position=(st.x, st.y), covariance=((st.p00, st.p01), (st.p01, st.p11)), time=st.time,
                        landmark=landmark,
                        info={"measurements": st.measurements, "gated": st.gated,
                              "zero_jacobian": st.zero_jacobian})

    def estimate(self, landmark: LandmarkId = 0) -> Estimate:
        """The current position (m) and covariance (m²) of ``landmark``; UnknownLandmarkError if never measured."""
        st = self._states.get(landmark)
        if st is None:
            raise unknown_landmark(landmark, self.landmarks())
        return self._estimate(landmark, st)

    def landmarks(self) -> list[LandmarkId]:
        """Landmark ids in order of first measurement."""
        return list(self._states)
