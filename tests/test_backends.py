"""Claims shared by every range-only backend (ekf, ukf, isam2, batch), then ekf/ukf specifics.

Figures the noisy tests measure are printed (``pytest -s``) and attached with ``record_property``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from mono_ssl import ConfigError, MeasurementError, RangeMeasurement, UnknownLandmarkError, build_backend, load_config
from mono_ssl.trajectories import through_waypoints

BACKENDS = ["ekf", "ukf", "isam2", "batch"]
SMOOTHERS = ("isam2", "batch")
FILTERS = ("ekf", "ukf")
PAPER_SOURCE = (2.0, 2.5)  # the paper's Location A, m
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs" / "backends"

#: Final-error bounds on exact ranges from one lap of the paper's circle (m).
NOISE_FREE_BOUND = {"ekf": 0.01, "ukf": 0.01, "isam2": 1e-3, "batch": 1e-3}
#: Loose bounds on the 50-seed mean final error with sigma 0.1 m (measured: ekf 0.050, ukf 0.021).
NOISY_MEAN_BOUND = {"ekf": 0.08, "ukf": 0.04, "isam2": 0.05, "batch": 0.05}
#: Backends whose average NEES must lie in the 95 % interval (the EKF is overconfident: measured 33.9).
CONSISTENT = ("ukf", "isam2", "batch")
N_SEEDS = 50
N_NOISY = 300


def make_backend(name: str, **keys):
    """``build_backend({"type": name, **keys})``; any error while building it fails the test."""
    return build_backend({"type": name, **keys})


def feed(backend, measurements):
    estimate = None
    for m in measurements:
        estimate = backend.update(m)
    return estimate


def feed_all(backend, measurements):
    """All measurements, then the final estimate: one solve at the end for batch (its ``add`` only queues)."""
    if backend.type_name != "batch":
        return feed(backend, measurements)
    for m in measurements:
        backend.add(m)
    return backend.estimate(measurements[-1].landmark)


def nees(estimate, truth) -> float:
    """Normalised estimation error squared e' P^-1 e (chi-square with 2 dof for a consistent estimator)."""
    err = estimate.position - np.asarray(truth, dtype=float)
    return float(err @ np.linalg.solve(estimate.covariance, err))


def assert_valid_covariance(cov: np.ndarray) -> None:
    assert np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov, cov.T, rtol=0, atol=1e-12 * max(1.0, float(np.abs(cov).max())))
    assert np.linalg.eigvalsh(cov)[0] > 0.0


# -- convergence ------------------------------------------------------------------------------------------

def noise_free_final(name, trajectory, simulate_ranges):
    final = feed(make_backend(name), simulate_ranges(trajectory, PAPER_SOURCE, sigma=0.1, noise=0.0, n=N_NOISY))
    print(f"\n{name}: noise-free final error {final.error_to(PAPER_SOURCE) * 1000:.3f} mm")
    assert_valid_covariance(final.covariance)
    return final


@pytest.mark.parametrize("name", BACKENDS)
def test_noise_free_circle_converges(name, paper_circle, simulate_ranges):
    final = noise_free_final(name, paper_circle, simulate_ranges)
    assert final.error_to(PAPER_SOURCE) < NOISE_FREE_BOUND[name]


def test_ukf_weighted_predicted_range_is_what_stalls_it(paper_circle, simulate_ranges):
    """The textbook weighted sigma-point mean of the range, from the paper's 1 m prior, ends centimetres off."""
    ranges = simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, noise=0.0, n=N_NOISY)
    weighted = feed(make_backend("ukf", predicted_range="weighted"), ranges).error_to(PAPER_SOURCE)
    central = feed(make_backend("ukf"), ranges).error_to(PAPER_SOURCE)
    assert weighted > 0.03 > 0.01 > central


@pytest.fixture(scope="module")
def noisy_runs(paper_circle, simulate_ranges):
    """50 seeds x 300 ranges (sigma 0.1 m) from the paper's circle to its source."""
    return [simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, n=N_NOISY, seed=seed) for seed in range(N_SEEDS)]


