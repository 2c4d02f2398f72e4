"""Pseudo-ranges in the filters (ekf, ukf): clock-state augmentation, convergence from the paper's prior,
consistency, fusion with biased ranges, the latency of the time stamps, unobservable paths and bad input.

Oracle pseudo-ranges ``sqrt(d² + Δh²) + b + β (t − t₀)`` are generated here from the paper's circle (radius
1 m, centre (0, 1), from the origin heading +x, counter-clockwise, 0.04 m/s, every 0.1 s for one lap) to the
paper's locations A-D, with Δh = 0.3 m; for the latency also from a lawnmower sweep, with the sensor where it
was a true latency before each time stamp, or with an error proportional to the radial velocity. Figures are
printed (``pytest -s``).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from conftest import SENSOR_OFFSET

from backends.ekf import ClockFit, ClockSettings, second_order_variance
from mono_ssl import PSEUDORANGE, MeasurementError, RangeMeasurement, build_backend
from mono_ssl.geometry import sensor_positions
from mono_ssl.scoring import NEES_BOUND
from mono_ssl.trajectories import Trajectory, lawnmower, through_waypoints
from mono_ssl.types import Estimate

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


def sensor_velocities(trajectory: Trajectory, h: float = 1e-3) -> np.ndarray:
    """The sensor's global velocity (m/s, (N, 2)) at each pose, by central differences over ±``h`` s."""
    t = trajectory.times
    before, after = np.maximum(t - h, t[0]), np.minimum(t + h, t[-1])
    moved = (sensor_positions(trajectory.at(after), SENSOR_OFFSET)
             - sensor_positions(trajectory.at(before), SENSOR_OFFSET))
    return moved / (after - before)[:, None]


def make_pseudoranges(trajectory: Trajectory, source, drift_ppm: float, offset: float = OFFSET,
                      height: float = HEIGHT, noise: float = 0.0, sigma: float = SIGMA, seed: int = 0,
                      landmark=0, latency: float = 0.0, radial_error: float = 0.0,
                      velocity: bool = False) -> list[RangeMeasurement]:
    """One pseudo-range per pose of ``trajectory`` from the sensor at SENSOR_OFFSET to ``source``.

    ``latency`` (s): the sound arrived when the sensor was where it is ``latency`` before the time stamp
    (clamped to the first pose). ``radial_error`` (s): an error of ``radial_error`` times the radial velocity
    ``d|l − m|/dt`` (m/s) is added. ``velocity``: the measurements carry the sensor velocity at the stamp.
    """
    t = trajectory.times
    src = np.asarray(source, dtype=float)
    sensors = sensor_positions(trajectory.at(t - latency) if latency else trajectory.poses, SENSOR_OFFSET)
    d = np.linalg.norm(sensors - src, axis=1)
    rho = np.sqrt(d * d + height * height) + offset + drift_ppm * PPM * (t - t[0])
    v = sensor_velocities(trajectory)
    if radial_error:
        away = sensor_positions(trajectory.poses, SENSOR_OFFSET) - src
        rho = rho + radial_error * np.sum(away * v, axis=1) / np.linalg.norm(away, axis=1)
    rho = rho + noise * np.random.default_rng(seed).standard_normal(len(rho))
    return [RangeMeasurement(float(ti), tuple(p), float(r), sigma, SENSOR_OFFSET, landmark, kind=PSEUDORANGE,
                             sensor_velocity=tuple(vi) if velocity else None)
            for ti, p, r, vi in zip(t, trajectory.poses, rho, v)]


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
def test_known_height_drops_q_from_the_clock_state_and_keeps_the_accuracy(name, paper_circle):
    backend = build_backend({"type": name, "height_difference": HEIGHT})
    cases = (("B", 0), ("C", 1))  # B exact, C with noise; two landmarks interleaved in one backend
    streams = [make_pseudoranges(paper_circle, LOCATIONS[location], 200.0, noise=SIGMA * seed, seed=seed,
                                 landmark=location) for location, seed in cases]
    feed(backend, [m for pair in zip(*streams) for m in pair])
    for location, _ in cases:
        source = LOCATIONS[location]
        final = backend.estimate(location)
        s, P = full_state(backend, location)
        assert s.shape == (5,) and P.shape == (5, 5)  # (x, y, b, β, δ)
        assert final.error_to(source) <= 0.01
        clock = final.info["clock"]
        assert clock["height_difference_m"] == HEIGHT and clock["height_difference_sigma_m"] is None
        assert clock["drift_ppm"] == pytest.approx(200.0, abs=1.0)
    assert backend.landmarks() == ["B", "C"]


