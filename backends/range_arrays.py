"""Known-pose ranges and pseudo-ranges to one landmark as numpy columns, and their Gauss-Newton Gaussians.

The smoothers keep the committed measurements of each landmark in growable columns
(:class:`RangeBuffer`, :class:`PseudorangeBuffer`) and linearise them in one vectorised pass without a
gtsam factor: :func:`range_gaussian` and :func:`pseudorange_gaussian` give the Hessian ``G = Jᵀ W J``, the
information vector ``g = -Jᵀ W r`` and the constant ``f = rᵀ W r`` that gtsam makes by linearising the
block factors of :mod:`backends.factors`, and the residual curvature ``M`` that Gauss-Newton leaves out
(:func:`residual_curvature`, :func:`pseudorange_curvature`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from .factors import MIN_DISTANCE, PseudorangeSpec, RangeSpec, calibration_terms, clock_q
from .graph_params import robust_weights

#: Columns a buffer allocates at least when it grows (it then doubles).
MIN_CAPACITY = 64

Spec = TypeVar("Spec")
Arrays = TypeVar("Arrays")


class _ColumnBuffer(Generic[Spec, Arrays]):
    """One landmark's committed measurements in growable columns (one row of ``_data`` a quantity):
    appending is amortised O(1) instead of a copy of every column.

    :meth:`view` writes new rows past the committed ones and returns arrays over both, leaving the
    committed rows as they were; :meth:`commit` keeps them, so a failed solve leaves nothing behind.
    A subclass says how many quantities it keeps (``ROWS``), how specs fill them (:meth:`_write`) and
    what arrays it returns (:meth:`_arrays`).
    """

    ROWS = 0

    def __init__(self) -> None:
        self._data = np.empty((self.ROWS, 0))
        self.count = 0  # committed rows

    def view(self, specs: list[Spec]) -> Arrays:
        n = self.count + len(specs)
        if n > self._data.shape[1]:
            grown = np.empty((self.ROWS, max(MIN_CAPACITY, 2 * self._data.shape[1], n)))
            grown[:, :self.count] = self._data[:, :self.count]
            self._data = grown
        if specs:
            self._write(specs, self._data[:, self.count:n])
        return self._arrays(0, n)

    def commit(self, count: int) -> None:
        self.count = count

    def append(self, specs: list[Spec]) -> Arrays:
        """Append and commit ``specs``; the appended measurements alone."""
        start = self.count
        self.commit(len(self.view(specs)))
        return self._arrays(start, self.count)

    def _write(self, specs: list[Spec], out: np.ndarray) -> None:
        """Fill the columns ``out`` (ROWS, len(specs)) from ``specs``."""
        raise NotImplementedError

    def _arrays(self, lo: int, hi: int) -> Arrays:
        """The arrays over columns ``lo:hi``."""
        raise NotImplementedError


class _SensorColumns:
    """What the column sets share: one row per measurement, with the sensor's x and y (m)."""

    x: np.ndarray
    y: np.ndarray
    ranges: np.ndarray

    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def sensors(self) -> np.ndarray:
        """Sensor positions (n, 2), m."""
        return np.column_stack([self.x, self.y])


@dataclass(frozen=True)
class RangeArrays(_SensorColumns):
    """Known-pose ranges to one landmark as columns: sensor x and y, ranges and sigmas, each (n,), m.

    ``weights`` (1 / sigma², 1/m²) and ``xy`` (the sensors as a (2, n) array) are optional precomputed
    forms, filled in by :class:`RangeBuffer`; they must agree with the other fields.
    """

    x: np.ndarray
    y: np.ndarray
    ranges: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray | None = None
    xy: np.ndarray | None = None

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """``(xy (2, n), weights (n,))``, precomputed where available."""
        xy = self.xy if self.xy is not None else np.stack([self.x, self.y])
        return xy, (self.weights if self.weights is not None else 1.0 / (self.sigmas * self.sigmas))


class RangeBuffer(_ColumnBuffer[RangeSpec, RangeArrays]):
    """One landmark's committed ranges in growable columns (x, y, range, sigma, weight), as
    :class:`_ColumnBuffer` (``view`` writes uncommitted rows past the committed ones, ``commit`` keeps them,
    ``append`` does both)."""

    ROWS = 5

    def _write(self, specs: list[RangeSpec], out: np.ndarray) -> None:
        rows = np.array([(sp.sensor[0], sp.sensor[1], sp.range, sp.sigma) for sp in specs], dtype=float).T
        out[:4] = rows
        out[4] = 1.0 / (rows[3] * rows[3])

    def _arrays(self, lo: int, hi: int) -> RangeArrays:
        d = self._data[:, lo:hi]
        return RangeArrays(d[0], d[1], d[2], d[3], weights=d[4], xy=d[:2])


