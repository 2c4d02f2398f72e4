"""``batch``: the range-only factor graph solved from scratch by Levenberg–Marquardt.

The offline reference the online backends are compared with: the same graph as ``isam2``
(:mod:`backends.smoother`), never summarised, optimised over ALL measurements so far. Solving is
lazy: :meth:`add` only queues a measurement, and the solve happens when :meth:`update` returns or
:meth:`estimate` is called with something new queued. Each solve is warm-started from the previous
solution and costs O(n) in the number n of measurements, so a loop of ``update`` calls costs O(n²) in
total; to process a log, ``add`` everything then call ``estimate`` once.

Two things keep the constant small, neither changing the cost function:

- With known poses and Gaussian noise, the committed ranges to a landmark are kept in growable numpy
  columns and enter LM as ONE vectorised block factor (rebuilt every ``BLOCK_SIZE`` new ranges, the newer
  ones staying single C++ factors until then); each row keeps its own sigma, so the varying sigmas of a
  neural front-end merge as well.
- With known poses, Gaussian noise and no calibration (``exact_fit``), the landmarks are independent 2-D
  least-squares problems, solved in numpy by Newton's method with the exact Hessian
  (:func:`solve_ranges`, safeguarded by Gauss-Newton steps and backtracking). LM, a Gauss-Newton method,
  converges only linearly when the residuals are large, as with biased ranges; Newton converges
  quadratically. Each solve is warm-started from the last: that fit's Hessian plus the new rows' sums
  give the first step without a pass over the old rows, then the passes over all of them check the
  step's cost and take the sums and the information there. The covariance is the inverse of the
  Gauss-Newton information there, what gtsam's marginals give. When a fit does not converge or its
  information is near singular, LM and gtsam's marginals solve the whole graph instead
  (``gtsam_solves``), so a rank-deficient system is still caught as before.

Pseudo-ranges: ``exact_fit`` holds only while no pseudo-range is in the graph. When the first ones enter
(held back until their landmark is initialised), the backend switches for good to LM over blocks: the
committed landmarks become LM's starting values and each landmark's committed ranges one block, the same
graph the numpy path solved. A landmark's known-pose Gaussian pseudo-ranges form one
:func:`pseudorange_block_arrays` factor on ``[L(j), K(j)]``, rebuilt whenever it gets new ones (no single
factors); the clocks' marginals come from gtsam's with the rest. With a latency (``latency_sigma`` > 0)
the blocks carry the sensor velocities and ``K(j)`` its δ (:mod:`backends.smoother`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple

import gtsam
import numpy as np

from mono_ssl.config import Param, at_least_one, positive

from .factors import BLOCK_SIZE, MIN_DISTANCE, PseudorangeSpec, RangeSpec, pseudorange_block_arrays, range_block_arrays
from .graph_params import GRAPH_PARAMS
from .range_arrays import PseudorangeArrays, PseudorangeBuffer, RangeArrays, RangeBuffer
from .smoother import FactorGraphBackend

#: Newton iterations of :func:`solve_ranges` per solve, and its tolerance (m) on the last step, or on the
#: next one predicted from quadratic convergence; where it does not converge, LM finishes the solve.
FIT_ITERATIONS = 50
FIT_STEP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class RangeFit:
    """What :func:`solve_ranges` returns.

    ``point`` (m) and whether it converged; ``count``, the rows it fitted; at ``evaluated``, the last point
    where the sums were taken (when converged, ``point`` is ``evaluated`` plus the last Newton step, at most
    a few micrometres): the ``cost``, the exact ``hessian`` and the Gauss-Newton ``information``
    J^T W J + P, each 2x2 as (xx, xy, yy) in 1/m², halved like the gradient (None where not reached);
    ``passes``, how many times it went over all the rows.
    """

    point: np.ndarray
    converged: bool
    count: int
    evaluated: np.ndarray
    cost: float
    hessian: tuple[float, float, float] | None
    information: tuple[float, float, float] | None
    passes: int = 0  # numpy passes over all the rows (cost, sums or information): what a solve costs


#: :func:`solve_ranges`' line search: at most this many halvings of a step; within ``NEAR_MINIMUM`` (m) of
#: the minimum, where a large-residual cost's decrease drowns in rounding, a step that raises the cost by
#: at most ``ROUNDING_SLACK`` of it counts as no worse (Newton's steps then shrink quadratically).
LINE_SEARCH_HALVINGS = 20
NEAR_MINIMUM = 1e-6
ROUNDING_SLACK = 1e-13


class _Rows(NamedTuple):
    """Range rows evaluated at a landmark point: offsets ``delta`` (2, k) from the sensors, distances ``d``
    (m), weighted residuals ``wres`` (w (d - z), 1/m) and the range cost ``sum(w (d - z)²)``."""

    delta: np.ndarray
    d: np.ndarray
    wres: np.ndarray
    cost: float


class _RangeProblem:
    """The cost of :func:`solve_ranges`, ``sum(w_i (|l - s_i| - z_i)²) + (l - m)ᵀ P (l - m)``, and its sums
    over the rows from ``lo`` on; ``passes`` counts the passes over all of them."""

    __slots__ = ("xy", "weights", "measured", "mx", "my", "pxx", "pxy", "pyy", "passes")

    def __init__(self, ranges: RangeArrays, prior_mean: np.ndarray | None,
                 prior_information: np.ndarray | None) -> None:
        self.xy, self.weights = ranges.stacked()
        self.measured = ranges.ranges
        if prior_mean is None or prior_information is None:
            self.mx, self.my, self.pxx, self.pxy, self.pyy = 0.0, 0.0, 0.0, 0.0, 0.0
        else:
            self.mx, self.my = (float(v) for v in prior_mean)
            info = np.asarray(prior_information, dtype=float)
            self.pxx, self.pxy, self.pyy = float(info[0, 0]), float(info[0, 1]), float(info[1, 1])
        self.passes = 0

    def prior_cost(self, px: float, py: float) -> float:
        ex, ey = px - self.mx, py - self.my
        return self.pxx * ex * ex + 2.0 * self.pxy * ex * ey + self.pyy * ey * ey

    def evaluate(self, px: float, py: float, lo: int = 0) -> _Rows:
        """The rows lo.. at (px, py)."""
        self.passes += lo == 0
        delta = np.array([[px], [py]]) - self.xy[:, lo:]
        square = delta * delta
        d = np.sqrt(square[0] + square[1])  # no range comes near overflow: np.hypot's guard is not needed
        measured = self.measured[lo:]
        wres = self.weights[lo:] * (d - measured)
        return _Rows(delta, d, wres, float(wres @ (d - measured)))

    def total(self, px: float, py: float) -> tuple[_Rows, float]:
        """The rows at (px, py) and the whole cost there, the prior's included."""
        rows = self.evaluate(px, py)
        return rows, rows.cost + self.prior_cost(px, py)

    def sums(self, rows: _Rows, lo: int = 0) -> tuple[float, float, float, float, float, np.ndarray]:
        """Halved gradient (gx, gy) and exact Hessian (hxx, hxy, hyy) of the range rows lo.., and 1 / d."""
        self.passes += lo == 0
        delta, d = rows.delta, rows.d
        if d.min() > MIN_DISTANCE:
            inv = 1.0 / d
        else:  # zero Jacobian where the direction is undefined, as the factors do
            inv = np.divide(1.0, d, out=np.zeros_like(d), where=d > MIN_DISTANCE)
        q = rows.wres * inv  # w r / d
        gx, gy = (delta @ q).tolist()
        # Exact Hessian: sum(w u u^T + w r / d (I - u u^T)) = sum(w m / d^3 delta delta^T) + sum(w r / d) I
        # (r = d - m the residual, m the measured range); Gauss-Newton drops the second term of the first form.
        k = self.weights[lo:] * self.measured[lo:] * (inv * inv * inv)
        (hxx, hxy), (_, hyy) = ((delta * k) @ delta.T).tolist()
        curv = float(q.sum())
        return gx, gy, hxx + curv, hxy, hyy + curv, inv

    def information(self, delta: np.ndarray, inv: np.ndarray, lo: int = 0) -> tuple[float, float, float]:
        """The Gauss-Newton information ``sum(w u uᵀ)`` (xx, xy, yy) of the range rows lo.."""
        self.passes += lo == 0
        (ixx, ixy), (_, iyy) = ((delta * (self.weights[lo:] * inv * inv)) @ delta.T).tolist()
        return ixx, ixy, iyy

    def newton_system(self, rows: _Rows, px: float, py: float) -> _System:
        """The Newton system of every row at (px, py), where ``rows`` were evaluated."""
        gx, gy, hxx, hxy, hyy, inv = self.sums(rows)
        ex, ey = px - self.mx, py - self.my
        gradient = (gx + self.pxx * ex + self.pxy * ey, gy + self.pxy * ex + self.pyy * ey)
        return _System(self, gradient, (hxx + self.pxx, hxy + self.pxy, hyy + self.pyy), rows, inv)

    def warm_system(self, warm: RangeFit | None, px: float, py: float) -> tuple[_System, float] | None:
        """The first Newton system at (px, py) from ``warm``, the converged fit of the first ``warm.count``
        rows evaluated there, with the sums of the new rows alone, and the cost there; None unless ``warm``
        is such a fit. The old rows' gradient at the evaluated point is -H s, s the last Newton step
        (``warm.point - warm.evaluated``)."""
        if not (warm is not None and warm.converged and warm.hessian is not None and warm.information is not None
                and 0 < warm.count <= len(self.measured) and float(warm.evaluated[0]) == px
                and float(warm.evaluated[1]) == py):
            return None
        lo = warm.count
        rows = self.evaluate(px, py, lo)
        gx, gy, hxx, hxy, hyy, inv = self.sums(rows, lo)
        ixx, ixy, iyy = self.information(rows.delta, inv, lo)
        h0, i0 = warm.hessian, warm.information
        sx, sy = float(warm.point[0]) - px, float(warm.point[1]) - py
        gradient = (gx - (h0[0] * sx + h0[1] * sy), gy - (h0[1] * sx + h0[2] * sy))
        system = _System(self, gradient, (h0[0] + hxx, h0[1] + hxy, h0[2] + hyy), None, None,
                         (i0[0] + ixx, i0[1] + ixy, i0[2] + iyy))
        return system, warm.cost + rows.cost

    def line_search(self, px: float, py: float, step_x: float, step_y: float, f: float,
                    length: float) -> tuple[float, float, _Rows, float, bool] | None:
        """The step from (px, py) halved until the cost ``f`` there decreases (to rounding, near the
        minimum): the new point, its rows and cost and whether the step was taken whole; None if none does."""
        slack = ROUNDING_SLACK * abs(f) if length < NEAR_MINIMUM else 0.0
        t = 1.0
        for _ in range(LINE_SEARCH_HALVINGS):
            tx, ty = px + t * step_x, py + t * step_y
            rows, f_trial = self.total(tx, ty)
            if f_trial < f or f_trial <= f + slack:
                return tx, ty, rows, f_trial, t == 1.0
            t *= 0.5
        return None


