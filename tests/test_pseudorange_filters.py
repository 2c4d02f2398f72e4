"""Pseudo-ranges in the filters (ekf, ukf): clock-state augmentation, convergence from the paper's prior,
consistency, fusion with biased ranges, unobservable paths and bad input.

Oracle pseudo-ranges ``sqrt(d² + Δh²) + b + β (t − t₀)`` are generated here from the paper's circle (radius
1 m, centre (0, 1), from the origin heading +x, counter-clockwise, 0.04 m/s, every 0.1 s for one lap) to the
paper's locations A-D, with Δh = 0.3 m. Figures are printed (``pytest -s``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SENSOR_OFFSET

from backends.ekf import second_order_variance
from mono_ssl import PSEUDORANGE, MeasurementError, RangeMeasurement, build_backend
from mono_ssl.geometry import sensor_positions
from mono_ssl.trajectories import Trajectory, through_waypoints

FILTERS = ("ekf", "ukf")
LOCATIONS = {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
SPEED_OF_SOUND = 343.0
HEIGHT = 0.3  # m
OFFSET = 7.3  # m
PPM = 1e-6 * SPEED_OF_SOUND  # m/s per ppm
#: (location, drift in ppm of the speed of sound, clock offset in m): every location, every drift of the brief;
#: D's offset of -20 m makes all its pseudo-ranges negative.
NOISE_FREE_CASES = [("A", 60.0, OFFSET), ("B", -60.0, OFFSET), ("C", 200.0, OFFSET), ("D", -200.0, -20.0)]
#: (location, seed) of the noisy runs (sigma 2 mm): every location, A with three seeds.
NOISY_CASES = [("A", 1), ("A", 2), ("A", 3), ("B", 1), ("C", 1), ("D", 1)]
SIGMA = 0.002  # m
CHI2_2DOF_99 = 9.21  # 99 % point of a chi-square with 2 degrees of freedom


def make_pseudoranges(trajectory: Trajectory, source, drift_ppm: float, offset: float = OFFSET,
                      height: float = HEIGHT, noise: float = 0.0, sigma: float = SIGMA, seed: int = 0,
                      landmark=0) -> list[RangeMeasurement]:
    """One pseudo-range per pose of ``trajectory`` from the sensor at SENSOR_OFFSET to ``source``."""
    sensors = sensor_positions(trajectory.poses, SENSOR_OFFSET)
    d = np.linalg.norm(sensors - np.asarray(source, dtype=float), axis=1)
    t = trajectory.times
    rho = np.sqrt(d * d + height * height) + offset + drift_ppm * PPM * (t - t[0])
    rho = rho + noise * np.random.default_rng(seed).standard_normal(len(rho))
    return [RangeMeasurement(float(ti), tuple(p), float(r), sigma, SENSOR_OFFSET, landmark, kind=PSEUDORANGE)
            for ti, p, r in zip(t, trajectory.poses, rho)]


def neural_like_ranges(trajectory: Trajectory, source, seed: int = 0) -> list[RangeMeasurement]:
    """Ranges as a learned front-end gives them: 0.73 × true − 0.08 m plus noise, claiming sigma 0.3 m."""
    sensors = sensor_positions(trajectory.poses, SENSOR_OFFSET)
    d = np.linalg.norm(sensors - np.asarray(source, dtype=float), axis=1)
    z = np.maximum(0.73 * d - 0.08 + 0.3 * np.random.default_rng(100 + seed).standard_normal(len(d)), 0.0)
    return [RangeMeasurement(float(ti), tuple(p), float(r), 0.3, SENSOR_OFFSET)
            for ti, p, r in zip(trajectory.times, trajectory.poses, z)]


def feed(backend, measurements):
    estimate = None
    for m in measurements:
        estimate = backend.update(m)
    return estimate


def nees(estimate, truth) -> float:
    err = estimate.position - np.asarray(truth, dtype=float)
    return float(err @ np.linalg.solve(estimate.covariance, err))


def full_state(backend, landmark=0) -> tuple[np.ndarray, np.ndarray]:
    """The whole mean and covariance of a landmark (ekf: ``state``, ukf: its filterpy filter)."""
    if backend.type_name == "ekf":
        return backend.state(landmark)
    ukf = backend.filter(landmark)
    return ukf.x.copy(), ukf.P.copy()


# -- convergence, clock recovery and consistency ---------------------------------------------------------------

@pytest.fixture(scope="module")
def noise_free(paper_circle):
    """Final estimates on exact pseudo-ranges, per filter and case."""
    return {(name, case): feed(build_backend({"type": name}),
                               make_pseudoranges(paper_circle, LOCATIONS[case[0]], case[1], case[2]))
            for name in FILTERS for case in NOISE_FREE_CASES}


@pytest.mark.parametrize("case", NOISE_FREE_CASES, ids=lambda c: f"{c[0]}{c[1]:+.0f}ppm")
@pytest.mark.parametrize("name", FILTERS)
def test_noise_free_lap_finds_source_drift_and_height(name, case, noise_free):
    location, ppm, offset = case
    final = noise_free[(name, case)]
    clock = final.info["clock"]
    error = final.error_to(LOCATIONS[location])
    print(f"\n{name} {location} {ppm:+.0f} ppm: error {error * 1000:.3f} mm, drift {clock['drift_ppm']:+.4f} ppm, "
          f"height {clock['height_difference_m']:.4f} m, offset {clock['offset_m']:.4f} m")
    assert error < 0.01
    assert clock["drift_ppm"] == pytest.approx(ppm, abs=1.0)
    assert clock["source_clock_ppm"] == pytest.approx(-ppm, abs=1.0)
    assert clock["height_difference_m"] == pytest.approx(HEIGHT, abs=0.03)
    assert clock["offset_m"] == pytest.approx(offset, abs=0.01)
    assert final.info["measurements_by_kind"] == {"range": 0, "pseudorange": 1572}
    assert final.info["geometry"] == "ok" and final.info["observable"] is True
    assert final.info["clock_settled"] is True


def test_negative_pseudoranges_are_valid_input(paper_circle):
    _, ppm, offset = NOISE_FREE_CASES[3]
    measurements = make_pseudoranges(paper_circle, LOCATIONS["D"], ppm, offset)
    assert max(m.range for m in measurements) < 0.0  # every one of them (the location-D case above)


@pytest.mark.parametrize("name", FILTERS)
def test_noisy_laps_are_accurate_and_consistent(name, paper_circle):
    errors, nees_values = [], []
    for location, seed in NOISY_CASES:
        source = LOCATIONS[location]
        final = feed(build_backend({"type": name}),
                     make_pseudoranges(paper_circle, source, 60.0, noise=SIGMA, seed=seed))
        errors.append(final.error_to(source))
        nees_values.append(nees(final, source))
    print(f"\n{name}: final errors {np.round(np.array(errors) * 1000, 2)} mm, NEES {np.round(nees_values, 2)}, "
          f"mean NEES {np.mean(nees_values):.2f}")
    assert max(errors) <= 0.01
    assert np.mean(nees_values) <= 6.0


@pytest.mark.parametrize("name", FILTERS)
def test_fused_with_biased_ranges_stays_within_a_centimetre(name, paper_circle):
    """Neural-like ranges (27 % short, claiming sigma 0.3 m) fused with pseudo-ranges: the range calibration
    absorbs their bias. Interleaved at A; at D the first 30 s are ranges only (the clock comes later)."""
    for location, ranges_first in (("A", 0), ("D", 300)):
        source = LOCATIONS[location]
        ranges = neural_like_ranges(paper_circle, source)
        pseudo = make_pseudoranges(paper_circle, source, -200.0, noise=SIGMA, seed=4)
        fused = ranges[:ranges_first] + [m for pair in zip(ranges[ranges_first:], pseudo[ranges_first:])
                                         for m in pair]
        final = feed(build_backend({"type": name}), fused)
        calibration = final.info["range_calibration"]
        print(f"\n{name} {location}: error {final.error_to(source) * 1000:.2f} mm, NEES {nees(final, source):.2f}, "
              f"range scale {calibration['scale']:.3f}, offset {calibration['offset_m']:.3f} m")
        assert final.error_to(source) <= 0.01
        assert nees(final, source) < CHI2_2DOF_99
        assert final.info["measurements_by_kind"] == {"range": 1572, "pseudorange": 1572 - ranges_first}
        assert calibration["scale"] == pytest.approx(0.73, abs=0.02)


@pytest.mark.parametrize("name", FILTERS)
def test_known_height_gives_a_4d_clock_state_and_the_same_accuracy(name, paper_circle):
    backend = build_backend({"type": name, "height_difference": HEIGHT})
    cases = (("B", 0), ("C", 1))  # B exact, C with noise; two landmarks interleaved in one backend
    streams = [make_pseudoranges(paper_circle, LOCATIONS[location], 200.0, noise=SIGMA * seed, seed=seed,
                                 landmark=location) for location, seed in cases]
    feed(backend, [m for pair in zip(*streams) for m in pair])
    for location, _ in cases:
        source = LOCATIONS[location]
        final = backend.estimate(location)
        s, P = full_state(backend, location)
        assert s.shape == (4,) and P.shape == (4, 4)  # (x, y, b, β)
        assert final.error_to(source) <= 0.01
        clock = final.info["clock"]
        assert clock["height_difference_m"] == HEIGHT and clock["height_difference_sigma_m"] is None
        assert clock["drift_ppm"] == pytest.approx(200.0, abs=1.0)
    assert backend.landmarks() == ["B", "C"]


# -- unobservable paths: no confident false fix -----------------------------------------------------------------

def covers_truth_or_mirror(estimate, source, line_y: float = 0.0) -> bool:
    mirror = (source[0], 2.0 * line_y - source[1])
    return min(nees(estimate, source), nees(estimate, mirror)) < CHI2_2DOF_99


@pytest.mark.parametrize("height", [None, HEIGHT])
@pytest.mark.parametrize("name", FILTERS)
def test_stationary_robot_is_not_observable(name, height):
    still = through_waypoints(np.array([[0.0, 0.0], [1e-3, 0.0]]), speed=1e-5)  # 100 s within 1 mm
    source = LOCATIONS["A"]
    final = feed(build_backend({"type": name, "height_difference": height}),
                 make_pseudoranges(still, source, 60.0, noise=SIGMA, seed=5)[:300])
    assert final.info["geometry"] == "stationary" and final.info["observable"] is False
    assert covers_truth_or_mirror(final, source)
    assert np.linalg.eigvalsh(final.covariance)[0] > 0.5  # no direction is pinned down


@pytest.mark.parametrize("height", [None, HEIGHT])
@pytest.mark.parametrize("name", FILTERS)
def test_straight_path_is_not_observable(name, height):
    line = through_waypoints(np.array([[0.0, 0.0], [4.0, 0.0]]), speed=0.04)  # 100 s along y = 0
    source = LOCATIONS["B"]
    final = feed(build_backend({"type": name, "height_difference": height}),
                 make_pseudoranges(line, source, -60.0, noise=SIGMA, seed=6))
    assert final.info["geometry"] == "collinear" and final.info["observable"] is False
    assert covers_truth_or_mirror(final, source)
    # Across the line the estimate and its own mirror image are equally likely: one sigma reaches the mirror.
    assert math.sqrt(final.covariance[1, 1]) >= 2.0 * abs(final.position[1]) > 1.0


def test_the_honest_covariance_only_replaces_pseudorange_only_landmarks(paper_circle):
    """With ranges too, the reported covariance is the filter's own (ranges fix a circle, not nothing)."""
    still = through_waypoints(np.array([[0.0, 0.0], [1e-3, 0.0]]), speed=1e-5)
    pseudo = make_pseudoranges(still, LOCATIONS["A"], 0.0)[:50]
    backend = build_backend({"type": "ekf"})
    only = feed(backend, pseudo)
    _, P = backend.state()
    assert only.info["geometry"] == "stationary"
    assert not np.allclose(only.covariance, P[:2, :2])  # inflated
    mixed = build_backend({"type": "ekf"})
    feed(mixed, [RangeMeasurement(0.0, (0.0, 0.0, 0.0), 3.0, 0.1, SENSOR_OFFSET)] + pseudo[1:])
    estimate = mixed.estimate()
    np.testing.assert_array_equal(estimate.covariance, mixed.state()[1][:2, :2])


