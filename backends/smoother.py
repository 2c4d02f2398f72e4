"""The smoother base class: factor-graph construction shared by the gtsam range-only smoothers (``isam2`` and
``batch``), which add the solver.

The parameters and noise models are in :mod:`backends.graph_params`, the factors in :mod:`backends.factors`,
the numpy columns and Gaussians of the measurements in :mod:`backends.range_arrays` and the pseudo-range
initialisers in :mod:`backends.pseudorange_init`.

One graph, two solvers, two measurement kinds (``RangeMeasurement.kind``): ranges and pseudo-ranges
(:mod:`backends.clock`). Variables (keys from gtsam symbol shorthands):

- ``L(j)``: landmark ``j`` as a ``Point2`` (x, y) in metres; landmark ids (int or str) map to indices ``j``
  in order of first appearance.
- ``C(0)``: the range calibration, a ``Vector`` holding ``[scale]``, ``[offset]`` (m) or ``[scale, offset]``,
  shared by all measurements (``measured = scale * true + offset + noise``).
- ``X(i)``: robot poses ``Pose2`` in range-only SLAM (``poses: odometry``), linked by odometry factors.
- ``A(0)``: with known poses and no calibration, one anchor ``Pose2`` pinned at the identity by a tight
  prior. Every range factor is then gtsam's C++ ``RangeFactorWithTransform2D(A(0), L(j))`` whose
  ``body_T_sensor`` is the known sensor position, linearised in C++ rather than as a Python
  ``CustomFactor`` on the landmark alone; the pinned anchor changes a landmark's covariance by
  less than 1e-10 m².
- ``K(j)``: the clock of landmark ``j`` once it has pseudo-ranges, a ``Vector`` ``[b, q, β]``: the offset b
  (m) at t₀ (the landmark's first pseudo-range), q = Δh² (m²) and the drift β (m/s); ``[b, β]`` when
  ``height_difference`` fixes q = height_difference². The drift comes last because gtsam's Cholesky
  declares a system indeterminate when the last diagonal entry of a frontal block's factor is 2^12
  times smaller than the one before it, i.e. the last variable's marginal sigma 2^12 times the previous
  one's given it. Last, β's sigma is at most its prior's (0.07 m/s at 200 ppm) against q's given β, which
  would have to fall below 2e-5 m²; ``[b, β, q]`` instead sets q's marginal sigma (its prior's, 4 m²,
  until the path curves) against β's given q, below 1e-3 m/s within seconds of mm-level pseudo-ranges:
  a well-posed system fails.
  With ``latency_sigma`` > 0 the clock also holds the latency δ (s) of the measurement times against the
  poses, ``[b, q, δ, β]`` (``[b, δ, β]`` with a fixed q): the last two diagonal entries then set β's
  marginal sigma (at most 0.07 m/s) against δ's given β, which would have to fall below 2e-5 s (a
  sensor displacement of a micrometre at the paper's 0.04 m/s) to trip the check; δ last instead would
  set its marginal sigma, its prior's 0.1 s on the paper's circle (where δ is confounded with the
  landmark's bearing about the centre), against β's given δ, below 2.4e-5 m/s (0.07 ppm) within a lap,
  and a well-posed system would fail. b and q keep their indices 0 and 1, β stays at -1 and δ is at -2.

Each range adds a range factor from the sensor (the robot pose composed with the sensor offset,
paper eq. 2) to the landmark, with a Gaussian noise model of the measurement's sigma, optionally wrapped
in ``gtsam.noiseModel.Robust`` (Huber, Cauchy or Tukey). With calibration the factor is a
``CustomFactor`` with analytic Jacobians. With known poses and Gaussian noise the solvers merge committed
single range factors into blocks of ``BLOCK_SIZE`` (one vectorised ``CustomFactor`` each, exactly the
same cost function): relinearising then costs one Python call per block rather than one per measurement.
``isam2`` merges only calibrated factors (its uncalibrated singles are C++ and it summarises them
anyway); ``batch`` merges both, into one block per landmark (rebuilt every ``BLOCK_SIZE`` new ranges), and
without calibration or robust noise solves them in numpy instead (:func:`backends.batch.solve_ranges`).
Both keep the ranges themselves in growable columns (:class:`backends.range_arrays.RangeBuffer`) for their
numpy passes.

A pseudo-range ρ to landmark ``j`` at time t adds ``sqrt(|l - m|² + q) + b + β (t - t₀) - ρ`` with the same
noise models and analytic Jacobians (:func:`~backends.factors.pseudorange_factor`; in SLAM
:func:`~backends.factors.pseudorange_pose_factor`
on the latest pose ``X(i)``, the sensor m = t + R(θ) p). ``K(j)`` enters with one diagonal prior:
β ~ N(0, drift_sigma²) and q ~ N(0, height_prior_sigma²) (``CLOCK_PARAMS``), b about its initial value
with a sigma of ``CLOCK_OFFSET_PRIOR_SIGMA`` = 1 km (the data fix it; the prior only keeps a clock with
one pseudo-range determinate). ``clock_noise`` > 0 (a random walk of b) is refused with a ConfigError.
Ranges keep the calibration ``C(0)``: a landmark fed both kinds has ``C(0)`` for its ranges and ``K(j)``
for its pseudo-ranges. Known-pose pseudo-ranges carry a :class:`~backends.factors.PseudorangeSpec`; Gaussian
ones merge likewise into :func:`~backends.factors.pseudorange_block` s on ``[L(j), K(j)]`` (kept in
:class:`~backends.range_arrays.PseudorangeBuffer` columns, linearised in numpy by
:func:`~backends.range_arrays.pseudorange_gaussian`): ``isam2`` keeps each landmark's newest ones in one
block replaced at every update, ``batch`` one block per landmark rebuilt whenever it gets new ones.
Robust ones stay single factors, which ``isam2`` re-folds in numpy all the same, each row weighted by
its m-estimator weight (:func:`~backends.graph_params.robust_weights`).

Latency (``latency_sigma`` > 0): a pseudo-range's time stamp may lag the pose's by an unknown δ (s; the
chirp's range-Doppler coupling, the audio-pose stamping latency), the same for every pseudo-range to a
landmark. Its sensor is then taken where it was δ earlier, ``m - δ ṁ`` with ``ṁ`` the measurement's
``sensor_velocity`` (m/s; a measurement without it has ``ṁ = 0`` and says nothing about δ):

    ρ = sqrt(|l - m + δ ṁ|² + q) + b + β (t - t₀),   ∂ρ/∂δ = (l - m + δ ṁ)ᵀ ṁ / sqrt(|l - m + δ ṁ|² + q),

with the prior δ ~ N(0, latency_sigma²) in ``K(j)``'s diagonal prior; every pseudo-range factor (singles,
blocks, the numpy Gaussians, the SLAM one, whose ṁ is a constant) uses it, and the initialisers ignore δ
(it starts at 0). Where δ is confounded with another direction of the state (on a circle, the bearing
about its centre), the prior fixes it and the marginals carry the rest. Ranges have no latency.

Initialisation: a landmark's measurements are held back until those of one kind fix it: its ranges by
linear least-squares multilateration (:func:`mono_ssl.geometry.multilaterate`, ``result.ok``), its
pseudo-ranges by :func:`initialise_pseudoranges` (linear least squares over a profile of the drift, then
Levenberg-Marquardt on the full model) once their sensor positions spread at least ``min_spread`` along
both principal axes (:class:`backends.clock.SensorSpread`: a straight path leaves the mirror image as
likely) and the polished solution converged with a condition number of at most ``max_condition``. The
landmark variable then starts there and all its held-back factors enter the graph together with the
calibration (with its first ranges) and its clock. With robust noise a landmark located by ranges starts
from :func:`robust_guess` instead (the multilateration weighs gross outliers fully, and from its answer a
redescending m-estimator can find no information at all); a landmark located by ranges alone whose first
commit fails is guessed again that way from all its ranges so far (:meth:`FactorGraphBackend._guess_again`).
No landmark prior is added unless ``prior: true`` asks
for ``N(initial_position, initial_covariance)``: the multilateration both starts the landmark and makes the
system determinate, and a prior at a guessed position (the paper's EKF starts at (1, 1) with σ = 1 m) would
pull every landmark towards it, by metres for one tens of metres away. Until then the estimate is
``initial_position`` with ``initial_covariance`` (``info["status"]`` ``waiting for geometry``,
``info["initialised"]`` false). A landmark located by ranges gets its clock fitted at its
current position (:func:`clock_from_position`) from its held-back or first pseudo-range; once its
pseudo-ranges alone fix it, a clock in the wrong basin (ranges are far less precise) moves the landmark
and clock to the pseudo-range solution, once (:meth:`FactorGraphBackend._check_clock`). Nothing is random.

Read-out: ``Estimate.info`` holds ``measurements`` and ``measurements_by_kind``, ``status``,
``initialised``, the ``calibration`` (when estimated) and, for a landmark with pseudo-ranges, ``clock``
(:func:`backends.clock.clock_info`, sigmas from the marginals, ``latency_s`` and ``latency_sigma_s`` None
without a latency; the prior while ``K(j)`` is not solved), and with the consistency check on
``consistency`` (:mod:`backends.consistency`).

Time order: with known poses the graph, and so the solution, does not depend on the order in which the
measurements arrive (a pseudo-range's τ is taken from the landmark's first pseudo-range received, earlier
ones get a negative τ), so any order is accepted (interleaved, unsorted logs). In range-only SLAM
(``poses: odometry``) a measurement attaches to the latest pose, so times must not decrease there, and
one earlier than the latest measurement or odometry is refused (``time went backwards``).

Consistency (``consistency``, :mod:`backends.consistency`): with known poses each range that
:meth:`update` fuses for an initialised landmark is first compared with the landmark's last estimate,
``ν = z - (scale d̂ + offset)`` with ``S = scale² uᵀ Σ u + σ²`` (``Σ`` its marginal covariance, ``u`` the unit
line of sight); the windowed test on ``ν² / S`` flags the landmark, and a rejected window's excess variance
``b²`` inflates the reported covariance to ``Σ + b² I`` (the solution is unchanged). Only what :meth:`update`
fuses is tested (:meth:`add` reads no estimate); pseudo-ranges and range-only SLAM (whose sensor
positions are uncertain) are not.

Pose attachment (``poses: odometry``): the first event (measurement or :meth:`add_odometry`) creates
``X(0)`` at ``initial_pose`` (or, when that is null, the first measurement's ``robot_pose``), with a prior
of ``pose_prior_sigmas``. ``add_odometry(time, delta, sigmas)`` adds the next pose at ``time``. A
measurement is attached to the LATEST pose variable at or before its time (no interpolation), so feed
odometry at the measurement rate; its ``robot_pose`` is then only used as the guess for initialisation.

Failures: if a solver step raises (gtsam's ``IndeterminantLinearSystemException`` surfaces as
``RuntimeError``, a key gtsam cannot find as ``IndexError``), the solver is as it was before the step (a
subclass's :meth:`FactorGraphBackend._commit` is transactional), the new factors stay pending and are
retried on the next update, a warning is issued, and the estimates, those of the last successful step,
report ``info["status"] == "indeterminate"``. A read-out the solver cannot answer is an
:class:`~mono_ssl.errors.EstimationError`, never gtsam's own exception; an estimate then is the last one
the solver gave for that landmark (or the prior), with ``status`` ``indeterminate`` and the ``failure``.
"""

