"""Tests of the gtsam smoothers (``isam2``, ``batch``) beyond the claims shared by every backend.

Outliers with robust noise, range-only SLAM, range calibration, the summarised iSAM2 against batch,
indeterminate systems, bad input and each configuration error. Seeds are fixed.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, C, L, X

import backends.batch as batch_module
from backends.batch import solve_ranges
from backends.factors import (
    BLOCK_SIZE,
    RangeSpec,
    calibrated_pose_range_factor,
    calibrated_range_factor,
    calibration_terms,
    range_block,
    range_block_arrays,
)
from backends.graph_params import robust_noise
from backends.range_arrays import RangeArrays, RangeBuffer, range_gaussian, residual_curvature
from mono_ssl import (
    ConfigError,
    MeasurementError,
    RangeMeasurement,
    UnknownLandmarkError,
    build_backend,
    load_config,
)
from mono_ssl.geometry import between, compose, multilaterate, sensor_positions
from mono_ssl.paths import configs_dir
from mono_ssl.trajectories import circle, lawnmower

SOURCE = np.array([2.0, 2.5])
OFFSET = (0.1, 0.0)
SMOOTHERS = ("isam2", "batch")


def true_ranges(traj, source, offset=OFFSET):
    return np.hypot(*(sensor_positions(traj.poses, offset) - source).T)


def feed(backend, traj, ranges, sigma, offset=OFFSET, landmark=0):
    """One range per pose (``add`` for batch: one solve at the end); returns the final estimate."""
    lazy = hasattr(backend, "solves")
    for t, pose, r in zip(traj.times, traj.poses, ranges):
        m = RangeMeasurement(t, pose, abs(r), sigma, offset, landmark)
        backend.add(m) if lazy else backend.update(m)
    return backend.estimate(landmark)


# ---------------------------------------------------------------------------------------------- outliers
def test_robust_isam2_with_ten_percent_gross_outliers_stays_within_twice_its_clean_error():
    traj = circle(rate=2.0)
    truth = true_ranges(traj, SOURCE)
    clean_err, robust_err, plain_err = [], [], []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        clean = truth + 0.1 * rng.standard_normal(len(truth))
        dirty = clean.copy()
        idx = rng.choice(len(dirty), len(dirty) // 10, replace=False)
        dirty[idx] += rng.uniform(1.0, 3.0, len(idx))
        clean_err.append(feed(build_backend({"type": "isam2"}), traj, clean, 0.1).error_to(SOURCE))
        robust_err.append(feed(build_backend({"type": "isam2", "robust": "cauchy"}), traj, dirty, 0.1)
                          .error_to(SOURCE))
        plain_err.append(feed(build_backend({"type": "isam2"}), traj, dirty, 0.1).error_to(SOURCE))
    assert np.mean(plain_err) > 4 * np.mean(clean_err)  # the outliers do hurt a Gaussian model
    assert np.mean(robust_err) < 2 * np.mean(clean_err)


@pytest.mark.parametrize("kind", ["isam2", "batch"])
def test_a_solve_interval_solves_once_per_interval_and_between_returns_the_last_solved_estimate(kind):
    traj = circle()  # one lap at 10 Hz
    ranges = true_ranges(traj, SOURCE) + 0.05 * np.random.default_rng(0).standard_normal(len(traj))
    every, seldom = build_backend({"type": kind}), build_backend({"type": kind, "solve_interval": 1.0})
    returned = []
    for t, p, r in zip(traj.times, traj.poses, ranges):
        m = RangeMeasurement(float(t), tuple(p), float(r), 0.05, OFFSET)
        every.update(m)
        returned.append(seldom.update(m))
    solved = [a for a, b in zip(returned, returned[1:] + [None]) if a is not b]
    ready = [e for e in solved if e.info["initialised"]]
    gaps = np.diff([e.time for e in ready])
    # once the landmark is in the graph, a solve every 1.0 s of measurement time (10 updates)
    assert gaps.min() >= 1.0 - 1e-9 and gaps.max() < 1.1 and len(ready) <= traj.duration / 1.0 + 1
    between = [b for a, b in zip(returned, returned[1:]) if a is b]  # the last solved estimate, as it was
    assert len(between) >= 9 * (len(ready) - 1) and len(ready) > 100
    # estimate() solves what is queued: the same answer as solving on every update
    a, b = seldom.estimate(), every.estimate()
    assert np.hypot(*(a.position - b.position)) < (1e-6 if kind == "batch" else 1e-3)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-3 if kind == "batch" else 0.05)


def _outlier_lap(seed):
    """The robust tests' lap: ranges with sigma 0.1 m, a tenth of them 1-3 m too long."""
    traj = circle(rate=2.0)
    rng = np.random.default_rng(seed)
    clean = true_ranges(traj, SOURCE) + 0.1 * rng.standard_normal(len(traj))
    dirty = clean.copy()
    idx = rng.choice(len(dirty), len(dirty) // 10, replace=False)
    dirty[idx] += rng.uniform(1.0, 3.0, len(idx))
    return traj, dirty


def test_the_robust_guess_finds_the_inliers_fit_from_a_start_metres_off():
    from backends.smoother import robust_guess

    traj = circle(rate=2.0, laps=0.5)
    sensors = sensor_positions(traj.poses, OFFSET)
    rng = np.random.default_rng(0)
    ranges = np.hypot(*(sensors - SOURCE).T) + 0.1 * rng.standard_normal(len(sensors))
    bad = rng.choice(len(ranges), len(ranges) * 3 // 10, replace=False)
    ranges[bad] += rng.uniform(1.0, 3.0, len(bad))  # 30 % gross outliers
    sigmas = np.full(len(ranges), 0.1)
    for start in ((-1.6, 9.1), (8.0, -4.0), (np.nan, np.nan)):
        assert np.hypot(*(robust_guess(np.array(start), sensors, ranges, sigmas) - SOURCE)) < 0.1, start  # 0.021 m
    plain = multilaterate(sensors, ranges, 1.0 / sigmas ** 2).position
    assert np.hypot(*(plain - SOURCE)) > 0.2  # what the closed form makes of them: 0.95 m


@pytest.mark.parametrize("kind", ["isam2", "batch"])
def test_a_redescending_m_estimator_starts_from_a_guess_that_outliers_do_not_hold(kind):
    # Multilateration weighs the outliers fully: on seeds 1, 3, 5 and 7 its guess lies metres off, where
    # every range is beyond Tukey's threshold and a solver step finds no information; the smoother then
    # kept its prior for good (3 seeds) or ended 3.7 m off. The Cauchy-weighted guess starts it near the inliers.
    errors = []
    for seed in range(8):
        traj, dirty = _outlier_lap(seed)
        backend = build_backend({"type": kind, "robust": "tukey"})
        errors.append(feed(backend, traj, dirty, 0.1).error_to(SOURCE))
        assert backend.failures == 0
    assert max(errors) < 0.1 and np.mean(errors) < 0.04  # measured 0.056 and 0.027 m (isam2)


@pytest.mark.parametrize("again", [True, False])
def test_a_landmark_whose_first_commit_fails_is_guessed_again_from_all_its_ranges(again, monkeypatch):
    import backends.smoother as smoother_module

    real = smoother_module.robust_guess
    calls = []

    def first_plain(start, *args):  # the initialiser's guess stays multilateration's (7 m off on seed 1)
        calls.append(1)
        return np.asarray(start, dtype=float) if len(calls) == 1 else real(start, *args)

    monkeypatch.setattr(smoother_module, "robust_guess", first_plain)
    if not again:
        monkeypatch.setattr(smoother_module.FactorGraphBackend, "_guess_again", lambda self: None)
    traj, dirty = _outlier_lap(1)
    backend = build_backend({"type": "isam2", "robust": "tukey"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the failed step's warning
        est = feed(backend, traj, dirty, 0.1)
    assert backend.failures >= 1  # the first commit failed there
    if again:
        assert backend.failures == 1 and est.error_to(SOURCE) < 0.1 and est.info["initialised"]
    else:  # retried at the same guess for good: still the prior
        assert backend.failures > 100 and not est.info["initialised"]


@pytest.mark.parametrize("kind", ["huber", "cauchy", "tukey"])
def test_robust_noise_wraps_the_named_m_estimator(kind):
    model = robust_noise(0.1, kind, 2.0)
    assert isinstance(model, gtsam.noiseModel.Robust)
    # below the threshold every m-estimator is nearly quadratic; far above it all grow slower than quadratic
    assert model.loss(0.01) == pytest.approx(0.5 * 0.01, rel=0.05)
    assert model.loss(100.0) < 0.5 * 100.0 * 0.5


# ------------------------------------------------------------------------------------------ range-only SLAM
def _slam_scene(seed=3):
    traj = lawnmower(rate=5.0)
    beacons = {"north": np.array([1.0, 5.0]), 7: np.array([3.5, -1.0])}
    rng = np.random.default_rng(seed)
    true = traj.poses
    odometry, dead_reckoning = [], [true[0]]
    for k in range(1, len(true)):
        d = between(true[k - 1], true[k])
        # drifting odometry: 3 % scale error and a heading bias of 3 mrad per step, plus noise
        meas = np.array([d[0] * 1.03, d[1], d[2] + 0.003]) + np.array([0.01, 0.005, 0.004]) * rng.standard_normal(3)
        odometry.append(meas)
        dead_reckoning.append(compose(dead_reckoning[-1], meas))
    ranges = [{lm: abs(np.hypot(*(true[k, :2] - p)) + 0.05 * rng.standard_normal()) for lm, p in beacons.items()}
              for k in range(len(true))]
    return traj, beacons, odometry, np.array(dead_reckoning), ranges


def test_range_only_slam_beats_dead_reckoning_on_beacons_and_trajectory():
    traj, beacons, odometry, dr, ranges = _slam_scene()
    true = traj.poses
    slam = build_backend({"type": "isam2", "poses": "odometry", "initial_pose": list(true[0])})
    fixed = build_backend({"type": "isam2"})  # the beacons located from the dead-reckoned poses taken as true
    for k in range(len(true)):
        if k > 0:
            slam.add_odometry(traj.times[k], odometry[k - 1], (0.02, 0.01, 0.006))
        for lm, r in ranges[k].items():
            m = RangeMeasurement(traj.times[k], dr[k], r, 0.05, landmark=lm)
            slam.update(m)
            fixed.update(m)
    assert slam.landmarks() == ["north", 7]
    slam_beacon = np.mean([slam.estimate(lm).error_to(p) for lm, p in beacons.items()])
    dr_beacon = np.mean([fixed.estimate(lm).error_to(p) for lm, p in beacons.items()])
    times, poses = slam.trajectory()
    assert poses.shape == true.shape
    np.testing.assert_allclose(times, traj.times)
    slam_ate = np.sqrt(np.mean(np.sum((poses[:, :2] - true[:, :2]) ** 2, axis=1)))
    dr_ate = np.sqrt(np.mean(np.sum((dr[:, :2] - true[:, :2]) ** 2, axis=1)))
    assert dr_beacon > 0.5 and dr_ate > 0.5  # the drift is real
    assert slam_beacon < 0.4 * dr_beacon
    assert slam_ate < 0.4 * dr_ate


def test_slam_batch_agrees_with_isam2():
    traj, beacons, odometry, dr, ranges = _slam_scene(seed=5)
    out = {}
    for kind in SMOOTHERS:
        b = build_backend({"type": kind, "poses": "odometry", "initial_pose": list(traj.poses[0])})
        for k in range(0, len(traj.poses), 2):  # every other pose keeps it quick
            if k > 0:
                d = compose(odometry[k - 2], odometry[k - 1])  # chain two steps (exact for this test's purpose)
                b.add_odometry(traj.times[k], d, (0.03, 0.015, 0.009))
            for lm, r in ranges[k].items():
                m = RangeMeasurement(traj.times[k], dr[k], r, 0.05, landmark=lm)
                b.add(m) if kind == "batch" else b.update(m)
        out[kind] = np.array([b.estimate(lm).position for lm in beacons])
    np.testing.assert_allclose(out["isam2"], out["batch"], atol=5e-3)


def test_slam_pose_jacobian_of_calibrated_factor_matches_gtsam_range_factor():
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.3, -0.2, 0.7))
    values.insert(L(0), np.array([2.0, 2.5]))
    values.insert(C(0), np.array([1.0, 0.0]))
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.1)
    ours = calibrated_pose_range_factor(X(0), L(0), C(0), "scale_offset", (0.1, 0.05), 3.0, noise)
    ref = gtsam.RangeFactorWithTransform2D(X(0), L(0), 3.0, noise, gtsam.Pose2(0.1, 0.05, 0.0))
    (a_ours, b_ours), (a_ref, b_ref) = ours.linearize(values).jacobian(), ref.linearize(values).jacobian()
    np.testing.assert_allclose(a_ours[:, :5], a_ref, atol=1e-9)  # pose (3) and landmark (2) columns
    np.testing.assert_allclose(b_ours, b_ref, atol=1e-12)


def test_calibrated_range_jacobian_matches_finite_differences():
    values = gtsam.Values()
    values.insert(L(0), np.array([2.0, 2.5]))
    values.insert(C(0), np.array([1.07, 0.2]))
    f = calibrated_range_factor(L(0), C(0), "scale_offset", np.array([0.3, 0.1]), 3.0,
                                gtsam.noiseModel.Unit.Create(1))
    jac, _ = f.linearize(values).jacobian()  # whitened = plain with a unit model
    eps = 1e-6
    numeric = []
    for key, base in ((L(0), np.array([2.0, 2.5])), (C(0), np.array([1.07, 0.2]))):
        for i in range(2):
            plus = gtsam.Values(values)
            step = base.copy()
            step[i] += eps
            plus.update(key, step)
            numeric.append((f.unwhitenedError(plus)[0] - f.unwhitenedError(values)[0]) / eps)
    np.testing.assert_allclose(jac[0], numeric, atol=1e-5)


@pytest.mark.parametrize("mode", ["none", "scale", "offset", "scale_offset"])
def test_range_block_equals_the_sum_of_its_single_factors(mode):
    rng = np.random.default_rng(2)
    sensors, ranges, sigmas = rng.uniform(-1, 1, (7, 2)), rng.uniform(2, 3, 7), rng.uniform(0.05, 0.2, 7)
    values = gtsam.Values()
    values.insert(L(0), np.array([2.0, 2.5]))
    values.insert(C(0), {"none": [1.0], "scale": [1.07], "offset": [0.2], "scale_offset": [1.07, 0.2]}[mode])
    values.insert(A(0), gtsam.Pose2())
    singles = gtsam.NonlinearFactorGraph()
    for m, r, sg in zip(sensors, ranges, sigmas):
        noise = gtsam.noiseModel.Isotropic.Sigma(1, sg)
        if mode == "none":  # the anchored C++ factor the backends use without calibration
            singles.add(gtsam.RangeFactorWithTransform2D(A(0), L(0), r, noise, gtsam.Pose2(m[0], m[1], 0.0)))
        else:
            singles.add(calibrated_range_factor(L(0), C(0), mode, m, r, noise))
    block = gtsam.NonlinearFactorGraph()
    block.add(range_block(C(0), mode, [RangeSpec(L(0), tuple(m), r, sg) for m, r, sg in zip(sensors, ranges, sigmas)]))
    assert block.error(values) == pytest.approx(singles.error(values), rel=1e-12)
    keys = [L(0)] if mode == "none" else [L(0), C(0)]  # compare on the block's own variables
    h_single, eta_single = singles.linearize(values).hessian(_ordering(keys + ([A(0)] if mode == "none" else [])))
    h_block, eta_block = block.linearize(values).hessian(_ordering(keys))
    n = h_block.shape[0]
    np.testing.assert_allclose(h_block, h_single[:n, :n], rtol=1e-10)
    np.testing.assert_allclose(eta_block, eta_single[:n], rtol=1e-10)


def _ordering(keys):
    order = gtsam.Ordering()
    for key in keys:
        order.push_back(key)
    return order


# -------------------------------------------------------------------------------------------- calibration
def _calibration_case(scale, offset, modes, seed=0):
    traj = lawnmower(rate=2.0)
    source = np.array([5.0, 2.0])
    rng = np.random.default_rng(seed)
    ranges = scale * true_ranges(traj, source) + offset + 0.05 * rng.standard_normal(len(traj))
    out = {}
    for mode in modes:
        for kind in SMOOTHERS:
            est = feed(build_backend({"type": kind, "calibration": mode}), traj, ranges, 0.05)
            out[mode, kind] = (est.error_to(source), est.info.get("calibration"))
    return out


def test_scale_calibration_recovers_a_seven_percent_scale_error():
    out = _calibration_case(1.07, 0.0, ["none", "scale"])
    for kind in SMOOTHERS:
        err_none, _ = out["none", kind]
        err_scale, cal = out["scale", kind]
        assert err_scale * 5 <= err_none
        assert abs(cal["scale"] - 1.07) <= 0.01
        assert 0 < cal["scale_sigma"] < 0.01 and cal["offset"] == 0.0


def test_offset_calibration_recovers_a_range_offset():
    out = _calibration_case(1.0, 0.3, ["none", "offset"])
    for kind in SMOOTHERS:
        err_none, _ = out["none", kind]
        err_off, cal = out["offset", kind]
        assert err_off * 5 <= err_none
        assert abs(cal["offset"] - 0.3) <= 3 * cal["offset_sigma"] and cal["offset_sigma"] < 0.1
        assert cal["scale"] == 1.0


def test_scale_offset_calibration_recovers_both():
    out = _calibration_case(1.07, 0.3, ["none", "scale_offset"])
    for kind in SMOOTHERS:
        err_none, _ = out["none", kind]
        err_both, cal = out["scale_offset", kind]
        assert err_both * 5 <= err_none
        assert abs(cal["scale"] - 1.07) <= 3 * cal["scale_sigma"]
        assert abs(cal["offset"] - 0.3) <= 3 * cal["offset_sigma"]
    assert out["scale_offset", "isam2"][1]["scale"] == pytest.approx(out["scale_offset", "batch"][1]["scale"],
                                                                     abs=1e-3)


# ------------------------------------------------------------------------------------ summarised vs batch
def _long_circle(n, seed, sigma=0.1, rate=10.0):
    traj = circle(rate=rate, laps=1.3 * n / (rate * 157.0))
    rng = np.random.default_rng(seed)
    ranges = true_ranges(traj, SOURCE)[:n] + sigma * rng.standard_normal(n)
    return traj.times[:n], traj.poses[:n], ranges


def test_summarised_isam2_equals_batch_on_2000_noisy_measurements():
    times, poses, ranges = _long_circle(2000, seed=11)
    isam = build_backend({"type": "isam2"})
    batch = build_backend({"type": "batch"})
    for t, p, r in zip(times, poses, ranges):
        m = RangeMeasurement(t, p, abs(r), 0.1, OFFSET)
        isam.update(m)
        batch.add(m)
    a, b = isam.estimate(), batch.estimate()
    assert isam.summaries >= 5  # the flat-cost path was exercised
    assert np.hypot(*(a.position - b.position)) < 1e-3
    # the summaries keep their linearisation points, so the information differs to first order in the
    # movement since then (below 1 % here)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0.02, atol=1e-9)


def test_summarised_isam2_stays_consistent():
    # average NEES over 20 seeds (2 dof each): inside the two-sided 95 % chi-square(40)/20 interval
    nees = []
    for seed in range(20):
        times, poses, ranges = _long_circle(1000, seed=100 + seed, rate=5.0)
        b = build_backend({"type": "isam2"})
        for t, p, r in zip(times, poses, ranges):
            est = b.update(RangeMeasurement(t, p, abs(r), 0.1, OFFSET))
        assert b.summaries >= 5
        e = est.position - SOURCE
        nees.append(e @ np.linalg.solve(est.covariance, e))
    assert 24.43 / 20 < np.mean(nees) < 59.34 / 20


def test_summarised_calibrated_isam2_equals_batch():
    traj = lawnmower(rate=20.0)
    source = np.array([5.0, 2.0])
    rng = np.random.default_rng(1)
    ranges = 1.07 * true_ranges(traj, source) + 0.2 + 0.1 * rng.standard_normal(len(traj))
    out = {}
    for kind in SMOOTHERS:
        backend = build_backend({"type": kind, "calibration": "scale"})
        out[kind] = feed(backend, traj, ranges, 0.1, landmark="beacon")
        if kind == "isam2":
            assert backend.summaries >= 1
    a, b = out["isam2"], out["batch"]
    assert np.hypot(*(a.position - b.position)) < 1e-3
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0.02, atol=0.02 * np.max(np.diag(b.covariance)))
    assert a.info["calibration"]["scale"] == pytest.approx(b.info["calibration"]["scale"], abs=2e-4)
    assert a.info["calibration"]["scale_sigma"] == pytest.approx(b.info["calibration"]["scale_sigma"], rel=0.02)


