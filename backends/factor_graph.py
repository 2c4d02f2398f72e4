"""Shared factor-graph construction for the gtsam range-only smoothers (``isam2`` and ``batch``).

One graph, two solvers, two measurement kinds (``RangeMeasurement.kind``): ranges and pseudo-ranges
(:mod:`backends.clock`). Variables (keys from gtsam symbol shorthands):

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
- ``K(j)``: the clock of landmark ``j`` once it has pseudo-ranges, a ``Vector`` ``[b, q, β]``: the offset b
  (m) at t₀ (the landmark's first pseudo-range), q = Δh² (m²) and the drift β (m/s); ``[b, β]`` when
  ``height_difference`` fixes q = height_difference². The drift comes last because gtsam's Cholesky
  declares a system indeterminate when the last diagonal entry of a frontal block's factor is 2^12
  times smaller than the one before it, i.e. the last variable's marginal sigma 2^12 times the previous
  one's given it. Last, β's sigma is at most its prior's (0.07 m/s at 200 ppm) against q's given β, which
  would have to fall below 2e-5 m²; ``[b, β, q]`` instead sets q's marginal sigma (its prior's, 4 m²,
  until the path curves) against β's given q, below 1e-3 m/s within seconds of mm-level pseudo-ranges:
  a well-posed system fails.
  With ``latency_sigma`` > 0 the clock also holds the latency δ (s) of the measurement times against the
  poses, ``[b, q, δ, β]`` (``[b, δ, β]`` with a fixed q): the last two diagonal entries then set β's
  marginal sigma (at most 0.07 m/s) against δ's given β, which would have to fall below 2e-5 s (a
  sensor displacement of a micrometre at the paper's 0.04 m/s) to trip the check; δ last instead would
  set its marginal sigma, its prior's 0.1 s on the paper's circle (where δ is confounded with the
  landmark's bearing about the centre), against β's given δ, below 2.4e-5 m/s (0.07 ppm) within a lap,
  and a well-posed system would fail. b and q keep their indices 0 and 1, β stays at -1 and δ is at -2.

Each range adds a range factor from the sensor (the robot pose composed with the sensor offset,
paper eq. 2) to the landmark, with a Gaussian noise model of the measurement's sigma, optionally wrapped
in ``gtsam.noiseModel.Robust`` (Huber, Cauchy or Tukey). With calibration the factor is a
``CustomFactor`` with analytic Jacobians. With known poses and Gaussian noise the solvers merge committed
single range factors into blocks of ``BLOCK_SIZE`` (one vectorised ``CustomFactor`` each, exactly the
same cost function): relinearising then costs one Python call per block rather than one per measurement.
``isam2`` merges only calibrated factors (its uncalibrated singles are C++ and it summarises them
anyway); ``batch`` merges both, into one block per landmark (rebuilt every ``BLOCK_SIZE`` new ranges), and
without calibration or robust noise solves them in numpy instead (:func:`backends.batch.solve_ranges`).
Both keep the ranges themselves in growable columns (:class:`RangeBuffer`) for their numpy passes.

A pseudo-range ρ to landmark ``j`` at time t adds ``sqrt(|l - m|² + q) + b + β (t - t₀) - ρ`` with the same
noise models and analytic Jacobians (:func:`pseudorange_factor`; in SLAM :func:`pseudorange_pose_factor`
on the latest pose ``X(i)``, the sensor m = t + R(θ) p). ``K(j)`` enters with one diagonal prior:
β ~ N(0, drift_sigma²) and q ~ N(0, height_prior_sigma²) (``CLOCK_PARAMS``), b about its initial value
with a sigma of ``CLOCK_OFFSET_PRIOR_SIGMA`` = 1 km (the data fix it; the prior only keeps a clock with
one pseudo-range determinate). ``clock_noise`` > 0 (a random walk of b) is refused with a ConfigError.
Ranges keep the calibration ``C(0)``: a landmark fed both kinds has ``C(0)`` for its ranges and ``K(j)``
for its pseudo-ranges. Known-pose pseudo-ranges carry a :class:`PseudorangeSpec`; Gaussian ones merge
likewise into :func:`pseudorange_block` s on ``[L(j), K(j)]`` (kept in :class:`PseudorangeBuffer` columns,
linearised in numpy by :func:`pseudorange_gaussian`): ``isam2`` keeps each landmark's newest ones in one
block replaced at every update, ``batch`` one block per landmark rebuilt whenever it gets new ones.
Robust ones stay single factors, which ``isam2`` re-folds in numpy all the same, each row weighted by
its m-estimator weight (:func:`robust_weights`).

Latency (``latency_sigma`` > 0): a pseudo-range's time stamp may lag the pose's by an unknown δ (s; the
chirp's range-Doppler coupling, the audio-pose stamping latency), the same for every pseudo-range to a
landmark. Its sensor is then taken where it was δ earlier, ``m - δ ṁ`` with ``ṁ`` the measurement's
``sensor_velocity`` (m/s; a measurement without it has ``ṁ = 0`` and says nothing about δ):

    ρ = sqrt(|l - m + δ ṁ|² + q) + b + β (t - t₀),   ∂ρ/∂δ = (l - m + δ ṁ)ᵀ ṁ / sqrt(|l - m + δ ṁ|² + q),

with the prior δ ~ N(0, latency_sigma²) in ``K(j)``'s diagonal prior; every pseudo-range factor (singles,
blocks, the numpy Gaussians, the SLAM one, whose ṁ is a constant) uses it, and the initialisers ignore δ
(it starts at 0). Where δ is confounded with another direction of the state (on a circle, the bearing
about its centre), the prior fixes it and the marginals carry the rest. Ranges have no latency.

Initialisation: a landmark's measurements are held back until those of one kind fix it: its ranges by
linear least-squares multilateration (:func:`mono_ssl.geometry.multilaterate`, ``result.ok``), its
pseudo-ranges by :func:`initialise_pseudoranges` (linear least squares over a profile of the drift, then
Levenberg-Marquardt on the full model) once their sensor positions spread at least ``min_spread`` along
both principal axes (:class:`backends.clock.SensorSpread`: a straight path leaves the mirror image as
likely) and the polished solution converged with a condition number of at most ``max_condition``. The
landmark variable then starts there and all its held-back factors enter the graph together with the
calibration (with its first ranges) and its clock. No landmark prior is added unless ``prior: true`` asks
for ``N(initial_position, initial_covariance)``: the multilateration both starts the landmark and makes the
system determinate, and a prior at a guessed position (the paper's EKF starts at (1, 1) with σ = 1 m) would
pull every landmark towards it, by metres for one tens of metres away. Until then the estimate is
``initial_position`` with ``initial_covariance`` (``info["status"]`` ``waiting for geometry``,
``info["initialised"]`` false). A landmark located by ranges gets its clock fitted at its
current position (:func:`clock_from_position`) from its held-back or first pseudo-range; once its
pseudo-ranges alone fix it, a clock in the wrong basin (ranges are far less precise) moves the landmark
and clock to the pseudo-range solution, once (:meth:`FactorGraphBackend._check_clock`). Nothing is random.

Read-out: ``Estimate.info`` holds ``measurements`` and ``measurements_by_kind``, ``status``,
``initialised``, the ``calibration`` (when estimated) and, for a landmark with pseudo-ranges, ``clock``
(:func:`backends.clock.clock_info`, sigmas from the marginals, ``latency_s`` and ``latency_sigma_s`` None
without a latency; the prior while ``K(j)`` is not solved), and with the consistency check on
``consistency`` (:mod:`backends.consistency`).

Time order: with known poses the graph, and so the solution, does not depend on the order in which the
measurements arrive (a pseudo-range's τ is taken from the landmark's first pseudo-range received, earlier
ones get a negative τ), so any order is accepted (interleaved, unsorted logs). In range-only SLAM
(``poses: odometry``) a measurement attaches to the latest pose, so times must not decrease there, and
one earlier than the latest measurement or odometry is refused (``time went backwards``).

Consistency (``consistency``, :mod:`backends.consistency`): with known poses each range that
:meth:`update` fuses for an initialised landmark is first compared with the landmark's last estimate,
``ν = z - (scale d̂ + offset)`` with ``S = scale² uᵀ Σ u + σ²`` (``Σ`` its marginal covariance, ``u`` the unit
line of sight); the windowed test on ``ν² / S`` flags the landmark, and a rejected window's excess variance
``b²`` inflates the reported covariance to ``Σ + b² I`` (the solution is unchanged). Only what :meth:`update`
fuses is tested (:meth:`add` reads no estimate); pseudo-ranges and range-only SLAM (whose sensor
positions are uncertain) are not.

Pose attachment (``poses: odometry``): the first event (measurement or :meth:`add_odometry`) creates
``X(0)`` at ``initial_pose`` (or, when that is null, the first measurement's ``robot_pose``), with a prior
of ``pose_prior_sigmas``. ``add_odometry(time, delta, sigmas)`` adds the next pose at ``time``. A
measurement is attached to the LATEST pose variable at or before its time (no interpolation), so feed
odometry at the measurement rate; its ``robot_pose`` is then only used as the guess for initialisation.

Failures: if a solver step raises (gtsam's ``IndeterminantLinearSystemException`` surfaces as
``RuntimeError``, a key gtsam cannot find as ``IndexError``), the solver is as it was before the step (a
subclass's :meth:`FactorGraphBackend._commit` is transactional), the new factors stay pending and are
retried on the next update, a warning is issued, and the estimates, those of the last successful step,
report ``info["status"] == "indeterminate"``. A read-out the solver cannot answer is an
:class:`~mono_ssl.errors.EstimationError`, never gtsam's own exception; an estimate then is the last one
the solver gave for that landmark (or the prior), with ``status`` ``indeterminate`` and the ``failure``.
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
from gtsam.symbol_shorthand import A, C, K, L, X

from mono_ssl.config import Param, parse_params, positive, where
from mono_ssl.errors import ConfigError, EstimationError, MeasurementError, UnknownLandmarkError
from mono_ssl.geometry import multilaterate
from mono_ssl.types import PSEUDORANGE, RANGE, Estimate, LandmarkId, RangeMeasurement, finite_float

from .base import Backend
from .clock import CLOCK_PARAMS, GEOMETRY_OK, SensorSpread, clock_info, drift_sigma
from .consistency import CONSISTENCY_PARAMS, InnovationMonitor

POSE_MODES = ("known", "odometry")
ROBUST_MODES = ("none", "huber", "cauchy", "tukey")
CALIBRATION_MODES = ("none", "offset", "scale", "scale_offset")

#: The usual 95 %-efficiency tuning constants (in sigmas) used when ``robust_param`` is null.
DEFAULT_ROBUST_PARAM = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}

#: Standard deviation of the anchor's prior (m and rad): tight enough to be a constant, loose enough
#: for Cholesky to stay well conditioned.
ANCHOR_SIGMA = 1e-6

#: Below this distance (m) a range's direction is undefined and its Jacobian is set to zero.
MIN_DISTANCE = 1e-9


def _spd_2x2(value: Any) -> bool:
    m = np.asarray(value, dtype=float)
    return bool(np.allclose(m, m.T) and np.all(np.linalg.eigvalsh(m) > 0))


def _positive_triple(value: Any) -> bool:
    return all(v > 0 for v in value)


def optional_positive(value: Any) -> bool:
    """A ``Param`` check: None (unset) or a number > 0."""
    return value is None or value > 0


#: Parameters shared by ``isam2`` and ``batch``.
GRAPH_PARAMS: dict[str, Param] = {
    "poses": Param("known", "str", "known: robot poses are constants (the paper); odometry: range-only SLAM "
                   "with pose variables linked by add_odometry()", choices=POSE_MODES),
    "initial_position": Param((1.0, 1.0), "vector", "landmark prior mean (x, y), m, with prior: true; also the "
                              "estimate reported before multilateration succeeds", length=2),
    "initial_covariance": Param(((1.0, 0.0), (0.0, 1.0)), "matrix", "landmark prior covariance, m², with prior: "
                                "true; also the covariance reported before multilateration succeeds",
                                length=2, check=_spd_2x2, check_doc="symmetric positive definite"),
    "prior": Param(False, "bool", "add the landmark prior N(initial_position, initial_covariance) as a factor; "
                   "false: none, the landmark starts from its multilateration and only the measurements place it"),
    "robust": Param("none", "str", "robust noise model of the range factors (tukey ignores large residuals "
                    "outright, so it needs a good first guess)", choices=ROBUST_MODES),
    "robust_param": Param(None, "float", "m-estimator threshold k in sigmas; null: 1.345 (huber), "
                          "2.3849 (cauchy), 4.6851 (tukey)", nullable=True, check=optional_positive,
                          check_doc="> 0"),
    "calibration": Param("none", "str", "unknown range scale and/or offset shared by all measurements",
                         choices=CALIBRATION_MODES),
    "scale_prior_sigma": Param(0.2, "float", "sigma of the scale prior around 1; null: no prior",
                               nullable=True, check=optional_positive, check_doc="> 0"),
    "offset_prior_sigma": Param(1.0, "float", "sigma of the offset prior around 0, m; null: no prior",
                                nullable=True, check=optional_positive, check_doc="> 0"),
    "initial_pose": Param(None, "vector", "odometry mode: the start pose (x, y, theta), m and rad; null: the "
                          "first measurement's robot_pose, or (0, 0, 0) if odometry comes first",
                          length=3, nullable=True),
    "pose_prior_sigmas": Param((1e-3, 1e-3, 1e-3), "vector", "odometry mode: sigmas of the start-pose prior "
                               "(m, m, rad)", length=3, check=_positive_triple, check_doc="three numbers > 0"),
    "min_spread": Param(0.05, "float", "multilateration: smallest principal spread of the sensor positions "
                        "before a landmark is initialised, m", check=positive, check_doc="> 0"),
    "max_condition": Param(1e4, "float", "multilateration: largest condition number accepted",
                           check=positive, check_doc="> 0"),
    **CLOCK_PARAMS,
    **CONSISTENCY_PARAMS,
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


def robust_weights(robust: str, robust_param: float | None, whitened: np.ndarray) -> np.ndarray | None:
    """The m-estimator weights w(e) of whitened errors ``e`` (gtsam's ``mEstimator`` ``weight``: Huber
    ``min(1, k / |e|)``, Cauchy ``k² / (k² + e²)``, Tukey ``(1 - (e / k)²)²`` within k, else 0), or None for
    ``none``. gtsam linearises a robust factor as ``sqrt(w)`` times the Gaussian one."""
    if robust == "none":
        return None
    k = DEFAULT_ROBUST_PARAM[robust] if robust_param is None else float(robust_param)
    e = np.abs(whitened)
    if robust == "huber":
        return np.minimum(1.0, k / np.maximum(e, 1e-300))
    if robust == "cauchy":
        return k * k / (k * k + e * e)
    inside = 1.0 - (e / k) ** 2
    return np.where(e <= k, inside * inside, 0.0)


def calibration_terms(mode: str, cal: np.ndarray) -> tuple[float, float]:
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
        scale, offset = calibration_terms(calibration, values.atVector(calibration_key))
        dx, dy = lx - mx, ly - my
        d = hypot(dx, dy)
        if jacobians is not None:
            k = scale / d if d > MIN_DISTANCE else 0.0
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
        scale, offset = calibration_terms(calibration, values.atVector(calibration_key))
        c, s = cos(theta), sin(theta)
        dx = lx - (x + c * px - s * py)
        dy = ly - (y + s * px + c * py)
        d = hypot(dx, dy)
        if jacobians is not None:
            k = scale / d if d > MIN_DISTANCE else 0.0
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
        scale, offset = (calibration_terms(calibration, values.atVector(calibration_key)) if calibrated
                         else (1.0, 0.0))
        delta = np.asarray(values.atPoint2(landmark_key)) - sensors
        d = np.hypot(delta[:, 0], delta[:, 1])
        if jacobians is not None:
            safe = np.where(d > MIN_DISTANCE, d, np.inf)  # zero Jacobian where the direction is undefined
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


# ------------------------------------------------------------------------------------------ pseudo-ranges
#: Standard deviation (m) of the clock offset's prior, centred on its initial value: the pseudo-ranges fix
#: the offset, the prior only keeps a clock with a single pseudo-range determinate whatever happens to
#: the others; it moves the offset by (b₀ - b) σ_b² / 1e6 m², σ_b its sigma from the data.
CLOCK_OFFSET_PRIOR_SIGMA = 1e3

#: How much larger (in squared sigmas) the pseudo-range cost at the local minimum reached from a
#: range-based estimate may be than at the pseudo-range solution before the landmark moves there.
RESEED_MARGIN = 25.0


def _clock_q(clock: np.ndarray, height_q: float | None) -> float:
    """q (m²) of a clock vector ``[b, q, (δ,) β]``, or the fixed ``height_q`` of a ``[b, (δ,) β]`` one."""
    return float(clock[1]) if height_q is None else height_q


def clock_dimension(height_q: float | None, latency: bool) -> int:
    """Length of a clock vector: ``[b, q, δ, β]`` (4), ``[b, q, β]`` or ``[b, δ, β]`` (3), ``[b, β]`` (2)."""
    return 2 + (height_q is None) + bool(latency)


def _clock_row(k: float, ux: float, uy: float, vx: float, vy: float, tau: float, fixed: bool,
               latency: bool) -> np.ndarray:
    """The clock's Jacobian row ``[1, (1 / (2 D),) (uᵀ ṁ,) τ]`` of one pseudo-range, ``k = 1 / D``."""
    if not latency:
        return np.array([[1.0, tau]]) if fixed else np.array([[1.0, 0.5 * k, tau]])
    lag = ux * vx + uy * vy
    return np.array([[1.0, lag, tau]]) if fixed else np.array([[1.0, 0.5 * k, lag, tau]])


