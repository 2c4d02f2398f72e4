"""Shared factor-graph construction for the gtsam range-only smoothers (``isam2`` and ``batch``).

One graph, two solvers. Variables (keys from gtsam symbol shorthands):

- ``L(j)``: landmark ``j`` as a ``Point2`` (x, y) in metres; landmark ids (int or str) map to indices ``j``
  in order of first appearance.
- ``C(0)``: the range calibration, a ``Vector`` holding ``[scale]``, ``[offset]`` (m) or ``[scale, offset]``,
  shared by all measurements (``measured = scale * true + offset + noise``).
- ``X(i)``: robot poses ``Pose2`` in range-only SLAM (``poses: odometry``), linked by odometry factors.
- ``A(0)``: with known poses and no calibration, one anchor ``Pose2`` pinned at the identity by a tight
  prior. Every range factor is then gtsam's C++ ``RangeFactorWithTransform2D(A(0), L(j))`` whose
  ``body_T_sensor`` is the known sensor position: about 15x cheaper to linearise than a Python
  ``CustomFactor`` on the landmark alone, and the pinned anchor changes a landmark's covariance by
  less than 1e-10 m².

Each measurement adds a range factor from the sensor (the robot pose composed with the sensor offset,
paper eq. 2) to the landmark, with a Gaussian noise model of the measurement's sigma, optionally wrapped
in ``gtsam.noiseModel.Robust`` (Huber, Cauchy or Tukey). With calibration the factor is a
``CustomFactor`` with analytic Jacobians. With known poses and Gaussian noise the solvers merge committed
single range factors into blocks of ``BLOCK_SIZE`` (one vectorised ``CustomFactor`` each, exactly the
same cost function): relinearising then costs one Python call per block rather than one per measurement.
``isam2`` merges only calibrated factors (its uncalibrated singles are C++ and it summarises them
anyway); ``batch`` merges both, into one block per landmark (rebuilt every ``BLOCK_SIZE`` new ranges), and
without calibration or robust noise solves them in numpy instead (:func:`backends.batch.solve_ranges`).
Both keep the ranges themselves in growable columns (:class:`RangeBuffer`) for their numpy passes.

Initialisation: a landmark's measurements are held back until linear least-squares multilateration
(:func:`mono_ssl.geometry.multilaterate`) over their sensor positions succeeds (``result.ok``); the
landmark variable then starts at that position and all its held-back factors enter the graph together
with its prior (``initial_position``, ``initial_covariance``; ``prior: true``). Until then the estimate
is the prior itself. Nothing is random.

Pose attachment (``poses: odometry``): the first event (measurement or :meth:`add_odometry`) creates
``X(0)`` at ``initial_pose`` (or, when that is null, the first measurement's ``robot_pose``), with a prior
of ``pose_prior_sigmas``. ``add_odometry(time, delta, sigmas)`` adds the next pose at ``time``. A
measurement is attached to the LATEST pose variable at or before its time (no interpolation), so feed
odometry at the measurement rate; its ``robot_pose`` is then only used as the guess for multilateration.

Failures: if a solver step raises (gtsam's ``IndeterminantLinearSystemException`` surfaces as
``RuntimeError``), the solver state is restored, the new factors stay pending and are retried on the
next update, a warning is issued, and the estimates report ``info["status"] == "indeterminate"``.
"""

from __future__ import annotations

import math
import warnings
from abc import abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, C, L, X

from mono_ssl.config import Param, parse_params, positive, where
from mono_ssl.errors import ConfigError, MeasurementError, UnknownLandmarkError
from mono_ssl.geometry import multilaterate
from mono_ssl.types import Estimate, LandmarkId, RangeMeasurement, finite_float

from .base import Backend

POSE_MODES = ("known", "odometry")
ROBUST_MODES = ("none", "huber", "cauchy", "tukey")
CALIBRATION_MODES = ("none", "offset", "scale", "scale_offset")

#: The usual 95 %-efficiency tuning constants (in sigmas) used when ``robust_param`` is null.
DEFAULT_ROBUST_PARAM = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}

