"""The abstract range-only backend every estimator implements."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable

from mono_ssl.errors import MeasurementError
from mono_ssl.registry import Configurable
from mono_ssl.types import Estimate, LandmarkId, RangeMeasurement


class Backend(Configurable, ABC):
    """Fuses range measurements from known (or odometry-linked) robot poses into landmark positions.

    Subclasses implement :meth:`_update`, :meth:`estimate` and :meth:`landmarks`; :meth:`update`
    checks the measurement first, so a rejected measurement leaves the state untouched.

    Time order: a backend whose :meth:`accepts_unsorted` is false (the filters, whose state is the posterior
    given the past, and the smoothers in range-only SLAM, where a measurement attaches to the latest pose)
    refuses a measurement earlier than the latest one with a MeasurementError ("time went backwards ...");
    sort a log by time before feeding it. One whose result does not depend on the order (the smoothers with
    known poses) accepts any order.
    """

    def __init__(self) -> None:
        self._last_time = -math.inf  # the latest measurement time so far, s

    def accepts_unsorted(self) -> bool:
        """Whether measurements may come in any time order (False: non-decreasing times only)."""
        return False

    def update(self, measurement: RangeMeasurement) -> Estimate:
        """Fuse one measurement; return the estimate of that measurement's landmark."""
        self._check(measurement)
        estimate = self._update(measurement)
        self._last_time = max(self._last_time, measurement.time)
        return estimate

    def _check(self, measurement: RangeMeasurement) -> None:
        """Reject a non-measurement, or one earlier than the latest one unless :meth:`accepts_unsorted`,
        before any state changes."""
        if not isinstance(measurement, RangeMeasurement):
            raise MeasurementError(f"expected a RangeMeasurement, got {type(measurement).__name__}")
        if measurement.time < self._last_time and not self.accepts_unsorted():
            raise MeasurementError(f"time went backwards: measurement at t={measurement.time:.6f} s after "
                                   f"t={self._last_time:.6f} s; the state is unchanged")

    def update_many(self, measurements: Iterable[RangeMeasurement]) -> list[Estimate]:
        """Fuse measurements in order; one estimate per measurement."""
        return [self.update(m) for m in measurements]

    @abstractmethod
    def _update(self, measurement: RangeMeasurement) -> Estimate:
        """Fuse a checked measurement (its time is not before the previous one unless :meth:`accepts_unsorted`)."""

    @abstractmethod
    def estimate(self, landmark: LandmarkId = 0) -> Estimate:
        """The current estimate of ``landmark``; UnknownLandmarkError if never measured."""

    @abstractmethod
    def landmarks(self) -> list[LandmarkId]:
        """The landmark ids seen so far, in order of first appearance."""