def pseudorange_factor(landmark_key: int, clock_key: int, sensor: Any, tau: float, measured: float,
                       height_q: float | None, noise: gtsam.noiseModel.Base, velocity: Any = None,
                       latency: bool = False) -> gtsam.CustomFactor:
    """Known sensor position ``sensor`` (x, y): error ``sqrt(|l - sensor|² + q) + b + β τ - measured`` (m).

    ``clock_key`` holds ``[b, q, β]``, or ``[b, β]`` with ``height_q`` the fixed q (m²); ``tau = t - t₀``
    (s). With ``D = sqrt(d² + q)`` the Jacobians are ``(l - sensor)ᵀ / D`` for the landmark and
    ``[1, 1 / (2 D), τ]`` (or ``[1, τ]``) for the clock; below ``D = 1e-9`` m the landmark's and q's are 0.

    With ``latency`` the clock holds ``[b, q, δ, β]`` (or ``[b, δ, β]``) and the sensor is taken where it was
    δ (s) before the time stamp, ``m - δ ṁ`` with ``ṁ = velocity`` (m/s; None: 0): with
    ``p = l - m + δ ṁ`` and ``D = sqrt(|p|² + q)``, the error is ``D + b + β τ - measured``, the landmark's
    Jacobian ``pᵀ / D`` and δ's ``∂D/∂δ = pᵀ ṁ / D``.
    """
    mx, my = float(sensor[0]), float(sensor[1])
    vx, vy = (0.0, 0.0) if velocity is None else (float(velocity[0]), float(velocity[1]))
    tau, measured = float(tau), float(measured)
    sqrt = math.sqrt
    fixed = height_q is not None
    latency = bool(latency)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        lx, ly = values.atPoint2(landmark_key)
        clock = values.atVector(clock_key)
        q = height_q if fixed else clock[1]
        dx, dy = lx - mx, ly - my
        if latency:
            dx, dy = dx + clock[-2] * vx, dy + clock[-2] * vy
        distance = sqrt(max(dx * dx + dy * dy + q, 1e-18))
        if jacobians is not None:
            k = 1.0 / distance if distance > MIN_DISTANCE else 0.0
            jacobians[0] = np.array([[k * dx, k * dy]])
            jacobians[1] = _clock_row(k, k * dx, k * dy, vx, vy, tau, fixed, latency)
        return np.array([distance + clock[0] + clock[-1] * tau - measured])

    return gtsam.CustomFactor(noise, [landmark_key, clock_key], error)