@pytest.mark.parametrize("name", BACKENDS)
def test_noisy_mean_error_and_consistency(name, noisy_runs, record_property):
    finals = [feed_all(make_backend(name), run) for run in noisy_runs]
    errors = np.array([e.error_to(PAPER_SOURCE) for e in finals])
    average_nees = float(np.mean([nees(e, PAPER_SOURCE) for e in finals]))
    # Two-sided 95 % interval of the mean of N_SEEDS chi-square(2) draws: chi2(2 N_SEEDS) / N_SEEDS.
    low, high = chi2.ppf([0.025, 0.975], df=2 * N_SEEDS) / N_SEEDS
    print(f"\n{name}: mean final error {errors.mean():.4f} m (median {np.median(errors):.4f}, max {errors.max():.4f}) "
          f"over {N_SEEDS} seeds x {N_NOISY} ranges; average NEES {average_nees:.2f} "
          f"(95 % interval {low:.2f}..{high:.2f})")
    record_property("mean_final_error_m", float(errors.mean()))
    record_property("average_nees", average_nees)
    assert errors.mean() < NOISY_MEAN_BOUND[name]
    if name in CONSISTENT:
        assert low <= average_nees <= high


# -- several landmarks --------------------------------------------------------------------------------------

# Positions from which both filters converge from the (1, 1) prior with 90 ranges (the EKF and UKF lock onto
# wrong solutions for some sources ~2 m from it, e.g. (0.5, 2.8) and (2.5, 0.2): a filter limitation, not tested here).
LANDMARKS = {0: (2.0, 2.5), "beacon-b": (2.5, 1.5), 7: (-0.5, 0.5)}


@pytest.mark.parametrize("name", BACKENDS)
def test_several_landmarks_are_independent(name, paper_circle, simulate_ranges):
    per_landmark = {lm: simulate_ranges(paper_circle, pos, sigma=0.1, n=90, seed=i, landmark=lm)
                    for i, (lm, pos) in enumerate(LANDMARKS.items())}
    interleaved = [m for triple in zip(*per_landmark.values()) for m in triple]
    backend = make_backend(name)
    for m in interleaved:
        assert backend.update(m).landmark == m.landmark
    assert backend.landmarks() == list(LANDMARKS)
    for lm, measurements in per_landmark.items():
        alone = feed(make_backend(name), measurements)
        together = backend.estimate(lm)
        assert together.landmark == lm
        # isam2: within its summarize_error (2 mm), the bound of its fixed linearisation against the full solution
        atol = {"isam2": 2e-3, "batch": 1e-4}.get(name, 1e-9)
        np.testing.assert_allclose(together.position, alone.position, atol=atol)
        assert together.error_to(LANDMARKS[lm]) < 0.3