# -- the clock's initialisation and the second-order term ---------------------------------------------------------

@pytest.mark.parametrize("name", FILTERS)
def test_first_pseudorange_conditions_the_clock_exactly(name):
    backend = build_backend({"type": name})
    m = RangeMeasurement(3.0, (0.2, -0.1, 0.5), 9.0, 0.01, SENSOR_OFFSET, kind=PSEUDORANGE)
    estimate = backend.update(m)
    s, P = full_state(backend)
    dx, dy = np.array([1.0, 1.0]) - m.sensor_position
    r = math.hypot(dx, dy)  # q = 0 at the prior
    G = np.array([dx / r, dy / r, 0.5 / r])  # over (x, y, q), prior covariance diag(1, 1, 16)
    Pg = np.diag([1.0, 1.0, 16.0])
    np.testing.assert_allclose(s, [1.0, 1.0, 9.0 - r, 0.0, 0.0], rtol=0, atol=1e-12)
    assert P[2, 2] == pytest.approx(G @ Pg @ G + 0.01**2, rel=1e-12)  # var(b) = G P Gᵀ + σ²
    np.testing.assert_allclose(P[2, [0, 1, 4]], -G @ Pg, rtol=1e-12)  # cov(b, (x, y, q)) = −G P
    assert P[3, 3] == pytest.approx((200.0 * PPM) ** 2, rel=1e-12) and P[2, 3] == 0.0
    assert P[4, 4] == pytest.approx(16.0, rel=1e-12)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(estimate.position, [1.0, 1.0])
    assert estimate.info["clock"]["t0_s"] == 3.0
    assert estimate.info["measurements_by_kind"] == {"range": 0, "pseudorange": 1}