#: Standard deviation of the anchor's prior (m and rad): tight enough to be a constant, loose enough
#: for Cholesky to stay well conditioned.
ANCHOR_SIGMA = 1e-6

_MIN_DISTANCE = 1e-9  # m; below this a range's direction is undefined and its Jacobian is set to zero


def _spd_2x2(value: Any) -> bool:
    m = np.asarray(value, dtype=float)
    return bool(np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0))


def _positive_triple(value: Any) -> bool:
    return all(v > 0 for v in value)


def _optional_positive(value: Any) -> bool:
    return value is None or value > 0


#: Parameters shared by ``isam2`` and ``batch``.
GRAPH_PARAMS: dict[str, Param] = {
    "poses": Param("known", "str", "known: robot poses are constants (the paper); odometry: range-only SLAM "
                   "with pose variables linked by add_odometry()", choices=POSE_MODES),
    "initial_position": Param((1.0, 1.0), "vector", "landmark prior mean (x, y), m; also the estimate "
                              "before multilateration succeeds", length=2),
    "initial_covariance": Param(((1.0, 0.0), (0.0, 1.0)), "matrix", "landmark prior covariance, m²",
                                length=2, check=_spd_2x2, check_doc="symmetric positive definite"),
    "prior": Param(True, "bool", "add the landmark prior as a factor (keeps the system determinate)"),
    "robust": Param("none", "str", "robust noise model of the range factors (tukey ignores large residuals "
                    "outright, so it needs a good first guess)", choices=ROBUST_MODES),
    "robust_param": Param(None, "float", "m-estimator threshold k in sigmas; null: 1.345 (huber), "
                          "2.3849 (cauchy), 4.6851 (tukey)", nullable=True, check=_optional_positive,
                          check_doc="> 0"),
    "calibration": Param("none", "str", "unknown range scale and/or offset shared by all measurements",
                         choices=CALIBRATION_MODES),
    "scale_prior_sigma": Param(0.2, "float", "sigma of the scale prior around 1; null: no prior",
                               nullable=True, check=_optional_positive, check_doc="> 0"),
    "offset_prior_sigma": Param(1.0, "float", "sigma of the offset prior around 0, m; null: no prior",
                                nullable=True, check=_optional_positive, check_doc="> 0"),
    "initial_pose": Param(None, "vector", "odometry mode: the start pose (x, y, theta), m and rad; null: the "
                          "first measurement's robot_pose, or (0, 0, 0) if odometry comes first",
                          length=3, nullable=True),
    "pose_prior_sigmas": Param((1e-3, 1e-3, 1e-3), "vector", "odometry mode: sigmas of the start-pose prior "
                               "(m, m, rad)", length=3, check=_positive_triple, check_doc="three numbers > 0"),
    "min_spread": Param(0.05, "float", "multilateration: smallest principal spread of the sensor positions "
                        "before a landmark is initialised, m", check=positive, check_doc="> 0"),
    "max_condition": Param(1e4, "float", "multilateration: largest condition number accepted",
                           check=positive, check_doc="> 0"),
}


def robust_noise(sigma: float, robust: str = "none", robust_param: float | None = None) -> gtsam.noiseModel.Base:
    """A 1-D noise model of standard deviation ``sigma`` (m), wrapped in an m-estimator unless ``none``."""
    base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    if robust == "none":
        return base
    k = DEFAULT_ROBUST_PARAM[robust] if robust_param is None else float(robust_param)
    estimator = {
        "huber": gtsam.noiseModel.mEstimator.Huber,
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        "tukey": gtsam.noiseModel.mEstimator.Tukey,
    }[robust].Create(k)
    return gtsam.noiseModel.Robust.Create(estimator, base)


def _calibration_terms(mode: str, cal: np.ndarray) -> tuple[float, float]:
    """(scale, offset) from the calibration vector of ``mode``."""
    if mode == "scale":
        return float(cal[0]), 0.0
    if mode == "offset":
        return 1.0, float(cal[0])
    return float(cal[0]), float(cal[1])


def _calibration_jacobian(mode: str, distance: float) -> np.ndarray:
    """d(predicted range)/d(calibration vector), shape (1, dim)."""
    if mode == "scale":
        return np.array([[distance]])
    if mode == "offset":
        return np.array([[1.0]])
    return np.array([[distance, 1.0]])