from __future__ import annotations

import math
import warnings
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, C, K, L, X

from mono_ssl.config import parse_params
from mono_ssl.errors import EstimationError, MeasurementError
from mono_ssl.geometry import multilaterate
from mono_ssl.types import PSEUDORANGE, RANGE, Estimate, LandmarkId, RangeMeasurement, finite_float

from .base import Backend
from .clock import GEOMETRY_OK, SensorSpread, clock_info, drift_sigma
from .consistency import InnovationMonitor
from .factors import (
    MIN_DISTANCE,
    NO_VELOCITY,
    PseudorangeSpec,
    RangeSpec,
    calibrated_pose_range_factor,
    calibrated_range_factor,
    clock_dimension,
    component_prior,
    pseudorange_factor,
    pseudorange_pose_factor,
)
from .graph_params import DEFAULT_ROBUST_PARAM, GRAPH_PARAMS, check_graph_config, robust_noise, robust_weights
from .pseudorange_init import PseudorangeInit, clock_from_position, initialise_pseudoranges, polish_pseudoranges

#: Standard deviation of the anchor's prior (m and rad): tight enough to be a constant, loose enough
#: for Cholesky to stay well conditioned.
ANCHOR_SIGMA = 1e-6

#: Standard deviation (m) of the clock offset's prior, centred on its initial value: the pseudo-ranges fix
#: the offset, the prior only keeps a clock with a single pseudo-range determinate whatever happens to
#: the others; it moves the offset by (b₀ - b) σ_b² / 1e6 m², σ_b its sigma from the data.
CLOCK_OFFSET_PRIOR_SIGMA = 1e3

#: How much larger (in squared sigmas) the pseudo-range cost at the local minimum reached from a
#: range-based estimate may be than at the pseudo-range solution before the landmark moves there.
RESEED_MARGIN = 25.0

#: Noise models kept, one per sigma (m), before the cache is emptied: sigmas vary continuously with some
#: front-ends.
NOISE_CACHE_SIZE = 4096