# -- bad input --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", FILTERS)
def test_time_going_backwards_is_rejected_and_state_unchanged(name, paper_circle, simulate_ranges):
    measurements = simulate_ranges(paper_circle, PAPER_SOURCE, n=40, seed=3)
    backend = make_backend(name)
    assert not backend.accepts_unsorted()
    feed(backend, measurements[:20])
    before = backend.estimate()
    late = measurements[19]
    for landmark in (0, "new-one"):
        stale = RangeMeasurement(late.time - 1.0, late.robot_pose, late.range, late.sigma, late.sensor_offset, landmark)
        message = (f"time went backwards: measurement at t={late.time - 1.0:.6f} s after t={late.time:.6f} s; "
                   f"the state is unchanged")
        with pytest.raises(MeasurementError) as info:
            backend.update(stale)
        assert str(info.value) == message
    after = backend.estimate()
    np.testing.assert_array_equal(after.position, before.position)
    np.testing.assert_array_equal(after.covariance, before.covariance)
    assert backend.landmarks() == [0]
    # ... and it carries on exactly as if the bad measurement had never arrived.
    final = feed(backend, measurements[20:])
    reference = feed(make_backend(name), measurements)
    np.testing.assert_allclose(final.position, reference.position, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", BACKENDS)
def test_measurement_exactly_at_the_estimate_is_safe(name, paper_circle, simulate_ranges):
    backend = make_backend(name)
    feed(backend, simulate_ranges(paper_circle, PAPER_SOURCE, n=30, seed=4))
    here = backend.estimate().position
    at_estimate = RangeMeasurement(1e4, (float(here[0]), float(here[1]), 0.0), 0.05, 0.1)
    assert np.array_equal(at_estimate.sensor_position, here)  # the sensor sits exactly on the estimate
    result = backend.update(at_estimate)
    assert np.all(np.isfinite(result.position))
    assert_valid_covariance(result.covariance)


@pytest.mark.parametrize("name", BACKENDS)
def test_every_measurement_from_one_point_keeps_covariance_large(name, simulate_ranges):
    still = through_waypoints(np.array([[0.0, 0.0], [1e-3, 0.0]]), speed=1e-5)  # 100 s within 1 mm
    final = feed(make_backend(name), simulate_ranges(still, PAPER_SOURCE, n=100, seed=5))
    assert np.all(np.isfinite(final.position))
    largest = np.linalg.eigvalsh(final.covariance)[-1]
    assert largest > 0.1, f"{name}: covariance collapsed to {largest:.4g} m² from a single point"


@pytest.mark.parametrize("name", BACKENDS)
def test_measurements_from_one_line_keep_the_ambiguous_direction_large(name, simulate_ranges):
    line = through_waypoints(np.array([[0.0, 1.0], [2.0, 1.0]]), speed=0.1)  # y = 1: through the (1, 1) prior mean
    # Mirror-ambiguous: the source (1, 3) and its mirror (1, -1) give the same ranges, and the prior favours
    # neither, so the variance across the line must stay at the prior's, whatever the estimator.
    mirror = feed(make_backend(name), simulate_ranges(line, (1.0, 3.0), n=100, seed=6, offset=(0.0, 0.0)))
    assert mirror.covariance[1, 1] > 0.5
    # Source on the line: its offset across the line changes the ranges only to second order, so 100 ranges
    # of sigma 0.1 m at ~2 m resolve it to ~0.2 m at best, never to centimetres.
    along = feed(make_backend(name), simulate_ranges(line, (3.5, 1.0), n=100, seed=6, offset=(0.0, 0.0)))
    assert np.linalg.eigvalsh(along.covariance)[-1] > 0.02
    if name in FILTERS:
        # Control: from a line y = 0 that the prior is off (so it picks the side), the filters' covariance does
        # shrink, so the bounds above discriminate. (The smoothers keep the prior until the geometry spans 2-D.)
        below = through_waypoints(np.array([[0.0, 0.0], [2.0, 0.0]]), speed=0.1)
        off = feed(make_backend(name), simulate_ranges(below, (1.0, 2.0), n=100, seed=6, offset=(0.0, 0.0)))
        assert np.linalg.eigvalsh(off.covariance)[-1] < 0.01


@pytest.mark.parametrize("name", BACKENDS)
def test_unknown_landmark_raises_naming_it(name, paper_circle, simulate_ranges):
    backend = make_backend(name)
    with pytest.raises(UnknownLandmarkError, match="unknown landmark 0"):
        backend.estimate()
    feed(backend, simulate_ranges(paper_circle, PAPER_SOURCE, n=10, seed=7))
    with pytest.raises(UnknownLandmarkError, match="unknown landmark 'speaker-2'"):
        backend.estimate("speaker-2")
    assert backend.landmarks() == [0]


# -- configuration (ekf, ukf) ---------------------------------------------------------------------------------

CONFIG_ERRORS = [
    ({"bogus": 1}, "unknown key 'bogus' for type '{t}'; allowed keys: .*initial_position"),
    ({"initial_position": "ab"}, "key 'initial_position' of type '{t}' must be a list of 2 numbers"),
    ({"initial_position": [1.0, 2.0, 3.0]}, "key 'initial_position' of type '{t}' must be a list of 2 numbers"),
    ({"initial_position": [1.0, float("nan")]}, "key 'initial_position' of type '{t}' must be a list of finite"),
    ({"initial_covariance": [1.0, 0.0, 0.0, 1.0]}, "key 'initial_covariance' of type '{t}' must be a 2x2 list"),
    ({"initial_covariance": [[1.0, 0.5], [0.0, 1.0]]}, "key 'initial_covariance' .* symmetric positive definite"),
    ({"initial_covariance": [[1.0, 2.0], [2.0, 1.0]]}, "key 'initial_covariance' .* symmetric positive definite"),
    ({"initial_covariance": [[1.0, 0.0], [0.0, float("inf")]]}, "key 'initial_covariance' .* finite"),
    ({"process_noise": -0.1}, "key 'process_noise' of type '{t}' must be >= 0, got -0.1"),
    ({"process_noise": "none"}, "key 'process_noise' of type '{t}' must be a number"),
    ({"gate": 1.0}, "key 'gate' of type '{t}' must be a probability strictly between 0 and 1, or null, got 1.0"),
    ({"gate": True}, "key 'gate' of type '{t}' must be a number"),
]
UKF_CONFIG_ERRORS = [
    ({"alpha": 0.0}, "key 'alpha' of type 'ukf' must be in \\(0, 1\\], got 0.0"),
    ({"alpha": 1.5}, "key 'alpha' of type 'ukf' must be in \\(0, 1\\], got 1.5"),
    ({"beta": -1.0}, "key 'beta' of type 'ukf' must be >= 0"),
    ({"kappa": -2.0}, "key 'kappa' of type 'ukf' must be > -2"),
]


@pytest.mark.parametrize(("name", "keys", "message"),
                         [(t, k, m.format(t=t)) for t in FILTERS for k, m in CONFIG_ERRORS]
                         + [("ukf", k, m) for k, m in UKF_CONFIG_ERRORS])
def test_config_errors_name_the_key(name, keys, message):
    with pytest.raises(ConfigError, match=message):
        build_backend({"type": name, **keys})


def test_config_error_says_where_in_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("type: ekf\ninitial_position: [1.0, 1.0]\nprocess_nosie: 0.1\n")
    with pytest.raises(ConfigError, match=f"{path}:3: unknown key 'process_nosie'"):
        build_backend(load_config(path))


@pytest.mark.parametrize("name", FILTERS)
def test_shipped_config_has_every_key_and_the_defaults(name):
    config = load_config(CONFIG_DIR / f"{name}.yaml")
    cls = type(build_backend({"type": name}))
    assert config["type"] == name
    assert set(config) - {"type"} == set(cls.params)  # every key is declared, so read; none is missing
    shipped, default = build_backend(config), build_backend({"type": name})
    for key in cls.params:
        if isinstance(getattr(default, key), str):
            assert getattr(shipped, key) == getattr(default, key)
            continue
        np.testing.assert_array_equal(np.asarray(getattr(shipped, key), dtype=float),
                                      np.asarray(getattr(default, key), dtype=float))
        assert getattr(shipped, key) is not None or key in ("gate", "height_difference")


# -- ekf specifics --------------------------------------------------------------------------------------------

def test_ekf_correction_matches_the_papers_equations():
    backend = build_backend({"type": "ekf", "initial_position": [1.5, 2.0],
                             "initial_covariance": [[0.5, 0.1], [0.1, 0.3]]})
    m = RangeMeasurement(0.0, (0.2, -0.3, 0.7), 2.9, 0.2, sensor_offset=(0.1, 0.05))
    s, P = np.array([1.5, 2.0]), np.array([[0.5, 0.1], [0.1, 0.3]])
    sensor = m.sensor_position  # eq. 2
    d = np.linalg.norm(s - sensor)  # eq. 8
    G = ((s - sensor) / d)[None, :]  # eq. 10
    S = G @ P @ G.T + m.sigma**2
    K = P @ G.T / S  # eq. 9
    s_new = s + (K * (m.range - d))[:, 0]  # eq. 7
    P_new = (np.eye(2) - K @ G) @ P
    est = backend.update(m)
    np.testing.assert_allclose(est.position, s_new, rtol=1e-12)
    np.testing.assert_allclose(est.covariance, P_new, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(backend.K, K[:, 0], rtol=1e-12)
    assert backend.y == pytest.approx(m.range - d, rel=1e-12)
    assert backend.S == pytest.approx(float(S[0, 0]), rel=1e-12)
    np.testing.assert_array_equal(backend.x, est.position)
    np.testing.assert_array_equal(backend.P, est.covariance)


def test_ekf_zero_jacobian_skips_the_correction_and_counts_it():
    backend = build_backend({"type": "ekf", "process_noise": 0.01})
    on_prior = RangeMeasurement(0.0, (1.0, 1.0, 0.0), 2.0, 0.1)  # the sensor is exactly at the prior mean (1, 1)
    first = backend.update(on_prior)
    np.testing.assert_array_equal(first.position, [1.0, 1.0])
    np.testing.assert_array_equal(first.covariance, np.eye(2))
    assert first.info["zero_jacobian"] == 1
    # The prediction still runs: 5 s of random walk at 0.01 m²/s adds 0.05 m² (eq. 6 plus process noise).
    later = backend.update(RangeMeasurement(5.0, (1.0, 1.0, 0.0), 2.0, 0.1))
    np.testing.assert_allclose(later.covariance, 1.05 * np.eye(2), rtol=1e-12)
    assert later.info["consistency"]["windows"] == 0  # a skipped correction has no innovation to test
    later.info.pop("consistency")
    assert later.info == {"measurements": 2, "gated": 0, "zero_jacobian": 2, "initialised": True}


# -- gate (ekf, ukf) ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", FILTERS)
def test_innovation_gate_rejects_gross_outliers(name, paper_circle, simulate_ranges):
    clean_errors, ungated_errors, gated_errors = [], [], []
    for seed in range(5):
        clean = simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, n=N_NOISY, seed=seed)
        rng = np.random.default_rng(100 + seed)
        bad = set(rng.choice(N_NOISY, N_NOISY // 10, replace=False).tolist())  # 10 %: +1 to +3 m
        dirty = [RangeMeasurement(m.time, m.robot_pose, m.range + rng.uniform(1.0, 3.0), m.sigma, m.sensor_offset)
                 if i in bad else m for i, m in enumerate(clean)]
        clean_errors.append(feed(make_backend(name), clean).error_to(PAPER_SOURCE))
        ungated_errors.append(feed(make_backend(name), dirty).error_to(PAPER_SOURCE))
        gated_backend = make_backend(name, gate=0.997)
        estimates = [gated_backend.update(m) for m in dirty]
        gated_errors.append(estimates[-1].error_to(PAPER_SOURCE))
        assert len(bad) <= estimates[-1].info["gated"] <= len(bad) + 10  # every outlier, few clean ones (p 0.003)
    print(f"\n{name}: mean final error clean {np.mean(clean_errors):.4f} m, 10 % outliers "
          f"{np.mean(ungated_errors):.4f} m, with gate 0.997 {np.mean(gated_errors):.4f} m")
    assert np.mean(gated_errors) < 1.5 * np.mean(clean_errors)
    assert np.mean(ungated_errors) > 2.0 * np.mean(gated_errors)
    # Causal: the estimate after k measurements does not depend on later ones.
    prefix = feed(make_backend(name, gate=0.997), dirty[:150])
    np.testing.assert_array_equal(prefix.position, estimates[149].position)


# -- ukf specifics -----------------------------------------------------------------------------------------------

def test_ukf_matches_ekf_when_the_prior_is_tight():
    # With a 1 mm prior the range is linear over the sigma points, so the UKF must reproduce eqs. 7-10.
    keys = {"initial_position": [2.01, 2.48], "initial_covariance": [[1e-6, 0.0], [0.0, 1e-6]]}
    m = RangeMeasurement(0.0, (0.3, 0.1, 0.4), 3.0, 0.001, sensor_offset=(0.1, 0.0))
    ekf = build_backend({"type": "ekf", **keys}).update(m)
    ukf_backend = build_backend({"type": "ukf", **keys})
    ukf = ukf_backend.update(m)
    # They differ only by the UKF's second-order term, ~ P / d = 3e-7 m here.
    np.testing.assert_allclose(ukf.position, ekf.position, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ukf.covariance, ekf.covariance, rtol=1e-4)
    assert ukf_backend.filter(0).x is not None and ukf_backend.S > 0.0


def test_ukf_repairs_a_covariance_that_is_not_positive_definite(paper_circle, simulate_ranges):
    backend = build_backend({"type": "ukf"})
    measurements = simulate_ranges(paper_circle, PAPER_SOURCE, n=20, seed=8)
    feed(backend, measurements[:10])
    backend.filter(0).P = np.array([[0.2, 0.3], [0.3, 0.2]])  # indefinite: Cholesky of the sigma points fails
    estimate = feed(backend, measurements[10:])
    assert estimate.info["repairs"] == 1
    assert_valid_covariance(estimate.covariance)
    assert np.all(np.isfinite(estimate.position))


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy, inside filterpy, on the inf
def test_ukf_rejects_a_non_finite_result_and_keeps_its_state():
    backend = build_backend({"type": "ukf"})
    backend.update(RangeMeasurement(0.0, (0.0, 0.0, 0.0), 3.0, 0.1))
    before = backend.estimate()
    backend.filter(0).P = np.array([[math.inf, 0.0], [0.0, 1.0]])
    with pytest.raises(MeasurementError, match="the state is unchanged"):
        backend.update(RangeMeasurement(1.0, (0.5, 0.0, 0.0), 3.0, 0.1))
    np.testing.assert_array_equal(backend.estimate().position, before.position)
    assert backend.estimate().info["measurements"] == 1



@pytest.mark.parametrize("name", FILTERS)
def test_process_noise_grows_the_covariance_with_elapsed_time(name):
    far = [RangeMeasurement(t, (-20.0, 1.0, 0.0), 21.0, 5.0) for t in (0.0, 10.0)]  # weak: P barely shrinks
    static = feed(make_backend(name), far).covariance
    drifting = feed(make_backend(name, process_noise=0.01), far).covariance
    # 10 s at 0.01 m²/s adds ~0.1 m² to each variance before the second (weak) correction.
    assert 0.08 < drifting[1, 1] - static[1, 1] < 0.1 + 1e-9


def test_ukf_default_beta_is_closer_to_the_exact_linear_mmse_step():
    # The docstring's justification of beta = 0 (it matters with the weighted predicted range; the central one
    # has no centre deviation for beta to weight): from the paper's prior N((1, 1), I), one exact range from
    # (0.1, 0) to the source (2, 2.5); the exact linear-MMSE step by Monte Carlo vs the UKF's with beta 0 and 2.
    sensor, z, r = np.array([0.1, 0.0]), math.hypot(1.9, 2.5), 0.01
    s = np.random.default_rng(0).standard_normal((200_000, 2)) + 1.0
    d = np.linalg.norm(s - sensor, axis=1)
    exact = 1.0 + ((s - s.mean(0)) * (d - d.mean())[:, None]).mean(0) / (d.var() + r) * (z - d.mean())
    m = RangeMeasurement(0.0, (0.0, 0.0, 0.0), z, math.sqrt(r), sensor_offset=(0.1, 0.0))
    step = {beta: build_backend({"type": "ukf", "beta": beta, "predicted_range": "weighted"}).update(m).position
            for beta in (0.0, 2.0)}
    assert np.linalg.norm(step[0.0] - exact) < 0.75 * np.linalg.norm(step[2.0] - exact)  # 0.25 m vs 0.44 m


# -- time order ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", SMOOTHERS)
def test_smoothers_with_known_poses_accept_unsorted_measurements(name, paper_circle, simulate_ranges):
    landmarks = {0: PAPER_SOURCE, "b": (-1.5, 2.0)}
    measurements = [m for i, (lm, src) in enumerate(landmarks.items())
                    for m in simulate_ranges(paper_circle, src, sigma=0.1, n=200, seed=10 + i, landmark=lm)]
    shuffled = [measurements[i] for i in np.random.default_rng(0).permutation(len(measurements))]
    assert any(b.time < a.time for a, b in zip(shuffled, shuffled[1:]))
    in_order = make_backend(name)
    feed(in_order, sorted(measurements, key=lambda m: m.time))
    unsorted = make_backend(name)
    assert unsorted.accepts_unsorted()
    for m in shuffled:
        unsorted.update(m)
    for lm, src in landmarks.items():
        a, b = in_order.estimate(lm), unsorted.estimate(lm)
        assert b.error_to(src) < 0.05
        # isam2: within its summarize_error (2 mm) of the full solution, either order
        np.testing.assert_allclose(b.position, a.position, atol=2e-3 if name == "isam2" else 1e-6)
        assert b.time == max(m.time for m in measurements if m.landmark == lm)  # the latest, not the last fed


@pytest.mark.parametrize("name", SMOOTHERS)
def test_smoothers_in_range_only_slam_refuse_time_going_backwards(name):
    slam = make_backend(name, poses="odometry")
    assert not slam.accepts_unsorted()
    slam.update(RangeMeasurement(2.0, (0.0, 0.0, 0.0), 3.0, 0.1))
    with pytest.raises(MeasurementError) as info:
        slam.update(RangeMeasurement(1.5, (0.0, 0.0, 0.0), 3.0, 0.1))
    assert str(info.value) == ("time went backwards: measurement at t=1.500000 s after t=2.000000 s; "
                               "the state is unchanged")


# -- initial_position: auto (ekf, ukf) ----------------------------------------------------------------------------

#: A source tens of metres from the paper's prior mean (1, 1), seen from a 20 m square driven at 1 m/s.
FAR_SOURCE = (35.0, -22.0)


def _far_square(simulate_ranges, sigma=0.5, seed=0, **keys):
    square = through_waypoints(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0], [0.0, 0.0]]),
                               speed=1.0, rate=2.0)
    return simulate_ranges(square, FAR_SOURCE, sigma=sigma, seed=seed, offset=(0.0, 0.0), **keys)