def calibrated_range_factor(landmark_key: int, calibration_key: int, calibration: str, sensor: np.ndarray,
                            measured: float, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Known sensor position ``sensor`` (x, y): error ``scale * ||l - sensor|| + offset - measured`` (m).

    ``calibration`` is ``scale``, ``offset`` or ``scale_offset`` (the layout of the ``C`` vector).
    """
    mx, my = float(sensor[0]), float(sensor[1])
    measured = float(measured)
    hypot = math.hypot

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        lx, ly = values.atPoint2(landmark_key)
        scale, offset = _calibration_terms(calibration, values.atVector(calibration_key))
        dx, dy = lx - mx, ly - my
        d = hypot(dx, dy)
        if jacobians is not None:
            k = scale / d if d > _MIN_DISTANCE else 0.0
            jacobians[0] = np.array([[k * dx, k * dy]])
            jacobians[1] = _calibration_jacobian(calibration, d)
        return np.array([scale * d + offset - measured])

    return gtsam.CustomFactor(noise, [landmark_key, calibration_key], error)


def calibrated_pose_range_factor(pose_key: int, landmark_key: int, calibration_key: int, calibration: str,
                                 sensor_offset: tuple[float, float], measured: float,
                                 noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Range from the sensor on pose ``X`` (offset p in the robot frame) to ``L``, with calibration.

    Sensor m = t + R(theta) p (paper eq. 2); with u the unit vector from m to l, the Jacobian of the
    distance is -u^T [R(theta), R(theta) J p] in Pose2's tangent (body dx, dy, dtheta), J = [[0,-1],[1,0]],
    and u^T for the landmark; the error is ``scale * distance + offset - measured``.
    """
    px, py = float(sensor_offset[0]), float(sensor_offset[1])
    measured = float(measured)
    hypot, cos, sin = math.hypot, math.cos, math.sin

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        pose = values.atPose2(pose_key)
        x, y, theta = pose.x(), pose.y(), pose.theta()
        lx, ly = values.atPoint2(landmark_key)
        scale, offset = _calibration_terms(calibration, values.atVector(calibration_key))
        c, s = cos(theta), sin(theta)
        dx = lx - (x + c * px - s * py)
        dy = ly - (y + s * px + c * py)
        d = hypot(dx, dy)
        if jacobians is not None:
            k = scale / d if d > _MIN_DISTANCE else 0.0
            ux, uy = k * dx, k * dy  # scale * u
            bx, by = c * ux + s * uy, -s * ux + c * uy  # scale * R^T u, in the robot frame
            jacobians[0] = np.array([[-bx, -by, bx * py - by * px]])
            jacobians[1] = np.array([[ux, uy]])
            jacobians[2] = _calibration_jacobian(calibration, d)
        return np.array([scale * d + offset - measured])

    return gtsam.CustomFactor(noise, [pose_key, landmark_key, calibration_key], error)


#: Known poses and Gaussian noise: committed single range factors are merged into
#: blocks of this many (one vectorised CustomFactor each), so relinearising costs one Python call per
#: block rather than per measurement.
BLOCK_SIZE = 25


class RangeSpec(NamedTuple):
    """What a known-pose range factor needs, kept so that singles can be merged into blocks and ranges
    re-folded (a NamedTuple: one is made per measurement, in a third of a frozen dataclass's time)."""

    landmark_key: int
    sensor: tuple[float, float]  # m, global frame
    range: float  # m
    sigma: float  # m


def range_block(calibration_key: int | None, calibration: str, specs: list[RangeSpec]) -> gtsam.CustomFactor:
    """Many known-pose ranges to one landmark as ONE factor (vectorised error and Jacobians).

    ``calibration`` ``none`` (keys ``[L]``, ``calibration_key`` unused) or a calibration mode (keys
    ``[L, C]``). Exactly the sum of the single factors with Gaussian noise (a diagonal model of their
    sigmas); not for robust models, whose m-estimator would act on the whole block's norm.
    """
    landmark_key = specs[0].landmark_key
    if any(sp.landmark_key != landmark_key for sp in specs):
        raise ValueError("a range block must hold ranges to one landmark")
    return range_block_arrays(landmark_key, calibration_key, calibration, np.array([sp.sensor for sp in specs]),
                              np.array([sp.range for sp in specs]), np.array([sp.sigma for sp in specs]))


def range_block_arrays(landmark_key: int, calibration_key: int | None, calibration: str, sensors: np.ndarray,
                       measured: np.ndarray, sigmas: np.ndarray) -> gtsam.CustomFactor:
    """:func:`range_block` from arrays: sensor positions (n, 2), measured ranges (n,) and sigmas (n,), m.

    Each row keeps its own sigma (a diagonal noise model), so ranges of different sigmas share a block.
    """
    sensors = np.array(sensors, dtype=float).reshape(-1, 2)
    measured = np.array(measured, dtype=float).reshape(-1)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas, dtype=float).reshape(-1))
    ones = np.ones((len(measured), 1))
    calibrated = calibration != "none"

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        scale, offset = (_calibration_terms(calibration, values.atVector(calibration_key)) if calibrated
                         else (1.0, 0.0))
        delta = np.asarray(values.atPoint2(landmark_key)) - sensors
        d = np.hypot(delta[:, 0], delta[:, 1])
        if jacobians is not None:
            safe = np.where(d > _MIN_DISTANCE, d, np.inf)  # zero Jacobian where the direction is undefined
            jacobians[0] = scale * delta / safe[:, None]
            if calibration == "scale":
                jacobians[1] = d[:, None]
            elif calibration == "offset":
                jacobians[1] = ones
            elif calibrated:
                jacobians[1] = np.column_stack([d, ones[:, 0]])
        return scale * d + offset - measured

    keys = [landmark_key, calibration_key] if calibrated else [landmark_key]
    return gtsam.CustomFactor(noise, keys, error)


