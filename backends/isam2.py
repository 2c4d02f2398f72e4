"""``isam2``: the gtsam iSAM2 range-only smoother with a flat per-update cost.

The factor graph is built by :mod:`backends.smoother`. Plain iSAM2 slows down linearly here: every
range factor touches the one landmark variable, so each update re-eliminates a clique holding all of
them. With known poses this backend therefore SUMMARISES: every ``summarize_every`` factors it
linearises the active graph at the current estimate, folds it into one dense Gaussian
(``HessianFactor``) on the landmarks, the clocks, the calibration and the anchor, wraps it in a
``LinearContainerFactor`` (the marginal at a fixed linearisation point) and restarts iSAM2 on that one
factor, so iSAM2 never holds more than about ``summarize_every`` range factors. Pseudo-ranges count as
factors too; each landmark's newest ones (up to ``BLOCK_SIZE``) form one block factor on ``[L(j), K(j)]``
that every update replaces by a longer one, so an update relinearises one Python factor per landmark.

The answer then differs from the full nonlinear solution (``batch``) only through the fixed
linearisation of the summarised factors. For a landmark that moved D (m) from the points where they
were linearised (calibration shifts counted in range units and added to D for a landmark with ranges;
for one with pseudo-ranges, its clock's q shift |Δq| as ``|Δq| / (2 d)``, what it moves a pseudo-range
by at most), the summary's gradient is off by two terms, each read as a position error (m):

- ``S D`` with ``S = |Sigma M|``: ``M = sum_i r_i / sigma_i² d²h_i/dl²`` is the residual-curvature
  term of the Hessian that Gauss-Newton leaves out (:func:`residual_curvature`), Sigma the landmark's
  marginal covariance. It is first order in D and dominates with biased ranges (with unbiased ones the
  residuals' signs cancel and S is small); it is also how far one Gauss-Newton step falls short of the
  optimum, which is where iSAM2 stops.
- ``D² / (2 d)``: the range's curvature, 1 / d across the line of sight at distance d from the nearest
  sensor position (a pseudo-range's, ``(I - u uᵀ) / sqrt(d² + q)``, is no larger).

The clock's offset b and drift β do not count: a pseudo-range is linear in them, so its Jacobian and the
summary's linearisation do not depend on where they were linearised; its M (the same sum with
``D = sqrt(d² + q)``) joins the landmark's. A latency δ (``latency_sigma`` > 0) does count: the model
sees the landmark through ``l - m + δ ṁ``, so a shift Δδ moves every line of sight as a landmark
displacement of ``Δδ ṁ`` would, and ``|Δδ| max |ṁ|`` (the landmark's fastest pseudo-range) joins D.

Once this estimate exceeds ``summarize_error`` the backend RE-FOLDS: it linearises all the original
factors (kept in memory; the Gaussian known-pose ranges and pseudo-ranges as arrays, whose Hessian,
information vector and residual curvature :func:`range_gaussian` and :func:`pseudorange_gaussian` build
in one numpy pass per landmark, without a gtsam factor) at the current estimate into a fresh summary.
A re-fold is one Gauss-Newton step on the whole problem, so successive re-folds follow the nonlinear
solution, even across a change of basin, and the error stays near ``summarize_error``, wherever
Gauss-Newton contracts: near the minimum a step maps an error e to ``-G⁻¹ M e`` (``G = JᵀWJ``, M the
residual-curvature term of the Hessian over all the variables, the calibration's cross terms included),
which needs the spectral radius of ``G⁻¹ M`` below 1; beyond it successive re-folds do not settle on the
solution. So where a landmark's S reaches :data:`POLISH_SENSITIVITY` (one step then leaves at least half
the error), a re-fold of a graph without pseudo-ranges first moves its linearisation point to the
Levenberg-Marquardt minimum of all the original factors from the estimate (:meth:`ISAM2Backend._polished`;
``polishes`` counts them), the minimum ``batch`` tracks: with ranges that hardly depend on the distance
(a learned model in a room it does not know) the valley's lowest point moves metres as the lap goes on, and
unpolished re-folds end metres behind it, where the cost's gradient is not zero. (Not with pseudo-ranges:
there single steps follow ``batch``, and on the demo's toa recordings polished re-folds left it once for
a step where ``batch`` stayed.) A re-fold
costs O(n), so its frequency sets the cost: once per D_max = the displacement at which the estimate
reaches the bound, about ``summarize_error / S``. The marginal sigma plays no part.
A landmark that keeps moving (as biased ranges drift it) is re-folded every few updates; one on the
trajectory (d ~ 0) is re-folded on every update, as plain iSAM2 relinearises everything.

The robust weights of summarised factors are frozen between re-folds. In SLAM mode (``poses: odometry``)
nothing is summarised.

A landmark moved to its pseudo-range solution (:meth:`FactorGraphBackend._check_clock`) is re-folded there
(rebuilt from there in SLAM mode or with ``summarize_every: 0``).

A landmark entering the graph does not start at its initialiser's guess but, with what enters with it
(the calibration, its clock), at the Levenberg-Marquardt minimum of the committed graph and the new factors
from that guess (:meth:`ISAM2Backend._damped_start`; the committed variables keep their linearisation
points): Gauss-Newton from a guess metres off can diverge, LM's steps never raise the cost. For the same
reason an update that moves a landmark more than :data:`GUARD_STEP` and raises the committed graph's cost
is replaced by the LM minimum of that graph (:meth:`ISAM2Backend._guard_step`; ``guarded`` counts them).

Failures: a failed iSAM2 update leaves that iSAM2 object half-eliminated (values whose Bayes-tree cliques
are gone). A solver of at most ``COPY_LIMIT`` variables (known poses: the anchor, the calibration, the
landmarks and their clocks) is therefore copied before every update and the copy restored on failure, so
a failed step changes nothing. A larger one (range-only SLAM) is updated in place and, on failure,
rebuilt from the committed graph where the failed update left the committed variables, else at their
initial values; if gtsam refuses both, the solver is empty until the next commit rebuilds it, and the
estimates meanwhile are the last ones read, marked ``indeterminate`` (:mod:`backends.smoother`).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, TypeVar

import gtsam
import numpy as np

from mono_ssl.config import Param, at_least_one, non_negative, positive
from mono_ssl.errors import EstimationError
from mono_ssl.types import PSEUDORANGE, RangeMeasurement

from .factors import (
    BLOCK_SIZE,
    PseudorangeSpec,
    RangeSpec,
    calibration_terms,
    pseudorange_block,
    range_block,
    range_block_arrays,
)
from .graph_params import GRAPH_PARAMS
from .range_arrays import (
    PseudorangeArrays,
    PseudorangeBuffer,
    RangeArrays,
    RangeBuffer,
    pseudorange_curvature,
    pseudorange_gaussian,
    range_gaussian,
    residual_curvature,
)
from .smoother import FactorGraphBackend, LandmarkState

#: Forced relinearisations after a landmark enters the graph: iSAM2 takes one Gauss-Newton step per
#: update, and the committed variables the new ones share (the calibration) start where they were.
INIT_ITERATIONS = 3

#: Levenberg-Marquardt settings of the start of a landmark entering the graph
#: (:meth:`ISAM2Backend._damped_start`), ``batch``'s defaults: iteration limit, and the relative and absolute
#: decrease of the cost at which it stops.
START_ITERATIONS = 100
START_RELATIVE_TOLERANCE = 1e-10
START_ABSOLUTE_TOLERANCE = 1e-12

#: A re-fold first moves its linearisation point to the Levenberg-Marquardt minimum of all the original
#: factors when a landmark's sensitivity ``S = |Sigma M|`` (the module docstring) reaches this: one
#: Gauss-Newton step then shrinks the error by only about the factor S, and with S near 1 successive
#: re-folds trail the minimum by metres. ``POLISH_ITERATIONS`` bounds LM's iterations there.
POLISH_SENSITIVITY = 0.5
POLISH_ITERATIONS = 20

#: An update that moves a landmark farther than this (m) has its cost checked (:meth:`ISAM2Backend._guard_step`).
GUARD_STEP = 0.1

#: A solver of at most this many variables is copied before each update and restored from the copy if
#: the update fails (a copy costs O(variables)); a larger one (range-only SLAM, whose poses accumulate) is
#: updated in place and, on failure, rebuilt from the committed graph.
COPY_LIMIT = 100

Spec = TypeVar("Spec", RangeSpec, PseudorangeSpec)

#: :class:`_NearestSensor` recomputes its exact distance once the point moved more than this fraction of it
#: from where it was computed, so that its bound stays within (1 - this) of the exact distance.
NEAREST_RECOMPUTE_FRACTION = 0.25


class ISAM2Backend(FactorGraphBackend):
    """Incremental smoothing (iSAM2) of the range-only factor graph; see the module docstring."""

    type_name = "isam2"
    params = {
        **GRAPH_PARAMS,
        "relinearize_threshold": Param(0.001, "float", "ISAM2Params relinearisation threshold (tangent units: "
                                       "m, rad)", check=positive, check_doc="> 0"),
        "relinearize_skip": Param(1, "int", "ISAM2Params relinearizeSkip: check relinearisation every n updates",
                                  check=at_least_one, check_doc=">= 1"),
        "summarize_every": Param(50, "int", "known poses: try to summarise the active graph every n factors; "
                                 "0 disables (plain iSAM2, cost grows with n)", check=non_negative,
                                 check_doc=">= 0"),
        "summarize_error": Param(2e-3, "float", "known poses: largest position error (m) of the fixed "
                                 "linearisation of summarised factors (see the module docstring); beyond it all "
                                 "are re-folded at the current estimate", check=positive, check_doc="> 0"),
    }

    def __init__(self, relinearize_threshold: float, relinearize_skip: int, summarize_every: int,
                 summarize_error: float, **graph: Any) -> None:
        super().__init__(**graph)
        self._isam_params = gtsam.ISAM2Params()
        self._isam_params.setRelinearizeThreshold(relinearize_threshold)
        self._isam_params.relinearizeSkip = relinearize_skip
        self.summarize_every = summarize_every
        self.summarize_error = summarize_error
        self._isam = gtsam.ISAM2(self._isam_params)
        self._factors: dict[int, gtsam.NonlinearFactor] = {}  # iSAM2 factor index -> factor (rebuilds, summaries)
        self._singles: list[tuple[int, RangeSpec]] = []  # committed single factors that may be merged into blocks
        # known-pose Gaussian pseudo-ranges: each landmark's newest (up to BLOCK_SIZE) in one "tail" block,
        # replaced by a longer one with each new pseudo-range: landmark key -> (factor index, its specs)
        self._tails: dict[int, tuple[int, list[PseudorangeSpec]]] = {}
        self._theta = gtsam.Values()  # a value for every variable in it (initial guesses or a summary point)
        self._active = 0  # range and prior factors since the last summary
        self._next_check = summarize_every
        # The original factors, for re-folds: known-pose Gaussian ranges as arrays per landmark (re-folded
        # as one numpy Gaussian each, range_gaussian, much cheaper than linearising factors), others as
        # factors; "unfolded" ones are committed but still active.
        self._folded_ranges: dict[int, RangeBuffer] = {}  # landmark key -> its folded ranges
        self._folded_other = gtsam.NonlinearFactorGraph()
        self._unfolded_ranges: list[RangeSpec] = []
        self._unfolded_other: list[gtsam.NonlinearFactor] = []
        # Known-pose Gaussian pseudo-ranges likewise (re-folded as one pseudorange_gaussian per landmark)
        self._folded_pseudoranges: dict[int, PseudorangeBuffer] = {}  # landmark key -> its folded pseudo-ranges
        self._unfolded_pseudoranges: list[PseudorangeSpec] = []
        self._clock_keys: dict[int, int] = {}  # landmark key -> its clock key, for landmarks with pseudo-ranges
        self._ranged: set[int] = set()  # landmark keys with ranges: the calibration moves only their factors
        self._speeds: dict[int, float] = {}  # landmark key -> the largest sensor speed of its pseudo-ranges, m/s
        self._linearised_at: dict[int, _Ball] = {}  # key -> where the summary's factors were linearised (m)
        self._lagged_at: dict[int, _Ball] = {}  # clock key -> the latencies δ they were linearised at (s)
        self._nearest: dict[int, _NearestSensor] = {}  # landmark key -> sensor positions of its ranges
        self._curvature: dict[int, np.ndarray] = {}  # landmark key -> residual curvature M of its folded ranges
        self._sensitivity: dict[int, float] = {}  # landmark key -> |Sigma M|, error per metre of displacement
        # originals moved to the folded ones by folds that failed: their curvature joins at the next fold
        self._uncurved: list[tuple[dict[int, RangeArrays], dict[int, PseudorangeArrays]]] = []
        self.summaries = 0  # folds into a summary, re-folds included
        self.refolds = 0  # re-folds of all the original factors at a new linearisation point
        self.polishes = 0  # re-folds moved to the LM minimum first (POLISH_SENSITIVITY)
        self.guarded = 0  # updates whose Gauss-Newton steps raised the cost, replaced by the LM minimum
        self._broken: str | None = None  # why the solver is empty after a failed update and rebuild (_restore)

    @property
    def active_factors(self) -> int:
        """Factors in the active iSAM2 graph (a summary counts as one): what one update re-eliminates."""
        return len(self._factors)

    # ------------------------------------------------------------------ solver
    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None],
                values: gtsam.Values, landmark_keys: set[int]) -> None:
        if self._broken is not None:  # first: a rebuild renumbers the factors
            self._restore()  # EstimationError, a RuntimeError: still broken, the factors stay pending
        pseudo = [spec for spec in specs if type(spec) is PseudorangeSpec]
        graph, removed, tails = (self._with_tails(factors, specs, pseudo) if pseudo and self.robust == "none"
                                 else (factors, [], {}))
        # the graph's first factors, in order; robust pseudo-ranges stay singles (their specs re-fold them)
        kept = specs if not tails else [spec for spec in specs if type(spec) is not PseudorangeSpec]
        graph, kept, blocked = self._blocked(graph, kept, len(tails))
        if landmark_keys:
            values = self._damped_start(graph, values, removed)
        # A failed iSAM2 update leaves that object half-eliminated (values without their cliques), so a copy
        # taken before it replaces the solver on failure: the solver, and every variable it holds, is then
        # exactly as before (the factor graph's contract). Too large to copy, it is rebuilt instead.
        backup = gtsam.ISAM2(self._isam) if self._theta.size() <= COPY_LIMIT else None
        guard = self.poses_mode == "known" and bool(self._factors)
        before = self._isam.calculateEstimate() if guard else None
        try:
            result = self._isam.update(graph, values, removed)
            for _ in range(INIT_ITERATIONS if landmark_keys else 0):
                self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except (RuntimeError, IndexError):
            if backup is not None:
                self._isam = backup
            else:
                self._restore(self._committed_point())
            raise
        for index in removed:
            del self._factors[index]
        indices = result.getNewFactorsIndices()
        for i, spec in enumerate(kept):
            index = indices[i]
            self._factors[index] = graph.at(i)
            if spec is None:
                self._unfolded_other.append(graph.at(i))
            elif type(spec) is PseudorangeSpec:
                pass
            else:
                if self.calibration != "none":  # uncalibrated singles are C++ already
                    self._singles.append((index, spec))
                self._unfolded_ranges.append(spec)
        for i, (key, tail) in enumerate(tails.items(), start=len(kept)):
            self._factors[indices[i]] = graph.at(i)
            self._tails[key] = (indices[i], tail)
        for i in range(len(kept) + len(tails), graph.size()):  # the new ranges' blocks
            self._factors[indices[i]] = graph.at(i)
        self._unfolded_ranges.extend(blocked)
        self._unfolded_pseudoranges.extend(pseudo)
        self._theta.insert(values)
        self._active += factors.size()
        if before is not None:
            self._guard_step(before, values)
        if len(self._singles) >= BLOCK_SIZE:
            self._merge_singles()
        if self.poses_mode == "known" and self.summarize_every > 0:
            self._fold_or_refold()

    def _guard_step(self, before: gtsam.Values, values: gtsam.Values) -> None:
        """After an update: if it moved a landmark more than :data:`GUARD_STEP` and its Gauss-Newton steps
        raised the committed graph's cost above that at ``before`` (the estimate before it, with the new
        ``values``), a step Levenberg-Marquardt would refuse, restart the solver at the LM minimum of the
        committed graph from there (``guarded`` counts them). Before the first summary no re-fold checks
        iSAM2's steps: where Gauss-Newton does not contract (a learned model's ranges that hardly depend on
        the distance, on a short arc), each update's step overshoots the last, and the estimate runs off by
        kilometres while ``batch`` stays put."""
        after = self._isam.calculateEstimate()
        moved = max((float(np.linalg.norm(np.asarray(after.atPoint2(state.key))
                                          - np.asarray(before.atPoint2(state.key))))
                     for state in self._states.values() if before.exists(state.key) and after.exists(state.key)),
                    default=0.0)
        if moved <= GUARD_STEP:
            return
        graph = self._committed_graph()
        start, new = gtsam.Values(before), gtsam.Values(values)
        for key in new.keys():
            if start.exists(key):
                new.erase(key)
        start.insert(new)
        params = _start_params()
        try:
            if graph.error(after) <= graph.error(start):
                return
            minimum = gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()
            if not graph.error(minimum) < graph.error(after):
                return
            self._rebuild(minimum)
        except (RuntimeError, IndexError, EstimationError):  # the update's estimate stands
            return
        self.guarded += 1

    def _blocked(self, graph: gtsam.NonlinearFactorGraph, kept: list[RangeSpec | PseudorangeSpec | None],
                 tails: int) -> tuple[gtsam.NonlinearFactorGraph, list[RangeSpec | PseudorangeSpec | None],
                                      list[RangeSpec]]:
        """``graph`` (its first ``len(kept)`` factors those of ``kept``, then ``tails`` tail blocks) with its
        calibrated range singles replaced by one block per landmark, appended last, when there are
        ``BLOCK_SIZE`` or more of them (a landmark entering with its buffered ranges): one Python factor to
        linearise instead of hundreds, in the entry's damped start and in iSAM2 alike. Returns the graph,
        its leading factors' specs and the blocked ranges' specs; ``graph`` as it is when nothing is blocked."""
        singles = [spec for spec in kept if type(spec) is RangeSpec]
        if self.calibration == "none" or self.robust != "none" or len(singles) < BLOCK_SIZE:
            return graph, kept, []
        out = gtsam.NonlinearFactorGraph()
        lead = []
        for i, spec in enumerate(kept):
            if type(spec) is not RangeSpec:
                out.add(graph.at(i))
                lead.append(spec)
        for i in range(len(kept), len(kept) + tails):
            out.add(graph.at(i))
        for group in _by_landmark(singles).values():
            out.add(range_block(self._calibration_key, self.calibration, group))
        return out, lead, singles

    def _damped_start(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                      removed: list[int]) -> gtsam.Values:
        """Where the new variables ``values`` (a landmark entering with an initialiser's guess, and what
        enters with it) start: at the Levenberg-Marquardt minimum of the committed graph less the factors
        ``removed`` plus the new ``graph``, from the current estimate and ``values``; ``values`` themselves
        if LM fails or does not lower the cost. The committed variables keep their linearisation points.

        iSAM2's steps are undamped Gauss-Newton steps, and so is every re-fold (:meth:`_fold`): they
        converge only where the linearised model predicts the cost. A multilateration guess from biased,
        correlated ranges on a short arc of sensor positions can lie metres outside that region; with a
        ``scale`` calibration, nearly confounded there with the landmark's distance, the steps overshoot
        and the cost grows by orders of magnitude instead. LM's steps never raise the cost, so from the same
        guess it reaches the minimum ``batch`` (LM) reaches."""
        full = gtsam.NonlinearFactorGraph()
        for index in sorted(set(self._factors) - set(removed)):
            full.add(self._factors[index])
        full.push_back(graph)
        params = _start_params()
        try:
            start = self._isam.calculateEstimate() if self._factors else gtsam.Values()
            start.insert(values)
            result = gtsam.LevenbergMarquardtOptimizer(full, start, params).optimize()
            better = full.error(result) <= full.error(start)
        except (RuntimeError, IndexError):  # iSAM2's update then fails (or not) on the guess, as it would have
            return values
        if not better:
            return values
        out = gtsam.Values(result)
        for key in start.keys():
            if not values.exists(key):
                out.erase(key)
        return out

    def _with_tails(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None],
                    pseudo: list[PseudorangeSpec]) -> tuple[gtsam.NonlinearFactorGraph, list[int],
                                                            dict[int, list[PseudorangeSpec]]]:
        """The new factors with the pseudo-range singles replaced by each landmark's new tail block (its
        previous tail's pseudo-ranges and the new ones; a tail of ``BLOCK_SIZE`` or more is kept and a new one
        started): (graph, the old tails' factor indices to remove, the new tails' specs per landmark key).
        One Python factor per landmark to relinearise instead of up to ``BLOCK_SIZE`` singles."""
        graph = gtsam.NonlinearFactorGraph()
        for i, spec in enumerate(specs):
            if type(spec) is not PseudorangeSpec:
                graph.add(factors.at(i))
        removed, tails = [], {}
        for key, group in _by_landmark(pseudo).items():
            old = self._tails.get(key)
            if old is not None and len(old[1]) < BLOCK_SIZE:
                removed.append(old[0])
                group = old[1] + group
            tails[key] = group
            graph.add(pseudorange_block(self.height_q, group, self.latency))
        return graph, removed, tails

    def _committed_graph(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for index in sorted(self._factors):
            graph.add(self._factors[index])
        return graph

    def _record(self, m: RangeMeasurement, state: LandmarkState) -> None:
        """Known poses: what the bound on the summary's linearisation error (:meth:`_linearisation_error`)
        needs of each measurement: the sensor position (the distance to the nearest one), the landmarks
        with ranges (the calibration moves them) and, with pseudo-ranges, the clock key and the fastest
        sensor speed (the latency moves them)."""
        if self.poses_mode != "known":
            return
        self._nearest.setdefault(state.key, _NearestSensor()).add(m.sensor_xy)
        if m.kind == PSEUDORANGE:
            self._clock_keys[state.key] = state.clock_key
            if self.latency and m.sensor_velocity is not None:
                speed = math.hypot(*m.sensor_velocity)
                if speed > self._speeds.get(state.key, 0.0):
                    self._speeds[state.key] = speed
        else:
            self._ranged.add(state.key)

    def _merge_singles(self) -> None:
        """Replace the committed single calibrated range factors by one block factor per landmark."""
        blocks = gtsam.NonlinearFactorGraph()
        for group in _by_landmark([spec for _, spec in self._singles]).values():
            blocks.add(range_block(self._calibration_key, self.calibration, group))
        removed = [index for index, _ in self._singles]
        backup = gtsam.ISAM2(self._isam) if self._theta.size() <= COPY_LIMIT else None  # as in _commit
        try:
            result = self._isam.update(blocks, gtsam.Values(), removed)
        except (RuntimeError, IndexError):  # the same information in fewer factors: not expected; keep the singles
            if backup is not None:
                self._isam = backup
            else:
                try:
                    self._restore(self._committed_point())
                except EstimationError:  # broken: the next commit retries, the estimates say so meanwhile
                    pass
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

    def _committed_point(self) -> gtsam.Values:
        """The linearisation point of the committed variables in the solver (after a failed update, where it
        left them), or ``_theta`` where it cannot tell."""
        try:
            point = self._isam.getLinearizationPoint()
        except (RuntimeError, IndexError):
            return self._theta
        if not all(point.exists(key) for key in self._theta.keys()):
            return self._theta
        out = gtsam.Values(point)
        for key in point.keys():
            if not self._theta.exists(key):  # a variable of the failed update
                out.erase(key)
        return out

    def _restore(self, first: gtsam.Values | None = None) -> None:
        """After a failed in-place update: rebuild the solver on the committed graph at ``first`` (the
        committed variables where the failed update left them), else at ``_theta``. If neither works the
        solver is BROKEN (``_broken``): it holds nothing, every read-out is an EstimationError (estimates are
        the last ones read, :meth:`FactorGraphBackend._estimate`), and the next commit tries again; raises
        that EstimationError."""
        error: EstimationError | None = None
        for theta in ([first] if first is not None else []) + [self._theta]:
            try:
                self._rebuild(theta)
            except EstimationError as exc:
                error = exc
                continue
            self._broken = None
            return
        assert error is not None
        self._broken = str(error)
        self._isam = gtsam.ISAM2(self._isam_params)
        raise error

    def _rebuild(self, theta: gtsam.Values) -> None:
        """Replace the solver by a fresh iSAM2 on the committed graph linearised at ``theta`` (a value for
        every committed variable), or raise EstimationError and keep the old one (and ``_theta``) if gtsam
        cannot solve it there."""
        isam = gtsam.ISAM2(self._isam_params)
        if not self._factors:
            self._isam, self._theta = isam, gtsam.Values()
            return
        old_indices = sorted(self._factors)
        try:
            result = isam.update(self._committed_graph(), theta)
            for _ in range(INIT_ITERATIONS):
                isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [], None, None, None, True)
        except (RuntimeError, IndexError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise EstimationError(f"isam2: cannot rebuild the committed factor graph there: {first}") from exc
        renumber = dict(zip(old_indices, result.getNewFactorsIndices()))
        self._isam, self._theta = isam, theta
        self._factors = {renumber[i]: f for i, f in self._factors.items()}
        self._singles = [(renumber[i], spec) for i, spec in self._singles]
        self._tails = {key: (renumber[i], tail) for key, (i, tail) in self._tails.items()}

    def _fold_or_refold(self) -> None:
        """Re-fold everything if the summary's linearisation is too far from the estimate (beyond
        ``summarize_error``), else fold the active factors into the summary every ``summarize_every`` factors."""
        summarised = bool(self._linearised_at)
        if not summarised and self._active < self._next_check:
            return
        estimate = self._isam.calculateEstimate()
        if summarised and self._linearisation_error(estimate) > self.summarize_error:
            if self._fold(estimate, refold=True):
                self.refolds += 1
            else:
                self._next_check = self._active + self.summarize_every
        elif self._active >= self._next_check and not self._fold(estimate, refold=False):
            self._next_check = self._active + self.summarize_every

    def _tangent_state(self, estimate: gtsam.Values) -> dict[int, np.ndarray]:
        """The landmarks (m), the calibration (in range units, m) and the clocks' q (m²; b and β enter the
        model linearly, so their linearisation point does not matter) of ``estimate``."""
        state = {landmark.key: np.asarray(estimate.atPoint2(landmark.key)) for landmark in self._states.values()
                 if estimate.exists(landmark.key)}
        key = self._calibration_key
        if key is not None and estimate.exists(key):
            state[key] = np.asarray(estimate.atVector(key)) * self._calibration_range_weights()
        if self.height_q is None:
            for clock_key in self._clock_keys.values():
                if estimate.exists(clock_key):
                    state[clock_key] = np.asarray(estimate.atVector(clock_key))[1:2]
        return state

    def _latency_state(self, estimate: gtsam.Values) -> dict[int, np.ndarray]:
        """The clocks' latency δ (s) of ``estimate``, by clock key; empty without a latency."""
        if not self.latency:
            return {}
        return {clock_key: np.asarray(estimate.atVector(clock_key))[-2:-1] for clock_key in self._clock_keys.values()
                if estimate.exists(clock_key)}

    def _linearisation_error(self, estimate: gtsam.Values) -> float:
        """Estimated error (m) of the summary's fixed linearisation at ``estimate``, the worst landmark:
        ``S D + D² / (2 d)`` for a displacement D from the linearisation points (see the module docstring).

        D adds to the landmark's shift the calibration's (for a landmark with ranges) and its clock's q
        shift in range units, ``|Δq| / (2 d)`` (a pseudo-range moves by ``Δq / (2 sqrt(d² + q))``), and its
        latency's as the sensor displacement it stands for, ``|Δδ| max |ṁ|`` (the model sees ``l - m + δ ṁ``)."""
        state = self._tangent_state(estimate)
        lags = self._latency_state(estimate)
        cal_key = self._calibration_key
        cal_shift = (self._linearised_at[cal_key].farthest(state[cal_key])
                     if cal_key in self._linearised_at and cal_key in state else 0.0)
        clocks = self._clock_keys
        worst = 0.0
        for key, ball in self._linearised_at.items():
            if key == cal_key or key not in state or key not in self._nearest:
                continue  # the calibration and the clocks count with their landmarks
            shift = ball.farthest(state[key])
            if key in self._ranged:
                shift += cal_shift
            nearest = self._nearest.get(key)
            distance = nearest.distance(state[key]) if nearest is not None else math.inf
            if distance <= 0.0:
                return math.inf
            clock_key = clocks.get(key)
            if clock_key is not None and clock_key in state and clock_key in self._linearised_at:
                shift += self._linearised_at[clock_key].farthest(state[clock_key]) / (2.0 * distance)
            if clock_key is not None and clock_key in lags and clock_key in self._lagged_at:
                shift += self._lagged_at[clock_key].farthest(lags[clock_key]) * self._speeds.get(key, 0.0)
            worst = max(worst, self._sensitivity.get(key, 0.0) * shift + shift * shift / (2.0 * distance))
        return worst

    def _fold(self, estimate: gtsam.Values, refold: bool) -> bool:
        """Restart iSAM2 on one summary linearised at ``estimate``: of the committed graph (the previous
        summary and the active factors), or with ``refold`` of all the original factors. False if gtsam
        fails, the solver then as it was."""
        moved_rows, moved_pseudoranges = self._fold_originals()
        self._uncurved.append((moved_rows, moved_pseudoranges))  # counted in the curvature once folded
        if (refold and not self._folded_pseudoranges
                and max(self._sensitivity.values(), default=0.0) >= POLISH_SENSITIVITY):
            estimate = self._polished(estimate)
        try:
            if refold:
                linear, curvature = self._refold_linear(estimate)
            else:
                linear = self._committed_graph().linearize(estimate)
                curvature = dict(self._curvature)
                for new_rows, new_pseudoranges in self._uncurved:
                    self._add_curvature(curvature, estimate, new_rows, new_pseudoranges)
            summary = gtsam.LinearContainerFactor(gtsam.HessianFactor(linear), estimate)
            graph = gtsam.NonlinearFactorGraph()
            graph.add(summary)
            isam = gtsam.ISAM2(self._isam_params)
            result = isam.update(graph, estimate)
            sensitivity = {key: float(np.linalg.norm(isam.marginalCovariance(key) @ m))
                           for key, m in curvature.items()}
        except (RuntimeError, IndexError):  # IndexError: a variable missing from the new Bayes tree
            return False
        self._uncurved = []
        if refold:
            self._linearised_at, self._lagged_at = {}, {}
        self._curvature, self._sensitivity = curvature, sensitivity
        for balls, points in ((self._linearised_at, self._tangent_state(estimate)),
                              (self._lagged_at, self._latency_state(estimate))):
            for key, point in points.items():
                if key in balls:
                    balls[key].add(point)
                else:
                    balls[key] = _Ball(point)
        self._isam, self._theta = isam, estimate
        self._factors = {result.getNewFactorsIndices()[0]: summary}
        self._singles = []
        self._tails = {}
        self._active = 0
        self._next_check = self.summarize_every
        self.summaries += 1
        return True

    def _original_graph(self) -> gtsam.NonlinearFactorGraph:
        """Every original factor (all folded) of a graph without pseudo-ranges as a nonlinear graph: the
        other factors as they are, each landmark's Gaussian known-pose ranges as one
        :func:`range_block_arrays` factor."""
        graph = gtsam.NonlinearFactorGraph(self._folded_other)
        cal_key = self._calibration_key if self.calibration != "none" else None
        for key, buffer in self._folded_ranges.items():
            rows = buffer.view([])
            graph.add(range_block_arrays(key, cal_key, self.calibration, np.column_stack([rows.x, rows.y]),
                                         rows.ranges, rows.sigmas))
        return graph

    def _polished(self, estimate: gtsam.Values) -> gtsam.Values:
        """Where a re-fold of a graph without pseudo-ranges linearises when Gauss-Newton contracts slowly
        (:data:`POLISH_SENSITIVITY`): the Levenberg-Marquardt minimum of all the original factors from
        ``estimate`` (at most :data:`POLISH_ITERATIONS` iterations), what ``batch`` solves; ``estimate`` itself
        if LM fails or does not lower the cost. Called after :meth:`_fold_originals`, so every original factor
        is folded."""
        graph = self._original_graph()
        params = _start_params(POLISH_ITERATIONS)
        try:
            result = gtsam.LevenbergMarquardtOptimizer(graph, estimate, params).optimize()
            better = graph.error(result) < graph.error(estimate)
        except (RuntimeError, IndexError):
            return estimate
        if not better:
            return estimate
        self.polishes += 1
        out = gtsam.Values(estimate)
        out.update(result)
        return out

    def _fold_originals(self) -> tuple[dict[int, RangeArrays], dict[int, PseudorangeArrays]]:
        """Move the committed active factors to the folded originals (a fold keeps them either way); the
        ranges and the pseudo-ranges moved, per landmark key."""
        moved = {key: self._folded_ranges.setdefault(key, RangeBuffer()).append(group)
                 for key, group in _by_landmark(self._unfolded_ranges).items()}
        moved_pseudo = {key: self._folded_pseudoranges.setdefault(key, PseudorangeBuffer()).append(group)
                        for key, group in _by_landmark(self._unfolded_pseudoranges).items()}
        for factor in self._unfolded_other:
            self._folded_other.add(factor)
        self._unfolded_ranges, self._unfolded_pseudoranges, self._unfolded_other = [], [], []
        return moved, moved_pseudo

    def _add_curvature(self, curvature: dict[int, np.ndarray], estimate: gtsam.Values,
                       rows: dict[int, RangeArrays], pseudoranges: dict[int, PseudorangeArrays]) -> None:
        """Add the residual curvature M at ``estimate`` of newly folded ranges and pseudo-ranges (per landmark
        key) to ``curvature``."""
        scale, offset = ((1.0, 0.0) if self._calibration_key is None or not estimate.exists(self._calibration_key)
                         else calibration_terms(self.calibration, estimate.atVector(self._calibration_key)))
        for key, moved in rows.items():
            curvature[key] = curvature.get(key, 0.0) + residual_curvature(moved, estimate.atPoint2(key), scale,
                                                                          offset)
        for key, pseudo in pseudoranges.items():
            curvature[key] = curvature.get(key, 0.0) + pseudorange_curvature(
                pseudo, estimate.atPoint2(key), estimate.atVector(self._clock_keys[key]), self.height_q,
                self.robust, self.robust_param, self.latency)

    def _refold_linear(self, estimate: gtsam.Values) -> tuple[gtsam.GaussianFactorGraph, dict[int, np.ndarray]]:
        """All the original factors linearised at ``estimate`` (the others by gtsam, each landmark's ranges
        as one :func:`range_gaussian` and its pseudo-ranges, robust ones with their m-estimator weights, as
        one :func:`pseudorange_gaussian` on the landmark and its clock), and the residual curvature M of each
        landmark's ranges and pseudo-ranges."""
        linear = self._folded_other.linearize(estimate)
        cal_key = self._calibration_key if self.calibration != "none" else None
        cal = np.asarray(estimate.atVector(cal_key)) if cal_key is not None else None
        curvature = {}
        for key, buffer in self._folded_ranges.items():
            hessian, vector, constant, curvature[key] = range_gaussian(buffer.view([]), estimate.atPoint2(key),
                                                                       self.calibration, cal)
            if cal_key is None:
                linear.add(gtsam.HessianFactor(key, hessian, vector, constant))
            else:
                linear.add(gtsam.HessianFactor(key, cal_key, hessian[:2, :2], hessian[:2, 2:], vector[:2],
                                               hessian[2:, 2:], vector[2:], constant))
        for key, pseudo in self._folded_pseudoranges.items():
            clock_key = self._clock_keys[key]
            hessian, vector, constant, m = pseudorange_gaussian(pseudo.view([]), estimate.atPoint2(key),
                                                                estimate.atVector(clock_key), self.height_q,
                                                                self.robust, self.robust_param, self.latency)
            linear.add(gtsam.HessianFactor(key, clock_key, hessian[:2, :2], hessian[:2, 2:], vector[:2],
                                           hessian[2:, 2:], vector[2:], constant))
            curvature[key] = curvature[key] + m if key in curvature else m
        return linear, curvature

    def _reseed(self, values: dict[int, np.ndarray]) -> None:
        """Continue from the current estimate with ``values`` replaced: with known poses re-fold every
        original factor there into a new summary, else rebuild iSAM2 on the committed graph from there."""
        if self._broken is not None:
            warnings.warn(f"{self.type_name}: the solver is not restored ({self._broken}); the landmark is not "
                          f"moved to its pseudo-range solution", RuntimeWarning, stacklevel=2)
            return
        estimate = self._isam.calculateEstimate()
        for key, value in values.items():
            estimate.update(key, value)
        if self.poses_mode == "known" and self.summarize_every > 0 and self._fold(estimate, refold=True):
            self.refolds += 1
            return
        try:
            self._rebuild(estimate)
        except EstimationError as exc:  # the solver stands as it was: the landmark stays in its basin
            warnings.warn(f"{self.type_name}: {exc}; the landmark is not moved to its pseudo-range solution",
                          RuntimeWarning, stacklevel=2)

    # ------------------------------------------------------------------ read-outs
    def _solution_reader(self, kind: str) -> Any:
        """iSAM2's estimate of one variable (or its marginal covariance); an empty solver after a failed
        rebuild (:meth:`_restore`) holds none."""
        isam = self._isam
        return {"point": isam.calculateEstimatePoint2, "vector": isam.calculateEstimateVector,
                "pose": isam.calculateEstimatePose2, "covariance": isam.marginalCovariance}[kind]


