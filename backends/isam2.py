"""``isam2``: the gtsam iSAM2 range-only smoother with a flat per-update cost.

The factor graph is built by :mod:`backends.factor_graph`. Plain iSAM2 slows down linearly here: every
range factor touches the one landmark variable, so each update re-eliminates a clique holding all of
them. With known poses this backend therefore SUMMARISES: every ``summarize_every`` factors it checks
whether the linearisation is stable, i.e. every landmark moved less than ``summarize_tolerance`` (m)
since the previous check and its marginal sigma is below that tolerance too. If so, it linearises the
whole active graph at the current estimate, folds it into one dense Gaussian (``HessianFactor``) on the
landmarks, the calibration and the anchor, wraps it in a ``LinearContainerFactor`` (the marginal at a
fixed linearisation point) and restarts iSAM2 on that one factor. The answer then differs from the full
nonlinear solution only through the fixed linearisation of the summarised factors, whose range
directions are off by about sigma / distance (measured: < 1e-5 m from ``batch`` on 2,000 ranges), and the
robust weights of summarised factors are frozen at their values then. The per-update cost is then
bounded by ``summarize_every`` factors. A landmark whose sigma never drops below the tolerance (poor
geometry) is never summarised and costs what plain iSAM2 costs. In SLAM mode (``poses: odometry``)
nothing is summarised.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from mono_ssl.config import Param, positive
from mono_ssl.errors import EstimationError

from .factor_graph import GRAPH_PARAMS, FactorGraphBackend

#: Forced relinearisations after a landmark enters the graph: iSAM2 takes one Gauss-Newton step per
#: update, and the multilateration guess can be decimetres off with noisy ranges.
INIT_ITERATIONS = 3


#: Relinearisation threshold of the calibration variable relative to ``relinearize_threshold``.
CALIBRATION_THRESHOLD_FACTOR = 10.0


def _non_negative_int(x: Any) -> bool:
    return x >= 0


def _at_least_one(x: Any) -> bool:
    return x >= 1


class ISAM2Backend(FactorGraphBackend):
    """Incremental smoothing (iSAM2) of the range-only factor graph; see the module docstring."""

    type_name = "isam2"
    params = {
        **GRAPH_PARAMS,
        "relinearize_threshold": Param(0.001, "float", "ISAM2Params relinearisation threshold (tangent units: "
                                       "m, rad)", check=positive, check_doc="> 0"),
        "relinearize_skip": Param(1, "int", "ISAM2Params relinearizeSkip: check relinearisation every n updates",
                                  check=_at_least_one, check_doc=">= 1"),
        "summarize_every": Param(50, "int", "known poses: try to summarise the active graph every n factors; "
                                 "0 disables (plain iSAM2, cost grows with n)", check=_non_negative_int,
                                 check_doc=">= 0"),
        "summarize_tolerance": Param(0.02, "float", "summarise only once every landmark moved less than "
                                     "this since the previous check and its sigma is below it, m",
                                     check=positive, check_doc="> 0"),
    }

    def __init__(self, relinearize_threshold: float, relinearize_skip: int, summarize_every: int,
                 summarize_tolerance: float, **graph: Any) -> None:
        super().__init__(**graph)
        self._isam_params = gtsam.ISAM2Params()
        self._isam_params.setRelinearizeThreshold(self._thresholds(relinearize_threshold))
        self._isam_params.relinearizeSkip = relinearize_skip
        self.summarize_every = summarize_every
        self.summarize_tolerance = summarize_tolerance
        self._isam = gtsam.ISAM2(self._isam_params)
        self._graph = gtsam.NonlinearFactorGraph()  # the factors in the current iSAM2 (for rebuilds, summaries)
        self._theta = gtsam.Values()  # a value for every variable in it (initial guesses or a summary point)
        self._active = 0  # range and prior factors since the last summary
        self._next_check = summarize_every
        self._check_positions: dict[int, np.ndarray] | None = None
        self.summaries = 0

    def _thresholds(self, threshold: float) -> gtsam.ISAM2ThresholdMap:
        """Per-variable-type relinearisation thresholds.

        The range error is linear in scale and offset (only their product with the landmark's distance
        is not), so the calibration is relinearised at CALIBRATION_THRESHOLD_FACTOR times the threshold:
        with Python calibration factors every relinearisation of it re-evaluates all of them.
        """
        dims = {"scale": 1, "offset": 1, "scale_offset": 2}.get(self.calibration, 1)
        out = gtsam.ISAM2ThresholdMap()
        for sym, dim, factor in (("l", 2, 1.0), ("x", 3, 1.0), ("a", 3, 1.0),
                                 ("c", dims, CALIBRATION_THRESHOLD_FACTOR)):
            out.insert((sym, np.full(dim, threshold * factor)))
        return out

    # ------------------------------------------------------------------ solver
    def _commit(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        new_landmark = any(gtsam.Symbol(k).chr() == ord("l") for k in values.keys())
        try:
            self._isam.update(factors, values)
            for _ in range(INIT_ITERATIONS if new_landmark else 0):
                self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except RuntimeError:
            self._rebuild()
            raise
        self._graph.push_back(factors)
        self._theta.insert(values)
        self._active += factors.size()
        if self.poses_mode == "known" and self.summarize_every > 0 and self._active >= self._next_check:
            self._maybe_summarise()

    def _rebuild(self) -> None:
        """A fresh iSAM2 on the committed graph: a failed update may have left the old one inconsistent."""
        self._isam = gtsam.ISAM2(self._isam_params)
        if self._graph.size() == 0:
            return
        try:
            self._isam.update(self._graph, self._theta)
            for _ in range(INIT_ITERATIONS):
                self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except RuntimeError as exc:  # the committed graph solved before; this means a gtsam fault
            raise EstimationError(f"isam2: cannot rebuild the committed factor graph: {exc}") from exc

    def _maybe_summarise(self) -> None:
        estimate = self._isam.calculateEstimate()
        positions = {s.key: estimate.atPoint2(s.key) for s in self._landmarks.values() if s.in_graph or s.pending}
        previous = self._check_positions
        self._check_positions = positions
        # Stable linearisation: each landmark moved less than the tolerance since the previous check AND
        # its marginal sigma is below it, so the linearisation point is near the final answer (a range
        # Jacobian's direction is then off by about sigma / distance).
        stable = previous is not None and all(
            key in previous and float(np.hypot(*(pos - previous[key]))) < self.summarize_tolerance
            and float(np.sqrt(np.linalg.eigvalsh(self._isam.marginalCovariance(key))[-1])) < self.summarize_tolerance
            for key, pos in positions.items())
        if not stable:
            self._next_check = self._active + max(1, self.summarize_every // 2)
            return
        try:
            summary = gtsam.LinearContainerFactor(gtsam.HessianFactor(self._graph.linearize(estimate)), estimate)
            graph = gtsam.NonlinearFactorGraph()
            graph.add(summary)
            isam = gtsam.ISAM2(self._isam_params)
            isam.update(graph, estimate)
        except RuntimeError:  # keep the full graph; try again later
            self._next_check = self._active + self.summarize_every
            return
        self._isam, self._graph, self._theta = isam, graph, estimate
        self._active = 0
        self._next_check = self.summarize_every
        self.summaries += 1

    # ------------------------------------------------------------------ read-outs
    def _point(self, key: int) -> np.ndarray:
        return np.asarray(self._isam.calculateEstimatePoint2(key), dtype=float)

    def _vector(self, key: int) -> np.ndarray:
        return np.asarray(self._isam.calculateEstimateVector(key), dtype=float)

    def _pose(self, key: int) -> np.ndarray:
        pose = self._isam.calculateEstimatePose2(key)
        return np.array([pose.x(), pose.y(), pose.theta()])

    def _marginal_covariance(self, key: int) -> np.ndarray:
        return np.asarray(self._isam.marginalCovariance(key), dtype=float)
