"""Pseudo-ranges in the gtsam smoothers (``isam2``, ``batch``): clock variables, initialisation, fusion with
ranges, read-out and the factors' algebra.

Oracle pseudo-ranges come from the paper's circle (1 m radius about (0, 1), starting at the origin heading
+x, counter-clockwise, 0.04 m/s, one every 0.1 s: one lap is 157 s) with the sensor 0.1 m ahead of the
robot: ``ρ = sqrt(d² + Δh²) + b + β (t - t₀)`` with Δh = 0.3 m, b = 7.3 m and β a drift in ppm of
343 m/s. Seeds are fixed.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import K, L, X

from backends.factor_graph import (
    BLOCK_SIZE,
    PseudorangeBuffer,
    PseudorangeSpec,
    clock_from_position,
    initialise_pseudoranges,
    pseudorange_block,
    pseudorange_curvature,
    pseudorange_factor,
    pseudorange_gaussian,
    pseudorange_pose_factor,
    robust_noise,
)
from mono_ssl import PSEUDORANGE, ConfigError, RangeMeasurement, build_backend
from mono_ssl.geometry import between, sensor_positions
from mono_ssl.trajectories import circle, through_waypoints

OFFSET = (0.1, 0.0)
SOURCES = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
HEIGHT = 0.3  # m
CLOCK_OFFSET = 7.3  # m
SPEED_OF_SOUND = 343.0  # m/s
SMOOTHERS = ("isam2", "batch")
LAP = circle()


def pseudoranges(source, drift_ppm, noise=0.0, sigma=0.002, seed=0, traj=LAP, landmark=0, height=HEIGHT):
    """Oracle pseudo-ranges (m) to ``source`` along ``traj``, Gaussian noise of ``noise`` m, each reporting
    ``sigma`` m."""
    sensors = sensor_positions(traj.poses, OFFSET)
    d2 = np.sum((sensors - np.asarray(source)) ** 2, axis=1)
    t = traj.times
    rho = (np.sqrt(d2 + height**2) + CLOCK_OFFSET + drift_ppm * 1e-6 * SPEED_OF_SOUND * (t - t[0])
           + noise * np.random.default_rng(seed).standard_normal(len(t)))
    return [RangeMeasurement(float(tt), tuple(p), float(r), sigma, OFFSET, landmark, PSEUDORANGE)
            for tt, p, r in zip(t, traj.poses, rho)]


def neural_like_ranges(source, seed=0, traj=LAP, landmark=0):
    """Biased, noisy ranges like the neural front-end's: ``0.73 d - 0.08 + N(0, 0.3²)`` (m), sigma 0.3 m."""
    d = np.hypot(*(sensor_positions(traj.poses, OFFSET) - np.asarray(source)).T)
    r = np.maximum(0.73 * d - 0.08 + 0.3 * np.random.default_rng(seed + 100).standard_normal(len(d)), 0.0)
    return [RangeMeasurement(float(tt), tuple(p), float(x), 0.3, OFFSET, landmark) for tt, p, x in zip(traj.times,
                                                                                                   traj.poses, r)]


def run(backend, measurements):
    """``update`` for isam2 (it is incremental), ``add`` and one solve for batch (its use on a log)."""
    lazy = backend.type_name == "batch"
    for m in measurements:
        backend.add(m) if lazy else backend.update(m)
    return {lm: backend.estimate(lm) for lm in backend.landmarks()}


def nees(estimate, truth):
    e = estimate.position - np.asarray(truth)
    return float(e @ np.linalg.solve(estimate.covariance, e))