@dataclass(frozen=True)
class RangeArrays:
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

    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def sensors(self) -> np.ndarray:
        """Sensor positions (n, 2), m."""
        return np.column_stack([self.x, self.y])

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """``(xy (2, n), weights (n,))``, precomputed where available."""
        xy = self.xy if self.xy is not None else np.stack([self.x, self.y])
        return xy, (self.weights if self.weights is not None else 1.0 / (self.sigmas * self.sigmas))


class RangeBuffer:
    """One landmark's committed ranges in growable columns (x, y, range, sigma, weight): appending is
    amortised O(1) instead of a copy of every column.

    :meth:`view` writes new rows past the committed ones and returns arrays over both, leaving the
    committed rows as they were; :meth:`commit` keeps them, so a failed solve leaves nothing behind.
    """

    def __init__(self) -> None:
        self._data = np.empty((5, 0))
        self.count = 0  # committed rows

    def view(self, specs: list[RangeSpec]) -> RangeArrays:
        n = self.count + len(specs)
        if n > self._data.shape[1]:
            grown = np.empty((5, max(64, 2 * self._data.shape[1], n)))
            grown[:, :self.count] = self._data[:, :self.count]
            self._data = grown
        if specs:
            rows = np.array([(sp.sensor[0], sp.sensor[1], sp.range, sp.sigma) for sp in specs], dtype=float).T
            self._data[:4, self.count:n] = rows
            self._data[4, self.count:n] = 1.0 / (rows[3] * rows[3])
        return self._arrays(0, n)

    def commit(self, count: int) -> None:
        self.count = count

    def append(self, specs: list[RangeSpec]) -> RangeArrays:
        """Append and commit ``specs``; the appended ranges alone."""
        start = self.count
        self.commit(len(self.view(specs)))
        return self._arrays(start, self.count)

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
    if distance.min() > _MIN_DISTANCE:
        inverse = 1.0 / distance
    else:  # 0: no direction, no Jacobian, no curvature
        inverse = np.divide(1.0, distance, out=np.zeros_like(distance), where=distance > _MIN_DISTANCE)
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
    scale, offset = _calibration_terms(calibration, cal) if calibration != "none" else (1.0, 0.0)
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