@pytest.mark.parametrize("name", FILTERS)
def test_auto_start_locates_a_far_landmark_the_papers_prior_does_not(name, simulate_ranges):
    measurements = _far_square(simulate_ranges)
    paper = feed(make_backend(name, consistency=None), measurements)
    assert paper.error_to(FAR_SOURCE) > 5.0  # linearised about (1, 1), 40 m away: a wrong basin
    backend = make_backend(name, initial_position="auto")
    first = backend.update(measurements[0])
    assert first.info == {"measurements": 1, "initialised": False, "status": "waiting for geometry"}
    np.testing.assert_allclose(first.position, measurements[0].sensor_position)  # the sensors' mean
    assert first.covariance[0, 0] == pytest.approx(measurements[0].range ** 2)  # r̄² I: the range's circle
    started = None
    for k, m in enumerate(measurements[1:], start=2):
        est = backend.update(m)
        if started is None and est.info["initialised"]:
            started = k
            assert est.info["measurements"] == k  # the held ranges were used, once
    assert started is not None and started < len(measurements) / 2
    final = backend.estimate()
    assert final.error_to(FAR_SOURCE) < 0.6  # measured 0.36 (sigma 0.5 m, 160 ranges)
    assert nees(final, FAR_SOURCE) < 9.21


def test_auto_start_holds_pseudoranges_until_the_ranges_determine_the_landmark(simulate_ranges):
    from mono_ssl import PSEUDORANGE

    ranges = _far_square(simulate_ranges)
    clocked = [RangeMeasurement(m.time + 0.25, m.robot_pose, m.range + 3.0, 0.01, m.sensor_offset, kind=PSEUDORANGE)
               for m in ranges[::4]]
    backend = make_backend("ekf", initial_position="auto")
    held = [c for c in clocked if c.time < ranges[79].time]
    for m in sorted(ranges[:80] + held, key=lambda m: m.time):  # round the first corner: 2-D geometry
        est = backend.update(m)
    assert est.info["initialised"]
    assert est.info["measurements_by_kind"] == {"range": 80, "pseudorange": len(held)}  # every one fused, once
    only_clocked = make_backend("ekf", initial_position="auto")
    est = feed(only_clocked, clocked[:30])
    assert est.info["initialised"] is False  # auto needs ranges