@pytest.mark.parametrize("estimate_q", [True, False])
def test_second_order_term_is_the_variance_of_the_quadratic_term(estimate_q):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((5, 5))
    P = 1e-3 * (A @ A.T + np.eye(5))
    dx, dy, q = 1.2, -0.7, 0.09
    r = math.sqrt(dx * dx + dy * dy + q)
    predicted = second_order_variance(P.tolist(), dx, dy, q, r, estimate_q)
    idx = [0, 1, 4] if estimate_q else [0, 1]
    delta = rng.multivariate_normal(np.zeros(len(idx)), P[np.ix_(idx, idx)], size=400_000)
    dq = delta[:, 2] if estimate_q else 0.0
    exact = np.sqrt((dx + delta[:, 0]) ** 2 + (dy + delta[:, 1]) ** 2 + q + dq)
    linear = r + (dx * delta[:, 0] + dy * delta[:, 1] + 0.5 * dq) / r
    assert np.var(exact - linear) == pytest.approx(predicted, rel=0.05)
    if not estimate_q:  # the brief's closed form for a 2-D range: ½ (p⊥ / d)², p⊥ = u⊥ᵀ P u⊥
        u_perp = np.array([-dy, dx]) / math.hypot(dx, dy)
        p_perp = u_perp @ P[:2, :2] @ u_perp
        assert second_order_variance(P.tolist(), dx, dy, 0.0, math.hypot(dx, dy), False) == pytest.approx(
            0.5 * (p_perp / math.hypot(dx, dy)) ** 2, rel=1e-12)