# -- the latency of the time stamps ------------------------------------------------------------------------------

TRUE_LATENCY = 0.05  # s
LATENCY = 5  # index of δ in the default clock state (x, y, b, β, q, δ)


def lagged_pseudorange(s, m: RangeMeasurement, t0: float) -> float:
    """The model ``sqrt(|l − m + δ ṁ|² + q) + b + β τ`` of the state ``s = (x, y, b, β, q, δ)``, written out."""
    e = np.asarray(s[:2]) - m.sensor_position + s[LATENCY] * np.asarray(m.sensor_velocity)
    return float(np.sqrt(e @ e + s[4]) + s[2] + s[3] * (m.time - t0))


@pytest.fixture(scope="module")
def sweep_runs():
    """Per filter: the backend fed all but the last of a lawnmower sweep's pseudo-ranges to A (4 m x 4 m, five
    lanes, 0.2 m/s: the radial velocity changes sign lane by lane, so the latency is observable) with a true
    latency of 0.05 s and the sensor velocity, and that last pseudo-range."""
    source = LOCATIONS["A"]
    measurements = make_pseudoranges(lawnmower(speed=0.2), source, 60.0, noise=SIGMA, seed=8,
                                     latency=TRUE_LATENCY, velocity=True)
    runs = {}
    for name in FILTERS:
        backend = build_backend({"type": name})
        feed(backend, measurements[:-1])
        runs[name] = (backend, measurements)
    return runs


@pytest.mark.parametrize("name", FILTERS)
def test_latency_is_recovered_on_a_lawnmower_sweep(name, sweep_runs):
    backend, measurements = sweep_runs[name]
    source = LOCATIONS["A"]
    final = backend.estimate()
    clock = final.info["clock"]
    unlagged = build_backend({"type": name, "latency_sigma": 0.0})
    without = feed(unlagged, measurements[:-1])
    raw = Estimate(without.position, unlagged.P, without.time)  # the filter's own covariance, not inflated
    print(f"\n{name}: error {final.error_to(source) * 1000:.2f} mm, NEES {nees(final, source):.2f}, latency "
          f"{clock['latency_s'] * 1000:.2f} ± {clock['latency_sigma_s'] * 1000:.2f} ms; without the latency: error "
          f"{without.error_to(source) * 1000:.2f} mm, NEES {nees(without, source):.0f}")
    assert clock["latency_s"] == pytest.approx(TRUE_LATENCY, abs=0.005)
    assert clock["latency_sigma_s"] < 0.005
    assert final.error_to(source) <= 0.01
    assert final.info["clock_settled"] is True
    assert clock["drift_ppm"] == pytest.approx(60.0, abs=1.0)
    assert without.info["clock"]["latency_s"] is None
    assert nees(raw, source) > 100.0 > nees(final, source)  # the model without a latency is wrong ...
    assert without.info["consistency"]["consistent"] is False  # ... its innovations say so ...
    assert nees(without, source) < NEES_BOUND  # ... and the reported covariance is inflated to match the error
    # with it, the lane ends (where ṁ turns faster than the lagged model follows) still flag a few windows, whose
    # inflation keeps the reported sigma at millimetres
    assert math.sqrt(np.linalg.eigvalsh(final.covariance)[-1]) < 0.01