@dataclass
class LandmarkState:
    """Book-keeping of one landmark: its index ``j`` (key ``L(j)``) and held-back measurements."""

    landmark: LandmarkId
    index: int
    waiting: list[tuple[RangeMeasurement, Any, RangeSpec | None]] = field(default_factory=list)
    in_graph: bool = False       # L(j) is a variable of the solver
    pending: bool = False        # L(j) and its factors are queued for the next commit
    count: int = 0               # measurements received
    last_time: float = 0.0       # s
    attempts: int = 0            # multilateration attempts so far

    @property
    def key(self) -> int:
        return L(self.index)


class FactorGraphBackend(Backend):
    """Common bookkeeping of the gtsam smoothers; subclasses provide the solver.

    A subclass implements :meth:`_commit` (add new factors, their block specs and new values to its
    solver; raise ``RuntimeError`` with the solver state unchanged on failure) and the read-outs
    :meth:`_point`, :meth:`_vector`, :meth:`_pose` and :meth:`_marginal_covariance`.
    """

    params = GRAPH_PARAMS

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Any:
        parsed = parse_params(cls.params, config, owner=f"type {cls.type_name!r}")
        _check_robust(parsed, cls.type_name, where(config, "robust_param"))
        return cls(**parsed)

    def __init__(self, **config: Any) -> None:
        super().__init__()
        self.config: dict[str, Any] = dict(config)
        _check_robust(config, self.type_name, "<config>")
        self.poses_mode: str = config["poses"]
        self.calibration: str = config["calibration"]
        self.robust: str = config["robust"]
        self.robust_param: float | None = config["robust_param"]
        self.prior: bool = config["prior"]
        self.initial_position = np.array(config["initial_position"], dtype=float)
        self.initial_covariance = np.array(config["initial_covariance"], dtype=float)
        self._landmarks: dict[LandmarkId, LandmarkState] = {}
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_specs: list[RangeSpec | None] = []  # one per queued factor: its spec if it may be merged
        self._new_values = gtsam.Values()
        self._noise_cache: dict[float, gtsam.noiseModel.Base] = {}
        self._prior_noise = gtsam.noiseModel.Gaussian.Covariance(self.initial_covariance)
        self._anchor_key: int | None = None
        self._calibration_key: int | None = None
        self._calibration_in_graph = False
        self._pose_times: list[float] = []  # s, of X(0), X(1), ...
        self._pose_guess: list[np.ndarray] = []  # dead-reckoned (x, y, theta) of each pose
        self._poses_in_graph = 0
        self._range_sum, self._range_count = 0.0, 0  # m, for the mean measured range
        self.failure: str | None = None  # message of the last failed solver step, None after a success
        self.failures = 0

    # ------------------------------------------------------------------ solver interface
    @abstractmethod
    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | None],
                values: gtsam.Values) -> None:
        """Add ``factors`` (``specs[i]`` is factor i's RangeSpec when it may be merged into a block, else
        None) and new ``values`` to the solver; RuntimeError (state unchanged) on failure."""

    @abstractmethod
    def _point(self, key: int) -> np.ndarray:
        """Current estimate of a Point2 variable, (2,) in metres."""

    @abstractmethod
    def _vector(self, key: int) -> np.ndarray:
        """Current estimate of a Vector variable."""

    @abstractmethod
    def _pose(self, key: int) -> np.ndarray:
        """Current estimate of a Pose2 variable as (x, y, theta)."""

    @abstractmethod
    def _marginal_covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of one variable (in its tangent space)."""

    # ------------------------------------------------------------------ public API
    def landmarks(self) -> list[LandmarkId]:
        """The landmark ids seen so far, in order of first appearance."""
        return list(self._landmarks)

    def add(self, measurement: RangeMeasurement) -> None:
        """Queue a measurement without solving; the next :meth:`update` or :meth:`estimate` solves.

        Same checks as :meth:`update`; use it to load many measurements into ``batch`` cheaply.
        """
        self._check(measurement)
        self._ingest(measurement)
        self._last_time = measurement.time

    def _update(self, measurement: RangeMeasurement) -> Estimate:
        self._ingest(measurement)
        self._flush()
        return self._estimate(self._landmarks[measurement.landmark])

    def estimate(self, landmark: LandmarkId = 0) -> Estimate:
        """The current estimate of ``landmark`` (solving first if needed); UnknownLandmarkError if unseen."""
        state = self._landmarks.get(landmark)
        if state is None:
            known = ", ".join(repr(k) for k in self._landmarks) or "none yet"
            raise UnknownLandmarkError(f"unknown landmark {landmark!r}; known landmarks: {known}")
        self._flush()
        return self._estimate(state)

    def add_odometry(self, time: float, delta_pose: Any, sigmas: Any) -> None:
        """Range-only SLAM: the robot moved by ``delta_pose`` (dx, dy, dtheta in the frame of the latest pose;
        m, m, rad) between the latest pose variable and ``time`` (s), with standard deviations ``sigmas``.

        Adds pose ``X(i+1)`` (initial value: the latest estimate composed with the delta) and a
        ``BetweenFactorPose2``. Needs ``poses: odometry``. Solved with the next update or estimate.
        Measurements added afterwards attach to this pose, so add the odometry up to a measurement's
        time before the measurement.
        """
        if self.poses_mode != "odometry":
            raise MeasurementError(f"add_odometry needs poses: odometry; this {self.type_name} backend has "
                                   f"poses: {self.poses_mode!r}")
        t = finite_float("time", time)
        delta = _finite_vector("delta_pose", delta_pose, 3)
        sig = _finite_vector("sigmas", sigmas, 3)
        if np.any(sig <= 0):
            raise MeasurementError(f"sigmas must be > 0 (m, m, rad), got {tuple(sig)!r}")
        if t < self._last_time:
            raise MeasurementError(f"time went backwards: odometry at t={t:.6f} s after t={self._last_time:.6f} "
                                   f"s; the state is unchanged")
        if not self._pose_times:
            self._start_pose(t, None)
        k = len(self._pose_times) - 1
        base = self._pose(X(k)) if k < self._poses_in_graph else self._pose_guess[k]
        new = gtsam.Pose2(*base).compose(gtsam.Pose2(*delta))
        self._new_values.insert(X(k + 1), new)
        self._queue(gtsam.BetweenFactorPose2(X(k), X(k + 1), gtsam.Pose2(*delta),
                                             gtsam.noiseModel.Diagonal.Sigmas(sig)))
        self._pose_times.append(t)
        self._pose_guess.append(np.array([new.x(), new.y(), new.theta()]))
        self._last_time = t

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Odometry mode: the pose times (N,) in s and the smoothed poses (N, 3) (x, y, theta)."""
        self._flush()
        poses = [self._pose(X(i)) if i < self._poses_in_graph else self._pose_guess[i]
                 for i in range(len(self._pose_times))]
        return np.array(self._pose_times), np.array(poses).reshape(-1, 3)

    def calibration_estimate(self) -> dict[str, float] | None:
        """The calibration ``{"scale", "scale_sigma", "offset", "offset_sigma"}`` (offset in m), or None."""
        if self.calibration == "none":
            return None
        self._flush()
        return self._calibration_info()

    # ------------------------------------------------------------------ graph construction
    def _noise(self, sigma: float) -> gtsam.noiseModel.Base:
        model = self._noise_cache.get(sigma)
        if model is None:
            if len(self._noise_cache) > 4096:  # sigmas vary continuously with some front-ends
                self._noise_cache.clear()
            model = self._noise_cache[sigma] = robust_noise(sigma, self.robust, self.robust_param)
        return model

    def _start_pose(self, time: float, measurement: RangeMeasurement | None) -> None:
        if self.config["initial_pose"] is not None:
            pose = np.array(self.config["initial_pose"], dtype=float)
        elif measurement is not None:
            pose = np.array(measurement.robot_pose, dtype=float)
        else:
            pose = np.zeros(3)
        self._new_values.insert(X(0), gtsam.Pose2(*pose))
        self._queue(gtsam.PriorFactorPose2(
            X(0), gtsam.Pose2(*pose), gtsam.noiseModel.Diagonal.Sigmas(np.array(self.config["pose_prior_sigmas"]))))
        self._pose_times.append(time)
        self._pose_guess.append(pose)

    def _queue(self, factor: gtsam.NonlinearFactor, spec: RangeSpec | None = None) -> None:
        self._new_factors.add(factor)
        self._new_specs.append(spec)

    def _range_factor(self, m: RangeMeasurement, landmark_key: int) -> tuple[gtsam.NonlinearFactor, RangeSpec | None]:
        """The range factor of ``m`` and, when it may later be merged into a block, its RangeSpec."""
        noise = self._noise(m.sigma)
        if self.poses_mode == "odometry":
            if not self._pose_times:
                self._start_pose(m.time, m)
            pose_key = X(len(self._pose_times) - 1)  # the latest pose at or before m.time
            if self.calibration == "none":
                return gtsam.RangeFactorWithTransform2D(pose_key, landmark_key, m.range, noise,
                                                        gtsam.Pose2(*m.sensor_offset, 0.0)), None
            return calibrated_pose_range_factor(pose_key, landmark_key, self._ensure_calibration(),
                                                self.calibration, m.sensor_offset, m.range, noise), None
        sensor = m.sensor_xy
        spec = RangeSpec(landmark_key, sensor, m.range, m.sigma) if self.robust == "none" else None
        if self.calibration == "none":
            return gtsam.RangeFactorWithTransform2D(self._ensure_anchor(), landmark_key, m.range, noise,
                                                    gtsam.Pose2(sensor[0], sensor[1], 0.0)), spec
        return calibrated_range_factor(landmark_key, self._ensure_calibration(), self.calibration, sensor,
                                       m.range, noise), spec

    def _ensure_anchor(self) -> int:
        if self._anchor_key is None:
            self._anchor_key = A(0)
            self._new_values.insert(A(0), gtsam.Pose2())
            self._queue(gtsam.PriorFactorPose2(A(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, ANCHOR_SIGMA)))
        return self._anchor_key

    def _ensure_calibration(self) -> int:
        # The key is fixed; the variable and its priors enter the graph with the first landmark (_try_initialise).
        if self._calibration_key is None:
            self._calibration_key = C(0)
        return self._calibration_key

    def _calibration_initial(self) -> tuple[np.ndarray, list[tuple[float, float | None]]]:
        """Initial calibration vector and the (mean, sigma) of each component's prior."""
        scale = (1.0, self.config["scale_prior_sigma"])
        offset = (0.0, self.config["offset_prior_sigma"])
        parts = {"scale": [scale], "offset": [offset], "scale_offset": [scale, offset]}[self.calibration]
        return np.array([p[0] for p in parts]), parts

    def _ingest(self, m: RangeMeasurement) -> None:
        state = self._landmarks.get(m.landmark)
        if state is None:
            state = self._landmarks[m.landmark] = LandmarkState(m.landmark, len(self._landmarks))
        factor, spec = self._range_factor(m, state.key)
        state.count += 1
        state.last_time = m.time
        self._range_sum += m.range
        self._range_count += 1
        if state.in_graph or state.pending:
            self._queue(factor, spec)
        else:
            state.waiting.append((m, factor, spec))
            self._try_initialise(state)

    def _try_initialise(self, state: LandmarkState) -> None:
        n = len(state.waiting)
        # Multilateration is O(n); past 64 held-back measurements retry only at every ~3 % growth.
        if n < 3 or (n > 64 and n % max(1, n // 32) != 0):
            return
        state.attempts += 1
        rows = np.array([(*w[0].sensor_xy, w[0].range, w[0].sigma) for w in state.waiting])
        sensors, ranges, weights = rows[:, :2], rows[:, 2], 1.0 / rows[:, 3] ** 2
        result = multilaterate(sensors, ranges, weights, min_spread=self.config["min_spread"],
                               max_condition=self.config["max_condition"])
        if not result.ok:
            return
        self._new_values.insert(state.key, np.asarray(result.position, dtype=float))
        if self.prior:
            self._queue(gtsam.PriorFactorPoint2(state.key, self.initial_position, self._prior_noise))
        if self.calibration != "none" and not self._calibration_in_graph:
            initial, priors = self._calibration_initial()
            self._new_values.insert(self._ensure_calibration(), initial)
            for i, (mean, sigma) in enumerate(priors):
                if sigma is not None:
                    self._queue(_component_prior(self._calibration_key, len(priors), i, mean, sigma))
            self._calibration_in_graph = True
        for _, factor, spec in state.waiting:
            self._queue(factor, spec)
        state.waiting = []
        state.pending = True

    def _flush(self) -> None:
        """Commit the queued factors and values to the solver, or keep them queued if it fails."""
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        try:
            self._commit(self._new_factors, self._new_specs, self._new_values)
        except RuntimeError as exc:
            self.failures += 1
            self.failure = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ''}"
            warnings.warn(f"{self.type_name}: solver step failed ({self.failure}); the new factors are kept "
                          f"and retried with the next measurement, earlier estimates stand", RuntimeWarning,
                          stacklevel=3)
            return
        self.failure = None
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_specs = []
        self._new_values = gtsam.Values()
        self._poses_in_graph = len(self._pose_times)
        for state in self._landmarks.values():
            if state.pending:
                state.pending, state.in_graph = False, True

    # ------------------------------------------------------------------ read-outs
    def _calibration_info(self) -> dict[str, float]:
        if not self._calibration_in_graph or self._calibration_key is None or self._calibration_key_pending():
            initial, priors = self._calibration_initial()
            vec = initial
            sig = np.array([np.inf if s is None else s for _, s in priors])
        else:
            vec = self._vector(self._calibration_key)
            sig = np.sqrt(np.maximum(np.diag(self._marginal_covariance(self._calibration_key)), 0.0))
        if self.calibration == "scale":
            return {"scale": float(vec[0]), "scale_sigma": float(sig[0]), "offset": 0.0, "offset_sigma": 0.0}
        if self.calibration == "offset":
            return {"scale": 1.0, "scale_sigma": 0.0, "offset": float(vec[0]), "offset_sigma": float(sig[0])}
        return {"scale": float(vec[0]), "scale_sigma": float(sig[0]), "offset": float(vec[1]),
                "offset_sigma": float(sig[1])}

    def _calibration_key_pending(self) -> bool:
        return self._calibration_key is not None and self._new_values.exists(self._calibration_key)

    def _estimate(self, state: LandmarkState) -> Estimate:
        info: dict[str, Any] = {"measurements": state.count}
        if state.in_graph:
            position = self._point(state.key)
            covariance = self._marginal_covariance(state.key)
            info["status"] = "ok" if self.failure is None else "indeterminate"
        else:
            position, covariance = self.initial_position, self.initial_covariance
            info["status"] = "indeterminate" if state.pending else "waiting for geometry"
        if self.failure is not None:
            info["failure"] = self.failure
        if self.calibration != "none":
            info["calibration"] = self._calibration_info()
        return Estimate(position, covariance, state.last_time, state.landmark, info)


def _check_robust(config: Mapping[str, Any], type_name: str, location: str) -> None:
    if config["robust"] == "none" and config["robust_param"] is not None:
        raise ConfigError(f"{location}: key 'robust_param' of type {type_name!r} is {config['robust_param']!r} "
                          f"but robust is 'none'; set robust to one of "
                          f"{', '.join(repr(r) for r in ROBUST_MODES[1:])} or remove robust_param")


def _component_prior(key: int, dim: int, index: int, mean: float, sigma: float) -> gtsam.NonlinearFactor:
    """A prior on one component of a Vector variable (a full prior if the vector has one component)."""
    if dim == 1:
        return gtsam.PriorFactorVector(key, np.array([mean]), gtsam.noiseModel.Isotropic.Sigma(1, sigma))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        if jacobians is not None:
            row = np.zeros((1, dim))
            row[0, index] = 1.0
            jacobians[0] = row
        return np.array([values.atVector(key)[index] - mean])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, sigma), [key], error)



def _finite_vector(name: str, value: Any, length: int) -> np.ndarray:
    try:
        out = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MeasurementError(f"{name} must be {length} numbers, got {value!r}") from None
    if out.shape != (length,) or not np.all(np.isfinite(out)):
        raise MeasurementError(f"{name} must be {length} finite numbers, got {value!r}")
    return out