#: An initialisation attempt (multilateration, :func:`initialise_pseudoranges`) costs O(n) in the n
#: held-back measurements: it is made on every new one up to ``RETRY_ALWAYS_UP_TO`` of them, and past that
#: only when n is a multiple of n // ``RETRY_GROWTH`` (every 1/32, ~3 %, of growth).
RETRY_ALWAYS_UP_TO = 64
RETRY_GROWTH = 32


@dataclass
class LandmarkState:
    """Book-keeping of one landmark: its index ``j`` (keys ``L(j)`` and ``K(j)``) and held-back measurements."""

    landmark: LandmarkId
    index: int
    waiting: list[tuple[RangeMeasurement, Any, RangeSpec | PseudorangeSpec | None]] = field(default_factory=list)
    in_graph: bool = False       # L(j) is a variable of the solver
    pending: bool = False        # L(j) and its factors are queued for the next commit
    count: int = 0               # measurements received
    last_time: float = 0.0       # s
    attempts: int = 0            # initialisation attempts so far (multilateration or pseudo-ranges)
    ranges: int = 0              # measurements of each kind received
    pseudoranges: int = 0
    waiting_ranges: int = 0      # of each kind held back
    waiting_pseudoranges: int = 0
    t0: float | None = None      # s, time of the first pseudo-range (the clock's reference)
    clock: bool = False          # K(j) is a variable of the solver, or queued with its prior
    spread: SensorSpread = field(default_factory=SensorSpread)  # sensor positions of the pseudo-ranges
    # while a clock fitted at a position from ranges is unconfirmed: its pseudo-ranges' rows
    # (x, y, t - t0, range, sigma), until they alone fix the landmark (see FactorGraphBackend._check_clock)
    probation: list[tuple[float, float, float, float, float]] | None = None
    guess: tuple[np.ndarray, np.ndarray] | None = None  # the last pseudo-range attempt's (position, clock)
    # while a landmark located by ranges waits for its first commit: its ranges' rows (x, y, range, sigma),
    # to guess again after a failed commit (FactorGraphBackend._guess_again)
    guess_rows: list[tuple[float, float, float, float]] | None = None
    last_estimate: Estimate | None = None  # the last estimate read from the solver (FactorGraphBackend._estimate)
    checkable: bool = False  # last_estimate is the current one (no measurement added since): the consistency check

    @property
    def key(self) -> int:
        return L(self.index)

    @property
    def clock_key(self) -> int:
        return K(self.index)