def _lap_replay(range_of, sigma_of, config, n=1570, seed=0):
    """One lap of the paper's circle (10 Hz) replayed through isam2 (``update``) and batch (``add``).

    Returns the final isam2 and batch estimates and the largest active iSAM2 graph after any update
    once the landmark entered the graph.
    """
    traj = circle(laps=1.01)
    rng = np.random.default_rng(seed)
    ranges = np.maximum(range_of(true_ranges(traj, SOURCE)[:n], rng), 0.0)
    # no consistency check: it inflates only what update() reports (isam2 here), not what add() feeds (batch)
    isam = build_backend({"type": "isam2", "consistency": None, **config})
    batch = build_backend({"type": "batch"})
    largest = 0
    for t, p, r in zip(traj.times[:n], traj.poses[:n], ranges):
        m = RangeMeasurement(t, p, r, sigma_of(r), OFFSET)
        est = isam.update(m)
        batch.add(m)
        if est.info["status"] == "ok":
            largest = max(largest, isam.active_factors)
    return isam, isam.estimate(), batch.estimate(), largest


def _neural_like(true, rng):
    """Biased, noisy ranges like the shipped neural front-end's on the demo's recording (m)."""
    return 0.73 * true + 0.3 + 0.3 * rng.standard_normal(len(true))


