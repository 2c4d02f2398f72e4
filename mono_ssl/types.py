"""The small immutable types passed between front-ends, backends and the pipeline.

Units: metres, seconds, radians. Poses are ``(x, y, theta)`` of the robot in the global frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .errors import MeasurementError

LandmarkId = int | str

#: What a measured value means (``RangeMeasurement.kind``, ``RangeEstimate.kind``):
#:
#: * ``range``: a distance, ``measured = scale * d + offset + noise`` with ``d`` the horizontal (2-D)
#:   sensor-landmark distance (scale 1 and offset 0 unless a backend estimates them);
#: * ``pseudorange``: a time of flight in metres on an unsynchronised clock,
#:   ``measured = sqrt(d² + Δh²) + b + β (t - t₀) + noise``: the 3-D distance (``Δh`` the landmark-sensor
#:   height difference), plus the clock's offset ``b`` (m) and drift ``β`` (m/s) since the landmark's
#:   first pseudo-range at ``t₀``, each unknown and estimated per landmark by the backends.
RANGE = "range"
PSEUDORANGE = "pseudorange"
MEASUREMENT_KINDS = (RANGE, PSEUDORANGE)


def _finite_tuple(name: str, value: Any, length: int) -> tuple[float, ...]:
    try:
        values = tuple(map(float, value))
    except (TypeError, ValueError):
        raise MeasurementError(f"{name} must be a sequence of {length} numbers, got {value!r}") from None
    if len(values) != length:
        raise MeasurementError(f"{name} must have {length} elements, got {len(values)}: {value!r}")
    if not all(map(math.isfinite, values)):
        raise MeasurementError(f"{name} must be finite, got {values!r}")
    return values


def rotated_offset(theta: float, offset: tuple[float, float]) -> tuple[float, float]:
    """The robot-frame ``offset`` (m) in the global frame of a robot heading ``theta`` (rad): R(theta) p_M."""
    c, s = math.cos(theta), math.sin(theta)
    return (c * offset[0] - s * offset[1], s * offset[0] + c * offset[1])


def finite_float(name: str, value: Any) -> float:
    """``float(value)``, or MeasurementError naming ``name`` if it is not a finite number."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise MeasurementError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise MeasurementError(f"{name} must be finite, got {out!r}")
    return out


def _check_landmark(value: Any) -> LandmarkId:
    if isinstance(value, bool) or not isinstance(value, (int, str, np.integer)):
        raise MeasurementError(f"landmark must be an int or a str, got {value!r}")
    return int(value) if isinstance(value, np.integer) else value


def _check_kind(value: Any) -> str:
    if value not in MEASUREMENT_KINDS:
        raise MeasurementError(f"kind must be one of {', '.join(map(repr, MEASUREMENT_KINDS))}, got {value!r}")
    return str(value)


def _frozen_array(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: callers cannot mutate it afterwards
    if arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class RangeMeasurement:
    """One range from a robot-mounted sensor to a landmark.

    ``robot_pose`` is the robot's ``(x, y, theta)`` in the global frame at ``time`` (s, m, rad);
    ``sensor_offset`` is the sensor's ``(x, y)`` in the robot frame (the paper's p_M, eq. 2);
    ``range`` and ``sigma`` (its standard deviation) are in metres; ``kind`` says which measurement model
    ``range`` follows (:data:`RANGE` or :data:`PSEUDORANGE`, see :data:`MEASUREMENT_KINDS`). A pseudo-range
    may be negative (the clock offset is arbitrary); a range may not. ``sensor_velocity`` is the sensor's
    global ``(vx, vy)`` at ``time`` (m/s) where known (the pipeline fills it in from the poses), else None;
    a backend that estimates the latency of the measurement times against the poses needs it.
    """

    time: float
    robot_pose: tuple[float, float, float]
    range: float
    sigma: float
    sensor_offset: tuple[float, float] = (0.0, 0.0)
    landmark: LandmarkId = 0
    kind: str = RANGE
    sensor_velocity: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.sensor_velocity is not None:
            set_(self, "sensor_velocity", _finite_tuple("sensor_velocity", self.sensor_velocity, 2))
        set_(self, "time", finite_float("time", self.time))
        set_(self, "robot_pose", _finite_tuple("robot_pose", self.robot_pose, 3))
        set_(self, "sensor_offset", _finite_tuple("sensor_offset", self.sensor_offset, 2))
        kind = self.kind if self.kind is RANGE else _check_kind(self.kind)
        set_(self, "kind", kind)
        rng = finite_float("range", self.range)
        if rng < 0.0 and kind == RANGE:
            raise MeasurementError(f"range must be >= 0 m, got {rng!r}")
        set_(self, "range", rng)
        try:
            sigma = float(self.sigma)
        except (TypeError, ValueError):
            raise MeasurementError(f"sigma must be a number, got {self.sigma!r}") from None
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise MeasurementError(f"sigma must be finite and > 0 m, got {sigma!r}")
        set_(self, "sigma", sigma)
        set_(self, "landmark", _check_landmark(self.landmark))

    @property
    def sensor_position(self) -> np.ndarray:
        """The sensor's global ``(x, y)``: R(theta) p_M + p (paper eq. 2), metres."""
        return np.array(self.sensor_xy)

    @cached_property
    def sensor_xy(self) -> tuple[float, float]:
        """:attr:`sensor_position` as two floats, computed once (m)."""
        x, y, theta = self.robot_pose
        rx, ry = rotated_offset(theta, self.sensor_offset)
        return (x + rx, y + ry)


@dataclass(frozen=True)
class Estimate:
    """A landmark's position estimate: ``position`` (2,) in metres, ``covariance`` (2, 2) in m².

    ``info`` carries backend-specific extras (for example calibration estimates and their sigmas).
    """

    position: np.ndarray
    covariance: np.ndarray
    time: float
    landmark: LandmarkId = 0
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _frozen_array(self.position, (2,)))
        object.__setattr__(self, "covariance", _frozen_array(self.covariance, (2, 2)))
        object.__setattr__(self, "time", float(self.time))
        object.__setattr__(self, "info", dict(self.info))

    def error_to(self, truth: Any) -> float:
        """Euclidean distance from the estimate to a true ``(x, y)``, metres."""
        return float(np.hypot(*(self.position - np.asarray(truth, dtype=float)[:2])))


@dataclass(frozen=True)
class RangeEstimate:
    """A front-end's output for one audio segment: ``range`` and its standard deviation ``sigma`` (m), and
    the measurement model it follows (``kind``, as :attr:`RangeMeasurement.kind`)."""

    range: float
    sigma: float
    kind: str = RANGE

    def __post_init__(self) -> None:
        kind = _check_kind(self.kind)
        object.__setattr__(self, "kind", kind)
        rng = finite_float("range", self.range)
        if rng < 0.0 and kind == RANGE:
            raise MeasurementError(f"range must be >= 0 m, got {rng!r}")
        sigma = finite_float("sigma", self.sigma)
        if sigma <= 0.0:
            raise MeasurementError(f"sigma must be > 0 m, got {sigma!r}")
        object.__setattr__(self, "range", rng)
        object.__setattr__(self, "sigma", sigma)


@dataclass(frozen=True)
class SegmentContext:
    """What the pipeline knows about a segment besides its audio: its centre ``time`` (s, on the
    microphone's clock: sample ``n`` of a stream is at ``t0 + n / fs``) and the sensor's global
    ``sensor_position`` (m) there. Learned front-ends ignore it; the oracle and the time-of-arrival
    front-end use it."""

    time: float
    sensor_position: tuple[float, float] | None = None