# ---------------------------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("drift_ppm", [60.0, -60.0, 200.0, -200.0])
@pytest.mark.parametrize("kind", SMOOTHERS)
def test_noise_free_pseudoranges_locate_every_source_and_its_clock(kind, drift_ppm):
    for name, source in SOURCES.items():
        backend = build_backend({"type": kind})
        est = run(backend, pseudoranges(source, drift_ppm))[0]
        clock = est.info["clock"]
        assert est.info["initialised"] and est.info["status"] == "ok", name
        assert est.error_to(source) < 0.01, name
        assert abs(clock["drift_ppm"] - drift_ppm) < 1.0, name
        assert abs(clock["height_difference_m"] - HEIGHT) < 0.03, name
        assert abs(clock["offset_m"] - CLOCK_OFFSET) < 0.01, name
        assert clock["source_clock_ppm"] == pytest.approx(-clock["drift_ppm"])
        assert est.info["measurements_by_kind"] == {"range": 0, "pseudorange": len(LAP)}


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_noisy_pseudoranges_are_accurate_and_their_covariance_consistent(kind):
    errors, position_nees, drift_z = [], [], []
    for name in ("A", "D"):
        for seed in range(4):
            source = SOURCES[name]
            est = run(build_backend({"type": kind}), pseudoranges(source, -60.0, noise=0.002, seed=seed))[0]
            errors.append(est.error_to(source))
            position_nees.append(nees(est, source))
            clock = est.info["clock"]
            drift_z.append((clock["drift_ppm"] + 60.0) / clock["drift_sigma_ppm"])
    assert max(errors) <= 0.01
    assert 0.2 <= np.mean(position_nees) <= 6.0  # chi-square with 2 dof: mean 2
    assert np.mean(np.square(drift_z)) <= 4.0  # the drift's marginal sigma is honest too


def test_isam2_with_summaries_and_refolds_matches_batch_on_pseudoranges():
    measurements = pseudoranges(SOURCES["B"], 200.0, noise=0.002, seed=5)
    isam2 = build_backend({"type": "isam2"})
    est = run(isam2, measurements)[0]
    reference = run(build_backend({"type": "batch"}), measurements)[0]
    assert isam2.summaries > 10 and isam2.refolds > 0  # the summarised path, re-folds included, was taken
    assert np.hypot(*(est.position - reference.position)) < 5e-4  # well inside the 3 mm major sigma
    np.testing.assert_allclose(est.covariance, reference.covariance, rtol=0.05)
    assert est.info["clock"]["drift_ppm"] == pytest.approx(reference.info["clock"]["drift_ppm"], abs=0.05)


def test_isam2_active_graph_stays_bounded_over_a_lap_of_pseudoranges():
    isam2 = build_backend({"type": "isam2"})
    active = []
    for m in pseudoranges(SOURCES["A"], 60.0, noise=0.002):
        isam2.update(m)
        active.append(isam2.active_factors)
    assert isam2.estimate(0).info["measurements_by_kind"]["pseudorange"] == len(LAP)
    assert max(active) <= isam2.summarize_every + BLOCK_SIZE
    assert np.mean(active[-500:]) < isam2.summarize_every


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_a_known_height_difference_fixes_q(kind):
    backend = build_backend({"type": kind, "height_difference": HEIGHT})
    est = run(backend, pseudoranges(SOURCES["C"], 200.0, noise=0.002, seed=1))[0]
    assert est.error_to(SOURCES["C"]) < 0.01
    clock = est.info["clock"]
    assert clock["height_difference_m"] == pytest.approx(HEIGHT) and clock["height_difference_sigma_m"] is None
    assert abs(clock["drift_ppm"] - 200.0) < 3 * clock["drift_sigma_ppm"]
    assert backend._vector(K(0)).shape == (2,)  # [b, β]: no q