# -- ranges are untouched, bad input is refused ---------------------------------------------------------------------

@pytest.mark.parametrize("name", FILTERS)
def test_range_only_landmarks_are_unaffected_by_a_pseudorange_landmark(name, paper_circle, simulate_ranges):
    ranges = simulate_ranges(paper_circle, LOCATIONS["A"], sigma=0.1, n=200, seed=2)
    pseudo = make_pseudoranges(paper_circle, LOCATIONS["B"], 60.0, landmark="speaker")[::8][:200]
    mixed = build_backend({"type": name})
    feed(mixed, sorted(ranges + pseudo, key=lambda m: m.time))
    alone = feed(build_backend({"type": name}), ranges)
    together = mixed.estimate(0)
    np.testing.assert_array_equal(together.position, alone.position)
    np.testing.assert_array_equal(together.covariance, alone.covariance)
    assert together.info == alone.info  # no clock keys on a landmark that never had a pseudo-range
    assert "clock" in mixed.estimate("speaker").info


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy, inside filterpy, on the inf
@pytest.mark.parametrize("name", FILTERS)
def test_pseudorange_making_the_state_non_finite_is_refused(name, paper_circle):
    measurements = make_pseudoranges(paper_circle, LOCATIONS["A"], 60.0, noise=SIGMA, seed=7)[:60]
    backend = build_backend({"type": name})
    feed(backend, measurements[:40])
    before, (s_before, P_before) = backend.estimate(), full_state(backend)
    late = measurements[39]
    # sigma 1e200 m: its variance overflows to inf, and the update to inf * 0 (as for a range, eq. 9).
    for landmark in (0, "new-one"):
        huge = RangeMeasurement(late.time, late.robot_pose, late.range, 1e200, SENSOR_OFFSET, landmark,
                                kind=PSEUDORANGE)
        with pytest.raises(MeasurementError, match="the state is unchanged"):
            backend.update(huge)
    s_after, P_after = full_state(backend)
    np.testing.assert_array_equal(s_after, s_before)
    np.testing.assert_array_equal(P_after, P_before)
    assert backend.estimate().info == before.info
    assert backend.landmarks() == [0]
    final = feed(backend, measurements[40:])
    reference = feed(build_backend({"type": name}), measurements)
    np.testing.assert_allclose(final.position, reference.position, rtol=0, atol=1e-12)