class FactorGraphBackend(Backend):
    """Common bookkeeping of the gtsam smoothers; subclasses provide the solver.

    An update is one path through this class: :meth:`_update` checks the measurement against its landmark's
    last estimate (:meth:`_observe`), :meth:`_ingest` builds its factor and queues it (or holds it back
    until the landmark is initialised, :meth:`_try_initialise`), :meth:`_flush` hands what is queued to the
    solver (:meth:`_commit`) and :meth:`_estimate` reads the landmark back from it (:meth:`_point`,
    :meth:`_marginal_covariance`, ...).

    A subclass implements :meth:`_commit` (add new factors, their block specs and new values to its
    solver; raise ``RuntimeError`` with the solver state unchanged on failure) and
    :meth:`_solution_reader` (the solver's read-out of one variable); :meth:`_record` lets it keep what it
    needs of each measurement on the side.
    """

    params = GRAPH_PARAMS
    _states: dict[LandmarkId, LandmarkState]

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> Any:
        parsed = parse_params(cls.params, config, owner=f"type {cls.type_name!r}")
        check_graph_config(parsed, cls.type_name, config)
        return cls(**parsed)

    def __init__(self, **config: Any) -> None:
        super().__init__()
        self.config: dict[str, Any] = dict(config)
        self.monitor = InnovationMonitor(config["consistency"], config["consistency_window"],
                                         config["consistency_inflation"])
        check_graph_config(config, self.type_name, config)
        self.poses_mode: str = config["poses"]
        self.calibration: str = config["calibration"]
        self.robust: str = config["robust"]
        self.robust_param: float | None = config["robust_param"]
        self.prior: bool = config["prior"]
        self.initial_position = np.array(config["initial_position"], dtype=float)
        self.initial_covariance = np.array(config["initial_covariance"], dtype=float)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_specs: list[RangeSpec | PseudorangeSpec | None] = []  # one per queued factor: its spec, if any
        self._new_values = gtsam.Values()
        self._new_landmark_keys: set[int] = set()  # the L(j) and K(j) among _new_values
        self._noise_cache: dict[float, gtsam.noiseModel.Base] = {}
        self._prior_noise = gtsam.noiseModel.Gaussian.Covariance(self.initial_covariance)
        self._anchor_key: int | None = None
        self._calibration_key: int | None = None
        self._calibration_in_graph = False
        self._pose_times: list[float] = []  # s, of X(0), X(1), ...
        self._pose_guess: list[np.ndarray] = []  # dead-reckoned (x, y, theta) of each pose
        self._poses_in_graph = 0
        self._range_sum, self._range_count = 0.0, 0  # m, for the mean measured range (ranges only)
        # pseudo-ranges: q fixed by height_difference (m²) or estimated; the clock priors' sigmas
        height = config["height_difference"]
        self.height_q: float | None = None if height is None else float(height) ** 2
        self.drift_sigma = drift_sigma(config)  # m/s
        self.q_sigma = float(config["height_prior_sigma"])  # m²
        self.speed_of_sound = float(config["speed_of_sound"])  # m/s
        self.latency_sigma = float(config["latency_sigma"])  # s; 0: no latency δ in the clocks
        self.latency = self.latency_sigma > 0.0
        sigmas = ([CLOCK_OFFSET_PRIOR_SIGMA] + ([self.q_sigma] if self.height_q is None else [])
                  + ([self.latency_sigma] if self.latency else []) + [self.drift_sigma])
        self._clock_prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas))
        self.solve_interval = float(config["solve_interval"])  # s; 0: solve on every update
        self._solved_at = -math.inf  # the latest measurement time when the solver last ran, s
        self.failure: str | None = None  # message of the last failed solver step, None after a success
        self.failures = 0
        self.reseeds = 0  # landmarks moved to their pseudo-range solution (_check_clock)

    # ------------------------------------------------------------------ solver interface
    @abstractmethod
    def _commit(self, factors: gtsam.NonlinearFactorGraph, specs: list[RangeSpec | PseudorangeSpec | None],
                values: gtsam.Values, landmark_keys: set[int]) -> None:
        """Add ``factors`` (``specs[i]`` is factor i's RangeSpec or PseudorangeSpec when it is a known-pose
        one, else None) and new ``values`` to the solver; ``landmark_keys`` are the keys of the landmark
        variables ``L(j)`` and clocks ``K(j)`` among ``values`` (they start from an initialiser's guess).
        RuntimeError or IndexError (gtsam's), with the solver state unchanged, on failure."""

    @abstractmethod
    def _solution_reader(self, kind: str) -> Callable[[int], Any]:
        """The solver's read-out of one variable by key: of a Point2 (``kind`` ``point``), a Vector
        (``vector``), a Pose2 (``pose``) or its marginal covariance in its tangent space (``covariance``).
        A key the solver does not hold raises gtsam's IndexError or RuntimeError."""

    def _record(self, m: RangeMeasurement, state: LandmarkState) -> None:
        """Called for each measurement as it is ingested, before its factor is built: a subclass keeps what
        it needs of it on the side. Nothing here."""

    # ------------------------------------------------------------------ read-outs of the solver
    def _point(self, key: int) -> np.ndarray:
        """Current estimate of a Point2 variable, (2,) in metres."""
        return np.asarray(self._read("point", key), dtype=float)

    def _vector(self, key: int) -> np.ndarray:
        """Current estimate of a Vector variable."""
        return np.asarray(self._read("vector", key), dtype=float)

    def _pose(self, key: int) -> np.ndarray:
        """Current estimate of a Pose2 variable as (x, y, theta)."""
        pose = self._read("pose", key)
        return np.array([pose.x(), pose.y(), pose.theta()])

    def _marginal_covariance(self, key: int) -> np.ndarray:
        """Marginal covariance of one variable (in its tangent space)."""
        return np.asarray(self._read("covariance", key), dtype=float)

    def _read(self, kind: str, key: int) -> Any:
        """:meth:`_solution_reader` of ``kind`` at ``key``, gtsam's IndexError (a key it does not hold) or
        RuntimeError as an EstimationError: the solver cannot answer, or does not hold what the
        book-keeping says."""
        try:
            return self._solution_reader(kind)(key)
        except (IndexError, RuntimeError) as exc:
            raise EstimationError(f"{self.type_name}: cannot read {gtsam.Symbol(key).string()} from the solver: "
                                  f"{str(exc).strip() or type(exc).__name__}") from exc

    # ------------------------------------------------------------------ public API
    def accepts_unsorted(self) -> bool:
        """With known poses any time order is accepted (module docstring); in SLAM, non-decreasing times only."""
        return self.poses_mode == "known"

    def add(self, measurement: RangeMeasurement) -> None:
        """Queue a measurement without solving; the next :meth:`update` or :meth:`estimate` solves.

        Same checks as :meth:`update`; use it to load many measurements into ``batch`` cheaply.
        """
        self._check(measurement)
        state = self._states.get(measurement.landmark)
        if state is not None:
            state.checkable = False  # its last estimate will be out of date
        self._ingest(measurement)
        self._last_time = max(self._last_time, measurement.time)

    def _update(self, measurement: RangeMeasurement) -> Estimate:
        self._observe(measurement)
        self._ingest(measurement)
        return self._solve_or_last(measurement)

    def _solve_or_last(self, last: RangeMeasurement) -> Estimate:
        """After ingesting up to ``last``: solve and read the estimate of ``last``'s landmark, or, within
        ``solve_interval`` of the previous solve and with that landmark already estimated, its last solved
        estimate (the new measurements stay queued for the next solve)."""
        state = self._states[last.landmark]
        latest = max(self._last_time, last.time)
        if (self.solve_interval > 0.0 and latest - self._solved_at < self.solve_interval - SOLVE_TIME_TOLERANCE
                and state.in_graph
                and state.last_estimate is not None and not state.pending):
            return state.last_estimate
        self._flush()
        self._solved_at = latest
        return self._estimate(last.landmark, state)

    def update_many(self, measurements: Sequence[RangeMeasurement]) -> Estimate:
        """Fuse measurements that arrive together and solve once (:meth:`Backend.update_many`): the solver
        runs once instead of once per measurement. ``batch`` then gives exactly the separate updates' last
        estimate; iSAM2 the same to within its relinearisation schedule, which counts one step for the
        group. The consistency check tests every range of the group against the estimate before it."""
        group = self._check_many(measurements)
        for m in group:
            self._observe(m)
        for m in group:
            self._ingest(m)
            self._last_time = max(self._last_time, m.time)
        return self._solve_or_last(group[-1])

    def _observe(self, m: RangeMeasurement) -> None:
        """The consistency check of a known-pose range against its landmark's last estimate (module docstring)."""
        state = self._states.get(m.landmark)
        if (not self.monitor.enabled or self.poses_mode != "known" or m.kind != RANGE or state is None
                or not state.checkable or state.last_estimate is None):
            return
        last = state.last_estimate
        cal = last.info.get("calibration")
        scale, offset = (1.0, 0.0) if cal is None else (cal["scale"], cal["offset"])
        sx, sy = m.sensor_xy
        dx, dy = float(last.position[0]) - sx, float(last.position[1]) - sy
        d = math.hypot(dx, dy)
        if d < MIN_DISTANCE:
            return
        ux, uy = dx / d, dy / d
        inflation = self.monitor.inflation(m.landmark)  # the marginal covariance is the reported one less b² I
        (cxx, cxy), (_, cyy) = last.covariance.tolist()
        spread = (cxx - inflation) * ux * ux + 2.0 * cxy * ux * uy + (cyy - inflation) * uy * uy
        self.monitor.observe(m.landmark, m.range - (scale * d + offset), scale * scale * spread + m.sigma * m.sigma)

    def estimate(self, landmark: LandmarkId = 0) -> Estimate:
        """The current estimate of ``landmark`` (solving first if needed); UnknownLandmarkError if unseen."""
        state = self._state(landmark)
        self._flush()
        self._solved_at = self._last_time
        return self._estimate(landmark, state)

    def add_odometry(self, time: float, delta_pose: Any, sigmas: Any) -> None:
        """Range-only SLAM: the robot moved by ``delta_pose`` (dx, dy, dtheta in the frame of the latest pose;
        m, m, rad) between the latest pose variable and ``time`` (s), with standard deviations ``sigmas``.

        Adds pose ``X(i+1)`` (initial value: the latest estimate composed with the delta) and a
        ``BetweenFactorPose2``. Needs ``poses: odometry``. Solved with the next update or estimate.
        Measurements added afterwards attach to this pose, so add the odometry up to a measurement's
        time before the measurement.
        """
        if self.poses_mode != "odometry":
            raise MeasurementError(f"add_odometry needs poses: odometry; this {self.type_name} backend has "
                                   f"poses: {self.poses_mode!r}")
        t = finite_float("time", time)
        delta = _finite_vector("delta_pose", delta_pose, 3)
        sig = _finite_vector("sigmas", sigmas, 3)
        if np.any(sig <= 0):
            raise MeasurementError(f"sigmas must be > 0 (m, m, rad), got {tuple(sig)!r}")
        if t < self._last_time:
            raise MeasurementError(f"time went backwards: odometry at t={t:.6f} s after t={self._last_time:.6f} "
                                   f"s; the state is unchanged")
        if not self._pose_times:
            self._start_pose(t, None)
        k = len(self._pose_times) - 1
        base = self._pose(X(k)) if k < self._poses_in_graph else self._pose_guess[k]
        new = gtsam.Pose2(*base).compose(gtsam.Pose2(*delta))
        self._new_values.insert(X(k + 1), new)
        self._queue(gtsam.BetweenFactorPose2(X(k), X(k + 1), gtsam.Pose2(*delta),
                                             gtsam.noiseModel.Diagonal.Sigmas(sig)))
        self._pose_times.append(t)
        self._pose_guess.append(np.array([new.x(), new.y(), new.theta()]))
        self._last_time = t

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Odometry mode: the pose times (N,) in s and the smoothed poses (N, 3) (x, y, theta)."""
        self._flush()
        poses = [self._pose(X(i)) if i < self._poses_in_graph else self._pose_guess[i]
                 for i in range(len(self._pose_times))]
        return np.array(self._pose_times), np.array(poses).reshape(-1, 3)

    def calibration_estimate(self) -> dict[str, float] | None:
        """The calibration ``{"scale", "scale_sigma", "offset", "offset_sigma"}`` (offset in m), or None."""
        if self.calibration == "none":
            return None
        self._flush()
        return self._calibration_info()

    # ------------------------------------------------------------------ graph construction
    def _noise(self, sigma: float) -> gtsam.noiseModel.Base:
        model = self._noise_cache.get(sigma)
        if model is None:
            if len(self._noise_cache) > NOISE_CACHE_SIZE:
                self._noise_cache.clear()
            model = self._noise_cache[sigma] = robust_noise(sigma, self.robust, self.robust_param)
        return model

    def _start_pose(self, time: float, measurement: RangeMeasurement | None) -> None:
        if self.config["initial_pose"] is not None:
            pose = np.array(self.config["initial_pose"], dtype=float)
        elif measurement is not None:
            pose = np.array(measurement.robot_pose, dtype=float)
        else:
            pose = np.zeros(3)
        self._new_values.insert(X(0), gtsam.Pose2(*pose))
        self._queue(gtsam.PriorFactorPose2(
            X(0), gtsam.Pose2(*pose), gtsam.noiseModel.Diagonal.Sigmas(np.array(self.config["pose_prior_sigmas"]))))
        self._pose_times.append(time)
        self._pose_guess.append(pose)

    def _queue(self, factor: gtsam.NonlinearFactor, spec: RangeSpec | PseudorangeSpec | None = None) -> None:
        self._new_factors.add(factor)
        self._new_specs.append(spec)

    def _range_factor(self, m: RangeMeasurement, landmark_key: int) -> tuple[gtsam.NonlinearFactor, RangeSpec | None]:
        """The range factor of ``m`` and, when it may later be merged into a block, its RangeSpec."""
        noise = self._noise(m.sigma)
        if self.poses_mode == "odometry":
            if not self._pose_times:
                self._start_pose(m.time, m)
            pose_key = X(len(self._pose_times) - 1)  # the latest pose at or before m.time
            if self.calibration == "none":
                return gtsam.RangeFactorWithTransform2D(pose_key, landmark_key, m.range, noise,
                                                        gtsam.Pose2(*m.sensor_offset, 0.0)), None
            return calibrated_pose_range_factor(pose_key, landmark_key, self._ensure_calibration(),
                                                self.calibration, m.sensor_offset, m.range, noise), None
        sensor = m.sensor_xy
        spec = RangeSpec(landmark_key, sensor, m.range, m.sigma) if self.robust == "none" else None
        if self.calibration == "none":
            return gtsam.RangeFactorWithTransform2D(self._ensure_anchor(), landmark_key, m.range, noise,
                                                    gtsam.Pose2(sensor[0], sensor[1], 0.0)), spec
        return calibrated_range_factor(landmark_key, self._ensure_calibration(), self.calibration, sensor,
                                       m.range, noise), spec

    def _pseudorange_factor(self, m: RangeMeasurement, state: LandmarkState
                            ) -> tuple[gtsam.NonlinearFactor, PseudorangeSpec | None]:
        """The pseudo-range factor of ``m`` (on ``L(j)``, ``K(j)`` and, in SLAM, the latest pose) and, when
        it may later be merged into a block, its PseudorangeSpec."""
        noise = self._noise(m.sigma)
        tau = m.time - state.t0
        if self.poses_mode == "odometry":
            if not self._pose_times:
                self._start_pose(m.time, m)
            pose_key = X(len(self._pose_times) - 1)  # the latest pose at or before m.time
            return pseudorange_pose_factor(pose_key, state.key, state.clock_key, m.sensor_offset, tau, m.range,
                                           self.height_q, noise, m.sensor_velocity, self.latency), None
        sensor = m.sensor_xy
        velocity = NO_VELOCITY if m.sensor_velocity is None else m.sensor_velocity
        # with robust noise the spec serves isam2's numpy re-folds only (the factor is never merged)
        spec = PseudorangeSpec(state.key, state.clock_key, sensor, tau, m.range, m.sigma, velocity)
        return pseudorange_factor(state.key, state.clock_key, sensor, tau, m.range, self.height_q, noise, velocity,
                                  self.latency), spec

    def _ensure_anchor(self) -> int:
        if self._anchor_key is None:
            self._anchor_key = A(0)
            self._new_values.insert(A(0), gtsam.Pose2())
            self._queue(gtsam.PriorFactorPose2(A(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, ANCHOR_SIGMA)))
        return self._anchor_key

    def _ensure_calibration(self) -> int:
        # The key is fixed; the variable and its priors enter the graph with the first landmark (_try_initialise).
        if self._calibration_key is None:
            self._calibration_key = C(0)
        return self._calibration_key

    def _calibration_initial(self) -> tuple[np.ndarray, list[tuple[float, float | None]]]:
        """Initial calibration vector and the (mean, sigma) of each component's prior."""
        scale = (1.0, self.config["scale_prior_sigma"])
        offset = (0.0, self.config["offset_prior_sigma"])
        parts = {"scale": [scale], "offset": [offset], "scale_offset": [scale, offset]}[self.calibration]
        return np.array([p[0] for p in parts]), parts

    def _ingest(self, m: RangeMeasurement) -> None:
        state = self._states.get(m.landmark)
        if state is None:
            state = self._states[m.landmark] = LandmarkState(m.landmark, len(self._states))
        pseudo = m.kind == PSEUDORANGE
        if pseudo and state.t0 is None:
            state.t0 = m.time
        self._record(m, state)
        if pseudo:
            factor, spec = self._pseudorange_factor(m, state)
            state.pseudoranges += 1
            state.spread.add(*m.sensor_xy)
        else:
            factor, spec = self._range_factor(m, state.key)
            state.ranges += 1
            self._range_sum += m.range
            self._range_count += 1
        state.last_time = m.time if state.count == 0 else max(state.last_time, m.time)
        state.count += 1
        if state.in_graph or state.pending:
            if pseudo and not state.clock:  # the first pseudo-range of a landmark located by ranges
                self._queue_clock(state, clock_from_position(self._current_point(state), [m.sensor_xy], [m.range],
                                                             [m.time - state.t0], [m.sigma], self.drift_sigma,
                                                             self.height_q))
                state.probation = []
            if pseudo and state.probation is not None:
                state.probation.append((*m.sensor_xy, m.time - state.t0, m.range, m.sigma))
                self._check_clock(state)
            elif not pseudo and self.calibration != "none" and not self._calibration_in_graph:
                self._queue_calibration()  # the first range of a landmark located by pseudo-ranges
            if not pseudo and state.pending and state.guess_rows is not None:
                state.guess_rows.append((*map(float, m.sensor_xy), float(m.range), float(m.sigma)))
            self._queue(factor, spec)
        else:
            state.waiting.append((m, factor, spec))
            if pseudo:
                state.waiting_pseudoranges += 1
            else:
                state.waiting_ranges += 1
            self._try_initialise(state, m.kind)

    def _try_initialise(self, state: LandmarkState, kind: str = RANGE) -> None:
        """Initialise ``state`` from its held-back measurements of ``kind`` if they fix it: multilateration
        for ranges, :func:`initialise_pseudoranges` for pseudo-ranges. The landmark, its prior, the
        calibration (first ranges in the graph) and its clock (if it has pseudo-ranges: from that
        initialiser, else fitted at the multilaterated position) then enter with all its held-back factors."""
        found = self._initial_from_pseudoranges(state) if kind == PSEUDORANGE else self._initial_from_ranges(state)
        if found is None:
            return
        position, clock = found
        self._new_values.insert(state.key, np.asarray(position, dtype=float))
        self._new_landmark_keys.add(state.key)
        if self.prior:
            self._queue(gtsam.PriorFactorPoint2(state.key, self.initial_position, self._prior_noise))
        if state.waiting_ranges and self.calibration != "none" and not self._calibration_in_graph:
            self._queue_calibration()
        if state.waiting_pseudoranges:
            if clock is None:  # located by ranges: fit the clock there, and check it later
                sensors, taus, ranges, sigmas = self._waiting_pseudoranges(state)
                clock = clock_from_position(position, sensors, ranges, taus, sigmas, self.drift_sigma, self.height_q)
                state.probation = [(*m.sensor_xy, m.time - state.t0, m.range, m.sigma) for m, _, _ in state.waiting
                                   if m.kind == PSEUDORANGE]
            self._queue_clock(state, clock)
        for _, factor, spec in state.waiting:
            self._queue(factor, spec)
        state.waiting = []
        state.waiting_ranges = state.waiting_pseudoranges = 0
        state.pending = True

    def _initial_from_ranges(self, state: LandmarkState) -> tuple[np.ndarray, None] | None:
        """The multilaterated position of the held-back ranges once it is trustworthy, else None."""
        if not _attempt_due(state.waiting_ranges, 3):
            return None
        state.attempts += 1
        waiting = (state.waiting if not state.waiting_pseudoranges
                   else [w for w in state.waiting if w[0].kind != PSEUDORANGE])
        rows = np.array([(*w[0].sensor_xy, w[0].range, w[0].sigma) for w in waiting])
        sensors, ranges, weights = rows[:, :2], rows[:, 2], 1.0 / rows[:, 3] ** 2
        result = multilaterate(sensors, ranges, weights, min_spread=self.config["min_spread"],
                               max_condition=self.config["max_condition"])
        if not result.ok:
            return None
        state.guess_rows = [tuple(map(float, row)) for row in rows]
        position = np.asarray(result.position, dtype=float)
        if self.robust != "none":  # the closed form weighs gross outliers fully
            position = robust_guess(position, sensors, ranges, rows[:, 3])
        return position, None

    def _initial_from_pseudoranges(self, state: LandmarkState) -> tuple[np.ndarray, np.ndarray] | None:
        """Position and clock from the held-back pseudo-ranges (:func:`initialise_pseudoranges`) once the
        sensor path spreads in both directions (:class:`backends.clock.SensorSpread`) and they fix
        them, else None."""
        if not self._pseudorange_attempt_due(state, state.waiting_pseudoranges):
            return None
        state.attempts += 1
        sensors, taus, ranges, sigmas = self._waiting_pseudoranges(state)
        result = self._pseudorange_attempt(state, sensors, taus, ranges, sigmas)
        return (result.position, result.clock) if result.ok else None

    def _pseudorange_attempt_due(self, state: LandmarkState, n: int) -> bool:
        """Whether to attempt :func:`initialise_pseudoranges` on ``n`` pseudo-ranges of ``state``: at least as
        many as unknowns (the position and the clock without δ), due by :func:`_attempt_due`, and a sensor
        path that spreads in both directions."""
        return (_attempt_due(n, 2 + clock_dimension(self.height_q, False))
                and state.spread.geometry(self.config["min_spread"]) == GEOMETRY_OK)

    def _pseudorange_attempt(self, state: LandmarkState, sensors: np.ndarray, taus: np.ndarray, ranges: np.ndarray,
                             sigmas: np.ndarray) -> PseudorangeInit:
        """:func:`initialise_pseudoranges` warm-started from the landmark's previous attempt."""
        result = initialise_pseudoranges(sensors, ranges, taus, sigmas, self.drift_sigma, self.height_q,
                                         self.q_sigma, self.config["max_condition"], state.guess)
        state.guess = None if result.ok or not np.all(np.isfinite(result.position)) else (result.position,
                                                                                           result.clock)
        return result

    def _check_clock(self, state: LandmarkState) -> None:
        """A landmark located by ranges whose clock was fitted there: once its pseudo-ranges alone fix it
        (:func:`initialise_pseudoranges` accepts them), compare their cost at that solution with the cost of
        the local minimum reached from the current estimate (:func:`polish_pseudoranges`); if the latter is
        worse by more than ``RESEED_MARGIN``, the current estimate is in the wrong basin (ranges are far
        less precise), and the landmark and clock move to the pseudo-range solution (:meth:`_reseed`).
        Checked once; retried at every ~3 % growth of its pseudo-ranges until then."""
        rows = state.probation
        assert rows is not None
        if not self._pseudorange_attempt_due(state, len(rows)):
            return
        state.attempts += 1
        data = np.array(rows)
        sensors, taus, ranges, sigmas = data[:, :2], data[:, 2], data[:, 3], data[:, 4]
        result = self._pseudorange_attempt(state, sensors, taus, ranges, sigmas)
        if not result.ok:
            return
        queued = self._new_values.exists(state.clock_key)  # the clock may still wait for a commit
        try:
            clock = (np.asarray(self._new_values.atVector(state.clock_key), dtype=float) if queued
                     else self._vector(state.clock_key))
        except EstimationError:  # the solver cannot answer now (a failed update): check again later
            return
        state.probation = None
        _, _, cost_here, _ = polish_pseudoranges(sensors, ranges, taus, sigmas, self._current_point(state), clock,
                                                 self.drift_sigma, self.height_q, self.q_sigma)
        if not cost_here > result.cost + RESEED_MARGIN:
            return
        self.reseeds += 1
        moved = {state.key: np.asarray(result.position, dtype=float), state.clock_key: self._full_clock(result.clock)}
        for key in [key for key in moved if self._new_values.exists(key)]:  # queued: start there
            self._new_values.update(key, moved.pop(key))
        if moved:
            self._reseed(moved)

    def _reseed(self, values: dict[int, np.ndarray]) -> None:
        """Move committed variables (key -> value) to new values: the solver continues from there."""
        raise NotImplementedError(f"{self.type_name} cannot move committed variables")

    def _waiting_pseudoranges(self, state: LandmarkState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The held-back pseudo-ranges as columns: sensors (n, 2) in m, times since t₀ (s), pseudo-ranges
        and sigmas (m)."""
        t0 = state.t0
        rows = np.array([(*m.sensor_xy, m.time - t0, m.range, m.sigma) for m, _, _ in state.waiting
                         if m.kind == PSEUDORANGE])
        return rows[:, :2], rows[:, 2], rows[:, 3], rows[:, 4]

    def _current_point(self, state: LandmarkState) -> np.ndarray:
        """The landmark's current estimate (m): queued, or the solver's (where it cannot answer, the last
        estimate read from it, or the prior's mean)."""
        if self._new_values.exists(state.key):
            return np.asarray(self._new_values.atPoint2(state.key), dtype=float)
        try:
            return self._point(state.key)
        except EstimationError:
            return state.last_estimate.position if state.last_estimate is not None else self.initial_position

    def _queue_calibration(self) -> None:
        """Queue the calibration variable and the priors of its components."""
        initial, priors = self._calibration_initial()
        self._new_values.insert(self._ensure_calibration(), initial)
        for i, (mean, sigma) in enumerate(priors):
            if sigma is not None:
                self._queue(component_prior(self._calibration_key, len(priors), i, mean, sigma))
        self._calibration_in_graph = True

    def _full_clock(self, clock: np.ndarray) -> np.ndarray:
        """A clock vector of the initialisers (``[b, q, β]`` or ``[b, β]``, no latency) in the graph's layout:
        with a latency, δ = 0 inserted before β."""
        clock = np.asarray(clock, dtype=float)
        if self.latency and len(clock) < clock_dimension(self.height_q, True):
            clock = np.concatenate([clock[:-1], [0.0], clock[-1:]])
        return clock

    def _queue_clock(self, state: LandmarkState, clock: np.ndarray) -> None:
        """Queue ``K(j)`` at ``clock`` (an initialiser's, :meth:`_full_clock`) and its prior: the offset's very
        weak one about its initial value, β ~ N(0, drift_sigma²), q ~ N(0, height_prior_sigma²) and
        δ ~ N(0, latency_sigma²) (one diagonal prior)."""
        clock = self._full_clock(clock)
        mean = np.zeros(len(clock))
        mean[0] = clock[0]
        self._new_values.insert(state.clock_key, clock)
        self._new_landmark_keys.add(state.clock_key)
        self._queue(gtsam.PriorFactorVector(state.clock_key, mean, self._clock_prior_noise))
        state.clock = True

    def _flush(self) -> None:
        """Commit the queued factors and values to the solver, or keep them queued if it fails."""
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        try:
            self._commit(self._new_factors, self._new_specs, self._new_values, self._new_landmark_keys)
        except (RuntimeError, IndexError) as exc:
            self.failures += 1
            self.failure = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc) else ''}"
            warnings.warn(f"{self.type_name}: solver step failed ({self.failure}); the new factors are kept "
                          f"and retried with the next measurement, earlier estimates stand", RuntimeWarning,
                          stacklevel=3)
            self._guess_again()
            return
        self.failure = None
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_specs = []
        self._new_values = gtsam.Values()
        self._new_landmark_keys = set()
        self._poses_in_graph = len(self._pose_times)
        for state in self._states.values():
            if state.pending:
                state.pending, state.in_graph, state.guess_rows = False, True, None

    def _guess_again(self) -> None:
        """After a failed commit: each landmark located by ranges alone and not yet committed starts the next try
        from :func:`robust_guess` over all its ranges so far, from where it started this one. A guess that a
        solver step cannot start from (with a redescending m-estimator such as Tukey's, every range may lie
        beyond its threshold there: no information at all) would otherwise be retried for good."""
        for state in self._states.values():
            if not (state.pending and state.guess_rows and not state.pseudoranges
                    and self._new_values.exists(state.key)):
                continue  # (a clock fitted at the old guess would not fit the new one)
            rows = np.array(state.guess_rows)
            start = np.asarray(self._new_values.atPoint2(state.key), dtype=float)
            guess = robust_guess(start, rows[:, :2], rows[:, 2], rows[:, 3])
            self._new_values.update(state.key, guess)

    # ------------------------------------------------------------------ read-outs
    def _calibration_info(self) -> dict[str, float]:
        if not self._calibration_in_graph or self._calibration_key is None or self._calibration_key_pending():
            initial, priors = self._calibration_initial()
            vec = initial
            sig = np.array([np.inf if s is None else s for _, s in priors])
        else:
            vec = self._vector(self._calibration_key)
            sig = np.sqrt(np.maximum(np.diag(self._marginal_covariance(self._calibration_key)), 0.0))
        if self.calibration == "scale":
            return {"scale": float(vec[0]), "scale_sigma": float(sig[0]), "offset": 0.0, "offset_sigma": 0.0}
        if self.calibration == "offset":
            return {"scale": 1.0, "scale_sigma": 0.0, "offset": float(vec[0]), "offset_sigma": float(sig[0])}
        return {"scale": float(vec[0]), "scale_sigma": float(sig[0]), "offset": float(vec[1]),
                "offset_sigma": float(sig[1])}

    def _calibration_key_pending(self) -> bool:
        return self._calibration_key is not None and self._new_values.exists(self._calibration_key)

    def _clock_info(self, state: LandmarkState) -> dict[str, float | None]:
        """:func:`backends.clock.clock_info` of the landmark's clock: the estimate and its marginal sigmas,
        or the prior (offset 0 with an infinite sigma) while ``K(j)`` is not in the solver."""
        key = state.clock_key
        fixed = self.height_q is not None
        if state.clock and state.in_graph and not self._new_values.exists(key):
            vec = self._vector(key)
            sig = np.sqrt(np.maximum(np.diag(self._marginal_covariance(key)), 0.0))
            q, q_sigma = (self.height_q, None) if fixed else (float(vec[1]), float(sig[1]))
            lag, lag_sigma = (float(vec[-2]), float(sig[-2])) if self.latency else (None, None)
            return clock_info(vec[0], sig[0], vec[-1], sig[-1], q, q_sigma, state.t0, self.speed_of_sound, lag,
                              lag_sigma)
        q, q_sigma = (self.height_q, None) if fixed else (0.0, self.q_sigma)
        lag, lag_sigma = (0.0, self.latency_sigma) if self.latency else (None, None)
        return clock_info(0.0, math.inf, 0.0, self.drift_sigma, q, q_sigma, state.t0, self.speed_of_sound, lag,
                          lag_sigma)

    def _estimate(self, landmark: LandmarkId, state: LandmarkState) -> Estimate:
        """The landmark's estimate from the solver; if the solver cannot answer (EstimationError: it failed and
        is not restored yet), the last one read from it (or the prior) with status ``indeterminate``."""
        try:
            estimate = self._read_estimate(state)
        except EstimationError as exc:
            message = self.failure or str(exc)  # why the solver cannot answer, rather than that it cannot
            last = state.last_estimate
            info = {**(last.info if last is not None else {}), "measurements": state.count,
                    "measurements_by_kind": {RANGE: state.ranges, PSEUDORANGE: state.pseudoranges},
                    "status": "indeterminate", "initialised": state.in_graph, "failure": message}
            if last is None:
                return Estimate(self.initial_position, self.initial_covariance, state.last_time, state.landmark, info)
            return Estimate(last.position, last.covariance, state.last_time, state.landmark, info)
        if state.in_graph:
            state.last_estimate = estimate
            state.checkable = True
        return estimate

    def _read_estimate(self, state: LandmarkState) -> Estimate:
        info: dict[str, Any] = {"measurements": state.count,
                                "measurements_by_kind": {RANGE: state.ranges, PSEUDORANGE: state.pseudoranges}}
        if state.in_graph:
            position = self._point(state.key)
            covariance = self._marginal_covariance(state.key)
            info["status"] = "ok" if self.failure is None else "indeterminate"
        else:
            position, covariance = self.initial_position, self.initial_covariance
            info["status"] = "indeterminate" if state.pending else "waiting for geometry"
        info["initialised"] = state.in_graph
        if self.failure is not None:
            info["failure"] = self.failure
        if self.calibration != "none":
            info["calibration"] = self._calibration_info()
        if state.pseudoranges:
            info["clock"] = self._clock_info(state)
        if state.in_graph:
            covariance = self.monitor.report(state.landmark, covariance, info)
        return Estimate(position, covariance, state.last_time, state.landmark, info)


