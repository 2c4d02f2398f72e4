"""``batch``: the range-only factor graph solved from scratch by Levenberg–Marquardt.

The offline reference the online backends are compared with: the same graph as ``isam2``
(:mod:`backends.factor_graph`), never summarised, optimised over ALL measurements so far. Solving is
lazy: :meth:`add` only queues a measurement, and the solve happens when :meth:`update` returns or
:meth:`estimate` is called with something new queued. Each solve is warm-started from the previous
solution and costs O(n) in the number n of measurements (a few LM iterations plus the marginals), so a
loop of ``update`` calls costs O(n²) in total; to process a log, ``add`` everything then call
``estimate`` once. With known poses and Gaussian noise, committed ranges are merged into vectorised
blocks of ``BLOCK_SIZE`` (the same cost function), which keeps the constant small: about 0.5 ms per
update at n = 1,000 on a 2-core CPU.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from mono_ssl.config import Param, positive

from .factor_graph import BLOCK_SIZE, GRAPH_PARAMS, FactorGraphBackend, RangeSpec, range_block


def _at_least_one(x: Any) -> bool:
    return x >= 1


class BatchBackend(FactorGraphBackend):
    """Levenberg–Marquardt over the full range-only factor graph; see the module docstring."""

    type_name = "batch"
    params = {
        **GRAPH_PARAMS,
        "max_iterations": Param(100, "int", "LM iteration limit per solve", check=_at_least_one, check_doc=">= 1"),
        "relative_tolerance": Param(1e-10, "float", "LM stops when the error decreases by less than this "
                                    "fraction", check=positive, check_doc="> 0"),
        "absolute_tolerance": Param(1e-12, "float", "LM stops when the error decreases by less than this",
                                    check=positive, check_doc="> 0"),
    }

    def __init__(self, max_iterations: int, relative_tolerance: float, absolute_tolerance: float,
                 **graph: Any) -> None:
        super().__init__(**graph)
        self._lm_params = gtsam.LevenbergMarquardtParams()
        self._lm_params.setMaxIterations(max_iterations)
        self._lm_params.setRelativeErrorTol(relative_tolerance)
        self._lm_params.setAbsoluteErrorTol(absolute_tolerance)
        self._fixed = gtsam.NonlinearFactorGraph()  # committed factors, blocks included, singles not
        self._singles: list[tuple[gtsam.NonlinearFactor, RangeSpec]] = []  # committed, not yet merged
        self._graph = gtsam.NonlinearFactorGraph()
        self._result = gtsam.Values()
        self._marginals: gtsam.Marginals | None = None
        self._covariances: dict[int, np.ndarray] = {}
        self.solves = 0

    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | None],
                values: gtsam.Values) -> None:
        # Work on copies so that a failed solve leaves the committed graph and solution untouched.
        fixed = gtsam.NonlinearFactorGraph()
        fixed.push_back(self._fixed)  # copies pointers, in C++
        singles = list(self._singles)
        for i, spec in enumerate(specs):
            if spec is None:
                fixed.add(factors.at(i))
            else:
                singles.append((factors.at(i), spec))
        if len(singles) >= BLOCK_SIZE:  # merge calibrated singles: one Python call per block per linearisation
            by_landmark: dict[int, list[RangeSpec]] = {}
            for _, spec in singles:
                by_landmark.setdefault(spec.landmark_key, []).append(spec)
            for group in by_landmark.values():
                fixed.add(range_block(self._calibration_key, self.calibration, group))
            singles = []
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(fixed)
        for factor, _ in singles:
            graph.add(factor)
        initial = gtsam.Values(self._result)
        initial.insert(values)
        result = gtsam.LevenbergMarquardtOptimizer(graph, initial, self._lm_params).optimize()
        # LM's damping hides a rank-deficient system; the marginals expose it (IndeterminantLinearSystem).
        marginals = gtsam.Marginals(graph, result)
        self._fixed, self._singles = fixed, singles
        self._graph, self._result, self._marginals = graph, result, marginals
        self._covariances = {}
        self.solves += 1

    def _point(self, key: int) -> np.ndarray:
        return np.asarray(self._result.atPoint2(key), dtype=float)

    def _vector(self, key: int) -> np.ndarray:
        return np.asarray(self._result.atVector(key), dtype=float)

    def _pose(self, key: int) -> np.ndarray:
        pose = self._result.atPose2(key)
        return np.array([pose.x(), pose.y(), pose.theta()])

    def _marginal_covariance(self, key: int) -> np.ndarray:
        cov = self._covariances.get(key)
        if cov is None:
            assert self._marginals is not None  # a committed variable implies a successful solve
            cov = self._covariances[key] = np.asarray(self._marginals.marginalCovariance(key), dtype=float)
        return cov
