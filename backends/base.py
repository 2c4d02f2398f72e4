"""The abstract range-only backend every estimator implements, and what all of them share: the landmark
prior's parameters and the error for a landmark never measured."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

from mono_ssl.config import Param
from mono_ssl.errors import MeasurementError, UnknownLandmarkError
from mono_ssl.registry import Configurable
from mono_ssl.types import Estimate, LandmarkId, RangeMeasurement


def is_spd_2x2(m: Any) -> bool:
    """True for a finite, symmetric (to 1e-9 relative), positive definite 2x2 matrix (tuple of tuples)."""
    (a, b), (c, d) = m
    if not all(math.isfinite(v) for v in (a, b, c, d)):
        return False
    symmetric = abs(b - c) <= 1e-9 * max(abs(a), abs(d), 1e-300)
    return symmetric and a > 0.0 and a * d - b * c > 0.0


#: The landmark prior ``N(initial_position, initial_covariance)``, declared once for every backend. The
#: defaults are the paper's (Sec. IV-A: "initialized with the sound source at (1,1) and the covariance
#: matrix as the identity matrix"); each family says in its own parameters how it uses the prior.
LANDMARK_PRIOR_PARAMS: dict[str, Param] = {
    "initial_position": Param((1.0, 1.0), "vector", "prior mean (x, y) of a new landmark, m (the paper's room)",
                              length=2),
    "initial_covariance": Param(((1.0, 0.0), (0.0, 1.0)), "matrix", "prior covariance of a new landmark, m²",
                                length=2, check=is_spd_2x2, check_doc="symmetric positive definite"),
}


def unknown_landmark(landmark: Any, known: list[LandmarkId]) -> UnknownLandmarkError:
    """The error for the estimate of a landmark that was never measured, naming the ``known`` ones."""
    seen = ", ".join(repr(k) for k in known) or "none yet"
    return UnknownLandmarkError(f"unknown landmark {landmark!r}; known landmarks: {seen}")


class Backend(Configurable, ABC):
    """Fuses range measurements from known (or odometry-linked) robot poses into landmark positions.

    A subclass keeps one state per landmark in ``_states`` (landmark id -> state, in order of first
    measurement) and implements :meth:`_update` and :meth:`_estimate` (the estimate read from one
    state); :meth:`update` checks the measurement first, so a rejected measurement leaves the state
    untouched, and :meth:`estimate` refuses a landmark that has no state.

    Time order: a backend whose :meth:`accepts_unsorted` is false (the filters, whose state is the posterior
    given the past, and the smoothers in range-only SLAM, where a measurement attaches to the latest pose)
    refuses a measurement earlier than the latest one with a MeasurementError ("time went backwards ...");
    sort a log by time before feeding it. One whose result does not depend on the order (the smoothers with
    known poses) accepts any order.
    """

    def __init__(self) -> None:
        self._last_time = -math.inf  # the latest measurement time so far, s
        self._states: dict[LandmarkId, Any] = {}  # landmark id -> its state, in order of first measurement

    def accepts_unsorted(self) -> bool:
        """Whether measurements may come in any time order (False: non-decreasing times only)."""
        return False

    def update(self, measurement: RangeMeasurement) -> Estimate:
        """Fuse one measurement; return the estimate of that measurement's landmark."""
        self._check(measurement)
        estimate = self._update(measurement)
        self._last_time = max(self._last_time, measurement.time)
        return estimate

    def update_many(self, measurements: Sequence[RangeMeasurement]) -> Estimate:
        """Fuse measurements that arrive together (one segment's, from several front-ends), in the given order;
        return the estimate of the last one's landmark.

        Every measurement is checked first, as :meth:`update` checks one (and the times must not decrease
        within the group unless :meth:`accepts_unsorted`), so a refused one leaves the state untouched. The
        result is that of :meth:`update` on each in turn; here it is exactly that, while a backend whose
        solve costs more than taking a measurement in (the smoothers) solves once for the group.
        """
        group = self._check_many(measurements)
        estimate = None
        for m in group:
            estimate = self._update(m)
            self._last_time = max(self._last_time, m.time)
        return estimate

    def _check_many(self, measurements: Sequence[RangeMeasurement]) -> list[RangeMeasurement]:
        """:meth:`_check` each of ``measurements``, each against the times before it; the list, or the first
        refusal (MeasurementError) with no state changed."""
        group = list(measurements)
        if not group:
            raise MeasurementError("update_many needs at least one measurement, got none")
        latest = self._last_time
        try:
            for m in group:
                self._check(m)
                self._last_time = max(self._last_time, m.time)
        finally:
            self._last_time = latest
        return group

    def _check(self, measurement: RangeMeasurement) -> None:
        """Reject a non-measurement, or one earlier than the latest one unless :meth:`accepts_unsorted`,
        before any state changes."""
        if not isinstance(measurement, RangeMeasurement):
            raise MeasurementError(f"expected a RangeMeasurement, got {type(measurement).__name__}")
        if measurement.time < self._last_time and not self.accepts_unsorted():
            raise MeasurementError(f"time went backwards: measurement at t={measurement.time:.6f} s after "
                                   f"t={self._last_time:.6f} s; the state is unchanged")

    def estimate(self, landmark: LandmarkId = 0) -> Estimate:
        """The current position (m) and covariance (m², inflated by the consistency check where it rejected
        a window) of ``landmark``; UnknownLandmarkError if never measured."""
        return self._estimate(landmark, self._state(landmark))

    def landmarks(self) -> list[LandmarkId]:
        """The landmark ids seen so far, in order of first measurement."""
        return list(self._states)

    def _state(self, landmark: LandmarkId) -> Any:
        """The state of ``landmark``; UnknownLandmarkError if it has none."""
        state = self._states.get(landmark)
        if state is None:
            raise unknown_landmark(landmark, self.landmarks())
        return state

    @abstractmethod
    def _update(self, measurement: RangeMeasurement) -> Estimate:
        """Fuse a checked measurement (its time is not before the previous one unless :meth:`accepts_unsorted`)."""

    @abstractmethod
    def _estimate(self, landmark: LandmarkId, state: Any) -> Estimate:
        """The estimate of ``landmark`` read from its ``state`` (an entry of ``_states``)."""