# ---------------------------------------------------------------------------------------------- fusion
@pytest.mark.parametrize("kind", SMOOTHERS)
def test_pseudoranges_fused_with_calibrated_neural_like_ranges(kind):
    for name in ("A", "C"):
        source = SOURCES[name]
        pairs = zip(neural_like_ranges(source, seed=1), pseudoranges(source, -60.0, noise=0.002, seed=1))
        backend = build_backend({"type": kind, "calibration": "scale"})
        est = run(backend, [m for pair in pairs for m in pair])[0]
        assert est.error_to(source) < 0.01, name
        # scale only: the ranges' -0.08 m offset pulls it to 0.73 - 0.08 Σd / Σd² ≈ 0.70
        assert abs(est.info["calibration"]["scale"] - 0.73) < 0.04, name
        assert est.info["measurements_by_kind"] == {"range": len(LAP), "pseudorange": len(LAP)}
        assert abs(est.info["clock"]["drift_ppm"] + 60.0) < 1.0


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_a_landmark_located_by_ranges_first_moves_to_its_pseudorange_solution(kind):
    # C's biased ranges put it near the path at first; its pseudo-ranges start 40 s later, each fitting the
    # clock at that (wrong) position, and the range-based basin is not the pseudo-ranges' one.
    source = SOURCES["C"]
    ranges = neural_like_ranges(source, seed=1)
    late = pseudoranges(source, -60.0, noise=0.002, seed=1)[400:]
    backend = build_backend({"type": kind, "calibration": "scale"})
    for m in ranges[:400]:
        est = backend.update(m)
    assert est.info["initialised"] and "clock" not in est.info
    for m in sorted(ranges[400:] + late, key=lambda m: m.time):  # batch: add(), then one solve
        backend.add(m) if kind == "batch" else backend.update(m)
    est = backend.estimate(0)
    if kind == "isam2":  # one Gauss-Newton step per update does not leave that basin (1.3 m off without)
        assert backend.reseeds == 1
    assert est.error_to(source) < 0.01
    assert abs(est.info["calibration"]["scale"] - 0.73) < 0.04
    assert est.info["clock"]["t0_s"] == pytest.approx(LAP.times[400])
    assert backend.failures == 0


def test_batch_leaves_its_numpy_path_for_lm_at_the_first_pseudorange_and_keeps_its_estimates():
    from conftest import make_ranges

    batch = build_backend({"type": "batch"})
    for m in make_ranges(LAP, (2.0, 2.5), sigma=0.1, landmark="ranged")[:800]:
        batch.update(m)
    before = batch.estimate("ranged")
    assert batch.exact_fit
    measurements = iter([m for m in pseudoranges(SOURCES["D"], 60.0, landmark="clocked", traj=circle(laps=2.0))
                         if m.time > LAP.times[799]])
    while not batch.update(next(measurements)).info["initialised"]:
        assert batch.exact_fit  # held back, the pseudo-ranges are not in the graph yet
    assert not batch.exact_fit  # the first pseudo-ranges entered: LM over blocks from now on
    after = batch.estimate("ranged")
    assert np.hypot(*(after.position - before.position)) < 1e-9
    np.testing.assert_allclose(after.covariance, before.covariance, rtol=1e-6)
    for m in measurements:
        batch.add(m)
    assert batch.estimate("clocked").error_to(SOURCES["D"]) < 0.01
    assert np.hypot(*(batch.estimate("ranged").position - before.position)) < 1e-9


# ---------------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("kind", SMOOTHERS)
@pytest.mark.parametrize("path", ["stationary", "straight"])
def test_a_path_that_cannot_fix_the_landmark_never_initialises_it(kind, path):
    if path == "stationary":
        still = circle()
        traj = type(still)(still.times[:600], np.repeat(still.poses[:1], 600, axis=0))
    else:  # the mirror image across the line fits the pseudo-ranges exactly as well
        traj = through_waypoints(np.array([[0.0, 0.0], [6.0, 0.0]]), speed=0.1)
    backend = build_backend({"type": kind})
    for m in pseudoranges((2.0, 1.5), 200.0, noise=0.002, traj=traj):
        est = backend.update(m)
    assert not est.info["initialised"] and est.info["status"] == "waiting for geometry"
    np.testing.assert_array_equal(est.position, backend.initial_position)
    assert est.info["clock"]["offset_sigma_m"] == np.inf  # the prior: nothing estimated
    assert est.info["measurements_by_kind"]["pseudorange"] == len(traj)