@pytest.mark.parametrize(("key", "value", "message"), [
    ("initial_position", "automatic", "key 'initial_position' of type 'ekf' must be a list of 2 numbers or 'auto', "
                                      "got 'automatic' (str)"),
    ("calibration", "offset", "key 'calibration' of type 'ekf' must be one of 'none', 'scale'; got 'offset'"),
    ("consistency", 1.0, "key 'consistency' of type 'ekf' must be a probability strictly between 0 and 1, or null, "
                         "got 1.0"),
    ("consistency_window", 1, "key 'consistency_window' of type 'ekf' must be >= 2, got 1"),
])
def test_new_filter_keys_are_checked(key, value, message):
    with pytest.raises(ConfigError) as info:
        build_backend({"type": "ekf", key: value})
    assert str(info.value) == f"<config>: {message}"


# -- calibration: scale (ekf, ukf) --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", FILTERS)
def test_filter_scale_calibration_removes_a_distance_proportional_bias(name, simulate_ranges):
    long = [RangeMeasurement(m.time, m.robot_pose, 1.07 * m.range, m.sigma, m.sensor_offset)
            for m in _far_square(simulate_ranges, sigma=0.3, seed=2)]
    plain = feed(make_backend(name, initial_position="auto"), long)
    scaled = feed(make_backend(name, initial_position="auto", calibration="scale"), long)
    assert plain.error_to(FAR_SOURCE) > 1.5  # 7 % of ~45 m pushes it outwards
    assert scaled.error_to(FAR_SOURCE) < 0.3
    assert scaled.info["range_calibration"]["scale"] == pytest.approx(1.07, abs=0.005)
    assert scaled.info["range_calibration"]["offset_m"] == 0.0


