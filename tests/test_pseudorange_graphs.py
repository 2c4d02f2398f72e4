"""Pseudo-ranges in the gtsam smoothers (``isam2``, ``batch``): clock variables, initialisation, fusion with
ranges, read-out and the factors' algebra.

Oracle pseudo-ranges come from the paper's circle (1 m radius about (0, 1), starting at the origin heading
+x, counter-clockwise, 0.04 m/s, one every 0.1 s: one lap is 157 s) with the sensor 0.1 m ahead of the
robot: ``ρ = sqrt(d² + Δh²) + b + β (t - t₀)`` with Δh = 0.3 m, b = 7.3 m and β a drift in ppm of
343 m/s. Measurements carry no ``sensor_velocity`` unless a test asks for it (then the sensor's velocity
by central differences of its positions), so the latency δ has no information there. The latency tests
add a true latency (the sensor where it was δ before the time stamp, interpolated along the path) or
an error proportional to the radial velocity. Seeds are fixed.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import K, L, X

from backends.factors import (
    BLOCK_SIZE,
    PseudorangeSpec,
    pseudorange_block,
    pseudorange_factor,
    pseudorange_pose_factor,
)
from backends.graph_params import robust_noise
from backends.pseudorange_init import clock_from_position, initialise_pseudoranges
from backends.range_arrays import PseudorangeBuffer, pseudorange_curvature, pseudorange_gaussian
from mono_ssl import PSEUDORANGE, ConfigError, MeasurementError, RangeMeasurement, build_backend
from mono_ssl.errors import EstimationError
from mono_ssl.geometry import between, sensor_positions
from mono_ssl.trajectories import circle, lawnmower, through_waypoints

OFFSET = (0.1, 0.0)
SOURCES = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
HEIGHT = 0.3  # m
CLOCK_OFFSET = 7.3  # m
SPEED_OF_SOUND = 343.0  # m/s
SMOOTHERS = ("isam2", "batch")
LAP = circle()


def pseudoranges(source, drift_ppm, noise=0.0, sigma=0.002, seed=0, traj=LAP, landmark=0, height=HEIGHT,
                 offset=OFFSET, velocity=False, latency=0.0, doppler=0.0):
    """Oracle pseudo-ranges (m) to ``source`` along ``traj``, Gaussian noise of ``noise`` m, each reporting
    ``sigma`` m; with ``velocity`` the measurements carry the sensor's velocity. ``latency`` (s): the
    sensor is where it was that long before the time stamp; ``doppler`` (s): adds that times the radial
    velocity dD/dt (m/s) of the 3-D distance D."""
    t = traj.times
    sensors = sensor_positions(traj.poses, offset)
    velocities = np.gradient(sensors, t, axis=0)
    seen = sensor_positions(traj.at(t - latency), offset) if latency else sensors
    delta = np.asarray(source) - sensors
    distance = np.sqrt(np.sum(delta**2, axis=1) + height**2)
    radial = -np.sum(delta * velocities, axis=1) / distance
    rho = (np.sqrt(np.sum((seen - np.asarray(source)) ** 2, axis=1) + height**2) + doppler * radial + CLOCK_OFFSET
           + drift_ppm * 1e-6 * SPEED_OF_SOUND * (t - t[0])
           + noise * np.random.default_rng(seed).standard_normal(len(t)))
    return [RangeMeasurement(float(tt), tuple(p), float(r), sigma, offset, landmark, PSEUDORANGE,
                             tuple(v) if velocity else None)
            for tt, p, r, v in zip(t, traj.poses, rho, velocities)]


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
    assert backend._vector(K(0)).shape == (3,)  # [b, δ, β]: no q
    plain = build_backend({"type": kind, "height_difference": HEIGHT, "latency_sigma": 0.0})
    run(plain, pseudoranges(SOURCES["C"], 200.0, noise=0.002, seed=1))
    assert plain._vector(K(0)).shape == (2,)  # [b, β]: no latency either


# ---------------------------------------------------------------------------------------------- latency
#: A lawnmower over the sources (four 3 m lanes, 0.25 m/s, 60 s): its lanes run both ways, so a latency
#: shifts the sensor back and forth along them, which no move of the landmark or its clock mimics. The
#: sensor sits on the robot's centre, which the path's corners do not make jump.
MOWER = lawnmower(3.0, 3.0, 4, speed=0.25)


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_a_latency_is_recovered_where_the_path_makes_it_observable(kind):
    for name in ("A", "C"):
        source = SOURCES[name]
        measurements = pseudoranges(source, 60.0, noise=0.002, seed=2, traj=MOWER, offset=(0.0, 0.0), velocity=True,
                                    latency=0.05)
        est = run(build_backend({"type": kind}), measurements)[0]
        clock = est.info["clock"]
        assert est.info["status"] == "ok" and est.error_to(source) < 0.01, name
        assert abs(clock["latency_s"] - 0.05) < 0.005, name
        assert clock["latency_sigma_s"] < 0.002, name  # observed: far below its prior's 0.1 s
        assert abs(clock["drift_ppm"] - 60.0) < 1.0, name
        assert nees(est, source) < 13.8  # chi-square, 2 dof, 99.9 %
        # without the latency the same data leave the position biased by about 5 mm, far outside its sigmas
        plain = run(build_backend({"type": kind, "latency_sigma": 0.0}), measurements)[0]
        assert nees(plain, source) > 100, name
        assert plain.info["clock"]["latency_s"] is None


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_a_radial_velocity_error_on_the_circle_is_absorbed_by_the_latency_and_the_covariance_is_honest(kind):
    # 0.05 s times the radial velocity: a latency of -0.05 s to first order, which the circle confounds with
    # the landmark's bearing about its centre; the prior holds δ and the covariance grows along the bearing
    for name, seed in (("A", 0), ("D", 1)):
        source = SOURCES[name]
        measurements = pseudoranges(source, -60.0, noise=0.002, seed=seed, velocity=True, doppler=0.05)
        est = run(build_backend({"type": kind}), measurements)[0]
        assert est.error_to(source) < 0.01, name
        assert nees(est, source) <= 6.0, name
        assert est.info["clock"]["latency_sigma_s"] == pytest.approx(0.1, rel=0.01)  # the prior's, nearly
        plain = run(build_backend({"type": kind, "latency_sigma": 0.0}), measurements)[0]
        assert nees(plain, source) > 100, name  # ~500: a 5 mm bias against sub-millimetre sigmas
        assert np.hypot(*(est.position - plain.position)) < 2e-3  # the estimate itself barely moves


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_without_sensor_velocities_the_latency_keeps_its_prior_and_changes_nothing(kind):
    measurements = pseudoranges(SOURCES["B"], 200.0, noise=0.002, seed=3)
    assert all(m.sensor_velocity is None for m in measurements)
    est = run(build_backend({"type": kind}), measurements)[0]
    plain = run(build_backend({"type": kind, "latency_sigma": 0.0}), measurements)[0]
    clock = est.info["clock"]
    assert clock["latency_s"] == pytest.approx(0.0, abs=1e-9)
    assert clock["latency_sigma_s"] == pytest.approx(0.1, rel=1e-6)
    np.testing.assert_allclose(est.position, plain.position, atol=1e-7)
    np.testing.assert_allclose(est.covariance, plain.covariance, rtol=1e-4)
    assert clock["drift_ppm"] == pytest.approx(plain.info["clock"]["drift_ppm"], abs=1e-3)
    # half of them with a velocity: still fine (ṁ = 0 for the others)
    mixed = [m if k % 2 else RangeMeasurement(m.time, m.robot_pose, m.range, m.sigma, m.sensor_offset, m.landmark,
                                              m.kind, (0.04, 0.0)) for k, m in enumerate(measurements)]
    assert run(build_backend({"type": kind}), mixed)[0].error_to(SOURCES["B"]) < 0.01


def test_isam2_matches_batch_with_a_latency_and_counts_its_shift_in_the_refold_bound():
    measurements = pseudoranges(SOURCES["C"], 60.0, noise=0.002, seed=4, traj=MOWER, offset=(0.0, 0.0),
                                velocity=True, latency=0.05)
    isam2 = build_backend({"type": "isam2"})
    est = run(isam2, measurements)[0]
    reference = run(build_backend({"type": "batch"}), measurements)[0]
    assert isam2.summaries > 5  # the summarised path was taken
    assert np.hypot(*(est.position - reference.position)) < 5e-4
    np.testing.assert_allclose(est.covariance, reference.covariance, rtol=0.05)
    assert est.info["clock"]["latency_s"] == pytest.approx(reference.info["clock"]["latency_s"], abs=2e-4)
    # a shift Δδ of the latency counts as a sensor displacement of Δδ max|ṁ| (0.25 m/s here)
    estimate = isam2._isam.calculateEstimate()
    bound = isam2._linearisation_error(estimate)
    moved = gtsam.Values(estimate)
    moved.update(K(0), estimate.atVector(K(0)) + np.array([0.0, 0.0, 0.02, 0.0]))
    shifted = isam2._linearisation_error(moved)
    distance = isam2._nearest[L(0)].distance(estimate.atPoint2(L(0)))
    assert shifted - bound >= (0.02 * 0.25) ** 2 / (2.0 * distance)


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
    # the paper's landmark prior at (1, 1) holds C in the range-based basin (without it isam2 leaves it unaided)
    backend = build_backend({"type": kind, "calibration": "scale", "prior": True})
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
def test_latency_jacobians_match_finite_differences_and_the_sensor_is_taken_delta_earlier(height_q):
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.01)
    delta, velocity = 0.3, (0.4, 0.25)  # s, m/s: a large lag, so that the l - m + δ ṁ terms matter
    clock = np.array([7.3, 0.05, delta, 0.02]) if height_q is None else np.array([7.3, delta, 0.02])
    values = gtsam.Values()
    pose = gtsam.Pose2(0.3, -0.2, 0.7)
    values.insert(X(0), pose)
    values.insert(L(0), np.array([2.0, 2.5]))
    values.insert(K(0), clock)
    pose_factor = pseudorange_pose_factor(X(0), L(0), K(0), (0.1, 0.05), 3.0, 10.0, height_q, noise, velocity,
                                          latency=True)
    known = pose.transformFrom(np.array([0.1, 0.05]))
    known_factor = pseudorange_factor(L(0), K(0), known, 3.0, 10.0, height_q, noise, velocity, latency=True)
    block = pseudorange_block(height_q, [PseudorangeSpec(L(0), K(0), tuple(known), 3.0, 10.0, 0.01, velocity)],
                              latency=True)
    for factor, keys in ((pose_factor, [X(0), L(0), K(0)]), (known_factor, [L(0), K(0)]), (block, [L(0), K(0)])):
        analytic, _ = factor.linearize(values).jacobian()
        analytic = analytic[0] * 0.01  # unwhiten
        numeric = np.concatenate(_numeric_jacobians(factor, values, keys))
        np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    # the model: the sensor where it was δ before the stamp, m - δ ṁ
    q = 0.05 if height_q is None else height_q
    p = np.array([2.0, 2.5]) - (known - delta * np.array(velocity))
    distance = np.sqrt(p @ p + q)
    assert known_factor.unwhitenedError(values)[0] == pytest.approx(distance + 7.3 + 0.02 * 3.0 - 10.0)
    # ∂ρ/∂δ = +(l - m + δ ṁ)ᵀ ṁ / D: with this velocity the sensor moved towards the landmark, so taking it
    # earlier lengthens the pseudo-range
    derivative = float(p @ np.array(velocity)) / distance
    assert derivative > 0
    analytic, _ = known_factor.linearize(values).jacobian()
    assert analytic[0, -2] * 0.01 == pytest.approx(derivative, rel=1e-9)
    moved = gtsam.Values(values)
    moved.update(K(0), clock + np.eye(len(clock))[-2] * 1e-6)
    assert (known_factor.unwhitenedError(moved)[0] - known_factor.unwhitenedError(values)[0]) / 1e-6 == (
        pytest.approx(derivative, rel=1e-5))


@pytest.mark.parametrize("latency", [False, True])
@pytest.mark.parametrize("height_q", [None, 0.09])
def test_pseudorange_block_equals_its_singles_and_its_numpy_gaussian(height_q, latency):
    rng = np.random.default_rng(2)
    specs = [PseudorangeSpec(L(0), K(0), tuple(rng.uniform(-1, 1, 2)), float(t), float(rng.uniform(8, 10)),
                             float(rng.uniform(0.001, 0.01)), tuple(rng.uniform(-0.5, 0.5, 2)) if latency else (0, 0))
             for t in np.linspace(0, 50, 40)]
    clock = np.array([7.1, 0.08, -0.01]) if height_q is None else np.array([7.1, -0.01])
    if latency:
        clock = np.insert(clock, len(clock) - 1, 0.07)  # δ (s) before β
    values = gtsam.Values()
    point = np.array([1.5, 2.2])
    values.insert(L(0), point)
    values.insert(K(0), clock)
    block = pseudorange_block(height_q, specs, latency)
    singles = gtsam.NonlinearFactorGraph()
    for sp in specs:
        singles.add(pseudorange_factor(L(0), K(0), sp.sensor, sp.tau, sp.range, height_q,
                                       gtsam.noiseModel.Isotropic.Sigma(1, sp.sigma), sp.velocity, latency))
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
    hessian, vector, constant, curvature = pseudorange_gaussian(arrays, point, clock, height_q, latency=latency)
    np.testing.assert_allclose(hessian, h_block, rtol=1e-10)  # keys ordered L, K in both
    np.testing.assert_allclose(vector, g_block, rtol=1e-10, atol=1e-8)
    assert constant == pytest.approx(2.0 * block.error(values), rel=1e-12)
    np.testing.assert_allclose(curvature, pseudorange_curvature(arrays, point, clock, height_q, latency=latency))
    # G + M is the exact Hessian of the cost over the landmark (finite differences of the gradient)

    def gradient(p):  # J^T W r over the landmark
        return -pseudorange_gaussian(arrays, p, clock, height_q, latency=latency)[1][:2]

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
@pytest.mark.parametrize("latency", [False, True])
def test_robust_pseudoranges_refold_in_numpy_as_gtsam_linearises_them(robust, latency):
    rng = np.random.default_rng(3)
    specs = [PseudorangeSpec(L(0), K(0), tuple(rng.uniform(-1, 1, 2)), float(t), float(rng.uniform(9.0, 9.6)),
                             0.05, tuple(rng.uniform(-0.5, 0.5, 2))) for t in np.linspace(0, 20, 30)]
    point, clock = np.array([1.5, 2.2]), np.array([7.0, 0.08, -0.04, 0.01] if latency else [7.0, 0.08, 0.01])
    values = gtsam.Values()
    values.insert(L(0), point)
    values.insert(K(0), clock)
    singles = gtsam.NonlinearFactorGraph()
    for sp in specs:
        singles.add(pseudorange_factor(L(0), K(0), sp.sensor, sp.tau, sp.range, None,
                                       robust_noise(sp.sigma, robust, 1.5), sp.velocity, latency))
    ordering = gtsam.Ordering()
    ordering.push_back(L(0))
    ordering.push_back(K(0))
    h_gtsam, g_gtsam = singles.linearize(values).hessian(ordering)
    buffer = PseudorangeBuffer()
    buffer.append(specs)
    hessian, vector, _, _ = pseudorange_gaussian(buffer.view([]), point, clock, None, robust, 1.5, latency)
    residuals = np.array([s.unwhitenedError(values)[0] for s in (singles.at(i) for i in range(singles.size()))])
    assert np.any(np.abs(residuals) > 1.5 * 0.05)  # some rows are down-weighted
    np.testing.assert_allclose(hessian, h_gtsam, rtol=1e-9)
    np.testing.assert_allclose(vector, g_gtsam, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------------- failures
def _indeterminate_variable(backend, key):
    """Queue a Point2 variable ``key`` whose y nothing fixes: gtsam's Cholesky declares the system
    indeterminate at the next commit, for real (no stand-in for gtsam)."""
    def error(this, values, jacobians):
        if jacobians is not None:
            jacobians[0] = np.array([[1.0, 0.0]])
        return np.array([values.atPoint2(key)[0]])

    backend._new_values.insert(key, np.zeros(2))
    backend._queue(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, 1.0), [key], error))


@pytest.mark.parametrize("summarize_every", [50, 0])
def test_a_failed_isam2_update_leaves_the_solver_and_every_estimate_as_they_were(summarize_every):
    # A failed iSAM2 update leaves that iSAM2 object half-eliminated: values without their Bayes-tree
    # cliques, whose marginals raise IndexError. The update must run on a copy, so that the solver, its
    # estimates and their covariances stand as they were, and later measurements still get valid answers.
    config = {"type": "isam2", "calibration": "scale", "summarize_every": summarize_every}
    measurements = [m for pair in zip(neural_like_ranges(SOURCES["A"], seed=1),
                                      pseudoranges(SOURCES["A"], -60.0, noise=0.002, seed=1)) for m in pair]
    isam2 = build_backend(config)
    for m in measurements[:1200]:
        isam2.update(m)
    before = isam2.estimate(0)
    assert before.info["status"] == "ok" and isam2.failures == 0
    _indeterminate_variable(isam2, L(99))
    with pytest.warns(RuntimeWarning, match="solver step failed .*Indeterminate"):
        after = isam2.estimate(0)
    assert isam2.failures == 1 and after.info["status"] == "indeterminate" and "failure" in after.info
    np.testing.assert_array_equal(after.position, before.position)
    np.testing.assert_array_equal(after.covariance, before.covariance)
    assert after.info["clock"] == before.info["clock"] and after.info["calibration"] == before.info["calibration"]
    for key in isam2._theta.keys():  # every committed variable is still in the Bayes tree
        isam2._isam.marginalCovariance(key)
    # the bad factor stays pending and fails again with every update; each answer is valid all the same
    with pytest.warns(RuntimeWarning, match="solver step failed"):
        for m in measurements[1200:1260]:
            est = isam2.update(m)
            assert est.info["status"] == "indeterminate" and np.all(np.isfinite(est.covariance))
    assert isam2.failures == 61
    with pytest.warns(RuntimeWarning, match="solver step failed"):
        assert isam2.estimate(0).error_to(SOURCES["A"]) < 0.05


class _FailingOnce:
    """Wraps an ISAM2 so that its next ``update`` raises as gtsam does on an indeterminate system, after
    touching the real state."""

    def __init__(self, isam):
        self._isam = isam

    def update(self, *args, **kwargs):
        self._isam.update(*args, **kwargs)
        raise RuntimeError("Indeterminant linear system detected while working near variable 0 (injected)")

    def __getattr__(self, name):
        return getattr(self._isam, name)


def test_a_solver_too_large_to_copy_is_rebuilt_after_a_failed_update_or_reports_the_last_estimates(monkeypatch):
    import backends.isam2 as isam2_module

    monkeypatch.setattr(isam2_module, "COPY_LIMIT", 0)  # the path of range-only SLAM's large solvers
    measurements = pseudoranges(SOURCES["D"], 60.0, noise=0.002, seed=6)
    clean, flaky = build_backend({"type": "isam2"}), build_backend({"type": "isam2"})
    rebuilds = {"refused": 0}
    real_rebuild = flaky._rebuild

    def refusing_rebuild(theta):  # gtsam refusing the committed graph at both points tried
        if rebuilds["refused"] < 2:
            rebuilds["refused"] += 1
            raise EstimationError("isam2: cannot rebuild the committed factor graph there: (refused)")
        real_rebuild(theta)

    for k, m in enumerate(measurements):
        clean.update(m)
        if k in (700, 1000):
            before = flaky.estimate(0)
            flaky._isam = _FailingOnce(flaky._isam)
            if k == 1000:
                monkeypatch.setattr(flaky, "_rebuild", refusing_rebuild)
            with pytest.warns(RuntimeWarning, match="solver step failed"):
                est = flaky.update(m)
            assert est.info["status"] == "indeterminate" and np.all(np.isfinite(est.covariance))
            if k == 1000:  # both rebuilds refused: broken, the last estimate stands
                assert flaky._broken is not None and "refused" in est.info["failure"]
                np.testing.assert_array_equal(est.position, before.position)
                np.testing.assert_array_equal(est.covariance, before.covariance)
                assert est.info["clock"] == before.info["clock"]
                with pytest.raises(EstimationError, match="cannot read"):
                    flaky._marginal_covariance(L(0))
        else:
            est = flaky.update(m)  # after the broken step too: restored at the next commit
            assert k < 700 or est.info["status"] == "ok", k
    assert flaky.failures == 2 and flaky._broken is None and rebuilds["refused"] == 2
    reference = clean.estimate(0)
    assert np.hypot(*(est.position - reference.position)) < 1e-4
    np.testing.assert_allclose(est.covariance, reference.covariance, rtol=1e-3)


def test_a_read_out_the_solver_cannot_answer_is_an_estimation_error():
    isam2 = build_backend({"type": "isam2"})
    run(isam2, pseudoranges(SOURCES["A"], 60.0, noise=0.002)[:900])
    with pytest.raises(EstimationError, match="isam2: cannot read l99"):
        isam2._marginal_covariance(L(99))
    batch = build_backend({"type": "batch"})
    run(batch, pseudoranges(SOURCES["A"], 60.0, noise=0.002)[:900])
    with pytest.raises(EstimationError, match="batch: cannot read l99"):
        batch._marginal_covariance(L(99))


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


# ------------------------------------------------------------------------------------ one segment, one solve
@pytest.mark.parametrize("kind", ("ekf", "ukf", *SMOOTHERS))
def test_update_many_gives_the_separate_updates_estimate(kind):
    # one segment's neural-like range and pseudo-range at a time, as the pipeline hands them to a fused backend
    source = SOURCES["A"]
    pairs = list(zip(neural_like_ranges(source, seed=1), pseudoranges(source, -60.0, noise=0.002, seed=1)))[:900]
    config = {"type": kind, "calibration": "scale"}
    separate, grouped = build_backend(config), build_backend(config)
    gaps = []
    for r, p in pairs:
        separate.update(r)
        a = separate.update(p)
        b = grouped.update_many([r, p])
        assert b.time == a.time and b.info["measurements"] == a.info["measurements"]
        gaps.append(float(np.hypot(*(np.asarray(b.position) - np.asarray(a.position)))))
    assert b.info["initialised"] and b.error_to(source) < 0.02
    # the filters compute the same thing, batch to its solver's tolerance; iSAM2 counts one relinearisation step
    # per group, which moves its path while it converges (0.026 m at most here, 0.13 m from the source)
    bound = {"ekf": 1e-9, "ukf": 1e-9, "batch": 1e-5, "isam2": 0.05}[kind]
    assert max(gaps) <= bound, max(gaps)
    assert gaps[-1] <= min(bound, 1e-3)


@pytest.mark.parametrize("kind", ("ekf", *SMOOTHERS))
def test_update_many_refuses_a_group_with_a_bad_measurement_and_keeps_the_state(kind):
    ms = pseudoranges(SOURCES["C"], 40.0, noise=0.002, seed=2)
    backend = build_backend({"type": kind})
    for m in ms[:500]:
        backend.update(m)
    before = backend.estimate(0)
    with pytest.raises(MeasurementError, match=r"^expected a RangeMeasurement, got str$"):
        backend.update_many([ms[500], "nope"])
    with pytest.raises(MeasurementError, match=r"^update_many needs at least one measurement, got none$"):
        backend.update_many([])
    if kind == "ekf":  # a filter takes time order within the group too
        with pytest.raises(MeasurementError, match=rf"^time went backwards: measurement at t={ms[400].time:.6f} s "
                                                   rf"after t={ms[500].time:.6f} s; the state is unchanged$"):
            backend.update_many([ms[500], ms[400]])
    after = backend.estimate(0)
    assert after.info["measurements"] == before.info["measurements"] == 500
    np.testing.assert_array_equal(after.position, before.position)
    assert backend.update_many([ms[500], ms[501]]).info["measurements"] == 502