def test_summarised_isam2_equals_batch_on_a_lap_of_neural_like_ranges():
    isam, a, b, largest = _lap_replay(_neural_like, lambda r: float(neural_sigma(r)), {})
    assert isam.summaries >= 50 and isam.refolds >= 10  # the flat-cost path, re-folds included, was exercised
    assert largest <= 50 + 1  # summarize_every factors and the summary: each update's work is bounded
    assert np.hypot(*(a.position - b.position)) < 5e-3  # measured 2.4e-3 m (summarize_error 2e-3)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0.1, atol=0.1 * np.max(np.abs(b.covariance)))


@pytest.mark.parametrize("polish", [True, False])
def test_isam2_on_ranges_that_hardly_see_the_distance_ends_at_a_minimum_where_batch_does(polish, monkeypatch):
    # A learned model in a room it does not know can read about 3 m whatever the distance (the paper-room
    # model on T60-calibrated rooms: 0.09 d + 3.0): the cost's valley is a ring about the path whose lowest
    # point moves as the lap goes on. Gauss-Newton contracts slowly there (S = |Sigma M| near 1), so re-folds
    # of one step each trail the minimum by metres; polished re-folds (at LM's minimum of every factor) follow it.
    import backends.isam2 as isam2_module

    if not polish:
        monkeypatch.setattr(isam2_module, "POLISH_SENSITIVITY", math.inf)
    traj = circle(laps=1.0)
    times, poses = traj.times[::4], traj.poses[::4]  # a range every 0.4 s, as the demo's neural front-end
    sensors = sensor_positions(poses, OFFSET)
    d = np.hypot(*(sensors - SOURCE).T)
    ranges = 0.1 * d + 3.0 + 0.1 * np.random.default_rng(0).standard_normal(len(d))
    isam, batch = build_backend({"type": "isam2"}), build_backend({"type": "batch"})
    for t, p, r in zip(times, poses, ranges):
        m = RangeMeasurement(float(t), tuple(p), float(r), 1.35, OFFSET)
        a, b = isam.update(m), batch.update(m)
    dist = np.hypot(*(sensors - a.position).T)
    gradient = np.linalg.norm(((dist - ranges) / 1.35 ** 2) @ ((a.position - sensors) / dist[:, None]))
    if polish:
        assert isam.polishes > 0 and gradient < 0.05  # measured 0.008 (batch: 3e-14)
        assert np.hypot(*(a.position - b.position)) < 0.03  # measured 0.008 m
    else:
        assert isam.polishes == 0 and gradient > 1.0  # measured 2.7: not at a minimum
        assert np.hypot(*(a.position - b.position)) > 1.0  # measured 2.3 m