# -- consistency check --------------------------------------------------------------------------------------------

def _scaled_ranges(simulate_ranges, paper_circle, factor, seed=1):
    return [RangeMeasurement(m.time, m.robot_pose, factor * m.range, m.sigma, m.sensor_offset)
            for m in simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, n=600, seed=seed)]


@pytest.mark.parametrize("name", BACKENDS)
def test_consistency_check_flags_biased_ranges_and_inflates_the_covariance_to_the_error(name, paper_circle,
                                                                                       simulate_ranges):
    short = _scaled_ranges(simulate_ranges, paper_circle, 0.9)  # 10 % short: an error the model does not have
    off = feed(make_backend(name, consistency=None), short)
    on = feed(make_backend(name), short)
    np.testing.assert_array_equal(on.position, off.position)  # only the report changes
    assert "consistency" not in off.info
    assert nees(off, PAPER_SOURCE) > 1000.0  # measured 3500-4200: a 0.28 m error with millimetre sigmas
    check = on.info["consistency"]
    assert check["consistent"] is False and check["rejected"] >= 1 and check["inflation_m2"] > 0.01
    np.testing.assert_allclose(on.covariance - off.covariance, check["inflation_m2"] * np.eye(2), atol=1e-12)
    assert nees(on, PAPER_SOURCE) < 9.21  # measured 5.1-7.0