def test_the_initialiser_fixes_position_and_clock_only_once_the_arc_conditions_them():
    sensors = sensor_positions(LAP.poses, OFFSET)
    ms = pseudoranges(SOURCES["A"], 200.0)
    rho, tau = np.array([m.range for m in ms]), LAP.times
    sigmas = np.full(len(ms), 0.002)
    drift = 200e-6 * SPEED_OF_SOUND
    short = initialise_pseudoranges(sensors[:150], rho[:150], tau[:150], sigmas[:150], drift, None, 4.0, 1e4)
    assert not short.ok  # 15 s: a 0.6 m arc leaves position, q and drift confounded
    full = initialise_pseudoranges(sensors[:800], rho[:800], tau[:800], sigmas[:800], drift, None, 4.0, 1e4)
    assert full.ok and full.converged and full.condition <= 1e4
    assert np.hypot(*(full.position - SOURCES["A"])) < 1e-3
    b, q, beta = full.clock
    assert b == pytest.approx(CLOCK_OFFSET, abs=1e-3) and q == pytest.approx(HEIGHT**2, abs=2e-3)
    assert beta == pytest.approx(drift, rel=1e-3)
    # at the true position one pseudo-range gives the offset, and the drift its prior mean
    clock = clock_from_position(SOURCES["A"], sensors[:1], rho[:1], tau[:1], sigmas[:1], drift, HEIGHT**2)
    np.testing.assert_allclose(clock, [CLOCK_OFFSET, 0.0], atol=1e-9)
    clock = clock_from_position(SOURCES["A"], sensors[:1], rho[:1], tau[:1], sigmas[:1], drift, None)
    np.testing.assert_allclose(clock, [rho[0] - np.hypot(*(sensors[0] - SOURCES["A"])), 0.0, 0.0], atol=1e-9)


# ---------------------------------------------------------------------------------------------- SLAM
@pytest.mark.parametrize("kind", SMOOTHERS)
def test_pseudoranges_in_range_only_slam(kind):
    traj = circle(rate=2.0)
    backend = build_backend({"type": kind, "poses": "odometry", "initial_pose": list(traj.poses[0])})
    for k, m in enumerate(pseudoranges(SOURCES["A"], 60.0, traj=traj)):
        if k > 0:
            backend.add_odometry(traj.times[k], between(traj.poses[k - 1], traj.poses[k]), (0.001, 0.001, 0.001))
        backend.add(m) if kind == "batch" and k % 25 else backend.update(m)
    est = backend.estimate(0)
    assert est.info["initialised"]
    assert est.error_to(SOURCES["A"]) < 0.02  # the odometry's drift leaves sigmas of 3-6 cm
    assert abs(est.info["clock"]["drift_ppm"] - 60.0) < 1.0
    _, poses = backend.trajectory()
    assert np.max(np.hypot(*(poses[:, :2] - traj.poses[:, :2]).T)) < 0.01


# ---------------------------------------------------------------------------------------------- factors
def _numeric_jacobians(factor, values, keys):
    e0 = factor.unwhitenedError(values)[0]
    out = []
    for key in keys:
        chr_ = gtsam.Symbol(key).chr()
        dim = 3 if chr_ == ord("x") else 2 if chr_ == ord("l") else len(values.atVector(key))
        row = []
        for i in range(dim):
            step = np.zeros(dim)
            step[i] = 1e-7
            moved = gtsam.Values(values)
            if chr_ == ord("x"):
                moved.update(key, values.atPose2(key).retract(step))
            elif chr_ == ord("l"):
                moved.update(key, values.atPoint2(key) + step)
            else:
                moved.update(key, values.atVector(key) + step)
            row.append((factor.unwhitenedError(moved)[0] - e0) / 1e-7)
        out.append(np.array(row))
    return out