@pytest.mark.parametrize("guard", [True, False])
def test_isam2_steps_that_raise_the_cost_are_replaced_before_the_first_summary(guard, monkeypatch):
    # Learned ranges of a model that reads this room badly (tests/data/flat_ranges_isam2.csv): the landmark
    # enters at 28.9 s, (9.4, 3.8) m, where Gauss-Newton does not contract; before any summary no re-fold
    # checks iSAM2's steps, and each update overshot the last (9 m, -11 m, 72 m, ...) to kilometres off.
    import backends.isam2 as isam2_module

    if not guard:
        monkeypatch.setattr(isam2_module, "GUARD_STEP", math.inf)
    rows = np.loadtxt(Path(__file__).parent / "data" / "flat_ranges_isam2.csv", delimiter=",", skiprows=2)
    isam, batch = build_backend({"type": "isam2"}), build_backend({"type": "batch"})
    for t, x, y, th, r, sigma in rows:
        m = RangeMeasurement(float(t), (float(x), float(y), float(th)), float(r), float(sigma))
        isam.update(m)
        batch.update(m)
    gap = np.hypot(*(isam.estimate().position - batch.estimate().position))
    if guard:
        assert isam.guarded > 0 and gap < 0.01  # measured 1e-5 m, batch 6 mm from the source
    else:
        assert isam.guarded == 0 and gap > 100.0  # measured 14 km


def test_a_smaller_summarize_error_brings_isam2_closer_to_batch_on_neural_like_ranges():
    isam, a, b, largest = _lap_replay(_neural_like, lambda r: float(neural_sigma(r)), {"summarize_error": 5e-4})
    assert largest <= 51
    assert np.hypot(*(a.position - b.position)) < 1e-3  # measured 1.3e-4 m


def test_summarised_isam2_equals_batch_on_a_lap_of_unbiased_ranges():
    isam, a, b, largest = _lap_replay(lambda true, rng: true + 0.05 * rng.standard_normal(len(true)),
                                      lambda r: 0.05, {})
    assert isam.summaries >= 20
    assert largest <= 51
    assert np.hypot(*(a.position - b.position)) < 1e-3
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=0.1, atol=0.1 * np.max(np.abs(b.covariance)))