def _geometry(ranges: RangeArrays, point: np.ndarray, scale: float, offset: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(unit lines of sight u (2, n), distances, 1 / distances (0 without a direction), residuals
    ``scale d + offset - z``, weights, weighted residuals) of ``ranges`` at the landmark ``point``."""
    xy, weight = ranges.stacked()
    delta = np.array([[float(point[0])], [float(point[1])]]) - xy
    square = delta * delta
    distance = np.sqrt(square[0] + square[1])
    if distance.min() > MIN_DISTANCE:
        inverse = 1.0 / distance
    else:  # 0: no direction, no Jacobian, no curvature
        inverse = np.divide(1.0, distance, out=np.zeros_like(distance), where=distance > MIN_DISTANCE)
    residual = distance - ranges.ranges if scale == 1.0 and offset == 0.0 else scale * distance + offset - ranges.ranges
    return delta * inverse, distance, inverse, residual, weight, residual * weight


def range_gaussian(ranges: RangeArrays, point: np.ndarray, calibration: str,
                   cal: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The Gauss-Newton Gaussian of known-pose Gaussian ranges to one landmark, in one vectorised pass.

    ``ranges`` to the landmark at ``point`` (m); ``cal`` the calibration vector of ``calibration`` (None
    for ``none``). Returns the Hessian ``G = J^T W J`` and information vector ``g = -J^T W r`` over
    [landmark, calibration], the constant ``f = r^T W r`` (the ``HessianFactor`` that gtsam makes by
    linearising :func:`range_block_arrays`, without building a factor) and, from the same residuals, the
    residual curvature M of :func:`residual_curvature`.
    """
    scale, offset = calibration_terms(calibration, cal) if calibration != "none" else (1.0, 0.0)
    u, distance, inverse, residual, weight, weighted_residual = _geometry(ranges, point, scale, offset)
    extra = []  # the calibration's Jacobian columns
    if calibration in ("scale", "scale_offset"):
        extra.append(distance)
    if calibration in ("offset", "scale_offset"):
        extra.append(np.ones_like(distance))
    dim = 2 + len(extra)
    hessian = np.empty((dim, dim))
    weighted_u = u * weight
    hessian[:2, :2] = (scale * scale) * (weighted_u @ u.T)
    vector = np.empty(dim)
    vector[:2] = -scale * (u @ weighted_residual)
    for i, column in enumerate(extra):
        hessian[:2, 2 + i] = hessian[2 + i, :2] = scale * (weighted_u @ column)
        for j in range(i, len(extra)):
            hessian[2 + i, 2 + j] = hessian[2 + j, 2 + i] = (weight * column) @ extra[j]
        vector[2 + i] = -(column @ weighted_residual)
    constant = float(residual @ weighted_residual)
    return hessian, vector, constant, _curvature(weighted_residual * inverse, u, scale)


def residual_curvature(ranges: RangeArrays, point: np.ndarray, scale: float, offset: float) -> np.ndarray:
    """The Hessian term Gauss-Newton leaves out, ``M = sum_i r_i / sigma_i² * d²h_i/dl²`` (2x2, 1/m²·m).

    Known-pose ``ranges`` to one landmark at ``point`` (m), predicted ``h_i = scale * |l - s_i| + offset``
    with residuals ``r_i = h_i - z_i``; ``d²h_i/dl² = scale (I - u_i u_i^T) / d_i`` across the line of
    sight ``u_i`` at distance ``d_i``.
    """
    u, _, inverse, _, _, weighted_residual = _geometry(ranges, point, scale, offset)
    return _curvature(weighted_residual * inverse, u, scale)


def _curvature(q: np.ndarray, u: np.ndarray, scale: float) -> np.ndarray:
    """``M = scale * sum_i q_i (I - u_i u_i^T)`` from ``q_i = r_i / (sigma_i² d_i)`` and the unit lines of
    sight ``u`` (2, n)."""
    (qxx, qxy), (_, qyy) = ((u * q) @ u.T).tolist()
    total = float(q.sum())
    return np.array([[scale * (total - qxx), -scale * qxy], [-scale * qxy, scale * (total - qyy)]])


@dataclass(frozen=True)
class PseudorangeArrays(_SensorColumns):
    """Known-pose pseudo-ranges to one landmark as columns, each (n,): sensor x and y (m), times since the
    landmark's t₀ (s), pseudo-ranges and sigmas (m), weights 1 / sigma² (1/m²); ``xy`` the sensors (2, n)
    and ``velocity`` their velocities ṁ (2, n) in m/s (None: 0)."""

    x: np.ndarray
    y: np.ndarray
    taus: np.ndarray
    ranges: np.ndarray
    sigmas: np.ndarray
    weights: np.ndarray
    xy: np.ndarray
    velocity: np.ndarray | None = None

    @property
    def velocities(self) -> np.ndarray:
        """Sensor velocities (n, 2), m/s."""
        return np.zeros((len(self), 2)) if self.velocity is None else self.velocity.T.copy()


class PseudorangeBuffer(_ColumnBuffer[PseudorangeSpec, PseudorangeArrays]):
    """One landmark's committed pseudo-ranges in growable columns (x, y, τ, ρ, sigma, weight, vx, vy), as
    :class:`RangeBuffer`."""

    ROWS = 8

    def _write(self, specs: list[PseudorangeSpec], out: np.ndarray) -> None:
        rows = np.array([(sp.sensor[0], sp.sensor[1], sp.tau, sp.range, sp.sigma, sp.velocity[0], sp.velocity[1])
                         for sp in specs], dtype=float).T
        out[:5] = rows[:5]
        out[5] = 1.0 / (rows[4] * rows[4])
        out[6:] = rows[5:]

    def _arrays(self, lo: int, hi: int) -> PseudorangeArrays:
        d = self._data[:, lo:hi]
        return PseudorangeArrays(d[0], d[1], d[2], d[3], d[4], d[5], d[:2], d[6:8])


def _pseudorange_geometry(arrays: PseudorangeArrays, point: Any, clock: np.ndarray, height_q: float | None,
                          latency: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(``u = (l - s) / D`` (2, n), 1 / D (0 below 1e-9 m), residuals ``D + b + β τ - ρ``, weighted
    residuals) of ``arrays`` at the landmark ``point`` and ``clock``; with ``latency`` the sensors are
    ``s - δ ṁ``."""
    delta = np.array([[float(point[0])], [float(point[1])]]) - arrays.xy
    if latency and arrays.velocity is not None:
        delta = delta + float(clock[-2]) * arrays.velocity
    square = delta * delta
    distance = np.sqrt(np.maximum(square[0] + square[1] + clock_q(clock, height_q), 1e-18))
    if distance.min() > MIN_DISTANCE:
        inverse = 1.0 / distance
    else:
        inverse = np.divide(1.0, distance, out=np.zeros_like(distance), where=distance > MIN_DISTANCE)
    residual = distance + float(clock[0]) + float(clock[-1]) * arrays.taus - arrays.ranges
    return delta * inverse, inverse, residual, residual * arrays.weights


def pseudorange_gaussian(arrays: PseudorangeArrays, point: Any, clock: np.ndarray, height_q: float | None,
                         robust: str = "none", robust_param: float | None = None, latency: bool = False
                         ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """The Gauss-Newton Gaussian of known-pose pseudo-ranges to one landmark, in one numpy pass.

    Over ``[l (2), clock]`` (clock ``[b, q, β]``, or ``[b, β]`` with ``height_q`` fixed; with ``latency``
    ``[b, q, δ, β]`` or ``[b, δ, β]``, δ's Jacobian ``uᵀ ṁ``): the Hessian
    ``G = Jᵀ W J``, the information vector ``g = -Jᵀ W r``, the constant ``f = rᵀ W r`` (what gtsam makes by
    linearising :func:`pseudorange_block_arrays`) and the landmark's residual curvature
    ``M = sum_i r_i / sigma_i² (I - u_i u_iᵀ) / D_i`` (2x2, ``u_i = (l - s_i) / D_i``, with ``latency``
    ``(l - s_i + δ ṁ_i) / D_i``; the model is linear in b and β, so they have none). With a ``robust`` model
    each row's weight 1 / sigma² is multiplied by its m-estimator weight at the current residual
    (:func:`robust_weights`), as gtsam linearises the robust single factors.
    """
    u, inverse, residual, weighted = _pseudorange_geometry(arrays, point, clock, height_q, latency)
    weights = arrays.weights
    factors = robust_weights(robust, robust_param, residual / arrays.sigmas)
    if factors is not None:
        weights = weights * factors
        weighted = weighted * factors
    n = len(residual)
    columns = [u, np.ones((1, n))]
    if height_q is None:
        columns.append(0.5 * inverse[None, :])
    if latency:
        columns.append(np.zeros((1, n)) if arrays.velocity is None
                       else np.sum(u * arrays.velocity, axis=0, keepdims=True))
    columns.append(arrays.taus[None, :])
    jacobian = np.vstack(columns)  # (dim, n)
    hessian = (jacobian * weights) @ jacobian.T
    vector = -(jacobian @ weighted)
    return hessian, vector, float(residual @ weighted), _curvature(weighted * inverse, u, 1.0)


def pseudorange_curvature(arrays: PseudorangeArrays, point: Any, clock: np.ndarray, height_q: float | None,
                          robust: str = "none", robust_param: float | None = None,
                          latency: bool = False) -> np.ndarray:
    """The landmark's residual curvature M of :func:`pseudorange_gaussian` alone (2x2)."""
    u, inverse, residual, weighted = _pseudorange_geometry(arrays, point, clock, height_q, latency)
    factors = robust_weights(robust, robust_param, residual / arrays.sigmas)
    if factors is not None:
        weighted = weighted * factors
    return _curvature(weighted * inverse, u, 1.0)