@pytest.mark.parametrize("height_q", [None, 0.09])
def test_pseudorange_factor_jacobians_match_finite_differences(height_q):
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.01)
    clock = np.array([7.3, 0.05, 0.02]) if height_q is None else np.array([7.3, 0.02])  # [b, q, β] / [b, β]
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.3, -0.2, 0.7))
    values.insert(L(0), np.array([2.0, 2.5]))
    values.insert(K(0), clock)
    pose_factor = pseudorange_pose_factor(X(0), L(0), K(0), (0.1, 0.05), 3.0, 10.0, height_q, noise)
    known = gtsam.Pose2(0.3, -0.2, 0.7).transformFrom(np.array([0.1, 0.05]))
    known_factor = pseudorange_factor(L(0), K(0), known, 3.0, 10.0, height_q, noise)
    assert known_factor.unwhitenedError(values)[0] == pytest.approx(pose_factor.unwhitenedError(values)[0])
    for factor, keys in ((pose_factor, [X(0), L(0), K(0)]), (known_factor, [L(0), K(0)])):
        analytic, _ = factor.linearize(values).jacobian()
        analytic = analytic[0] * 0.01  # unwhiten
        numeric = np.concatenate(_numeric_jacobians(factor, values, keys))
        np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    # the model itself: sqrt(d² + q) + b + β τ - ρ
    q = 0.05 if height_q is None else height_q
    d2 = float(np.sum((np.array([2.0, 2.5]) - known) ** 2))
    assert known_factor.unwhitenedError(values)[0] == pytest.approx(np.sqrt(d2 + q) + 7.3 + 0.02 * 3.0 - 10.0)


@pytest.mark.parametrize("height_q", [None, 0.09])
def test_pseudorange_block_equals_its_singles_and_its_numpy_gaussian(height_q):
    rng = np.random.default_rng(2)
    specs = [PseudorangeSpec(L(0), K(0), tuple(rng.uniform(-1, 1, 2)), float(t), float(rng.uniform(8, 10)),
                             float(rng.uniform(0.001, 0.01))) for t in np.linspace(0, 50, 40)]
    clock = np.array([7.1, 0.08, -0.01]) if height_q is None else np.array([7.1, -0.01])
    values = gtsam.Values()
    point = np.array([1.5, 2.2])
    values.insert(L(0), point)
    values.insert(K(0), clock)
    block = pseudorange_block(height_q, specs)
    singles = gtsam.NonlinearFactorGraph()
    for sp in specs:
        singles.add(pseudorange_factor(L(0), K(0), sp.sensor, sp.tau, sp.range, height_q,
                                       gtsam.noiseModel.Isotropic.Sigma(1, sp.sigma)))
    assert block.error(values) == pytest.approx(singles.error(values), rel=1e-12)
    ordering = gtsam.Ordering()
    ordering.push_back(L(0))
    ordering.push_back(K(0))
    linear = gtsam.GaussianFactorGraph()
    linear.push_back(block.linearize(values))
    h_block, g_block = linear.hessian(ordering)
    h_singles, g_singles = singles.linearize(values).hessian(ordering)
    np.testing.assert_allclose(h_block, h_singles, rtol=1e-10)
    np.testing.assert_allclose(g_block, g_singles, rtol=1e-10, atol=1e-8)
    buffer = PseudorangeBuffer()
    buffer.append(specs[:15])
    arrays = buffer.view(specs[15:])  # the committed rows and the new ones
    hessian, vector, constant, curvature = pseudorange_gaussian(arrays, point, clock, height_q)
    np.testing.assert_allclose(hessian, h_block, rtol=1e-10)  # keys ordered L, K in both
    np.testing.assert_allclose(vector, g_block, rtol=1e-10, atol=1e-8)
    assert constant == pytest.approx(2.0 * block.error(values), rel=1e-12)
    np.testing.assert_allclose(curvature, pseudorange_curvature(arrays, point, clock, height_q))
    # G + M is the exact Hessian of the cost over the landmark (finite differences of the gradient)

    def gradient(p):  # J^T W r over the landmark
        return -pseudorange_gaussian(arrays, p, clock, height_q)[1][:2]

    exact = np.column_stack([(gradient(point + d) - gradient(point - d)) / 2e-6 for d in np.eye(2) * 1e-6])
    np.testing.assert_allclose(hessian[:2, :2] + curvature, exact, rtol=1e-5)


