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

from .factor_graph import BLOCK_SIZE, GRAPH_PARAMS, FactorGraphBackend, RangeSpec, range_block

#: Forced relinearisations after a landmark enters the graph: iSAM2 takes one Gauss-Newton step per
#: update, and the multilateration guess can be decimetres off with noisy ranges.
INIT_ITERATIONS = 3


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
        self._isam_params.setRelinearizeThreshold(relinearize_threshold)
        self._isam_params.relinearizeSkip = relinearize_skip
        self.summarize_every = summarize_every
        self.summarize_tolerance = summarize_tolerance
        self._isam = gtsam.ISAM2(self._isam_params)
        self._factors: dict[int, gtsam.NonlinearFactor] = {}  # iSAM2 factor index -> factor (rebuilds, summaries)
        self._singles: list[tuple[int, RangeSpec]] = []  # committed single factors that may be merged into blocks
        self._theta = gtsam.Values()  # a value for every variable in it (initial guesses or a summary point)
        self._active = 0  # range and prior factors since the last summary
        self._next_check = summarize_every
        self._check_positions: dict[int, np.ndarray] | None = None
        self.summaries = 0

    # ------------------------------------------------------------------ solver
    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | None],
                values: gtsam.Values) -> None:
        new_landmark = any(gtsam.Symbol(k).chr() == ord("l") for k in values.keys())
        try:
            result = self._isam.update(factors, values)
            for _ in range(INIT_ITERATIONS if new_landmark else 0):
                self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except RuntimeError:
            self._rebuild()
            raise
        for i, index in enumerate(result.getNewFactorsIndices()):
            self._factors[index] = factors.at(i)
            if specs[i] is not None and self.calibration != "none":  # uncalibrated singles are C++ already
                self._singles.append((index, specs[i]))
        self._theta.insert(values)
        self._active += factors.size()
        if len(self._singles) >= BLOCK_SIZE:
            self._merge_singles()
        if self.poses_mode == "known" and self.summarize_every > 0 and self._active >= self._next_check:
            self._maybe_summarise()

    def _committed_graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for index in sorted(self._factors):
            graph.add(self._factors[index])
        return graph

    def _merge_singles(self) -> None:
        """Replace the committed single calibrated range factors by one block factor per landmark."""
        by_landmark: dict[int, list[RangeSpec]] = {}
        for _, spec in self._singles:
            by_landmark.setdefault(spec.landmark_key, []).append(spec)
        blocks = gtsam.NonlinearFactorGraph()
        for group in by_landmark.values():
            blocks.add(range_block(self._calibration_key, self.calibration, group))
        removed = [index for index, _ in self._singles]
        try:
            result = self._isam.update(blocks, gtsam.Values(), removed)
        except RuntimeError:  # the same information in fewer factors: not expected; keep the singles
            self._rebuild()
            return
        for index in removed:
            del self._factors[index]
        for i, index in enumerate(result.getNewFactorsIndices()):
            self._factors[index] = blocks.at(i)
        self._singles = []

    def _calibration_range_weights(self) -> np.ndarray:
        """Metres per unit of each calibration component: the mean measured range for scale, 1 for offset."""
        mean_range = self._range_sum / max(self._range_count, 1)
        return np.array({"scale": [mean_range], "offset": [1.0], "scale_offset": [mean_range, 1.0]}[self.calibration])

    def _rebuild(self) -> None:
        """A fresh iSAM2 on the committed graph: a failed update may have left the old one inconsistent."""
        self._isam = gtsam.ISAM2(self._isam_params)
        if not self._factors:
            return
        old_indices = sorted(self._factors)
        try:
            result = self._isam.update(self._committed_graph(), self._theta)
            for _ in range(INIT_ITERATIONS):
                self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except RuntimeError as exc:  # the committed graph solved before; this means a gtsam fault
            raise EstimationError(f"isam2: cannot rebuild the committed factor graph: {exc}") from exc
        renumber = dict(zip(old_indices, result.getNewFactorsIndices()))
        self._factors = {renumber[i]: f for i, f in self._factors.items()}
        self._singles = [(renumber[i], spec) for i, spec in self._singles]

    def _maybe_summarise(self) -> None:
        estimate = self._isam.calculateEstimate()
        tol = self.summarize_tolerance
        # Stable linearisation, in range units (m): every landmark moved less than the tolerance since the
        # previous check AND its marginal sigma is below it, so a range Jacobian's direction is off by
        # about sigma / distance; likewise the calibration, its scale weighted by the mean range (the
        # Jacobian of a range with respect to the landmark is proportional to the scale).
        state: dict[int, np.ndarray] = {}
        sigmas: list[float] = []
        for landmark in self._landmarks.values():
            if landmark.in_graph or landmark.pending:
                state[landmark.key] = np.asarray(estimate.atPoint2(landmark.key))
                sigmas.append(float(np.sqrt(np.linalg.eigvalsh(self._isam.marginalCovariance(landmark.key))[-1])))
        key = self._calibration_key
        if key is not None and estimate.exists(key):
            weights = self._calibration_range_weights()
            state[key] = np.asarray(estimate.atVector(key)) * weights
            sigmas.extend(np.sqrt(np.maximum(np.diag(self._isam.marginalCovariance(key)), 0.0)) * weights)
        previous = self._check_positions
        self._check_positions = state
        stable = (previous is not None and max(sigmas, default=0.0) < tol
                  and all(k in previous and float(np.max(np.abs(v - previous[k]))) < tol for k, v in state.items()))
        if not stable:
            self._next_check = self._active + max(1, self.summarize_every // 2)
            return
        try:
            linear = self._committed_graph().linearize(estimate)
            summary = gtsam.LinearContainerFactor(gtsam.HessianFactor(linear), estimate)
            graph = gtsam.NonlinearFactorGraph()
            graph.add(summary)
            isam = gtsam.ISAM2(self._isam_params)
            result = isam.update(graph, estimate)
        except RuntimeError:  # keep the full graph; try again later
            self._next_check = self._active + self.summarize_every
            return
        self._isam, self._theta = isam, estimate
        self._factors = {result.getNewFactorsIndices()[0]: summary}
        self._singles = []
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