def pseudorange_pose_factor(pose_key: int, landmark_key: int, clock_key: int, sensor_offset: tuple[float, float],
                            tau: float, measured: float, height_q: float | None,
                            noise: gtsam.noiseModel.Base, velocity: Any = None,
                            latency: bool = False) -> gtsam.CustomFactor:
    """:func:`pseudorange_factor` from the sensor on pose ``X`` (offset p in the robot frame, paper eq. 2).

    With ``u = (l - m) / D`` the pose's Jacobian is ``-uᵀ [R(θ), R(θ) J p]`` in Pose2's tangent (body dx,
    dy, dθ; J = [[0, -1], [1, 0]]), as for :func:`calibrated_pose_range_factor`. With ``latency`` the sensor
    is ``m - δ ṁ`` (``ṁ = velocity``, a constant: the pose moves m alone) and ``u = (l - m + δ ṁ) / D``.
    """
    px, py = float(sensor_offset[0]), float(sensor_offset[1])
    vx, vy = (0.0, 0.0) if velocity is None else (float(velocity[0]), float(velocity[1]))
    tau, measured = float(tau), float(measured)
    sqrt, cos, sin = math.sqrt, math.cos, math.sin
    fixed = height_q is not None
    latency = bool(latency)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        pose = values.atPose2(pose_key)
        x, y, theta = pose.x(), pose.y(), pose.theta()
        lx, ly = values.atPoint2(landmark_key)
        clock = values.atVector(clock_key)
        q = height_q if fixed else clock[1]
        c, s = cos(theta), sin(theta)
        dx = lx - (x + c * px - s * py)
        dy = ly - (y + s * px + c * py)
        if latency:
            dx, dy = dx + clock[-2] * vx, dy + clock[-2] * vy
        distance = sqrt(max(dx * dx + dy * dy + q, 1e-18))
        if jacobians is not None:
            k = 1.0 / distance if distance > MIN_DISTANCE else 0.0
            ux, uy = k * dx, k * dy
            bx, by = c * ux + s * uy, -s * ux + c * uy  # R^T u, in the robot frame
            jacobians[0] = np.array([[-bx, -by, bx * py - by * px]])
            jacobians[1] = np.array([[ux, uy]])
            jacobians[2] = _clock_row(k, ux, uy, vx, vy, tau, fixed, latency)
        return np.array([distance + clock[0] + clock[-1] * tau - measured])

    return gtsam.CustomFactor(noise, [pose_key, landmark_key, clock_key], error)


NO_VELOCITY = (0.0, 0.0)


class PseudorangeSpec(NamedTuple):
    """What a known-pose pseudo-range factor needs, kept so that singles can be merged into blocks and
    pseudo-ranges re-folded (the pseudo-range counterpart of :class:`RangeSpec`)."""

    landmark_key: int
    clock_key: int
    sensor: tuple[float, float]  # m, global frame
    tau: float  # s since the landmark's first pseudo-range
    range: float  # m, the pseudo-range
    sigma: float  # m
    velocity: tuple[float, float] = NO_VELOCITY  # m/s, the sensor's global velocity (0: unknown)


def pseudorange_block(height_q: float | None, specs: list[PseudorangeSpec], latency: bool = False
                      ) -> gtsam.CustomFactor:
    """Many known-pose pseudo-ranges to one landmark as ONE factor on ``[L, K]`` (vectorised error and
    Jacobians), exactly the sum of the single :func:`pseudorange_factor` s with Gaussian noise."""
    landmark_key, clock_key = specs[0].landmark_key, specs[0].clock_key
    if any(sp.landmark_key != landmark_key for sp in specs):
        raise ValueError("a pseudo-range block must hold pseudo-ranges to one landmark")
    return pseudorange_block_arrays(landmark_key, clock_key, height_q, np.array([sp.sensor for sp in specs]),
                                    np.array([sp.tau for sp in specs]), np.array([sp.range for sp in specs]),
                                    np.array([sp.sigma for sp in specs]),
                                    np.array([sp.velocity for sp in specs]) if latency else None, latency)