def _biased_arc_ranges(seed, n=400):
    """The first 40 s of the paper's circle (10 Hz, no sensor offset) with ranges to (2, 2) m biased by
    +0.8 m and AR(1)-correlated noise (0.5 m, lag-one correlation 0.95), fused with sigma 0.9 m: the
    landmark enters the graph from a multilateration of a 68 degree arc, metres from the minimum."""
    traj = circle(laps=1.01)
    source = np.array([2.0, 2.0])
    true = np.hypot(*(sensor_positions(traj.poses[:n], (0.0, 0.0)) - source).T)
    rng = np.random.default_rng(seed)
    noise = np.empty(n)
    noise[0] = rng.standard_normal()
    for i in range(1, n):
        noise[i] = 0.95 * noise[i - 1] + math.sqrt(1.0 - 0.95 ** 2) * rng.standard_normal()
    ranges = np.maximum(true + 0.8 + 0.5 * noise, 0.0)
    return [RangeMeasurement(t, p, r, 0.9, (0.0, 0.0)) for t, p, r in zip(traj.times[:n], traj.poses[:n], ranges)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_isam2_with_scale_calibration_follows_batch_from_a_far_multilateration_start(seed, monkeypatch):
    # Gauss-Newton from the multilateration guess overshoots further at every step here (scale and range
    # nearly confounded); isam2 must start where LM, batch's solver, converges from the same guess.
    measurements = _biased_arc_ranges(seed)
    isam = build_backend({"type": "isam2", "calibration": "scale", "consistency": None})
    batch = build_backend({"type": "batch", "calibration": "scale"})
    entry_graphs = []
    lm = gtsam.LevenbergMarquardtOptimizer

    def counting_lm(graph, *args):
        entry_graphs.append(graph.nrFactors())
        return lm(graph, *args)

    entered = None
    for i, m in enumerate(measurements):
        with monkeypatch.context() as patch:
            patch.setattr(gtsam, "LevenbergMarquardtOptimizer", counting_lm)
            a = isam.update(m)
        b = batch.update(m)
        if a.info["initialised"]:
            entered = i
            break
    assert entered is not None and b.info["initialised"]
    waiting = measurements[:entered + 1]
    guess = multilaterate(np.array([m.sensor_xy for m in waiting]), np.array([m.range for m in waiting]))
    assert guess.ok and np.hypot(*(guess.position - b.position)) > 2.0  # the failure mode: a far start
    assert np.hypot(*(a.position - b.position)) < 1e-2  # its marginal sigma is about 1 m
    # the buffered ranges entered as one block factor, in the damped start too, not one Python factor each
    assert entered + 1 >= BLOCK_SIZE and entry_graphs == [2]  # the block and the calibration's prior
    for m in measurements[entered + 1:]:
        isam.update(m)
        batch.add(m)
    a, b = isam.estimate(), batch.estimate()
    assert a.info["status"] == "ok" and isam.refolds >= 10  # re-folds followed, none failed
    assert np.hypot(*(a.position - b.position)) < 5e-3
    assert a.info["calibration"]["scale"] == pytest.approx(b.info["calibration"]["scale"], abs=1e-3)


@pytest.mark.parametrize("calibration", ["none", "scale", "offset", "scale_offset"])
def test_isam2_refold_gaussian_equals_gtsam_linearisation_of_the_range_blocks(calibration):
    # The re-fold builds each landmark's Gaussian in numpy; it must be the factor that linearising
    # range_block_arrays through gtsam gives, and M that of residual_curvature, away from the estimate too.
    isam, _, _, _ = _lap_replay(_neural_like, lambda r: float(neural_sigma(r)), {"calibration": calibration}, n=400)
    assert isam.summaries >= 1
    cal_key = isam._calibration_key if calibration != "none" else None
    estimate = isam._isam.calculateEstimate()
    for shift in (0.0, 0.3):
        point = gtsam.Values(estimate)
        for key in isam._folded_ranges:
            point.update(key, np.asarray(estimate.atPoint2(key)) + shift * np.array([1.0, -0.5]))
        if cal_key is not None:
            point.update(cal_key, np.asarray(estimate.atVector(cal_key)) * (1.0 + 0.2 * shift))
        linear, curvature = isam._refold_linear(point)
        reference = gtsam.NonlinearFactorGraph(isam._folded_other)
        scale, offset = ((1.0, 0.0) if cal_key is None
                         else calibration_terms(calibration, point.atVector(cal_key)))
        for key, buffer in isam._folded_ranges.items():
            arrays = buffer.view([])
            reference.add(range_block_arrays(key, cal_key, calibration, arrays.sensors, arrays.ranges, arrays.sigmas))
            expected = residual_curvature(arrays, point.atPoint2(key), scale, offset)
            np.testing.assert_allclose(curvature[key], expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(expected)))
        fast, slow = gtsam.HessianFactor(linear), gtsam.HessianFactor(reference.linearize(point))
        assert list(fast.keys()) == list(slow.keys())
        want = slow.augmentedInformation()
        np.testing.assert_allclose(fast.augmentedInformation(), want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))


@pytest.mark.parametrize("calibration, cal", [("none", None), ("scale_offset", np.array([1.1, 0.2]))])
def test_range_gaussian_and_residual_curvature_add_up_to_the_exact_hessian(calibration, cal):
    # Gauss-Newton's J^T W J plus the residual curvature M is the Hessian of half the cost; check both
    # against finite differences of that cost, and the information vector against its gradient.
    rng = np.random.default_rng(2)
    sensors = rng.uniform(-1, 1, (300, 2))
    measured = np.abs(np.hypot(*(sensors - SOURCE).T) + 0.3 + 0.2 * rng.standard_normal(300))
    arrays = RangeArrays(sensors[:, 0].copy(), sensors[:, 1].copy(), measured, neural_sigma(measured))
    scale, offset = (1.0, 0.0) if cal is None else calibration_terms(calibration, cal)

    def half_cost(point):
        r = scale * np.hypot(*(point - sensors).T) + offset - measured
        return 0.5 * np.sum((r / arrays.sigmas) ** 2)

    point, h = np.array([1.7, 2.2]), 1e-4
    eye = np.eye(2)
    exact = np.array([[(half_cost(point + h * (a + b)) - half_cost(point + h * (a - b)) - half_cost(point - h * (a - b))
                        + half_cost(point - h * (a + b))) / (4 * h * h) for b in eye] for a in eye])
    gradient = np.array([(half_cost(point + h * a) - half_cost(point - h * a)) / (2 * h) for a in eye])
    hessian, vector, constant, curvature = range_gaussian(arrays, point, calibration, cal)
    np.testing.assert_allclose(hessian[:2, :2] + curvature, exact, rtol=1e-5, atol=1e-6 * np.max(np.abs(exact)))
    np.testing.assert_allclose(curvature, residual_curvature(arrays, point, scale, offset), rtol=1e-12)
    np.testing.assert_allclose(vector[:2], -gradient, rtol=1e-6)
    assert constant == pytest.approx(2 * half_cost(point), rel=1e-12)
    assert np.max(np.abs(curvature)) > 0.05 * np.max(np.abs(exact))  # biased ranges: M is not negligible


# ------------------------------------------------------------------------- batch against a from-scratch solve
def neural_sigma(ranges):
    """The neural front-end's sigma model (m): it grows with the range."""
    return np.maximum(0.02, 0.148 + 0.225 * np.asarray(ranges))


