"""FRAM-RIR and the chirp: physical soundness (T60, DRR, direct delay), determinism, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from mono_ssl.errors import ConfigError
from mono_ssl.sim import (
    SPEED_OF_SOUND,
    chirp,
    chirp_train,
    drr_db,
    early_part,
    fram_rirs,
    periodic_response,
    schroeder_t60,
    simulate_rir,
)
from mono_ssl.sim.fram import direct_delay_samples, first_reflection_distance, place_impulses

FS = 16000
SIM1_ROOM = (5.9, 6.9, 2.9)
SMALL, LARGE = np.array([5.4, 6.4, 2.5]), np.array([6.4, 7.4, 3.5])


def _rooms(n: int = 12, seed: int = 7):
    """``n`` (room, T60, source, mic): the range's corners and random rooms, T60 0.4-0.75 s."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        dims = (SMALL, LARGE)[i % 2] if i < 4 else rng.uniform(SMALL, LARGE)
        t60 = (0.4, 0.75)[(i // 2) % 2] if i < 4 else rng.uniform(0.4, 0.75)
        src = rng.uniform(0.5, dims - 0.5)
        mic = rng.uniform(0.5, dims - 0.5)
        out.append((dims, float(t60), src, mic))
    return out


def _t60_ratios(calibrate: bool) -> np.ndarray:
    ratios = []
    for i, (dims, t60, src, mic) in enumerate(_rooms()):
        h = simulate_rir(dims, t60, src, [mic], seed=100 + i, calibrate_t60=calibrate)[0]
        ratios.append(schroeder_t60(h, FS) / t60)
    return np.array(ratios)


def test_calibrated_t60_within_15_percent_of_target():
    ratios = _t60_ratios(calibrate=True)
    assert np.all(np.abs(ratios - 1.0) <= 0.15), ratios
    assert abs(ratios.mean() - 1.0) < 0.05, ratios.mean()


def test_faithful_t60_is_the_published_algorithms_2_2_to_2_5_times_nominal():
    # Measured here over 100 random rooms: 5th-95th percentile 2.19-2.55, mean 2.35.
    ratios = _t60_ratios(calibrate=False)
    print("faithful FRAM-RIR measured/nominal T60:", np.round(ratios, 2), "mean", round(float(ratios.mean()), 3))
    assert np.all((ratios > 2.0) & (ratios < 2.8)), ratios
    assert 2.2 <= ratios.mean() <= 2.5, ratios.mean()


@pytest.mark.parametrize("calibrate", [False, True])
def test_rir_length_faithful_cut_at_nominal_t60_calibrated_decays_60_db(calibrate):
    src, mic = np.array([1.0, 1.0, 1.5]), np.array([3.0, 4.0, 1.2])
    h = simulate_rir(SIM1_ROOM, 0.6, src, [mic], seed=0, calibrate_t60=calibrate)[0]
    d = int(round(direct_delay_samples(src, mic, FS)[0]))
    early, late = np.mean(h[d + 40:d + 840] ** 2), np.mean(h[-800:] ** 2)
    decay_db = 10 * np.log10(late / early)
    if calibrate:
        assert len(h) >= FS * (np.linalg.norm(mic - src) / SPEED_OF_SOUND + 0.6)
        assert decay_db < -50.0
    else:
        assert len(h) == int(np.ceil(FS * 0.6))
        assert decay_db > -35.0  # the published recipe stops long before 60 dB of decay


@pytest.mark.parametrize("calibrate", [False, True])
def test_drr_falls_with_distance(calibrate):
    rng = np.random.default_rng(3)
    dims = np.array(SIM1_ROOM)
    src = rng.uniform(0.3, dims - 0.3, (200, 3))
    mic = rng.uniform(0.3, dims - 0.3, (200, 3))
    h = fram_rirs(dims, 0.6, src, mic, seed=11, calibrate_t60=calibrate)
    drr = drr_db(h, FS, direct_delay_samples(src, mic, FS))
    rho = spearmanr(np.linalg.norm(src - mic, axis=1), drr)[0]
    # measured over three draws of 200 pairs: faithful -0.82..-0.85 (its reverberant energy grows with the
    # random image count), calibrated -0.83..-0.89 (-0.96..-0.98 with a 1 ms direct window)
    assert rho < -0.8, rho


def test_calibrated_reverberant_energy_is_the_diffuse_fields():
    # A room has 4 pi r^2 / V image sources per metre of distance, each of energy exp(-13.8 r / (c T60)) / r^2:
    # the energy arriving after distance r0 is (4 pi / V) (c T60 / 13.8) exp(-13.8 r0 / (c T60)).
    dims, t60 = np.array(SIM1_ROOM), 0.6
    rng = np.random.default_rng(1)
    src, mic = rng.uniform(0.5, dims - 0.5, (48, 3)), rng.uniform(0.5, dims - 0.5, (48, 3))
    h = fram_rirs(dims, t60, src, mic, seed=2, calibrate_t60=True)
    start = direct_delay_samples(src, mic, FS) + 0.05 * FS  # from 50 ms after the direct sound
    decay = 3 * np.log(10) * 2  # 60 dB in nepers of energy
    ratios = []
    for row, n0 in zip(h, start):
        r0 = n0 / FS * SPEED_OF_SOUND
        theory = 4 * np.pi / np.prod(dims) * SPEED_OF_SOUND * t60 / decay * np.exp(-decay * r0 / (SPEED_OF_SOUND * t60))
        ratios.append(np.sum(row[int(n0):] ** 2) / theory)
    assert abs(np.mean(ratios) - 1.0) < 0.15, np.mean(ratios)
    assert np.std(ratios) < 0.2


@pytest.mark.parametrize("calibrate", [False, True])
def test_direct_path_delay_is_distance_over_c(calibrate):
    rng = np.random.default_rng(5)
    dims = np.array(SIM1_ROOM)
    src = rng.uniform(0.3, dims - 0.3, (20, 3))
    mic = rng.uniform(0.3, dims - 0.3, (20, 3))
    h = fram_rirs(dims, 0.6, src, mic, seed=2, calibrate_t60=calibrate)
    expected = direct_delay_samples(src, mic, FS)
    for row, tau in zip(h, expected):
        # the direct impulse is the largest sample before any reflection can arrive (tau + 8 samples)
        window = row[:int(tau) + 8]
        assert abs(int(np.argmax(np.abs(window))) - tau) <= 1.0, tau
    if not calibrate:  # in the published recipe every image is weaker than the direct path
        hits = np.abs(np.argmax(np.abs(h), axis=1) - expected) <= 1.0
        assert hits.mean() >= 0.95


def test_multichannel_rir_shares_images_and_delays_per_microphone():
    src = [1.0, 2.0, 1.4]
    mics = np.array([[3.0, 3.0, 1.5], [3.1, 3.0, 1.5], [4.5, 5.0, 1.5]])
    h = simulate_rir(SIM1_ROOM, 0.5, src, mics, seed=4)
    assert h.shape == (3, int(np.ceil(FS * 0.5)))
    peaks = np.argmax(np.abs(h[:, :400]), axis=1)
    assert np.all(np.abs(peaks - direct_delay_samples(src, mics, FS)) <= 1.0)
    # 10 cm apart, the first two channels see the same reflections; the far one does not
    c01 = np.corrcoef(h[0, 2000:4000], h[1, 2000:4000])[0, 1]
    c02 = np.corrcoef(h[0, 2000:4000], h[2, 2000:4000])[0, 1]
    assert abs(c02) < c01


@pytest.mark.parametrize("calibrate", [False, True])
def test_same_seed_same_rir_other_seed_differs(calibrate):
    args = (SIM1_ROOM, 0.6, [1.0, 1.0, 1.0], [[2.0, 3.0, 1.5]])
    a = simulate_rir(*args, seed=9, calibrate_t60=calibrate)
    b = simulate_rir(*args, seed=9, calibrate_t60=calibrate)
    c = simulate_rir(*args, seed=10, calibrate_t60=calibrate)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_batched_rirs_are_independent_and_match_shapes():
    src = np.array([[1.0, 1.0, 1.0]] * 3)
    mic = np.array([[2.0, 3.0, 1.5]] * 3)
    h, early = fram_rirs(SIM1_ROOM, 0.6, src, mic, seed=1, return_early=True)
    assert h.shape == early.shape == (3, int(np.ceil(0.6 * FS)))
    assert not np.allclose(h[0, 500:], h[1, 500:])  # same geometry, different random images
    np.testing.assert_allclose(h[0, :int(direct_delay_samples(src[0], mic[0], FS)[0]) - 8], 0.0, atol=1e-12)


def test_early_part_keeps_minus_6_to_plus_50_ms_around_direct_peak():
    h = simulate_rir(SIM1_ROOM, 0.6, [1.0, 1.0, 1.0], [[4.0, 5.0, 1.5]], seed=3)[0]
    peak = int(np.argmax(np.abs(h)))
    e = early_part(h, FS)
    lo, hi = peak - int(0.006 * FS), peak + int(0.050 * FS)
    np.testing.assert_array_equal(e[lo:hi], h[lo:hi])
    assert not np.any(e[:lo]) and not np.any(e[hi:])


def test_place_impulses_accumulates_coincident_impulses_with_subsample_accuracy():
    one = place_impulses(np.array([[100.3]]), np.array([[1.0]]), 256)
    two = place_impulses(np.array([[100.3, 100.3]]), np.array([[1.0, 0.5]]), 256)
    np.testing.assert_allclose(two, 1.5 * one, atol=1e-12)
    # the phase slope below half the Nyquist frequency gives the fractional delay
    spectrum = np.fft.rfft(one[0])
    k = np.arange(1, 64)
    phase = np.unwrap(np.angle(spectrum[k]))
    delay = -np.polyfit(2 * np.pi * k / 256, phase, 1)[0]
    assert abs(delay - 100.3) < 0.01
    assert abs(np.sum(one) - 1.0) < 0.05  # unit DC gain


def test_first_reflection_is_the_nearest_wall_mirror():
    src, mic = np.array([[1.0, 3.0, 1.5]]), np.array([[3.0, 3.0, 1.5]])
    # mirrors: x=0 wall -> (-1, 3, 1.5), 4 m away; z: 2.9 - 1.5 = 1.4 above -> 2*1.4 = 2.8 up -> sqrt(4 + 7.84)
    assert first_reflection_distance(np.array(SIM1_ROOM), src, mic)[0] == pytest.approx(np.sqrt(4 + 2.8**2))


def test_chirp_sweeps_its_band_and_repeats():
    x = chirp()
    assert x.shape == (1600,) and np.max(np.abs(x)) <= 1.0
    zc = np.abs(np.diff(np.signbit(x).astype(int)))
    # zero crossings per sample = 2 f / fs: about 0 at the start, about 1 (8 kHz) at the end
    assert zc[:160].mean() < 0.12 and zc[-160:].mean() > 0.85
    low = chirp(f0=100.0, f1=1000.0, period=0.05)
    assert len(low) == 800 and np.abs(np.diff(np.signbit(low).astype(int)))[-80:].mean() < 0.15
    train = chirp_train(0.35, offset=10)
    np.testing.assert_array_equal(train[:1590], x[10:])
    np.testing.assert_array_equal(train[1590:3190], x)


def test_periodic_response_is_the_steady_state_of_linear_convolution():
    from scipy.signal import fftconvolve

    x = chirp()
    h = np.random.default_rng(0).normal(size=5000)
    y = periodic_response(h, x)
    full = fftconvolve(np.tile(x, 8), h)[: 8 * 1600]
    np.testing.assert_allclose(full[6400:8000], y, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"source": [6.0, 1.0, 1.0]}, "source=(6.0, 1.0, 1.0) is outside room"),
        ({"source": [1.0, 1.0, -0.1]}, "source=(1.0, 1.0, -0.1) is outside room"),
        ({"mics": [[1.0, 1.0, 1.0], [1.0, 7.0, 1.0]]}, "mics[1]=(1.0, 7.0, 1.0) is outside room"),
        ({"rt60": 0.0}, "rt60 must be > 0 s, got 0.0"),
        ({"rt60": -0.5}, "rt60 must be > 0 s, got -0.5"),
        ({"rt60": 0.05}, "rt60=0.05 s is shorter than room (5.9, 6.9, 2.9) allows"),
        ({"room_dim": (5.9, 0.0, 2.9)}, "room_dim must be positive and finite, got (5.9, 0.0, 2.9)"),
        ({"room_dim": (5.9, 6.9)}, "room_dim must be three lengths"),
        ({"fs": 0}, "fs must be a positive integer sampling rate in Hz, got 0"),
        ({"fs": -16000}, "got -16000"),
        ({"method": "raytrace"}, "method must be one of 'fram', 'ism'; got 'raytrace'"),
    ],
)
def test_bad_input_names_parameter_and_value(kwargs, message):
    args = {"room_dim": SIM1_ROOM, "rt60": 0.6, "source": [1.0, 1.0, 1.0], "mics": [[2.0, 2.0, 1.5]]}
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        simulate_rir(**args)
    assert message in str(info.value)