def pseudorange_block_arrays(landmark_key: int, clock_key: int, height_q: float | None, sensors: np.ndarray,
                             taus: np.ndarray, measured: np.ndarray, sigmas: np.ndarray,
                             velocities: np.ndarray | None = None, latency: bool = False) -> gtsam.CustomFactor:
    """:func:`pseudorange_block` from arrays: sensor positions (n, 2) in m, times since t₀ (n,) in s,
    pseudo-ranges (n,) and sigmas (n,) in m; each row keeps its own sigma (a diagonal noise model). With
    ``latency``, ``velocities`` (n, 2) are the sensor velocities ṁ (m/s; None: 0) of the lagged model."""
    xy = np.array(sensors, dtype=float).reshape(-1, 2).T.copy()  # (2, n): contiguous x and y rows
    sx, sy = xy[0], xy[1]
    taus = np.array(taus, dtype=float).reshape(-1)
    measured = np.array(measured, dtype=float).reshape(-1)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas, dtype=float).reshape(-1))
    n = len(measured)
    fixed = height_q is not None
    latency = bool(latency)
    # columns 1, (1 / (2 D)), (uᵀ ṁ), τ; gtsam copies it
    clock_jacobian = np.ones((n, clock_dimension(height_q, latency)))
    clock_jacobian[:, -1] = taus
    if latency:
        v = (np.zeros((2, n)) if velocities is None
             else np.array(velocities, dtype=float).reshape(-1, 2).T.copy())
        vx, vy = v[0], v[1]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        clock = values.atVector(clock_key)
        q = height_q if fixed else float(clock[1])
        lx, ly = values.atPoint2(landmark_key)
        if latency:
            lag = float(clock[-2])
            dx, dy = (lx - sx) + lag * vx, (ly - sy) + lag * vy
        else:
            dx, dy = lx - sx, ly - sy
        square = dx * dx + dy * dy + q
        distance = np.sqrt(square if q >= 1e-18 else np.maximum(square, 1e-18))
        if jacobians is not None:
            if distance.min() > MIN_DISTANCE:
                inverse = 1.0 / distance
            else:  # zero Jacobian where the direction is undefined
                inverse = np.divide(1.0, distance, out=np.zeros_like(distance), where=distance > MIN_DISTANCE)
            landmark_jacobian = np.empty((n, 2))
            landmark_jacobian[:, 0] = dx * inverse
            landmark_jacobian[:, 1] = dy * inverse
            jacobians[0] = landmark_jacobian
            if not fixed:
                clock_jacobian[:, 1] = 0.5 * inverse
            if latency:
                clock_jacobian[:, -2] = landmark_jacobian[:, 0] * vx + landmark_jacobian[:, 1] * vy
            jacobians[1] = clock_jacobian
        return distance + (clock[0] - measured + clock[-1] * taus)

    return gtsam.CustomFactor(noise, [landmark_key, clock_key], error)


@dataclass(frozen=True)
class PseudorangeArrays:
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

    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def sensors(self) -> np.ndarray:
        """Sensor positions (n, 2), m."""
        return np.column_stack([self.x, self.y])

    @property
    def velocities(self) -> np.ndarray:
        """Sensor velocities (n, 2), m/s."""
        return np.zeros((len(self), 2)) if self.velocity is None else self.velocity.T.copy()


class PseudorangeBuffer:
    """One landmark's committed pseudo-ranges in growable columns, as :class:`RangeBuffer` (``view`` writes
    uncommitted rows past the committed ones, ``commit`` keeps them, ``append`` does both)."""

    _ROWS = 8  # x, y, τ, ρ, sigma, weight, vx, vy

    def __init__(self) -> None:
        self._data = np.empty((self._ROWS, 0))
        self.count = 0  # committed rows

    def view(self, specs: list[PseudorangeSpec]) -> PseudorangeArrays:
        n = self.count + len(specs)
        if n > self._data.shape[1]:
            grown = np.empty((self._ROWS, max(64, 2 * self._data.shape[1], n)))
            grown[:, :self.count] = self._data[:, :self.count]
            self._data = grown
        if specs:
            rows = np.array([(sp.sensor[0], sp.sensor[1], sp.tau, sp.range, sp.sigma, sp.velocity[0], sp.velocity[1])
                             for sp in specs], dtype=float).T
            self._data[:5, self.count:n] = rows[:5]
            self._data[5, self.count:n] = 1.0 / (rows[4] * rows[4])
            self._data[6:, self.count:n] = rows[5:]
        return self._arrays(0, n)

    def commit(self, count: int) -> None:
        self.count = count

    def append(self, specs: list[PseudorangeSpec]) -> PseudorangeArrays:
        """Append and commit ``specs``; the appended pseudo-ranges alone."""
        start = self.count
        self.commit(len(self.view(specs)))
        return self._arrays(start, self.count)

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
    distance = np.sqrt(np.maximum(square[0] + square[1] + _clock_q(clock, height_q), 1e-18))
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


class PseudorangeInit(NamedTuple):
    """What :func:`initialise_pseudoranges` returns: the landmark ``position`` (2,) in m and its ``clock``
    vector, whether to accept them (``ok``), whether the Gauss-Newton polish ``converged``, the
    ``condition`` number of the whitened, column-normalised Jacobian there and the ``cost`` (the sum of
    squared whitened residuals and the clock priors')."""

    position: np.ndarray
    clock: np.ndarray
    ok: bool
    converged: bool
    condition: float
    cost: float


#: :func:`initialise_pseudoranges`: drifts tried (within this many prior sigmas) on a grid of so many, starts
#: polished, Levenberg-Marquardt iterations per start and the step (m, in range units) that counts as converged.
INIT_DRIFT_SIGMAS = 4.0
INIT_GRID = 41
INIT_STARTS = 3
INIT_LM_ITERATIONS = 20
INIT_TOLERANCE = 1e-4
#: Attempts whose best start is this many times ``max_condition`` or worse are abandoned before the polish.
INIT_HOPELESS = 4.0