def test_robust_noise_rejects_gross_pseudorange_outliers_and_isam2_matches_batch():
    rng = np.random.default_rng(4)
    measurements = pseudoranges(SOURCES["A"], -200.0, noise=0.002, seed=4)
    for i in rng.choice(len(measurements), len(measurements) // 20, replace=False):  # 5 % late by 0.5-1.5 m
        m = measurements[i]
        measurements[i] = RangeMeasurement(m.time, m.robot_pose, m.range + rng.uniform(0.5, 1.5), m.sigma,
                                           m.sensor_offset, m.landmark, PSEUDORANGE)
    plain = run(build_backend({"type": "batch"}), measurements)[0]
    assert plain.error_to(SOURCES["A"]) > 0.05  # the outliers do hurt a Gaussian model
    isam2 = run(build_backend({"type": "isam2", "robust": "huber"}), measurements)[0]
    batch = run(build_backend({"type": "batch", "robust": "huber"}), measurements)[0]
    assert isam2.error_to(SOURCES["A"]) < 0.01 and batch.error_to(SOURCES["A"]) < 0.01
    assert np.hypot(*(isam2.position - batch.position)) < 5e-4


@pytest.mark.parametrize("robust", ["huber", "cauchy", "tukey"])
def test_robust_pseudoranges_refold_in_numpy_as_gtsam_linearises_them(robust):
    rng = np.random.default_rng(3)
    specs = [PseudorangeSpec(L(0), K(0), tuple(rng.uniform(-1, 1, 2)), float(t), float(rng.uniform(9.0, 9.6)),
                             0.05) for t in np.linspace(0, 20, 30)]
    point, clock = np.array([1.5, 2.2]), np.array([7.0, 0.08, 0.01])
    values = gtsam.Values()
    values.insert(L(0), point)
    values.insert(K(0), clock)
    singles = gtsam.NonlinearFactorGraph()
    for sp in specs:
        singles.add(pseudorange_factor(L(0), K(0), sp.sensor, sp.tau, sp.range, None,
                                       robust_noise(sp.sigma, robust, 1.5)))
    ordering = gtsam.Ordering()
    ordering.push_back(L(0))
    ordering.push_back(K(0))
    h_gtsam, g_gtsam = singles.linearize(values).hessian(ordering)
    buffer = PseudorangeBuffer()
    buffer.append(specs)
    hessian, vector, _, _ = pseudorange_gaussian(buffer.view([]), point, clock, None, robust, 1.5)
    residuals = np.array([s.unwhitenedError(values)[0] for s in (singles.at(i) for i in range(singles.size()))])
    assert np.any(np.abs(residuals) > 1.5 * 0.05)  # some rows are down-weighted
    np.testing.assert_allclose(hessian, h_gtsam, rtol=1e-9)
    np.testing.assert_allclose(vector, g_gtsam, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------- read-out, config
@pytest.mark.parametrize("kind", SMOOTHERS)
def test_every_smoother_estimate_says_whether_it_is_initialised_and_counts_each_kind(kind, simulate_ranges):
    backend = build_backend({"type": kind})
    ranges = simulate_ranges(LAP, (2.0, 2.5), sigma=0.1, n=200)
    first = backend.update(ranges[0])
    assert first.info["initialised"] is False and first.info["measurements_by_kind"] == {"range": 1,
                                                                                         "pseudorange": 0}
    for m in ranges[1:]:
        est = backend.update(m)
    assert est.info["initialised"] is True and "clock" not in est.info


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_a_clock_random_walk_is_refused_with_a_config_error(kind):
    with pytest.raises(ConfigError, match=f"key 'clock_noise' of type '{kind}' is 0.01.*set clock_noise to 0"):
        build_backend({"type": kind, "clock_noise": 0.01})
    with pytest.raises(ConfigError, match=f"key 'clock_drift_sigma_ppm' of type '{kind}' must be > 0"):
        build_backend({"type": kind, "clock_drift_sigma_ppm": 0.0})
