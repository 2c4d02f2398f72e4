"""The factors of the gtsam range-only smoothers (:mod:`backends.smoother`): gtsam ``CustomFactor`` s with
analytic Jacobians, single and in vectorised blocks.

Ranges (m): the error ``scale * |l - m| + offset - z`` from the sensor m to the landmark l, with the
calibration vector ``C`` holding ``[scale]``, ``[offset]`` or ``[scale, offset]``
(:func:`calibrated_range_factor`; on a robot pose, m = t + R(θ) p, paper eq. 2,
:func:`calibrated_pose_range_factor`). Known-pose Gaussian ranges to one landmark merge into one factor
(:func:`range_block`, :func:`range_block_arrays`), exactly the sum of the singles.

Pseudo-ranges (m): the error ``sqrt(|l - m + δ ṁ|² + q) + b + β τ - ρ`` with the landmark's clock vector
``K = [b, q, (δ,) β]`` (``[b, (δ,) β]`` when q is fixed; :func:`clock_dimension`), τ = t - t₀ (s) and ṁ the
sensor's velocity (m/s; δ only with a latency) (:func:`pseudorange_factor`, on a robot pose
:func:`pseudorange_pose_factor`, merged: :func:`pseudorange_block`, :func:`pseudorange_block_arrays`).

Below :data:`MIN_DISTANCE` the line of sight has no direction and its Jacobian is zero.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import gtsam
import numpy as np

#: Below this distance (m) a range's direction is undefined and its Jacobian is set to zero.
MIN_DISTANCE = 1e-9

#: Known poses and Gaussian noise: committed single range factors are merged into
#: blocks of this many (one vectorised CustomFactor each), so relinearising costs one Python call per
#: block rather than per measurement.
BLOCK_SIZE = 25

#: The sensor velocity (m/s) of a measurement that carries none.
NO_VELOCITY = (0.0, 0.0)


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


class RangeSpec(NamedTuple):
    """What a known-pose range factor needs, kept so that singles can be merged into blocks and ranges
    re-folded (a NamedTuple: one is made per measurement)."""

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


def clock_q(clock: np.ndarray, height_q: float | None) -> float:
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


def component_prior(key: int, dim: int, index: int, mean: float, sigma: float) -> gtsam.NonlinearFactor:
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