@pytest.mark.parametrize("name", ("ukf", "isam2", "batch"))
def test_consistency_check_rarely_flags_a_consistent_estimator(name, paper_circle, simulate_ranges):
    flagged = [not feed(make_backend(name), simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, n=300, seed=s)
                        ).info["consistency"]["consistent"] for s in range(20)]
    assert sum(flagged) <= 1  # six windows of p = 0.999 per run: 0.12 false alarms expected in 20 runs


def test_consistency_check_finds_the_ekfs_known_overconfidence(paper_circle, simulate_ranges):
    # From the paper's 1 m prior the EKF's linearisation errors make it overconfident on this lap (see CONSISTENT)
    runs = [feed(make_backend("ekf"), simulate_ranges(paper_circle, PAPER_SOURCE, sigma=0.1, n=300, seed=s))
            for s in range(20)]
    assert sum(not r.info["consistency"]["consistent"] for r in runs) >= 3  # measured 6 of 20


@pytest.mark.parametrize(("p", "dof"), [(0.99, 10), (0.999, 25), (0.999, 50), (0.999, 200), (0.9, 25)])
def test_chi2_quantile_approximation(p, dof):
    from backends.consistency import chi2_quantile

    assert chi2_quantile(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=2.5e-3 if dof <= 25 else 1e-3)
