"""The oracle front-end: the true distance, corrupted as configured, to test backends without a network."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mono_ssl.config import Param, non_negative, positive
from mono_ssl.errors import MeasurementError
from mono_ssl.types import RangeEstimate

from .base import RangeFrontend, SegmentContext


def _rate(x: float) -> bool:
    return 0.0 <= x <= 1.0


def _interval(v: tuple[float, float]) -> bool:
    return 0.0 <= v[0] <= v[1]


class OracleFrontend(RangeFrontend):
    """Range = (1 + scale_error) * d + bias + N(0, noise_std²), with d the true 2-D distance (m) from the
    segment's sensor position (``context.sensor_position``) to ``source``; with probability
    ``outlier_rate`` the range is instead drawn uniformly from ``outlier_range``. Ranges are clipped at
    0 m. The reported sigma is ``sigma`` (m), or ``noise_std`` when that is null. An all-zero segment
    gives ``None`` (no signal), so the pipeline's skip path can be exercised. The source's height is
    ignored: localisation is 2-D.
    """

    type_name = "oracle"
    params = {
        "source": Param(kind="vector", length=2, doc="true source (x, y) in the global frame, m"),
        "noise_std": Param(0.05, "float", "standard deviation of the Gaussian range noise, m", check=non_negative,
                           check_doc=">= 0"),
        "bias": Param(0.0, "float", "constant range bias added to every range, m"),
        "scale_error": Param(0.0, "float", "relative scale error: range = (1 + scale_error) * distance",
                             check=lambda x: x > -1.0, check_doc="> -1"),
        "outlier_rate": Param(0.0, "float", "probability that a range is an outlier", check=_rate,
                              check_doc="in [0, 1]"),
        "outlier_range": Param((0.0, 6.0), "vector", "[min, max] of the uniform outlier ranges, m", length=2,
                               check=_interval, check_doc="0 <= min <= max"),
        "sigma": Param(None, "float", "the sigma reported with each range, m (null: noise_std)", check=positive,
                       check_doc="> 0", nullable=True),
        "seed": Param(None, "int", "seed of the noise generator (null: nondeterministic)", nullable=True),
    }

    def __init__(self, *, source: tuple[float, float], noise_std: float, bias: float, scale_error: float,
                 outlier_rate: float, outlier_range: tuple[float, float], sigma: float | None,
                 seed: int | None) -> None:
        self.source = np.asarray(source, dtype=float)
        self.noise_std = float(noise_std)
        self.bias = float(bias)
        self.scale_error = float(scale_error)
        self.outlier_rate = float(outlier_rate)
        self.outlier_range = (float(outlier_range[0]), float(outlier_range[1]))
        reported = self.noise_std if sigma is None else float(sigma)
        if not (math.isfinite(reported) and reported > 0):
            raise MeasurementError(f"the oracle needs a reported sigma > 0 m: set 'sigma' when noise_std is "
                                   f"{self.noise_std!r}")
        self.sigma = reported
        self._rng = np.random.default_rng(seed)

    def estimate(self, audio: Any, fs: int, context: SegmentContext | None = None) -> RangeEstimate | None:
        """The corrupted true range from ``context.sensor_position`` (m); None for an all-zero segment."""
        samples = np.asarray(audio, dtype=float)
        if samples.size == 0:
            raise MeasurementError("audio segment is empty")
        if not np.all(np.isfinite(samples)):
            raise MeasurementError("audio segment has non-finite samples")
        if context is None or context.sensor_position is None:
            raise MeasurementError("the oracle front-end needs context.sensor_position (the pipeline sets it)")
        if not np.any(samples):
            return None
        d = float(np.hypot(*(np.asarray(context.sensor_position, dtype=float) - self.source)))
        # Draw every random number each call so that a seed gives the same noise whatever the outliers.
        noise = self._rng.normal(0.0, self.noise_std) if self.noise_std > 0 else 0.0
        is_outlier = self._rng.random() < self.outlier_rate
        outlier = self._rng.uniform(*self.outlier_range)
        rng = outlier if is_outlier else (1.0 + self.scale_error) * d + self.bias + noise
        return RangeEstimate(max(rng, 0.0), self.sigma)