def _start_params(iterations: int = START_ITERATIONS) -> gtsam.LevenbergMarquardtParams:
    """Levenberg-Marquardt settings: at most ``iterations``, the start tolerances (``batch``'s defaults)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setRelativeErrorTol(START_RELATIVE_TOLERANCE)
    params.setAbsoluteErrorTol(START_ABSOLUTE_TOLERANCE)
    return params


def _by_landmark(specs: list[Spec]) -> dict[int, list[Spec]]:
    """``specs`` grouped by their landmark key, in order of first appearance (each group in the given order)."""
    groups: dict[int, list[Spec]] = {}
    for spec in specs:
        groups.setdefault(spec.landmark_key, []).append(spec)
    return groups


class _Ball:
    """A ball (centre, radius; m) holding every point added: a bound on the distance to the farthest one.

    Growing it to hold a new point moves the centre towards it (the usual one-pass enclosing ball), so a
    bound costs O(1) however many folds went into the summary.
    """

    def __init__(self, point: np.ndarray) -> None:
        self.centre = [float(v) for v in point]  # floats: called every update, numpy's overhead would dominate
        self.radius = 0.0

    def add(self, point: np.ndarray) -> None:
        offset = [float(v) - c for v, c in zip(point, self.centre)]
        distance = math.hypot(*offset)
        if distance > self.radius:
            grown = 0.5 * (self.radius + distance)
            f = (grown - self.radius) / distance
            self.centre = [c + o * f for c, o in zip(self.centre, offset)]
            self.radius = grown

    def farthest(self, point: np.ndarray) -> float:
        """An upper bound on the distance from ``point`` to any point added (m)."""
        return math.hypot(*(float(v) - c for v, c in zip(point, self.centre))) + self.radius


class _NearestSensor:
    """The sensor positions (m) of one landmark's ranges and a lower bound on their distance to a point.

    The exact nearest distance is computed (O(n)) at a reference point and kept up to date as sensors
    are added (O(1) each); the bound at a point q is that distance less |q - reference|, recomputed
    at q once q is more than ``NEAREST_RECOMPUTE_FRACTION`` (a quarter) of the distance from the reference
    (so it is at least 3/4 of exact).
    """

    def __init__(self) -> None:
        self._sensors: list[tuple[float, float]] = []
        self._reference: tuple[float, float] | None = None
        self._distance = math.inf

    def add(self, sensor: Any) -> None:
        x, y = float(sensor[0]), float(sensor[1])
        self._sensors.append((x, y))
        if self._reference is not None:
            self._distance = min(self._distance, math.hypot(x - self._reference[0], y - self._reference[1]))

    def distance(self, point: np.ndarray) -> float:
        if not self._sensors:
            return math.inf
        px, py = float(point[0]), float(point[1])
        moved = 0.0 if self._reference is None else math.hypot(px - self._reference[0], py - self._reference[1])
        if self._reference is None or moved > NEAREST_RECOMPUTE_FRACTION * self._distance:
            self._reference, moved = (px, py), 0.0
            self._distance = float(np.min(np.hypot(*(np.array(self._sensors) - (px, py)).T)))
        return max(self._distance - moved, 0.0)