@pytest.mark.parametrize("name", FILTERS)
def test_update_follows_the_latency_jacobian(name, sweep_runs):
    """The update of a settled filter moves its state by ``P Hᵀ y / S`` (the EKF exactly, the UKF to first
    order), with ``H`` the finite-difference Jacobian of the model, whose latency entry is ``+e·ṁ / r``."""
    backend, measurements = sweep_runs[name]
    backend = copy.deepcopy(backend)
    m = measurements[-1]
    s, P = full_state(backend)
    assert s.shape == (6,) and abs(s[LATENCY] - TRUE_LATENCY) < 0.005  # at δ ≠ 0, so the δ ṁ in e counts
    t0 = backend.estimate().info["clock"]["t0_s"]
    steps = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-5])
    H = np.array([(lagged_pseudorange(s + h * np.eye(6)[i], m, t0) - lagged_pseudorange(s - h * np.eye(6)[i], m, t0))
                  / (2.0 * h) for i, h in enumerate(steps)])
    e = s[:2] - m.sensor_position + s[LATENCY] * np.asarray(m.sensor_velocity)
    r = math.sqrt(e @ e + s[4])
    assert H[LATENCY] == pytest.approx(e @ np.asarray(m.sensor_velocity) / r, rel=1e-6)  # ∂ρ/∂δ = +e·ṁ / r
    np.testing.assert_allclose(H[:2], e / r, rtol=1e-6)
    backend.update(m)
    s_new, _ = full_state(backend)
    a = (s_new - s) * backend.S / backend.y  # K S = P Hᵀ
    np.testing.assert_allclose(a, P @ H, rtol=1e-6)


def test_clock_fit_jacobian_matches_finite_differences():
    """The joint re-fit's whitened Jacobian, latency column included (zero for a range)."""
    clock = ClockSettings(200.0, 0.0, None, 4.0, SPEED_OF_SOUND, 0.0, latency_sigma=0.1)
    rng = np.random.default_rng(11)
    s0 = np.array([1.0, 1.0, 3.0, 0.0, 0.0, 0.0])
    fit = ClockFit(s0, np.eye(2), (0.1, -0.2), 5.0, 0.002, 0.0, clock, velocity=(0.2, 0.1))
    for k in range(1, 12):
        fit.add(k != 5, tuple(rng.uniform(-1.0, 1.0, 2)), float(rng.uniform(2.0, 6.0)), 0.002, 0.1 * k,
                tuple(rng.uniform(-0.3, 0.3, 2)))
    fit.add_calibration()
    fit.add(False, (0.5, 0.5), 2.0, 0.3, 1.3, (0.3, 0.3))
    data = fit._arrays()
    c = np.array([0.8, 1.9, 0.4, 0.01, 0.09, 0.04, 0.9, 0.1])
    _, J = fit._residuals(c, data, jacobian=True)
    fd = np.empty_like(J)
    for i in range(len(c)):
        h = np.zeros(len(c))
        h[i] = 1e-6
        fd[:, i] = -(fit._residuals(c + h, data, False)[0] - fit._residuals(c - h, data, False)[0]) / 2e-6
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-3)  # whitened: entries up to 1 / 0.002
    assert J[5, LATENCY] == 0.0 and J[-1, LATENCY] == 0.0  # ranges have no latency
    assert np.all(J[[k for k in range(len(J)) if k not in (5, len(J) - 1)], LATENCY] != 0.0)