def _scratch_solve(measurements, start):
    """One LM solve of single range factors from ``start``, run to convergence: (position, covariance)."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(A(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    graph.add(gtsam.PriorFactorPoint2(L(0), np.array([1.0, 1.0]), gtsam.noiseModel.Gaussian.Covariance(np.eye(2))))
    for m in measurements:
        s = m.sensor_position
        graph.add(gtsam.RangeFactorWithTransform2D(A(0), L(0), m.range, gtsam.noiseModel.Isotropic.Sigma(1, m.sigma),
                                                   gtsam.Pose2(s[0], s[1], 0.0)))
    values = gtsam.Values()
    values.insert(A(0), gtsam.Pose2())
    values.insert(L(0), np.asarray(start, dtype=float))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(10000)
    params.setRelativeErrorTol(1e-16)
    params.setAbsoluteErrorTol(0.0)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    return np.asarray(result.atPoint2(L(0))), gtsam.Marginals(graph, result).marginalCovariance(L(0))


@pytest.mark.parametrize("ranges", ["noisy", "biased"])
def test_batch_updates_equal_a_from_scratch_solve_with_varying_sigmas(ranges):
    # "biased": the constant range a front-end gives on uninformative audio, the large-residual case
    # where Gauss-Newton steps converge only linearly.
    times, poses, noisy = _long_circle(600, seed=5, sigma=0.1)
    measured = np.abs(noisy) if ranges == "noisy" else np.full(len(times), 0.3)
    ms = [RangeMeasurement(t, p, float(r), float(sg), OFFSET)
          for t, p, r, sg in zip(times, poses, measured, neural_sigma(measured))]
    # the landmark prior of _scratch_solve; no consistency check (the constant ranges would inflate the covariance)
    batch = build_backend({"type": "batch", "prior": True, "consistency": None})
    for m in ms:
        est = batch.update(m)
    assert est.info["status"] == "ok" and batch.lm_iterations == 0  # the exact fit left LM nothing to do
    position, covariance = _scratch_solve(ms, SOURCE if ranges == "noisy" else (0.0, 1.0))
    np.testing.assert_allclose(est.position, position, rtol=0, atol=1e-6)
    # batch takes the information at the last point it evaluated, a Newton step (~1e-6 m) short of the
    # minimum, so it moves by about step / distance (1e-6 relative)
    np.testing.assert_allclose(est.covariance, covariance, rtol=1e-5, atol=1e-9 * np.max(np.diag(covariance)))


def test_solve_ranges_reaches_a_zero_gradient_from_far_away():
    rng = np.random.default_rng(3)
    sensors = rng.uniform(-1, 1, (200, 2))
    measured = np.full(200, 0.3)  # inconsistent ranges: large residuals
    sigmas = neural_sigma(measured) * rng.uniform(0.5, 2.0, 200)
    arrays = RangeArrays(sensors[:, 0], sensors[:, 1], measured, sigmas)
    fit = solve_ranges(np.array([5.0, -4.0]), arrays, np.array([1.0, 1.0]), np.eye(2))
    point, ok = fit.point, fit.converged
    assert ok
    d = np.hypot(*(point - sensors).T)
    gradient = ((d - measured) / sigmas**2) @ ((point - sensors) / d[:, None]) + (point - 1.0)
    assert np.max(np.abs(gradient)) < 1e-6 * np.sum(1.0 / sigmas**2)


def test_solve_ranges_without_prior_on_a_single_sensor_position_gives_up_cleanly():
    arrays = RangeArrays(np.zeros(10), np.zeros(10), np.full(10, 2.0), np.full(10, 0.1))
    fit = solve_ranges(np.array([0.5, 0.5]), arrays)  # every point at distance 2 is a minimum
    point, ok = fit.point, fit.converged
    assert np.all(np.isfinite(point))
    assert ok is False or abs(np.hypot(*point) - 2.0) < 1e-6


@pytest.mark.parametrize("config", [{"robust": "huber"}, {"calibration": "offset"}])
def test_batch_general_path_matches_one_solve_at_the_end(config):
    # robust or calibrated: no exact fit; per-update solves warm-started must agree with one solve at the end
    times, poses, noisy = _long_circle(300, seed=8, sigma=0.05)
    sig = neural_sigma(np.abs(noisy))
    ms = [RangeMeasurement(t, p, float(abs(r)), float(sg), OFFSET) for t, p, r, sg in zip(times, poses, noisy, sig)]
    online, offline = build_backend({"type": "batch", **config}), build_backend({"type": "batch", **config})
    for m in ms:
        online.update(m)
        offline.add(m)
    assert not online.exact_fit
    a, b = online.estimate(), offline.estimate()
    np.testing.assert_allclose(a.position, b.position, atol=1e-5)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-4, atol=1e-10)


def test_range_buffer_grows_keeps_committed_rows_and_drops_uncommitted_ones():
    def specs(start, n):
        return [RangeSpec(L(0), (float(i), -float(i)), 1.0 + i, 0.1 + 0.001 * i) for i in range(start, start + n)]

    buffer = RangeBuffer()
    first = buffer.append(specs(0, 50))
    assert len(first) == 50 and buffer.count == 50
    tentative = buffer.view(specs(50, 100))  # past the first capacity: grows
    assert len(tentative) == 150 and buffer.count == 50  # not committed
    again = buffer.view(specs(1000, 3))  # a retry writes over the uncommitted rows
    np.testing.assert_array_equal(again.x[50:], [1000.0, 1001.0, 1002.0])
    new = buffer.append(specs(50, 100))  # the appended rows alone
    assert len(new) == 100 and new.x[0] == 50.0 and buffer.count == 150
    everything = buffer.view([])
    np.testing.assert_array_equal(everything.x, np.arange(150.0))
    np.testing.assert_array_equal(everything.y, -np.arange(150.0))
    np.testing.assert_array_equal(everything.ranges, 1.0 + np.arange(150.0))
    np.testing.assert_allclose(everything.weights, 1.0 / everything.sigmas**2, rtol=1e-15)
    np.testing.assert_array_equal(everything.xy, np.stack([everything.x, everything.y]))
    np.testing.assert_array_equal(first.x, np.arange(50.0))  # earlier views are unchanged by the growth


def test_a_warm_started_solve_reaches_the_cold_solve_minimum_with_its_sums():
    # The warm start uses the old rows' Hessian and the new rows' sums only; what it returns must be the
    # minimum, Hessian and information a cold start over all rows gives.
    rng = np.random.default_rng(4)
    sensors = rng.uniform(-1, 1, (401, 2))
    measured = np.abs(np.hypot(*(sensors - SOURCE).T) + 0.3 + 0.2 * rng.standard_normal(401))  # biased
    sigmas = neural_sigma(measured)

    def arrays(n):
        return RangeArrays(sensors[:n, 0], sensors[:n, 1], measured[:n], sigmas[:n])

    prior = (np.array([1.0, 1.0]), np.eye(2))
    old = solve_ranges(np.array([1.5, 1.5]), arrays(400), *prior)
    assert old.converged and old.count == 400
    warm = solve_ranges(old.evaluated, arrays(401), *prior, warm=old)
    cold = solve_ranges(old.point, arrays(401), *prior)
    assert warm.converged and cold.converged and warm.count == 401
    assert warm.passes <= 3 < cold.passes  # the warm step cost no pass over the old rows
    assert not np.allclose(warm.point, old.point, atol=1e-6)  # the new row did move the minimum
    np.testing.assert_allclose(warm.point, cold.point, atol=1e-9)
    np.testing.assert_allclose(warm.information, cold.information, rtol=1e-5)
    # the sums are the gradient's and Hessian's at the evaluated point: check them by finite differences
    def cost(point):
        d = np.hypot(*(point - sensors).T)
        return np.sum(((d - measured) / sigmas) ** 2) + (point - 1.0) @ (point - 1.0)
    h = 1e-4
    hessian = np.array([[(cost(warm.evaluated + h * (ei + ej)) - cost(warm.evaluated + h * (ei - ej))
                          - cost(warm.evaluated - h * (ei - ej)) + cost(warm.evaluated - h * (ei + ej))) / (8 * h * h)
                         for ej in np.eye(2)] for ei in np.eye(2)])  # halved, like the solver's
    np.testing.assert_allclose([hessian[0, 0], hessian[0, 1], hessian[1, 1]], warm.hessian, rtol=1e-5)
    assert warm.cost == pytest.approx(cost(warm.evaluated), rel=1e-12)


def _neural_lap(n=600, seed=6):
    """Half a lap of biased neural-like ranges; the landmark is initialised at the 297th."""
    times, poses, noisy = _long_circle(n, seed=seed, sigma=0.1)
    measured = np.abs(noisy) + 0.2
    return [RangeMeasurement(t, p, float(r), float(sg), OFFSET)
            for t, p, r, sg in zip(times, poses, measured, neural_sigma(measured))]


def test_batch_exact_fit_falls_back_to_gtsam_when_the_information_is_doubtful(monkeypatch):
    ms = _neural_lap()
    plain = build_backend({"type": "batch"})
    ref = [plain.update(m) for m in ms]
    assert plain.exact_fit and plain.gtsam_solves == 0
    doubtful = build_backend({"type": "batch"})
    for k, m in enumerate(ms):
        if k == 400:  # one solve where the numpy information looks near singular: LM and gtsam's marginals
            with monkeypatch.context() as patch:
                patch.setattr(batch_module, "_well_posed", lambda information: False)
                est = doubtful.update(m)
            assert doubtful.gtsam_solves == 1 and est.info["status"] == "ok"
        else:
            est = doubtful.update(m)
        np.testing.assert_allclose(est.position, ref[k].position, rtol=0, atol=1e-6)
        np.testing.assert_allclose(est.covariance, ref[k].covariance, rtol=1e-4)
    assert doubtful.gtsam_solves == 1


def test_batch_exact_fit_keeps_nothing_of_a_failed_solve(monkeypatch):
    ms = _neural_lap()
    plain = build_backend({"type": "batch"})
    for m in ms:
        final = plain.update(m)
    failing = build_backend({"type": "batch"})
    real = batch_module.solve_ranges
    for k, m in enumerate(ms):
        if k == 400:
            def fail(*args, **kwargs):
                raise RuntimeError("Indeterminant linear system detected (test)")
            with monkeypatch.context() as patch:
                patch.setattr(batch_module, "solve_ranges", fail)
                with pytest.warns(RuntimeWarning, match="solver step failed"):
                    est = failing.update(m)
            assert est.info["status"] == "indeterminate"
            assert failing._buffers[L(0)].count == 400  # measurements 0..399 only: the failed one is not kept
        else:
            assert real is batch_module.solve_ranges
            est = failing.update(m)
    # the failed measurement was retried with the next one: the same answer as a backend that never failed
    assert failing._buffers[L(0)].count == plain._buffers[L(0)].count == len(ms)
    np.testing.assert_allclose(est.position, final.position, atol=1e-9)
    np.testing.assert_allclose(est.covariance, final.covariance, rtol=1e-9)


# ------------------------------------------------------------------------------- indeterminate, bad input
INDETERMINATE = {"prior": False, "calibration": "scale_offset", "scale_prior_sigma": None,
                 "offset_prior_sigma": None}
SQUARE = [(0, 0), (1, 0), (0, 1), (1, 1), (0.5, -0.5), (-0.5, 0.5), (1.5, 0.3), (0.2, 1.6)]


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_indeterminate_system_is_caught_and_the_backend_stays_usable(kind):
    b = build_backend({"type": kind, **INDETERMINATE})
    statuses = []
    for k, p in enumerate(SQUARE):
        m = RangeMeasurement(float(k), (*p, 0.0), float(np.hypot(*(np.array(p) - SOURCE))), 0.1)
        if k == 2:  # three ranges, four unknowns (x, y, scale, offset): rank deficient
            with pytest.warns(RuntimeWarning, match="solver step failed"):
                est = b.update(m)
            assert "Indeterminate" in est.info["failure"]
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                est = b.update(m)
        statuses.append(est.info["status"])
    assert statuses[2] == "indeterminate" and statuses[-1] == "ok"
    assert b.failures == 1
    assert est.error_to(SOURCE) < 1e-6
    assert est.info["calibration"]["scale"] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("kind", SMOOTHERS)
@pytest.mark.parametrize("shape", ["point", "line"])
def test_unobservable_geometry_keeps_a_large_covariance(kind, shape):
    b = build_backend({"type": kind})
    for k in range(60):
        x = 0.0 if shape == "point" else 0.05 * k
        pose = (x, 0.0, 0.0)
        est = b.update(RangeMeasurement(0.1 * k, pose, float(np.hypot(*(np.array([x, 0.0]) - SOURCE))), 0.05))
    assert est.info["status"] == "waiting for geometry"
    assert np.linalg.eigvalsh(est.covariance)[0] >= 0.5  # the prior's, not collapsed


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_unknown_landmark_and_bad_odometry_raise_clear_errors(kind):
    b = build_backend({"type": kind})
    b.update(RangeMeasurement(0.0, (0, 0, 0), 3.0, 0.1, landmark="src"))
    with pytest.raises(UnknownLandmarkError, match="unknown landmark 0; known landmarks: 'src'"):
        b.estimate(0)
    with pytest.raises(MeasurementError, match="add_odometry needs poses: odometry"):
        b.add_odometry(1.0, (0.1, 0, 0), (0.01, 0.01, 0.01))
    slam = build_backend({"type": kind, "poses": "odometry"})
    slam.add_odometry(1.0, (0.1, 0, 0), (0.01, 0.01, 0.01))
    with pytest.raises(MeasurementError, match="sigmas must be > 0"):
        slam.add_odometry(2.0, (0.1, 0, 0), (0.01, 0.0, 0.01))
    with pytest.raises(MeasurementError, match="delta_pose must be 3 finite numbers"):
        slam.add_odometry(2.0, (0.1, float("nan"), 0), (0.01, 0.01, 0.01))
    with pytest.raises(MeasurementError, match="time went backwards"):
        slam.add_odometry(0.5, (0.1, 0, 0), (0.01, 0.01, 0.01))
    times, poses = slam.trajectory()
    np.testing.assert_allclose(poses[-1], [0.1, 0.0, 0.0], atol=1e-9)  # the rejected calls changed nothing


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_measurement_at_the_landmark_estimate_is_harmless(kind):
    traj = circle(rate=1.0)
    b = build_backend({"type": kind})
    est = feed(b, traj, true_ranges(traj, SOURCE), 0.1)
    on_top = RangeMeasurement(traj.times[-1] + 1.0, (*est.position, 0.0), 0.0, 0.1)  # zero-length Jacobian
    after = b.update(on_top)
    assert np.all(np.isfinite(after.position)) and np.all(np.isfinite(after.covariance))
    assert after.error_to(SOURCE) < 0.01


@pytest.mark.parametrize("kind", SMOOTHERS)
def test_several_landmarks_have_their_own_variables(kind):
    traj = circle(rate=1.0)
    sources = {"a": SOURCE, 3: np.array([-1.5, 0.5])}
    b = build_backend({"type": kind})
    for t, pose in zip(traj.times, traj.poses):
        for lm, src in sources.items():
            m = RangeMeasurement(t, pose, float(np.hypot(*(sensor_positions(pose, OFFSET) - src))), 0.1, OFFSET, lm)
            b.update(m)
    assert b.landmarks() == ["a", 3]
    for lm, src in sources.items():
        assert b.estimate(lm).error_to(src) < 1e-3


# ------------------------------------------------------------------------------------------ configuration
@pytest.mark.parametrize("kind", SMOOTHERS)
def test_shipped_config_builds_and_matches_the_declared_defaults(kind):
    config = load_config(configs_dir() / "backends" / f"{kind}.yaml")
    backend = build_backend(config)
    declared = type(backend).defaults()
    assert set(config) - {"type"} == set(declared)  # every shipped key is read, every key is shipped
    for key, value in config.items():
        if key != "type":
            expected = declared[key]
            if isinstance(expected, tuple):
                np.testing.assert_allclose(np.array(value, dtype=float), np.array(expected, dtype=float))
            else:
                assert value == expected, key


@pytest.mark.parametrize(
    ("kind", "config", "message"),
    [
        ("isam2", {"poses": "slam"}, "key 'poses' of type 'isam2' must be one of 'known', 'odometry'"),
        ("batch", {"robust": "l1"}, "key 'robust' of type 'batch' must be one of 'none', 'huber', 'cauchy'"),
        ("isam2", {"robust": "huber", "robust_param": 0.0}, "key 'robust_param' of type 'isam2' must be > 0"),
        ("isam2", {"robust_param": 2.0}, "key 'robust_param' of type 'isam2' is 2.0 but robust is 'none'"),
        ("batch", {"calibration": "gain"}, "key 'calibration' of type 'batch' must be one of 'none', 'offset'"),
        ("isam2", {"scale_prior_sigma": -0.1}, "key 'scale_prior_sigma' of type 'isam2' must be > 0"),
        ("batch", {"offset_prior_sigma": "big"}, "key 'offset_prior_sigma' of type 'batch' must be a number"),
        ("isam2", {"initial_covariance": [[1.0, 2.0], [2.0, 1.0]]},
         "key 'initial_covariance' of type 'isam2' must be symmetric positive definite"),
        ("isam2", {"initial_position": [1.0]}, "key 'initial_position' of type 'isam2' must be a list of 2"),
        ("batch", {"prior": "yes"}, "key 'prior' of type 'batch' must be true or false"),
        ("isam2", {"pose_prior_sigmas": [0.1, 0.0, 0.1]}, "must be three numbers > 0"),
        ("isam2", {"relinearize_threshold": 0}, "key 'relinearize_threshold' of type 'isam2' must be > 0"),
        ("isam2", {"relinearize_skip": 0}, "key 'relinearize_skip' of type 'isam2' must be >= 1"),
        ("isam2", {"summarize_every": -1}, "key 'summarize_every' of type 'isam2' must be >= 0"),
        ("batch", {"solve_interval": -0.5}, "key 'solve_interval' of type 'batch' must be >= 0"),
        ("isam2", {"summarize_error": 0.0}, "key 'summarize_error' of type 'isam2' must be > 0"),
        ("isam2", {"summarize_error": None}, "key 'summarize_error' of type 'isam2' must be a number"),
        ("batch", {"max_iterations": 0}, "key 'max_iterations' of type 'batch' must be >= 1"),
        ("batch", {"relative_tolerance": -1.0}, "key 'relative_tolerance' of type 'batch' must be > 0"),
        ("batch", {"absolute_tolerance": 0.0}, "key 'absolute_tolerance' of type 'batch' must be > 0"),
        ("isam2", {"initial_pose": [0.0, 0.0]}, "key 'initial_pose' of type 'isam2' must be a list of 3"),
        ("batch", {"min_spread": 0.0}, "key 'min_spread' of type 'batch' must be > 0"),
        ("isam2", {"max_condition": -5.0}, "key 'max_condition' of type 'isam2' must be > 0"),
        ("isam2", {"poses": 1}, "key 'poses' of type 'isam2' must be a string"),
        ("batch", {"summarize_every": 100}, "unknown key 'summarize_every' for type 'batch'; allowed keys:"),
        ("isam2", {"max_iterations": 5}, "unknown key 'max_iterations' for type 'isam2'; allowed keys:"),
    ],
)
def test_each_bad_config_key_gives_a_config_error(kind, config, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        build_backend({"type": kind, **config})


class _FailingOnce:
    """Wraps an ISAM2 so that its next ``update`` raises as gtsam does on an indeterminate system."""

    def __init__(self, isam):
        self._isam = isam

    def update(self, *args, **kwargs):
        self._isam.update(*args, **kwargs)  # the failure happens mid-update: the real state is touched
        raise RuntimeError("Indeterminant linear system detected while working near variable 0 (injected)")

    def __getattr__(self, name):
        return getattr(self._isam, name)


def test_isam2_failure_after_commits_rebuilds_and_matches_a_clean_run():
    traj = circle(rate=1.0)
    ranges = true_ranges(traj, SOURCE) + 0.1 * np.random.default_rng(4).standard_normal(len(traj))
    ms = [RangeMeasurement(t, p, abs(r), 0.1, OFFSET) for t, p, r in zip(traj.times, traj.poses, ranges)]
    clean, flaky = build_backend({"type": "isam2"}), build_backend({"type": "isam2"})
    for k, m in enumerate(ms):
        clean.update(m)
        if k == 100:
            flaky._isam = _FailingOnce(flaky._isam)
            with pytest.warns(RuntimeWarning, match="injected"):
                est = flaky.update(m)
            assert est.info["status"] == "indeterminate"
        else:
            est = flaky.update(m)
    assert flaky.failures == 1 and est.info["status"] == "ok"
    assert np.hypot(*(est.position - clean.estimate().position)) < 1e-4
    np.testing.assert_allclose(est.covariance, clean.estimate().covariance, rtol=1e-3)


def test_config_error_from_a_file_says_where(tmp_path):
    path = tmp_path / "smoother.yaml"
    path.write_text("type: isam2\nrobust: none\nrobust_param: 2.0\n")
    with pytest.raises(ConfigError, match=r"smoother\.yaml:3: key 'robust_param' of type 'isam2' is 2\.0"):
        build_backend(load_config(path))
    path.write_text("type: batch\ncalibration: scale\nscale_prior_sigma: 0\n")
    with pytest.raises(ConfigError, match=r"smoother\.yaml:3: key 'scale_prior_sigma' of type 'batch' must be > 0"):
        build_backend(load_config(path))