def initialise_pseudoranges(sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray, sigmas: np.ndarray,
                            drift_sigma_: float, height_q: float | None, q_sigma: float, max_condition: float,
                            start: tuple[np.ndarray, np.ndarray] | None = None) -> PseudorangeInit:
    """A landmark's position and clock from its pseudo-ranges alone (known sensor positions, m; ``taus`` s).

    For a fixed drift β the model is linear once squared: with ``ρ' = ρ - β τ``,
    ``ρ'² - |s|² = -2 sᵀ l + 2 ρ' b + w`` (``w = |l|² + q - b²``) has the four linear unknowns (l, b, w),
    solved by weighted least squares (sensors centred on their mean); q follows from w (clipped to
    [0, 3 q_sigma], or ``height_q``). The nonlinear cost of that solution (with the priors β ~ N(0,
    drift_sigma_²) and q ~ N(0, q_sigma²)) is profiled over a grid of β within ±4 prior sigmas; its
    lowest local minima are refined on finer grids and each polished by Levenberg-Marquardt on the full
    model; the lowest cost wins. ``ok`` when that polish converged (its last Gauss-Newton step below
    1e-4 m in range units) and the condition number of the whitened Jacobian (prior rows included, each
    column scaled to unit length) is at most ``max_condition``. The caller checks the sensor spread
    (:class:`backends.clock.SensorSpread`): a straight path leaves the mirror image as likely.

    ``start``: the (position, clock) of a previous attempt on fewer of these pseudo-ranges, polished
    first, so that a long curved valley of the cost (a partial arc fixes the landmark poorly) is followed
    across attempts; the grid's starts then get a quarter of the iterations unless they do better.
    Not ok, the result still holds the best point reached (NaN where none was), for the next ``start``.
    """
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    rho = np.asarray(ranges, dtype=float).reshape(-1)
    tau = np.asarray(taus, dtype=float).reshape(-1)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    dim = 4 if height_q is not None else 5
    failed = PseudorangeInit(np.full(2, np.nan), np.full(dim - 2, np.nan), False, False, math.inf, math.inf)
    n = len(rho)
    if n < dim or not np.all(np.isfinite(rho)):
        return failed
    centre = (weight @ s) / weight.sum()
    s = s - centre  # the linear system is far better conditioned about the sensors' mean
    square = np.einsum("ij,ij->i", s, s)
    prior = _clock_prior_information(drift_sigma_, height_q, q_sigma)
    q_max = 3.0 * q_sigma

    def linear(betas: np.ndarray) -> np.ndarray | None:
        """The parameters (G, 5) [x, y, b, β, q] of the linear solution at each drift of ``betas``, or None."""
        r = rho[None, :] - betas[:, None] * tau[None, :]
        design = np.empty((len(betas), n, 4))
        design[:, :, 0] = -2.0 * s[:, 0]
        design[:, :, 1] = -2.0 * s[:, 1]
        design[:, :, 2] = 2.0 * r
        design[:, :, 3] = 1.0
        target = r * r - square
        weighted = design * weight[None, :, None]
        normal = np.einsum("gni,gnj->gij", weighted, design)
        try:
            x = np.linalg.solve(normal, np.einsum("gni,gn->gi", weighted, target)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return None
        if height_q is None:  # q = w - |l|² + b², clipped to a plausible range
            q = np.clip(x[:, 3] - x[:, 0] ** 2 - x[:, 1] ** 2 + x[:, 2] ** 2, 0.0, q_max)
        else:
            q = np.full(len(betas), height_q)
        return np.column_stack([x[:, 0], x[:, 1], x[:, 2], betas, q])

    def costs(params: np.ndarray) -> np.ndarray:
        """The full model's cost (G,) of each parameter row [x, y, b, β, q]."""
        dx = params[:, 0:1] - s[None, :, 0]
        dy = params[:, 1:2] - s[None, :, 1]
        distance = np.sqrt(np.maximum(dx * dx + dy * dy + params[:, 4:5], 1e-18))
        residual = distance + params[:, 2:3] + params[:, 3:4] * tau[None, :] - rho[None, :]
        total = (residual * residual) @ weight + prior[3] * params[:, 3] ** 2
        if height_q is None:
            total += prior[4] * params[:, 4] ** 2
        return total

    span = INIT_DRIFT_SIGMAS * drift_sigma_
    grid = np.linspace(-span, span, INIT_GRID)
    params = linear(grid)
    if params is None:
        return failed
    profile = costs(params)
    profile = np.where(np.isfinite(profile), profile, np.inf)
    left = np.concatenate([[np.inf], profile[:-1]])
    right = np.concatenate([profile[1:], [np.inf]])
    minima = np.flatnonzero((profile <= left) & (profile <= right) & np.isfinite(profile))
    minima = minima[np.argsort(profile[minima])][:INIT_STARTS]
    if len(minima) == 0:
        return failed
    # Far too ill-conditioned at the best start: the path does not fix the landmark yet; skip the polish.
    condition = _condition(_pseudorange_jacobian(params[minima[0]], s, tau, dim), weight, prior)
    if not condition <= INIT_HOPELESS * max_condition:
        return failed._replace(condition=condition)
    step = grid[1] - grid[0]
    best: tuple[float, np.ndarray, bool, np.ndarray] | None = None
    iterations = INIT_LM_ITERATIONS
    if start is not None and np.all(np.isfinite(start[0])) and np.all(np.isfinite(start[1])):
        clock = np.asarray(start[1], dtype=float)
        warm = np.array([start[0][0] - centre[0], start[0][1] - centre[1], clock[0], clock[-1],
                         _clock_q(clock, height_q)])
        best = _polish_pseudoranges(warm, s, rho, tau, weight, prior, height_q)
        iterations = INIT_LM_ITERATIONS // 4 if best is not None else INIT_LM_ITERATIONS
    for index in minima:
        centre_beta, width = grid[index], step
        first = params[index]
        for _ in range(2):  # finer grids about the minimum: 1/10 of the spacing each time
            fine = np.linspace(centre_beta - width, centre_beta + width, 21)
            fine_params = linear(fine)
            if fine_params is None:
                break
            fine_costs = costs(fine_params)
            k = int(np.argmin(np.where(np.isfinite(fine_costs), fine_costs, np.inf)))
            if not math.isfinite(fine_costs[k]):
                break
            centre_beta, width, first = fine[k], width / 10.0, fine_params[k]
        polished = _polish_pseudoranges(first, s, rho, tau, weight, prior, height_q, iterations)
        if polished is not None and iterations < INIT_LM_ITERATIONS and best is not None and polished[0] < best[0]:
            polished = _polish_pseudoranges(polished[1], s, rho, tau, weight, prior, height_q)  # a better basin
        if polished is not None and (best is None or polished[0] < best[0]):
            best = polished
    if best is None:
        return failed
    cost, point, converged, jacobian = best
    condition = _condition(jacobian, weight, prior)
    if not math.isfinite(condition):
        return failed
    position = point[:2] + centre
    clock = _clock_vector(point, height_q)
    ok = bool(converged and math.isfinite(cost) and condition <= max_condition)
    return PseudorangeInit(position, np.array(clock, dtype=float), ok, converged, condition, cost)


def _pseudorange_jacobian(point: np.ndarray, s: np.ndarray, tau: np.ndarray, dim: int) -> np.ndarray:
    """The Jacobian (n, dim) of the pseudo-ranges over [x, y, b, β(, q)] at ``point`` [x, y, b, β, q]."""
    delta = point[:2][None, :] - s
    inverse = 1.0 / np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + point[4], 1e-18))
    jacobian = np.empty((len(tau), dim))
    jacobian[:, 0:2] = delta * inverse[:, None]
    jacobian[:, 2] = 1.0
    jacobian[:, 3] = tau
    if dim == 5:
        jacobian[:, 4] = 0.5 * inverse
    return jacobian


def _condition(jacobian: np.ndarray, weight: np.ndarray, prior: np.ndarray) -> float:
    """Condition number of the whitened Jacobian with the prior rows (β, q), columns scaled to unit length."""
    scaled = np.vstack([jacobian * np.sqrt(weight)[:, None], np.diag(np.sqrt(prior))[3:]])
    norms = np.linalg.norm(scaled, axis=0)
    if not (np.all(norms > 0) and np.all(np.isfinite(scaled))):
        return math.inf
    return float(np.linalg.cond(scaled / norms))


def _clock_prior_information(drift_sigma_: float, height_q: float | None, q_sigma: float) -> np.ndarray:
    """The diagonal prior information over [x, y, b, β(, q)]: β's and q's (the offset's is negligible)."""
    prior = np.zeros(4 if height_q is not None else 5)
    prior[3] = 1.0 / drift_sigma_**2
    if height_q is None:
        prior[4] = 1.0 / q_sigma**2
    return prior


def polish_pseudoranges(sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray, sigmas: np.ndarray,
                        position: Any, clock: np.ndarray, drift_sigma_: float, height_q: float | None,
                        q_sigma: float) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """Levenberg-Marquardt on the pseudo-ranges alone (the full model with the clock priors of
    :func:`initialise_pseudoranges`) from ``position`` (m) and ``clock``: (position, clock, cost, converged),
    the cost infinite where it cannot be evaluated."""
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    centre = (weight @ s) / weight.sum()
    clock = np.asarray(clock, dtype=float)
    start = np.array([float(position[0]) - centre[0], float(position[1]) - centre[1], clock[0], clock[-1],
                      _clock_q(clock, height_q)])
    polished = _polish_pseudoranges(start, s - centre, np.asarray(ranges, dtype=float).reshape(-1),
                                    np.asarray(taus, dtype=float).reshape(-1), weight,
                                    _clock_prior_information(drift_sigma_, height_q, q_sigma), height_q)
    if polished is None:
        return np.asarray(position, dtype=float), clock, math.inf, False
    cost, point, converged, _ = polished
    return point[:2] + centre, _clock_vector(point, height_q), cost, converged


def _clock_vector(point: np.ndarray, height_q: float | None) -> np.ndarray:
    """The clock vector ``[b, q, β]`` (or ``[b, β]``) of the initialiser's parameters [x, y, b, β, q]."""
    return np.array([point[2], point[3]] if height_q is not None else [point[2], point[4], point[3]], dtype=float)