@pytest.mark.parametrize("name", FILTERS)
def test_radial_velocity_error_on_the_circle_stays_consistent(name, paper_circle):
    """An error of 0.05 s times the radial velocity: on the circle the latency is confounded with the
    source's bearing, so its prior holds it, and the covariance grows along the bearing by as much."""
    for location in ("A", "D") if name == "ekf" else ("D",):  # the ukf ends where the ekf does: one is enough
        source = LOCATIONS[location]
        measurements = make_pseudoranges(paper_circle, source, 60.0, noise=SIGMA, seed=1,
                                         radial_error=TRUE_LATENCY, velocity=True)
        final = feed(build_backend({"type": name}), measurements)
        without = feed(build_backend({"type": name, "latency_sigma": 0.0}), measurements)
        clock = final.info["clock"]
        print(f"\n{name} {location}: error {final.error_to(source) * 1000:.2f} mm, NEES {nees(final, source):.2f}, "
              f"latency {clock['latency_s'] * 1000:.1f} ± {clock['latency_sigma_s'] * 1000:.1f} ms; without: "
              f"error {without.error_to(source) * 1000:.2f} mm, NEES {nees(without, source):.0f}")
        assert nees(final, source) <= 6.0
        assert nees(without, source) > 100.0
        assert final.error_to(source) <= 0.015
        assert clock["latency_sigma_s"] > 0.05  # the path hardly constrains it


@pytest.mark.parametrize("name", FILTERS)
def test_pseudoranges_without_sensor_velocity_leave_the_latency_at_its_prior(name):
    """ṁ = 0: the latency has no Jacobian and stays uncorrelated, so the estimate is that without it."""
    source = LOCATIONS["B"]
    measurements = make_pseudoranges(lawnmower(), source, -60.0, noise=SIGMA, seed=9)
    assert all(m.sensor_velocity is None for m in measurements)
    final = feed(build_backend({"type": name}), measurements)
    without = feed(build_backend({"type": name, "latency_sigma": 0.0}), measurements)
    clock = final.info["clock"]
    assert clock["latency_s"] == 0.0 and clock["latency_sigma_s"] == pytest.approx(0.1, rel=1e-9)
    assert final.error_to(source) <= 0.01 and final.info["clock_settled"] is True
    tolerance = 1e-10 if name == "ekf" else 1e-6  # the UKF's extra sigma points change its weights slightly
    np.testing.assert_allclose(final.position, without.position, rtol=0, atol=tolerance)
    np.testing.assert_allclose(final.covariance, without.covariance, rtol=0,
                               atol=1e-4 * np.abs(without.covariance).max())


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

@pytest.mark.parametrize("latency_sigma", [0.1, 0.0])
@pytest.mark.parametrize("name", FILTERS)
def test_first_pseudorange_conditions_the_clock_exactly(name, latency_sigma):
    backend = build_backend({"type": name, "latency_sigma": latency_sigma})
    v = (0.3, -0.2)
    m = RangeMeasurement(3.0, (0.2, -0.1, 0.5), 9.0, 0.01, SENSOR_OFFSET, kind=PSEUDORANGE, sensor_velocity=v)
    estimate = backend.update(m)
    s, P = full_state(backend)
    dx, dy = np.array([1.0, 1.0]) - m.sensor_position
    r = math.hypot(dx, dy)  # q = 0 and δ = 0 at the prior
    # over (x, y, q[, δ]), prior covariance diag(1, 1, 16[, σ_δ²])
    G = np.array([dx / r, dy / r, 0.5 / r, (dx * v[0] + dy * v[1]) / r][:3 + (latency_sigma > 0)])
    Pg = np.diag([1.0, 1.0, 16.0, latency_sigma**2][:len(G)])
    g = [0, 1, 4, 5][:len(G)]
    np.testing.assert_allclose(s, [1.0, 1.0, 9.0 - r, 0.0, 0.0, 0.0][:len(G) + 2], rtol=0, atol=1e-12)
    assert P[2, 2] == pytest.approx(G @ Pg @ G + 0.01**2, rel=1e-12)  # var(b) = G P Gᵀ + σ²
    np.testing.assert_allclose(P[2, g], -G @ Pg, rtol=1e-12)  # cov(b, (x, y, q[, δ])) = −G P
    assert P[3, 3] == pytest.approx((200.0 * PPM) ** 2, rel=1e-12) and P[2, 3] == 0.0
    assert P[4, 4] == pytest.approx(16.0, rel=1e-12)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(estimate.position, [1.0, 1.0])
    clock = estimate.info["clock"]
    assert clock["t0_s"] == 3.0
    if latency_sigma > 0:
        assert P[5, 5] == pytest.approx(latency_sigma**2, rel=1e-12) and P[3, 5] == P[4, 5] == 0.0
        assert clock["latency_s"] == 0.0 and clock["latency_sigma_s"] == pytest.approx(latency_sigma, rel=1e-12)
    else:
        assert clock["latency_s"] is None and clock["latency_sigma_s"] is None
    assert estimate.info["measurements_by_kind"] == {"range": 0, "pseudorange": 1}