def test_chirp_bad_band_and_period():
    with pytest.raises(ConfigError, match=r"f1 must be between 0 and fs/2 = 8000 Hz, got 9000.0"):
        chirp(f1=9000.0)
    with pytest.raises(ConfigError, match=r"period must be > 0 s and a whole number of samples at fs=16000 Hz"):
        chirp(period=0.00003)


def test_ism_without_pyroomacoustics_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pyroomacoustics", None)  # makes the import fail
    with pytest.raises(ConfigError, match=r"method='ism' needs pyroomacoustics: pip install 'mono-ssl\[ism\]'"):
        simulate_rir(SIM1_ROOM, 0.6, [1.0, 1.0, 1.0], [[2.0, 2.0, 1.5]], method="ism")


def test_ism_direct_delay_and_t60():
    pytest.importorskip("pyroomacoustics")
    src, mic = np.array([1.0, 1.0, 1.5]), np.array([3.0, 4.0, 1.5])
    h = simulate_rir(SIM1_ROOM, 0.6, src, [mic], method="ism")[0]
    tau = direct_delay_samples(src, mic, FS)[0]
    assert abs(int(np.argmax(np.abs(h))) - tau) <= 1.0
    assert abs(np.max(np.abs(h)) * np.linalg.norm(mic - src) - 1.0) < 0.15  # amplitude 1 / distance
    assert 0.6 * 0.8 < schroeder_t60(h, FS) < 0.6 * 1.5
