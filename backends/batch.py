"""``batch``: the range-only factor graph solved from scratch by Levenberg–Marquardt.

The offline reference the online backends are compared with: the same graph as ``isam2``
(:mod:`backends.factor_graph`), never summarised, optimised over ALL measurements so far. Solving is
lazy: :meth:`add` only queues a measurement, and the solve happens when :meth:`update` returns or
:meth:`estimate` is called with something new queued. Each solve is warm-started from the previous
solution and costs O(n) in the number n of measurements, so a loop of ``update`` calls costs O(n²) in
total; to process a log, ``add`` everything then call ``estimate`` once.

Two things keep the constant small, neither changing the cost function:

- With known poses and Gaussian noise, the committed ranges to a landmark are kept as ONE vectorised
  block factor (rebuilt every ``BLOCK_SIZE`` new ranges, the newer ones staying single C++ factors until
  then); each row keeps its own sigma, so the varying sigmas of a neural front-end merge as well.
- With known poses, Gaussian noise and no calibration, the landmarks are independent 2-D least-squares
  problems. Before LM runs, each landmark that received ranges is first solved in numpy by Newton's
  method with the exact Hessian (:func:`fit_ranges`, safeguarded by Gauss-Newton steps and backtracking).
  LM alone, a Gauss-Newton method, converges only linearly when the residuals are large, as with
  biased ranges (about 30 iterations per update, often the 100-iteration limit, on the neural
  front-end's ranges); Newton converges quadratically. LM then starts at that minimiser and stops
  after one iteration, and the marginals come from gtsam as before, so rank deficiency is still caught.

About 0.2-0.3 ms per update at n = 1,570 (one lap) on a 2-core CPU, with constant or varying sigmas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from mono_ssl.config import Param, positive

from .factor_graph import _MIN_DISTANCE, BLOCK_SIZE, GRAPH_PARAMS, FactorGraphBackend, RangeSpec, range_block_arrays

#: Newton iterations of :func:`fit_ranges` per solve, and its step tolerance (m): LM finishes from wherever
#: it stops, so neither limits the accuracy of the solution.
FIT_ITERATIONS = 50
FIT_STEP_TOLERANCE = 1e-9


def _at_least_one(x: Any) -> bool:
    return x >= 1


@dataclass(frozen=True)
class RangeArrays:
    """All committed known-pose ranges to one landmark: sensor x and y, ranges and sigmas, each (n,), m."""

    x: np.ndarray
    y: np.ndarray
    ranges: np.ndarray
    sigmas: np.ndarray

    @classmethod
    def empty(cls) -> RangeArrays:
        return cls(np.empty(0), np.empty(0), np.empty(0), np.empty(0))

    @property
    def sensors(self) -> np.ndarray:
        """Sensor positions (n, 2), m."""
        return np.column_stack([self.x, self.y])

    def extended(self, specs: list[RangeSpec]) -> RangeArrays:
        """A copy with ``specs`` appended (the original is left as it was, for a failed solve)."""
        return RangeArrays(np.concatenate([self.x, [sp.sensor[0] for sp in specs]]),
                           np.concatenate([self.y, [sp.sensor[1] for sp in specs]]),
                           np.concatenate([self.ranges, [sp.range for sp in specs]]),
                           np.concatenate([self.sigmas, [sp.sigma for sp in specs]]))


def fit_ranges(start: np.ndarray, ranges: RangeArrays, prior_mean: np.ndarray | None = None,
               prior_information: np.ndarray | None = None, max_iterations: int = FIT_ITERATIONS,
               step_tolerance: float = FIT_STEP_TOLERANCE) -> tuple[np.ndarray, bool]:
    """Minimise ``sum(((|l - s_i| - r_i) / sigma_i)^2) + (l - m)^T P (l - m)`` over the landmark l (m).

    The cost of the range factors and the landmark prior (mean m, information P, optional) of the
    graph. Newton's method from ``start`` with the exact Hessian when it is positive definite, else the
    Gauss-Newton step, each halved until the cost decreases. Returns the point and whether the last
    step was below ``step_tolerance`` (m); on a degenerate system it stops early and returns the best
    point so far, unconverged.
    """
    # Written out rather than built on factor_graph.range_gaussian (the same Gauss-Newton terms and residual
    # curvature): this loop runs on every update, and the fused no-calibration form is about 2x faster.
    sx, sy, measured = ranges.x, ranges.y, ranges.ranges
    weights = 1.0 / ranges.sigmas**2
    if prior_mean is None or prior_information is None:
        mean, info = np.zeros(2), np.zeros((2, 2))
    else:
        mean, info = np.asarray(prior_mean, dtype=float), np.asarray(prior_information, dtype=float)
    pxx, pxy, pyy = float(info[0, 0]), float(info[0, 1]), float(info[1, 1])

    def cost(px: float, py: float, d: np.ndarray) -> float:
        res = d - measured
        ex, ey = px - mean[0], py - mean[1]
        return float(np.dot(weights * res, res)) + pxx * ex * ex + 2.0 * pxy * ex * ey + pyy * ey * ey

    px, py = float(start[0]), float(start[1])
    dx, dy = px - sx, py - sy
    d = np.hypot(dx, dy)
    f = cost(px, py, d)
    for _ in range(max_iterations):
        if d.min() > _MIN_DISTANCE:
            inv = 1.0 / d
        else:  # zero Jacobian where the direction is undefined, as the factors do
            inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > _MIN_DISTANCE)
        q = weights * (d - measured) * inv  # w r / d
        ex, ey = px - mean[0], py - mean[1]
        gx = float(q @ dx) + pxx * ex + pxy * ey
        gy = float(q @ dy) + pxy * ex + pyy * ey
        dxx, dxy, dyy = dx * dx, dx * dy, dy * dy
        # Exact Hessian: sum(w u u^T + w r / d (I - u u^T)) + P = sum(w m / d^3 delta delta^T) + sum(w r / d) I + P
        # (r = d - m the residual, m the measured range); Gauss-Newton drops the second term of the first form.
        k = weights * measured * inv**3
        curv = float(q.sum())
        full = (float(k @ dxx) + curv + pxx, float(k @ dxy) + pxy, float(k @ dyy) + curv + pyy)
        newton = full[0] > 0 and full[0] * full[2] - full[1] ** 2 > 0
        moved = False
        for matrix in (full, None) if newton else (None,):  # None: the Gauss-Newton matrix
            if matrix is None:
                g2 = weights * inv * inv
                matrix = (float(g2 @ dxx) + pxx, float(g2 @ dxy) + pxy, float(g2 @ dyy) + pyy)
            hxx, hxy, hyy = matrix
            det = hxx * hyy - hxy * hxy
            if not det > 0:
                continue
            step_x, step_y = (hxy * gy - hyy * gx) / det, (hxy * gx - hxx * gy) / det  # -H^-1 g
            length = math.hypot(step_x, step_y)
            if not math.isfinite(length):
                continue
            if length <= step_tolerance:
                return np.array([px + step_x, py + step_y]), True
            # Within a micrometre of the minimum, the decrease of a large-residual cost drowns in
            # rounding: accept a step no worse to rounding (Newton's steps then shrink quadratically).
            slack = 1e-13 * abs(f) if length < 1e-6 else 0.0
            t = 1.0
            for _ in range(20):
                tx, ty = px + t * step_x, py + t * step_y
                tdx, tdy = tx - sx, ty - sy
                td = np.hypot(tdx, tdy)
                f_trial = cost(tx, ty, td)
                if f_trial < f or f_trial <= f + slack:
                    px, py, dx, dy, d, f, moved = tx, ty, tdx, tdy, td, f_trial, True
                    break
                t *= 0.5
            if moved:
                break
        if not moved:  # no descent along either step: at the minimum to rounding, or degenerate
            return np.array([px, py]), False
    return np.array([px, py]), False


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
        # The landmarks are independent 2-D problems that numpy can solve exactly (fit_ranges).
        self.exact_fit = self.poses_mode == "known" and self.robust == "none" and self.calibration == "none"
        self._prior_information = np.linalg.inv(self.initial_covariance) if self.prior else None
        self._others = gtsam.NonlinearFactorGraph()  # committed factors other than mergeable ranges
        self._ranges: dict[int, RangeArrays] = {}  # landmark key -> all its committed mergeable ranges
        self._blocks: dict[int, gtsam.CustomFactor] = {}  # landmark key -> one block of its older ranges
        self._singles: list[tuple[gtsam.NonlinearFactor, int]] = []  # (factor, landmark key): not in a block yet
        self._graph = gtsam.NonlinearFactorGraph()
        self._result = gtsam.Values()
        self._marginals: gtsam.Marginals | None = None
        self._covariances: dict[int, np.ndarray] = {}
        self.solves = 0
        self.lm_iterations = 0  # LM iterations of the last solve

    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | None],
                values: gtsam.Values) -> None:
        # Work on copies so that a failed solve leaves the committed graph and solution untouched.
        others = self._others
        if any(spec is None for spec in specs):
            others = gtsam.NonlinearFactorGraph()
            others.push_back(self._others)  # copies pointers, in C++
        singles = list(self._singles)
        new: dict[int, list[RangeSpec]] = {}
        for i, spec in enumerate(specs):
            if spec is None:
                others.add(factors.at(i))
            else:
                singles.append((factors.at(i), spec.landmark_key))
                new.setdefault(spec.landmark_key, []).append(spec)
        ranges = dict(self._ranges)
        for key, group in new.items():
            ranges[key] = ranges.get(key, RangeArrays.empty()).extended(group)
        blocks = self._blocks
        if len(singles) >= BLOCK_SIZE:
            # A landmark's singles are its newest ranges: its new block covers all of them.
            blocks = dict(blocks)
            for key in {key for _, key in singles}:
                arrays = ranges[key]
                blocks[key] = range_block_arrays(key, self._calibration_key, self.calibration, arrays.sensors,
                                                 arrays.ranges, arrays.sigmas)
            singles = []
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(others)
        for block in blocks.values():
            graph.add(block)
        for factor, _ in singles:
            graph.add(factor)
        initial = gtsam.Values(self._result)
        initial.insert(values)
        converged = self.exact_fit
        if self.exact_fit:
            for key in new:
                if initial.exists(key):
                    point, ok = fit_ranges(np.asarray(initial.atPoint2(key), dtype=float), ranges[key],
                                           self.initial_position if self.prior else None, self._prior_information)
                    initial.update(key, point)
                    converged = converged and ok
        if converged:  # every landmark that changed is at its minimum already: LM would stop at once
            result, iterations = initial, 0
        else:
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, self._lm_params)
            result, iterations = optimizer.optimize(), optimizer.iterations()
        # LM's damping hides a rank-deficient system; the marginals expose it (IndeterminantLinearSystem).
        marginals = gtsam.Marginals(graph, result)
        self._others, self._ranges, self._blocks, self._singles = others, ranges, blocks, singles
        self._graph, self._result, self._marginals = graph, result, marginals
        self._covariances = {}
        self.solves += 1
        self.lm_iterations = iterations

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