@pytest.mark.parametrize("lagged", [False, True])
@pytest.mark.parametrize("estimate_q", [True, False])
def test_second_order_term_is_the_variance_of_the_quadratic_term(estimate_q, lagged):
    """With a latency, over (x, y, q, δ): (dx, dy) is then the lagged offset e, which moves by δ ṁ too (ṁ across
    the line of sight, where the curvature is; a smaller P keeps the higher orders out of the comparison)."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((6, 6))
    P = (1e-4 if lagged else 1e-3) * (A @ A.T + np.eye(6))
    dx, dy, q = 1.2, -0.7, 0.09
    r = math.sqrt(dx * dx + dy * dy + q)
    latency, v = (5 if estimate_q else 4, (0.7, 1.2)) if lagged else (None, (0.0, 0.0))
    predicted = second_order_variance(P.tolist(), dx, dy, q, r, estimate_q, latency, v)
    idx = [0, 1] + ([4] if estimate_q else []) + ([latency] if lagged else [])
    delta = rng.multivariate_normal(np.zeros(len(idx)), P[np.ix_(idx, idx)], size=400_000)
    dq = delta[:, 2] if estimate_q else 0.0
    dd = delta[:, -1] if lagged else 0.0
    ex, ey = delta[:, 0] + dd * v[0], delta[:, 1] + dd * v[1]
    exact = np.sqrt((dx + ex) ** 2 + (dy + ey) ** 2 + q + dq)
    linear = r + (dx * ex + dy * ey + 0.5 * dq) / r
    assert np.var(exact - linear) == pytest.approx(predicted, rel=0.05)
    if lagged:  # the velocity matters: without it the term is that of (x, y, q) alone
        assert predicted > 1.5 * second_order_variance(P.tolist(), dx, dy, q, r, estimate_q)
    else:
        assert predicted == second_order_variance(P.tolist(), dx, dy, q, r, estimate_q, 5, (0.0, 0.0))
    if not estimate_q and not lagged:  # the brief's closed form for a 2-D range: ½ (p⊥ / d)², p⊥ = u⊥ᵀ P u⊥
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


@pytest.mark.parametrize("name", FILTERS)
def test_a_clock_fit_started_from_the_pseudoranges_alone_leaves_the_priors_valley(name, monkeypatch):
    # Part of a lap of the paper's circle leaves a long flat valley of the clock fit's cost; from the filter's
    # mean and the paper's (1, 1) prior, these runs are 0.63 m (ekf) and 0.59 m (ukf) off at Location A after
    # 300 pseudo-ranges. The third start, the smoothers' initialiser on the buffered pseudo-ranges, is in the
    # right place by then (0.04 m).
    import backends.ekf as ekf
    from mono_ssl.trajectories import circle

    source = LOCATIONS["A"]
    ms = make_pseudoranges(circle(), source, 60.0, noise=0.002, seed=3)

    def error_at_300(global_start_min: int) -> float:
        monkeypatch.setattr(ekf, "GLOBAL_START_MIN", global_start_min)
        backend = build_backend({"type": name})
        for m in ms[:300]:
            est = backend.update(m)
        return est.error_to(source)

    assert error_at_300(ekf.GLOBAL_START_MIN) < 0.07
    assert error_at_300(10**9) > 0.3  # without that start