class _System:
    """The Newton system at a point: the halved ``gradient`` (gx, gy) and the exact ``hessian`` (xx, xy, yy),
    priors included, and the Gauss-Newton information, taken from the ``rows`` when first needed (a warm
    start's system has it already, and no rows over every measurement)."""

    __slots__ = ("problem", "gradient", "hessian", "rows", "inv", "_information")

    def __init__(self, problem: _RangeProblem, gradient: tuple[float, float], hessian: tuple[float, float, float],
                 rows: _Rows | None, inv: np.ndarray | None,
                 information: tuple[float, float, float] | None = None) -> None:
        self.problem, self.gradient, self.hessian = problem, gradient, hessian
        self.rows, self.inv, self._information = rows, inv, information

    def information(self) -> tuple[float, float, float]:
        if self._information is None:
            assert self.rows is not None and self.inv is not None
            p = self.problem
            ixx, ixy, iyy = p.information(self.rows.delta, self.inv)
            self._information = (ixx + p.pxx, ixy + p.pxy, iyy + p.pyy)
        return self._information

    def matrices(self) -> Iterator[tuple[float, float, float]]:
        """The matrices to step with, in turn: the exact Hessian where it is positive definite (Newton), then
        the Gauss-Newton information (not for a warm start's system: it needs the sums over every row)."""
        h = self.hessian
        if h[0] > 0 and h[0] * h[2] - h[1] ** 2 > 0:
            yield h
        if self.rows is not None:
            yield self.information()

    def step(self, matrix: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """The step ``-matrix⁻¹ gradient`` (x, y) and its length (m), or None where ``matrix`` is singular or
        the step not finite."""
        hxx, hxy, hyy = matrix
        det = hxx * hyy - hxy * hxy
        if not det > 0:
            return None
        gx, gy = self.gradient
        step_x, step_y = (hxy * gy - hyy * gx) / det, (hxy * gx - hxx * gy) / det
        length = math.hypot(step_x, step_y)
        return (step_x, step_y, length) if math.isfinite(length) else None


def _converged(length: float, previous: float | None, newton: bool, step_tolerance: float) -> bool:
    """Converged: the step is below the tolerance, or Newton's steps contract quadratically (the previous one
    taken whole, ``previous`` its length) and so the next one, ~ length³ / previous², would be below it."""
    return length <= step_tolerance or (newton and previous is not None and length <= 0.1 * previous
                                        and length**3 <= step_tolerance * previous**2)


def solve_ranges(start: np.ndarray, ranges: RangeArrays, prior_mean: np.ndarray | None = None,
                 prior_information: np.ndarray | None = None, warm: RangeFit | None = None,
                 max_iterations: int = FIT_ITERATIONS, step_tolerance: float = FIT_STEP_TOLERANCE) -> RangeFit:
    """Minimise ``sum(((|l - s_i| - r_i) / sigma_i)^2) + (l - m)^T P (l - m)`` over the landmark l (m).

    The cost of the range factors and the landmark prior (mean m, information P, optional) of the
    graph. Newton's method from ``start`` with the exact Hessian when it is positive definite, else the
    Gauss-Newton step, each halved until the cost decreases. Returns the :class:`RangeFit` with its cost,
    Hessian and information; on a degenerate system it stops early with the best point so far, unconverged.

    ``warm``: the converged fit of the first ``warm.count`` rows of ``ranges`` (the same prior), whose
    ``evaluated`` point is ``start``. There the old rows' gradient is -H s (H their Hessian, s the Newton
    step from ``evaluated`` to ``warm.point``), so the first Newton step needs the sums of the new rows
    only: O(new rows) instead of O(n), the same step as a cold start's to rounding. The step is still
    checked by the cost at its end (O(n)), and then the usual iterations follow.

    Converged: a step below ``step_tolerance``, or a Newton step after a whole one that it is less than a
    tenth of, with ``length³ / previous² <= step_tolerance`` (quadratic convergence: the next step, and so
    the returned point's distance from the minimum, is about that small).
    """
    # Written out rather than built on range_arrays.range_gaussian (whose G + M is the same exact Hessian):
    # the line search needs the cost alone and the warm start the sums of the new rows alone.
    problem = _RangeProblem(ranges, prior_mean, prior_information)
    n = len(ranges.ranges)
    px, py = float(start[0]), float(start[1])
    warm_start = problem.warm_system(warm, px, py)
    predicted: _System | None = None  # a warm start's first system, without the sums over the old rows
    rows: _Rows | None = None
    if warm_start is not None:
        predicted, f = warm_start
    else:
        rows, f = problem.total(px, py)
    hessian_at: tuple[float, float, float] | None = None
    previous: float | None = None  # length of the last step if it was a whole Newton step, m
    for _ in range(max_iterations):
        if predicted is not None:
            system = predicted
        else:
            assert rows is not None
            system = problem.newton_system(rows, px, py)
        hessian_at = system.hessian
        moved = False
        for matrix in system.matrices():
            step = system.step(matrix)
            if step is None:
                continue
            step_x, step_y, length = step
            newton = matrix is system.hessian
            if _converged(length, previous, newton, step_tolerance):
                return RangeFit(np.array([px + step_x, py + step_y]), True, n, np.array([px, py]), f, system.hessian,
                                system.information(), problem.passes)
            found = problem.line_search(px, py, step_x, step_y, f, length)
            if found is not None:
                px, py, rows, f, whole = found
                previous = length if (whole and newton) else None
                moved = True
                break
        if predicted is not None:
            predicted = None
            if not moved:  # the warm step failed: the usual iteration from the same point, with every row
                rows, f = problem.total(px, py)
            continue
        if not moved:  # no descent along either step: at the minimum to rounding, or degenerate
            break
    return RangeFit(np.array([px, py]), False, n, np.array([px, py]), f, hessian_at, None, problem.passes)


class BatchBackend(FactorGraphBackend):
    """Levenberg–Marquardt over the full range-only factor graph; see the module docstring."""

    type_name = "batch"
    params = {
        **GRAPH_PARAMS,
        "max_iterations": Param(100, "int", "LM iteration limit per solve", check=at_least_one, check_doc=">= 1"),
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
        # The landmarks are independent 2-D problems that numpy can solve exactly (solve_ranges).
        self.exact_fit = self.poses_mode == "known" and self.robust == "none" and self.calibration == "none"
        self._prior_information = np.linalg.inv(self.initial_covariance) if self.prior else None
        self._others = gtsam.NonlinearFactorGraph()  # committed factors other than mergeable ranges
        self._buffers: dict[int, RangeBuffer] = {}  # landmark key -> all its committed mergeable ranges
        self._blocks: dict[int, gtsam.CustomFactor] = {}  # landmark key -> one block of its older ranges
        self._singles: list[tuple[gtsam.NonlinearFactor, int]] = []  # (factor, landmark key): not in a block yet
        # known-pose Gaussian pseudo-ranges: all of a landmark's in one block, rebuilt when it gets new ones
        self._pseudorange_buffers: dict[int, PseudorangeBuffer] = {}  # landmark key -> its pseudo-ranges
        self._pseudorange_blocks: dict[int, gtsam.CustomFactor] = {}  # landmark key -> one block of them all
        self._graph = gtsam.NonlinearFactorGraph()
        self._result = gtsam.Values()
        self._marginals: gtsam.Marginals | None = None
        self._covariances: dict[int, np.ndarray] = {}
        # exact_fit: the landmarks' points and covariances come from numpy (solve_ranges), the last
        # converged fit of each is the next solve's warm start, and gtsam runs only when that fails
        self._points: dict[int, np.ndarray] = {}
        self._fits: dict[int, RangeFit] = {}
        self.solves = 0
        self.lm_iterations = 0  # LM iterations of the last solve
        self.gtsam_solves = 0  # exact_fit: solves that needed LM and gtsam's marginals

    def _split(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None]
               ) -> tuple[gtsam.NonlinearFactorGraph, list[tuple[gtsam.NonlinearFactor, int]],
                          dict[int, list[RangeSpec]], dict[int, list[PseudorangeSpec]]]:
        """The committed factors with the new ones: (others, singles, new mergeable ranges per landmark, new
        mergeable pseudo-ranges per landmark), copies where they change, so that a failed solve leaves the
        committed state untouched."""
        others = self._others
        if any(spec is None or (type(spec) is PseudorangeSpec and self.robust != "none") for spec in specs):
            others = gtsam.NonlinearFactorGraph()
            others.push_back(self._others)  # copies pointers, in C++
        singles = list(self._singles)
        new: dict[int, list[RangeSpec]] = {}
        new_pseudo: dict[int, list[PseudorangeSpec]] = {}
        for i, spec in enumerate(specs):
            if spec is None:
                others.add(factors.at(i))
            elif type(spec) is PseudorangeSpec and self.robust == "none":  # its block is rebuilt instead
                new_pseudo.setdefault(spec.landmark_key, []).append(spec)
            elif type(spec) is PseudorangeSpec:  # robust: a single factor
                others.add(factors.at(i))
            else:
                singles.append((factors.at(i), spec.landmark_key))
                new.setdefault(spec.landmark_key, []).append(spec)
        return others, singles, new, new_pseudo

    def _views(self, new: dict[int, list[RangeSpec]], every: bool = True) -> dict[int, RangeArrays]:
        """The ranges of the landmarks in ``new`` with those appended (uncommitted), and with ``every``
        those of the other landmarks too."""
        views = {key: buffer.view([]) for key, buffer in self._buffers.items() if key not in new} if every else {}
        for key, group in new.items():
            views[key] = self._buffers.setdefault(key, RangeBuffer()).view(group)
        return views

    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None],
                values: gtsam.Values, landmark_keys: set[int]) -> None:
        if self.exact_fit and any(type(spec) is PseudorangeSpec for spec in specs):
            self._leave_exact_fit()
        if self.exact_fit:
            self._commit_exact(factors, specs, values, landmark_keys)
            return
        others, singles, new, new_pseudo = self._split(factors, specs)
        ranges = self._views(new)
        pseudoranges: dict[int, PseudorangeArrays] = {}
        pseudorange_blocks = self._pseudorange_blocks
        if new_pseudo:
            pseudorange_blocks = dict(pseudorange_blocks)
            for key, group in new_pseudo.items():
                arrays = pseudoranges[key] = self._pseudorange_buffers.setdefault(key, PseudorangeBuffer()).view(group)
                pseudorange_blocks[key] = pseudorange_block_arrays(key, group[0].clock_key, self.height_q,
                                                                   arrays.sensors, arrays.taus, arrays.ranges,
                                                                   arrays.sigmas, arrays.velocities if self.latency
                                                                   else None, self.latency)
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
        for block in pseudorange_blocks.values():
            graph.add(block)
        initial = gtsam.Values(self._result)
        initial.insert(values)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, self._lm_params)
        result, iterations = optimizer.optimize(), optimizer.iterations()
        # LM's damping hides a rank-deficient system; the marginals expose it (IndeterminantLinearSystem).
        marginals = gtsam.Marginals(graph, result)
        self._others, self._blocks, self._singles = others, blocks, singles
        for key, arrays in ranges.items():
            self._buffers[key].commit(len(arrays))
        self._pseudorange_blocks = pseudorange_blocks
        for key, pseudo in pseudoranges.items():
            self._pseudorange_buffers[key].commit(len(pseudo))
        self._graph, self._result, self._marginals = graph, result, marginals
        self._covariances = {}
        self.solves += 1
        self.lm_iterations = iterations

    def _leave_exact_fit(self) -> None:
        """Switch from the numpy path to LM over blocks (the first pseudo-range has arrived): the committed
        landmarks move into the LM estimate and each landmark's committed ranges into one block, the same
        graph the exact path solved; the covariances stand until the next solve."""
        self.exact_fit = False
        for key, point in self._points.items():
            self._result.insert(key, np.asarray(point, dtype=float))
        for key, buffer in self._buffers.items():
            arrays = buffer.view([])
            self._blocks[key] = range_block_arrays(key, None, "none", arrays.sensors, arrays.ranges, arrays.sigmas)
        self._singles = []
        self._points, self._fits = {}, {}

    def _commit_exact(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None],
                      values: gtsam.Values, landmark_keys: set[int]) -> None:
        """Known poses, Gaussian noise, no calibration: each landmark that received ranges is solved by
        :func:`solve_ranges` (warm-started from its last fit) and its covariance is the inverse of the
        Gauss-Newton information there, what gtsam's marginals give. If a fit did not converge or its
        information is near singular, LM and gtsam's marginals decide on the whole graph, as before."""
        others, _, new, _ = self._split(factors, specs)
        ranges = self._views(new, every=False)
        anchors = [key for key in values.keys() if key not in landmark_keys]  # the anchor, if new
        fits: dict[int, RangeFit] = {}
        well_posed = True
        for key in new:
            warm = self._fits.get(key)
            start = (warm.evaluated if warm is not None else
                     self._points[key] if key in self._points else np.asarray(values.atPoint2(key), dtype=float))
            fit = solve_ranges(start, ranges[key], self.initial_position if self.prior else None,
                               self._prior_information, warm)
            fits[key] = fit
            if not (fit.converged and _well_posed(fit.information)):
                well_posed = False
                break
        if well_posed:
            points = {key: fit.point for key, fit in fits.items()}
            covariances = {key: _inverse(fit.information) for key, fit in fits.items()}
            iterations = 0
        else:  # LM over everything, from the fits so far; the marginals catch a rank-deficient system
            ranges = self._views(new)
            graph = gtsam.NonlinearFactorGraph()
            graph.push_back(others)
            initial = gtsam.Values()
            for key in anchors:
                initial.insert(key, values.atPose2(key))
            for key in self._result.keys():
                initial.insert(key, self._result.atPose2(key))
            for key, arrays in ranges.items():
                graph.add(range_block_arrays(key, None, "none", arrays.sensors, arrays.ranges, arrays.sigmas))
                start = fits[key].point if key in fits else self._points.get(key)
                initial.insert(key, start if start is not None else np.asarray(values.atPoint2(key), dtype=float))
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, self._lm_params)
            result, iterations = optimizer.optimize(), optimizer.iterations()
            marginals = gtsam.Marginals(graph, result)
            points = {key: np.asarray(result.atPoint2(key), dtype=float) for key in ranges}
            covariances = {key: np.asarray(marginals.marginalCovariance(key), dtype=float) for key in ranges}
            fits = {}
            self.gtsam_solves += 1
        # success: commit
        self._others = others
        for key, arrays in ranges.items():
            self._buffers[key].commit(len(arrays))
        for key in anchors:
            self._result.insert(key, values.atPose2(key))
        self._points.update(points)
        self._covariances.update(covariances)
        for key in points:
            if key in fits:
                self._fits[key] = fits[key]
            else:
                self._fits.pop(key, None)
        self.solves += 1
        self.lm_iterations = iterations

    def _reseed(self, values: dict[int, np.ndarray]) -> None:
        """The next solve starts from ``values`` (key -> value) instead of the last solution."""
        for key, value in values.items():
            self._result.update(key, value)

    def _solution_reader(self, kind: str) -> Any:
        """The last solution's value of one variable, or its marginal covariance."""
        if kind == "covariance":
            assert self._marginals is not None  # a committed variable implies a successful solve
            return self._marginals.marginalCovariance
        return {"point": self._result.atPoint2, "vector": self._result.atVector, "pose": self._result.atPose2}[kind]

    def _point(self, key: int) -> np.ndarray:
        if self.exact_fit:
            return self._points[key]
        return super()._point(key)

    def _marginal_covariance(self, key: int) -> np.ndarray:
        cov = self._covariances.get(key)
        if cov is None:
            cov = self._covariances[key] = super()._marginal_covariance(key)
        return cov


def _well_posed(information: tuple[float, float, float] | None) -> bool:
    """A 2x2 information (xx, xy, yy) safely positive definite: its smaller eigenvalue is not lost in
    rounding. Otherwise gtsam's Cholesky decides whether the system is determinate."""
    if information is None:
        return False
    ixx, ixy, iyy = information
    return ixx > 0 and iyy > 0 and ixx * iyy - ixy * ixy > 1e-10 * ixx * iyy


def _inverse(information: tuple[float, float, float] | None) -> np.ndarray:
    """The covariance (m²) of a positive-definite 2x2 information (xx, xy, yy)."""
    assert information is not None
    ixx, ixy, iyy = information
    det = ixx * iyy - ixy * ixy
    return np.array([[iyy / det, -ixy / det], [-ixy / det, ixx / det]])