def _polish_pseudoranges(start: np.ndarray, s: np.ndarray, rho: np.ndarray, tau: np.ndarray, weight: np.ndarray,
                         prior: np.ndarray, height_q: float | None, iterations: int = INIT_LM_ITERATIONS
                         ) -> tuple[float, np.ndarray, bool, np.ndarray] | None:
    """Levenberg-Marquardt (at most ``iterations``) on the full pseudo-range model from ``start`` [x, y, b,
    β, q] (sensors ``s`` centred): (cost, parameters, converged, Jacobian (n, dim) at them), or None if it
    never evaluated."""
    dim = len(prior)
    point = np.array(start, dtype=float)
    if height_q is not None:
        point[4] = height_q
    tau_max = float(np.max(np.abs(tau))) if len(tau) else 0.0

    def evaluate(p: np.ndarray) -> tuple[float, np.ndarray]:
        delta = p[:2][None, :] - s
        distance = np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + p[4], 1e-18))
        residual = distance + p[2] + p[3] * tau - rho
        cost = float((residual * residual) @ weight + prior[3] * p[3] ** 2)
        if dim == 5:
            cost += prior[4] * p[4] ** 2
        return cost, residual

    cost, residual = evaluate(point)
    if not math.isfinite(cost):
        return None
    damping = 1e-4
    converged = False
    for _ in range(iterations):
        jacobian = _pseudorange_jacobian(point, s, tau, dim)
        weighted = jacobian * weight[:, None]
        hessian = weighted.T @ jacobian + np.diag(prior)
        gradient = weighted.T @ residual + prior * point[:dim]  # the priors' means are 0 (b has none)
        try:
            gauss_newton = -np.linalg.solve(hessian, gradient)
        except np.linalg.LinAlgError:
            break
        # the step in range units: position, offset, drift over the span, q through 1 / (2 D)
        size = math.hypot(gauss_newton[0], gauss_newton[1]) + abs(gauss_newton[2]) + abs(gauss_newton[3]) * tau_max
        if dim == 5:
            size += abs(gauss_newton[4]) * float(jacobian[:, 4].max())
        if size <= INIT_TOLERANCE:
            converged = True
            point[:dim] += gauss_newton
            cost, residual = evaluate(point)
            break
        moved = False
        while damping < 1e8:
            step = gauss_newton if damping <= 1e-12 else -np.linalg.solve(
                hessian + damping * np.diag(np.diag(hessian)), gradient)
            trial = point.copy()
            trial[:dim] += step
            trial_cost, trial_residual = evaluate(trial)
            if trial_cost <= cost:
                point, cost, residual = trial, trial_cost, trial_residual
                damping = max(damping * 0.1, 1e-12)
                moved = True
                break
            damping *= 10.0
        if not moved:
            break
    return cost, point, converged, _pseudorange_jacobian(point, s, tau, dim)


def clock_from_position(position: Any, sensors: np.ndarray, ranges: np.ndarray, taus: np.ndarray,
                        sigmas: np.ndarray, drift_sigma_: float, height_q: float | None) -> np.ndarray:
    """A clock vector for pseudo-ranges to a landmark at a known ``position`` (m): q at ``height_q`` (or
    0, the prior's mean), and (b, β) by weighted least squares on ``ρ - sqrt(d² + q) = b + β τ`` with the
    drift prior N(0, drift_sigma_²) (so a single pseudo-range gives β = 0 and b from it)."""
    q = 0.0 if height_q is None else height_q
    s = np.asarray(sensors, dtype=float).reshape(-1, 2)
    tau = np.asarray(taus, dtype=float).reshape(-1)
    weight = 1.0 / np.asarray(sigmas, dtype=float).reshape(-1) ** 2
    delta = np.asarray(position, dtype=float)[None, :2] - s
    distance = np.sqrt(np.maximum(np.einsum("ij,ij->i", delta, delta) + q, 1e-18))
    z = np.asarray(ranges, dtype=float).reshape(-1) - distance
    a, b_, c = weight.sum(), weight @ tau, weight @ (tau * tau) + 1.0 / drift_sigma_**2
    u, v = weight @ z, (weight * tau) @ z
    det = a * c - b_ * b_
    offset, drift = (c * u - b_ * v) / det, (a * v - b_ * u) / det
    return np.array([offset, drift] if height_q is not None else [offset, q, drift], dtype=float)