#: Measurement times this close (s) to a full ``solve_interval`` after the last solve count as a full one: a
#: 10 Hz stream's times are multiples of 0.1 s only to rounding.
SOLVE_TIME_TOLERANCE = 1e-9

#: :func:`robust_guess`: candidates per side of its grid, and Gauss-Newton iterations of its refinement.
GUESS_GRID = 25
GUESS_ITERATIONS = 20


def robust_guess(start: np.ndarray, sensors: np.ndarray, ranges: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """A landmark's 2-D position (m) from ranges that may hold gross outliers: of ``start`` and a
    ``GUESS_GRID`` × ``GUESS_GRID`` grid over the square about the sensors' centroid that holds every point
    within the median range of a sensor (the landmark, if most ranges are inliers), the point of least Cauchy
    cost ``Σ log(1 + (e_i / k)²)`` (e_i the whitened range errors, k = 2.3849), refined by
    ``GUESS_ITERATIONS`` steps of Gauss-Newton under the Cauchy weights ``k² / (k² + e²)``. The Cauchy
    weights never vanish, so the refinement moves from any start; the grid keeps it out of a basin that
    outliers made (multilateration weighs them fully)."""
    k2 = DEFAULT_ROBUST_PARAM["cauchy"] ** 2
    sensors = np.asarray(sensors, dtype=float).reshape(-1, 2)
    ranges, sigmas = np.asarray(ranges, dtype=float), np.asarray(sigmas, dtype=float)

    def cost(points: np.ndarray) -> np.ndarray:
        d = np.hypot(points[:, None, 0] - sensors[None, :, 0], points[:, None, 1] - sensors[None, :, 1])
        e = (d - ranges) / sigmas
        return np.sum(np.log1p(e * e / k2), axis=1)

    centre = sensors.mean(axis=0)
    half = float(np.max(np.hypot(*(sensors - centre).T)) + np.median(ranges))
    axis = np.linspace(-half, half, GUESS_GRID)
    grid = np.stack(np.meshgrid(centre[0] + axis, centre[1] + axis), axis=-1).reshape(-1, 2)
    start = np.asarray(start, dtype=float).reshape(2)
    candidates = np.vstack([start[None] if np.all(np.isfinite(start)) else np.empty((0, 2)), grid])
    p = candidates[int(np.argmin(cost(candidates)))].copy()
    for _ in range(GUESS_ITERATIONS):
        delta = p - sensors
        d = np.hypot(delta[:, 0], delta[:, 1])
        if np.any(d < MIN_DISTANCE):
            break
        w = robust_weights("cauchy", None, (d - ranges) / sigmas) / (sigmas * sigmas)
        jac = delta / d[:, None]
        info = (jac * w[:, None]).T @ jac
        if np.linalg.cond(info) > 1e12:
            break
        step = np.linalg.solve(info, (jac * w[:, None]).T @ (d - ranges))
        p = p - step
        if np.hypot(*step) < 1e-9:
            break
    return p if np.all(np.isfinite(p)) else start


def _attempt_due(n: int, least: int) -> bool:
    """Whether an initialisation attempt on ``n`` held-back measurements is due: at least ``least`` of them,
    and past ``RETRY_ALWAYS_UP_TO`` only at every ``1 / RETRY_GROWTH`` of growth."""
    return n >= least and (n <= RETRY_ALWAYS_UP_TO or n % max(1, n // RETRY_GROWTH) == 0)


def _finite_vector(name: str, value: Any, length: int) -> np.ndarray:
    try:
        out = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MeasurementError(f"{name} must be {length} numbers, got {value!r}") from None
    if out.shape != (length,) or not np.all(np.isfinite(out)):
        raise MeasurementError(f"{name} must be {length} finite numbers, got {value!r}")
    return out