@dataclass
class LandmarkState:
    """Book-keeping of one landmark: its index ``j`` (keys ``L(j)`` and ``K(j)``) and held-back measurements."""

    landmark: LandmarkId
    index: int
    waiting: list[tuple[RangeMeasurement, Any, RangeSpec | PseudorangeSpec | None]] = field(default_factory=list)
    in_graph: bool = False       # L(j) is a variable of the solver
    pending: bool = False        # L(j) and its factors are queued for the next commit
    count: int = 0               # measurements received
    last_time: float = 0.0       # s
    attempts: int = 0            # initialisation attempts so far (multilateration or pseudo-ranges)
    ranges: int = 0              # measurements of each kind received
    pseudoranges: int = 0
    waiting_ranges: int = 0      # of each kind held back
    waiting_pseudoranges: int = 0
    t0: float | None = None      # s, time of the first pseudo-range (the clock's reference)
    clock: bool = False          # K(j) is a variable of the solver, or queued with its prior
    spread: SensorSpread = field(default_factory=SensorSpread)  # sensor positions of the pseudo-ranges
    # while a clock fitted at a position from ranges is unconfirmed: its pseudo-ranges' rows
    # (x, y, t - t0, range, sigma), until they alone fix the landmark (see FactorGraphBackend._check_clock)
    probation: list[tuple[float, float, float, float, float]] | None = None
    guess: tuple[np.ndarray, np.ndarray] | None = None  # the last pseudo-range attempt's (position, clock)
    last_estimate: Estimate | None = None  # the last estimate read from the solver (FactorGraphBackend._estimate)
    checkable: bool = False  # last_estimate is the current one (no measurement added since): the consistency check

    @property
    def key(self) -> int:
        return L(self.index)

    @property
    def clock_key(self) -> int:
        return K(self.index)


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
        _check_clock(parsed, cls.type_name, where(config, "clock_noise"))
        return cls(**parsed)

    def __init__(self, **config: Any) -> None:
        super().__init__()
        self.config: dict[str, Any] = dict(config)
        self.monitor = InnovationMonitor(config["consistency"], config["consistency_window"],
                                         config["consistency_inflation"])
        _check_robust(config, self.type_name, "<config>")
        _check_clock(config, self.type_name, "<config>")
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
        self._range_sum, self._range_count = 0.0, 0  # m, for the mean measured range (ranges only)
        # pseudo-ranges: q fixed by height_difference (m²) or estimated; the clock priors' sigmas
        height = config["height_difference"]
        self.height_q: float | None = None if height is None else float(height) ** 2
        self.drift_sigma = drift_sigma(config)  # m/s
        self.q_sigma = float(config["height_prior_sigma"])  # m²
        self.speed_of_sound = float(config["speed_of_sound"])  # m/s
        self.latency_sigma = float(config["latency_sigma"])  # s; 0: no latency δ in the clocks
        self.latency = self.latency_sigma > 0.0
        sigmas = ([CLOCK_OFFSET_PRIOR_SIGMA] + ([self.q_sigma] if self.height_q is None else [])
                  + ([self.latency_sigma] if self.latency else []) + [self.drift_sigma])
        self._clock_prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas))
        self.failure: str | None = None  # message of the last failed solver step, None after a success
        self.failures = 0
        self.reseeds = 0  # landmarks moved to their pseudo-range solution (_check_clock)

    # ------------------------------------------------------------------ solver interface
    @abstractmethod
    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | None],
                values: gtsam.Values) -> None:
        """Add ``factors`` (``specs[i]`` is factor i's RangeSpec when it may be merged into a block, else
        None) and new ``values`` to the solver; RuntimeError or IndexError (gtsam's), with the solver state
        unchanged, on failure."""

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

    def accepts_unsorted(self) -> bool:
        """With known poses any time order is accepted (module docstring); in SLAM, non-decreasing times only."""
        return self.poses_mode == "known"

    def add(self, measurement: RangeMeasurement) -> None:
        """Queue a measurement without solving; the next :meth:`update` or :meth:`estimate` solves.

        Same checks as :meth:`update`; use it to load many measurements into ``batch`` cheaply.
        """
        self._check(measurement)
        state = self._landmarks.get(measurement.landmark)
        if state is not None:
            state.checkable = False  # its last estimate will be out of date
        self._ingest(measurement)
        self._last_time = max(self._last_time, measurement.time)

    def _update(self, measurement: RangeMeasurement) -> Estimate:
        self._observe(measurement)
        self._ingest(measurement)
        self._flush()
        return self._estimate(self._landmarks[measurement.landmark])

    def _observe(self, m: RangeMeasurement) -> None:
        """The consistency check of a known-pose range against its landmark's last estimate (module docstring)."""
        state = self._landmarks.get(m.landmark)
        if (not self.monitor.enabled or self.poses_mode != "known" or m.kind != RANGE or state is None
                or not state.checkable or state.last_estimate is None):
            return
        last = state.last_estimate
        cal = last.info.get("calibration")
        scale, offset = (1.0, 0.0) if cal is None else (cal["scale"], cal["offset"])
        sx, sy = m.sensor_xy
        dx, dy = float(last.position[0]) - sx, float(last.position[1]) - sy
        d = math.hypot(dx, dy)
        if d < MIN_DISTANCE:
            return
        ux, uy = dx / d, dy / d
        inflation = self.monitor.inflation(m.landmark)  # the marginal covariance is the reported one less b² I
        (cxx, cxy), (_, cyy) = last.covariance.tolist()
        spread = (cxx - inflation) * ux * ux + 2.0 * cxy * ux * uy + (cyy - inflation) * uy * uy
        self.monitor.observe(m.landmark, m.range - (scale * d + offset), scale * scale * spread + m.sigma * m.sigma)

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

    def _queue(self, factor: gtsam.NonlinearFactor, spec: RangeSpec | PseudorangeSpec | None = None) -> None:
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

    def _pseudorange_factor(self, m: RangeMeasurement, state: LandmarkState
                            ) -> tuple[gtsam.NonlinearFactor, PseudorangeSpec | None]:
        """The pseudo-range factor of ``m`` (on ``L(j)``, ``K(j)`` and, in SLAM, the latest pose) and, when
        it may later be merged into a block, its PseudorangeSpec."""
        noise = self._noise(m.sigma)
        tau = m.time - state.t0
        if self.poses_mode == "odometry":
            if not self._pose_times:
                self._start_pose(m.time, m)
            pose_key = X(len(self._pose_times) - 1)  # the latest pose at or before m.time
            return pseudorange_pose_factor(pose_key, state.key, state.clock_key, m.sensor_offset, tau, m.range,
                                           self.height_q, noise, m.sensor_velocity, self.latency), None
        sensor = m.sensor_xy
        velocity = NO_VELOCITY if m.sensor_velocity is None else m.sensor_velocity
        # with robust noise the spec serves isam2's numpy re-folds only (the factor is never merged)
        spec = PseudorangeSpec(state.key, state.clock_key, sensor, tau, m.range, m.sigma, velocity)
        return pseudorange_factor(state.key, state.clock_key, sensor, tau, m.range, self.height_q, noise, velocity,
                                  self.latency), spec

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
        pseudo = m.kind == PSEUDORANGE
        if pseudo:
            if state.t0 is None:
                state.t0 = m.time
            factor, spec = self._pseudorange_factor(m, state)
            state.pseudoranges += 1
            state.spread.add(*m.sensor_xy)
        else:
            factor, spec = self._range_factor(m, state.key)
            state.ranges += 1
            self._range_sum += m.range
            self._range_count += 1
        state.last_time = m.time if state.count == 0 else max(state.last_time, m.time)
        state.count += 1
        if state.in_graph or state.pending:
            if pseudo and not state.clock:  # the first pseudo-range of a landmark located by ranges
                self._queue_clock(state, clock_from_position(self._current_point(state), [m.sensor_xy], [m.range],
                                                             [m.time - state.t0], [m.sigma], self.drift_sigma,
                                                             self.height_q))
                state.probation = []
            if pseudo and state.probation is not None:
                state.probation.append((*m.sensor_xy, m.time - state.t0, m.range, m.sigma))
                self._check_clock(state)
            elif not pseudo and self.calibration != "none" and not self._calibration_in_graph:
                self._queue_calibration()  # the first range of a landmark located by pseudo-ranges
            self._queue(factor, spec)
        else:
            state.waiting.append((m, factor, spec))
            if pseudo:
                state.waiting_pseudoranges += 1
            else:
                state.waiting_ranges += 1
            self._try_initialise(state, m.kind)

    def _try_initialise(self, state: LandmarkState, kind: str = RANGE) -> None:
        """Initialise ``state`` from its held-back measurements of ``kind`` if they fix it: multilateration
        for ranges, :func:`initialise_pseudoranges` for pseudo-ranges. The landmark, its prior, the
        calibration (first ranges in the graph) and its clock (if it has pseudo-ranges: from that
        initialiser, else fitted at the multilaterated position) then enter with all its held-back factors."""
        found = self._initial_from_pseudoranges(state) if kind == PSEUDORANGE else self._initial_from_ranges(state)
        if found is None:
            return
        position, clock = found
        self._new_values.insert(state.key, np.asarray(position, dtype=float))
        if self.prior:
            self._queue(gtsam.PriorFactorPoint2(state.key, self.initial_position, self._prior_noise))
        if state.waiting_ranges and self.calibration != "none" and not self._calibration_in_graph:
            self._queue_calibration()
        if state.waiting_pseudoranges:
            if clock is None:  # located by ranges: fit the clock there, and check it later
                sensors, taus, ranges, sigmas = self._waiting_pseudoranges(state)
                clock = clock_from_position(position, sensors, ranges, taus, sigmas, self.drift_sigma, self.height_q)
                state.probation = [(*m.sensor_xy, m.time - state.t0, m.range, m.sigma) for m, _, _ in state.waiting
                                   if m.kind == PSEUDORANGE]
            self._queue_clock(state, clock)
        for _, factor, spec in state.waiting:
            self._queue(factor, spec)
        state.waiting = []
        state.waiting_ranges = state.waiting_pseudoranges = 0
        state.pending = True

    def _initial_from_ranges(self, state: LandmarkState) -> tuple[np.ndarray, None] | None:
        """The multilaterated position of the held-back ranges once it is trustworthy, else None."""
        n = state.waiting_ranges
        # Multilateration is O(n); past 64 held-back measurements retry only at every ~3 % growth.
        if n < 3 or (n > 64 and n % max(1, n // 32) != 0):
            return None
        state.attempts += 1
        waiting = (state.waiting if not state.waiting_pseudoranges
                   else [w for w in state.waiting if w[0].kind != PSEUDORANGE])
        rows = np.array([(*w[0].sensor_xy, w[0].range, w[0].sigma) for w in waiting])
        sensors, ranges, weights = rows[:, :2], rows[:, 2], 1.0 / rows[:, 3] ** 2
        result = multilaterate(sensors, ranges, weights, min_spread=self.config["min_spread"],
                               max_condition=self.config["max_condition"])
        return (np.asarray(result.position, dtype=float), None) if result.ok else None

    def _initial_from_pseudoranges(self, state: LandmarkState) -> tuple[np.ndarray, np.ndarray] | None:
        """Position and clock from the held-back pseudo-ranges (:func:`initialise_pseudoranges`) once the
        sensor path spreads in both directions (:class:`backends.clock.SensorSpread`) and they fix
        them, else None."""
        n = state.waiting_pseudoranges
        # O(n) and a few ms; past 64 held-back pseudo-ranges retry only at every ~3 % growth
        if (n < (4 if self.height_q is not None else 5) or (n > 64 and n % max(1, n // 32) != 0)
                or state.spread.geometry(self.config["min_spread"]) != GEOMETRY_OK):
            return None
        state.attempts += 1
        sensors, taus, ranges, sigmas = self._waiting_pseudoranges(state)
        result = self._pseudorange_attempt(state, sensors, taus, ranges, sigmas)
        return (result.position, result.clock) if result.ok else None

    def _pseudorange_attempt(self, state: LandmarkState, sensors: np.ndarray, taus: np.ndarray, ranges: np.ndarray,
                             sigmas: np.ndarray) -> PseudorangeInit:
        """:func:`initialise_pseudoranges` warm-started from the landmark's previous attempt."""
        result = initialise_pseudoranges(sensors, ranges, taus, sigmas, self.drift_sigma, self.height_q,
                                         self.q_sigma, self.config["max_condition"], state.guess)
        state.guess = None if result.ok or not np.all(np.isfinite(result.position)) else (result.position,
                                                                                           result.clock)
        return result

    def _check_clock(self, state: LandmarkState) -> None:
        """A landmark located by ranges whose clock was fitted there: once its pseudo-ranges alone fix it
        (:func:`initialise_pseudoranges` accepts them), compare their cost at that solution with the cost of
        the local minimum reached from the current estimate (:func:`polish_pseudoranges`); if the latter is
        worse by more than ``RESEED_MARGIN``, the current estimate is in the wrong basin (ranges are far
        less precise), and the landmark and clock move to the pseudo-range solution (:meth:`_reseed`).
        Checked once; retried at every ~3 % growth of its pseudo-ranges until then."""
        rows = state.probation
        assert rows is not None
        n = len(rows)
        if (n < (4 if self.height_q is not None else 5) or (n > 64 and n % max(1, n // 32) != 0)
                or state.spread.geometry(self.config["min_spread"]) != GEOMETRY_OK):
            return
        state.attempts += 1
        data = np.array(rows)
        sensors, taus, ranges, sigmas = data[:, :2], data[:, 2], data[:, 3], data[:, 4]
        result = self._pseudorange_attempt(state, sensors, taus, ranges, sigmas)
        if not result.ok:
            return
        queued = self._new_values.exists(state.clock_key)  # the clock may still wait for a commit
        try:
            clock = (np.asarray(self._new_values.atVector(state.clock_key), dtype=float) if queued
                     else self._vector(state.clock_key))
        except EstimationError:  # the solver cannot answer now (a failed update): check again later
            return
        state.probation = None
        _, _, cost_here, _ = polish_pseudoranges(sensors, ranges, taus, sigmas, self._current_point(state), clock,
                                                 self.drift_sigma, self.height_q, self.q_sigma)
        if not cost_here > result.cost + RESEED_MARGIN:
            return
        self.reseeds += 1
        moved = {state.key: np.asarray(result.position, dtype=float), state.clock_key: self._full_clock(result.clock)}
        for key in [key for key in moved if self._new_values.exists(key)]:  # queued: start there
            self._new_values.update(key, moved.pop(key))
        if moved:
            self._reseed(moved)

    def _reseed(self, values: dict[int, np.ndarray]) -> None:
        """Move committed variables (key -> value) to new values: the solver continues from there."""
        raise NotImplementedError(f"{self.type_name} cannot move committed variables")

    def _waiting_pseudoranges(self, state: LandmarkState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The held-back pseudo-ranges as columns: sensors (n, 2) in m, times since t₀ (s), pseudo-ranges
        and sigmas (m)."""
        t0 = state.t0
        rows = np.array([(*m.sensor_xy, m.time - t0, m.range, m.sigma) for m, _, _ in state.waiting
                         if m.kind == PSEUDORANGE])
        return rows[:, :2], rows[:, 2], rows[:, 3], rows[:, 4]

    def _current_point(self, state: LandmarkState) -> np.ndarray:
        """The landmark's current estimate (m): queued, or the solver's (where it cannot answer, the last
        estimate read from it, or the prior's mean)."""
        if self._new_values.exists(state.key):
            return np.asarray(self._new_values.atPoint2(state.key), dtype=float)
        try:
            return self._point(state.key)
        except EstimationError:
            return state.last_estimate.position if state.last_estimate is not None else self.initial_position

    def _queue_calibration(self) -> None:
        """Queue the calibration variable and the priors of its components."""
        initial, priors = self._calibration_initial()
        self._new_values.insert(self._ensure_calibration(), initial)
        for i, (mean, sigma) in enumerate(priors):
            if sigma is not None:
                self._queue(_component_prior(self._calibration_key, len(priors), i, mean, sigma))
        self._calibration_in_graph = True

    def _full_clock(self, clock: np.ndarray) -> np.ndarray:
        """A clock vector of the initialisers (``[b, q, β]`` or ``[b, β]``, no latency) in the graph's layout:
        with a latency, δ = 0 inserted before β."""
        clock = np.asarray(clock, dtype=float)
        if self.latency and len(clock) < clock_dimension(self.height_q, True):
            clock = np.concatenate([clock[:-1], [0.0], clock[-1:]])
        return clock

    def _queue_clock(self, state: LandmarkState, clock: np.ndarray) -> None:
        """Queue ``K(j)`` at ``clock`` (an initialiser's, :meth:`_full_clock`) and its prior: the offset's very
        weak one about its initial value, β ~ N(0, drift_sigma²), q ~ N(0, height_prior_sigma²) and
        δ ~ N(0, latency_sigma²) (one diagonal prior)."""
        clock = self._full_clock(clock)
        mean = np.zeros(len(clock))
        mean[0] = clock[0]
        self._new_values.insert(state.clock_key, clock)
        self._queue(gtsam.PriorFactorVector(state.clock_key, mean, self._clock_prior_noise))
        state.clock = True

    def _flush(self) -> None:
        """Commit the queued factors and values to the solver, or keep them queued if it fails."""
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        try:
            self._commit(self._new_factors, self._new_specs, self._new_values)
        except (RuntimeError, IndexError) as exc:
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

    def _clock_info(self, state: LandmarkState) -> dict[str, float | None]:
        """:func:`backends.clock.clock_info` of the landmark's clock: the estimate and its marginal sigmas,
        or the prior (offset 0 with an infinite sigma) while ``K(j)`` is not in the solver."""
        key = state.clock_key
        fixed = self.height_q is not None
        if state.clock and state.in_graph and not self._new_values.exists(key):
            vec = self._vector(key)
            sig = np.sqrt(np.maximum(np.diag(self._marginal_covariance(key)), 0.0))
            q, q_sigma = (self.height_q, None) if fixed else (float(vec[1]), float(sig[1]))
            lag, lag_sigma = (float(vec[-2]), float(sig[-2])) if self.latency else (None, None)
            return clock_info(vec[0], sig[0], vec[-1], sig[-1], q, q_sigma, state.t0, self.speed_of_sound, lag,
                              lag_sigma)
        q, q_sigma = (self.height_q, None) if fixed else (0.0, self.q_sigma)
        lag, lag_sigma = (0.0, self.latency_sigma) if self.latency else (None, None)
        return clock_info(0.0, math.inf, 0.0, self.drift_sigma, q, q_sigma, state.t0, self.speed_of_sound, lag,
                          lag_sigma)

    def _estimate(self, state: LandmarkState) -> Estimate:
        """The landmark's estimate from the solver; if the solver cannot answer (EstimationError: it failed and
        is not restored yet), the last one read from it (or the prior) with status ``indeterminate``."""
        try:
            estimate = self._read_estimate(state)
        except EstimationError as exc:
            message = self.failure or str(exc)  # why the solver cannot answer, rather than that it cannot
            last = state.last_estimate
            info = {**(last.info if last is not None else {}), "measurements": state.count,
                    "measurements_by_kind": {RANGE: state.ranges, PSEUDORANGE: state.pseudoranges},
                    "status": "indeterminate", "initialised": state.in_graph, "failure": message}
            if last is None:
                return Estimate(self.initial_position, self.initial_covariance, state.last_time, state.landmark, info)
            return Estimate(last.position, last.covariance, state.last_time, state.landmark, info)
        if state.in_graph:
            state.last_estimate = estimate
            state.checkable = True
        return estimate

    def _read_estimate(self, state: LandmarkState) -> Estimate:
        info: dict[str, Any] = {"measurements": state.count,
                                "measurements_by_kind": {RANGE: state.ranges, PSEUDORANGE: state.pseudoranges}}
        if state.in_graph:
            position = self._point(state.key)
            covariance = self._marginal_covariance(state.key)
            info["status"] = "ok" if self.failure is None else "indeterminate"
        else:
            position, covariance = self.initial_position, self.initial_covariance
            info["status"] = "indeterminate" if state.pending else "waiting for geometry"
        info["initialised"] = state.in_graph
        if self.failure is not None:
            info["failure"] = self.failure
        if self.calibration != "none":
            info["calibration"] = self._calibration_info()
        if state.pseudoranges:
            info["clock"] = self._clock_info(state)
        if state.in_graph:
            covariance = self.monitor.report(state.landmark, covariance, info)
        return Estimate(position, covariance, state.last_time, state.landmark, info)


def _check_robust(config: Mapping[str, Any], type_name: str, location: str) -> None:
    if config["robust"] == "none" and config["robust_param"] is not None:
        raise ConfigError(f"{location}: key 'robust_param' of type {type_name!r} is {config['robust_param']!r} "
                          f"but robust is 'none'; set robust to one of "
                          f"{', '.join(repr(r) for r in ROBUST_MODES[1:])} or remove robust_param")


def _check_clock(config: Mapping[str, Any], type_name: str, location: str) -> None:
    if config["clock_noise"] > 0:
        raise ConfigError(f"{location}: key 'clock_noise' of type {type_name!r} is {config['clock_noise']!r}, but "
                          f"the smoothers model a constant clock drift: a random walk of the clock offset is not "
                          f"supported by {type_name!r} yet; set clock_noise to 0")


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

