"""The time-of-arrival front-end: arrival, unwrapping, tracking, averaging, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mono_ssl import MeasurementError, build_frontend
from mono_ssl.errors import ConfigError
from mono_ssl.pipeline import RangeStream, replay
from mono_ssl.types import PSEUDORANGE, SegmentContext

FS = 16000
P = 1600  # samples in one 0.1 s period
C = 343.0


def sweep(t: np.ndarray, cosine: bool = False) -> np.ndarray:
    """The periodic 0-8 kHz chirp at times ``t`` (s, any real numbers), evaluated analytically."""
    u = np.mod(t, 0.1)
    phase = 2.0 * np.pi * (0.5 * 8000.0 / 0.1 * u * u)
    return np.cos(phase) if cosine else np.sin(phase)


def received(seconds: float, delay_fn, paths=((0.0, 1.0),), clock_ppm: float = 0.0, phase: float = 0.0,
             snr_db: float | None = None, seed: int = 0, cosine: bool = False) -> np.ndarray:
    """What a microphone hears: the source's chirp (clock fast by ``clock_ppm``, started ``phase`` s into a
    period) over a direct path of delay ``delay_fn(t)`` s plus ``paths`` (extra delay s, amplitude)."""
    t = np.arange(int(round(seconds * FS))) / FS
    eps = clock_ppm * 1e-6
    direct = delay_fn(t)
    x = np.zeros_like(t)
    for extra, amp in paths:
        x += amp * sweep((1.0 + eps) * (t - direct - extra) + phase, cosine)
    if snr_db is not None:
        rng = np.random.default_rng(seed)
        x += rng.normal(0.0, math.sqrt(np.mean(x * x) / 10 ** (snr_db / 10)), len(x))
    return 0.05 * x


def run(audio: np.ndarray, **params) -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    """(times, pseudo-ranges, sigmas, front-end) of a whole recording through a RangeStream."""
    frontend = build_frontend({"type": "toa", **params})
    stream = RangeStream(frontend, fs=FS, window=0.2, hop=0.1)
    t = np.arange(0.0, len(audio) / FS + 0.1, 0.05)
    poses = np.zeros((len(t), 3))
    out = list(replay(stream, audio, t, poses))
    assert all(m.kind == PSEUDORANGE for m in out)
    return (np.array([m.time for m in out]), np.array([m.range for m in out]), np.array([m.sigma for m in out]),
            frontend)


def test_first_segment_reports_the_arrival_lag_modulo_the_period():
    delay = 0.00731  # s: 116.96 samples
    times, rho, _, _ = run(received(2.0, lambda t: np.full_like(t, delay)))
    assert rho[0] == pytest.approx(C * delay, abs=5e-4)
    assert np.ptp(rho) < 1e-3


def test_sine_and_cosine_sweeps_give_the_same_arrival():
    delay = 0.0042
    _, sine, _, _ = run(received(1.0, lambda t: np.full_like(t, delay)))
    _, cosine, _, _ = run(received(1.0, lambda t: np.full_like(t, delay), cosine=True))
    np.testing.assert_allclose(sine, cosine, atol=3e-4)


def test_the_source_phase_is_an_offset_and_the_lag_unwraps_across_the_period_boundary():
    # the arrival moves through the period boundary: 0.0995 s -> 0.1005 s of delay (modulo 0.1 s)
    phase = 0.0371
    speed = 0.5  # m/s away from the source
    times, rho, _, _ = run(received(4.0, lambda t: 0.0985 + phase + speed * t / C, phase=phase))
    truth = C * 0.0985 + speed * times
    # continuous: no jump of a period (34.3 m) anywhere, and it follows the motion
    assert np.max(np.abs(np.diff(rho))) < 0.1
    offset = (rho - truth)[8:]  # once the arrival's rate has settled
    assert np.ptp(offset) < 3e-3
    assert rho[-1] > C * 0.1  # went past one period without wrapping back


@pytest.mark.parametrize("speed", [0.04, 0.3])
def test_a_moving_microphone_is_ranged_at_the_segment_centre_whatever_the_source_phase(speed):
    # Receding at `speed` m/s: the arrival drifts within every period, and a period block cut anywhere but
    # at the sweep's start errs by up to speed * P / 2 (2 mm at 0.04 m/s, 15 mm at 0.3 m/s), by where the
    # sweep restarts in it: that is, by the source's phase. Cut at the sweep's start and corrected for the
    # range-Doppler coupling, the pseudo-range is the distance at the segment's centre for every phase.
    means = []
    for phase in np.arange(8) * 0.0125:
        times, rho, _, _ = run(received(4.0, lambda t: 0.006 + speed * t / C, phase=phase))
        truth = C * (0.006 - phase) + speed * times
        error = rho - truth
        error -= C * 0.1 * np.round(error / (C * 0.1))  # the lag is reported modulo the period at the start
        means.append(float(np.mean(error[20:])))
        assert np.ptp(error[20:]) < 5e-4  # after the rate has settled
    assert np.ptp(means) < 3e-4 and np.max(np.abs(means)) < 5e-4


@pytest.mark.parametrize("ppm", [-200.0, 200.0])
def test_a_drifting_source_clock_makes_a_linear_drift_of_minus_c_epsilon(ppm):
    times, rho, _, _ = run(received(6.0, lambda t: np.full_like(t, 0.005), clock_ppm=ppm))
    slope = np.polyfit(times, rho, 1)[0]
    assert slope == pytest.approx(-C * ppm * 1e-6, rel=0.02)


@pytest.mark.parametrize("lag", [12, 20])
def test_the_taper_keeps_a_nearby_reflections_sidelobes_off_the_direct_peak(lag):
    # A reflection `lag` samples (0.75 or 1.25 ms) after the direct path, 3 dB weaker: untapered, the
    # envelope's sidelobes fall off as 1 / k and the reflection's lays a slope across the direct peak that
    # moves it; a Hann taper's fall off as k^-3. The shift turns with the reflection's fractional delay.
    shifts = {0.0: [], 1.0: []}
    for frac in (0.0, 0.25, 0.5, 0.75):
        audio = received(1.0, lambda t: np.full_like(t, 0.006), paths=((0.0, 1.0), ((lag + frac) / FS, 0.7)))
        for taper in shifts:
            _, rho, _, _ = run(audio, refine_taper=taper)
            shifts[taper].append(float(np.median(rho)) - C * 0.006)
    untapered, hann = np.max(np.abs(shifts[0.0])), np.max(np.abs(shifts[1.0]))
    assert untapered > 6e-4  # more than half a millimetre
    assert hann < 0.1 * untapered


def test_the_refinement_taper_is_a_fraction():
    with pytest.raises(ConfigError, match=r"^<config>: key 'refine_taper' of type 'toa' must be in \[0, 1\], got 1.5$"):
        build_frontend({"type": "toa", "refine_taper": 1.5})


def test_the_first_arrival_is_taken_even_when_a_reflection_is_stronger():
    delay = 0.006
    paths = ((0.0, 0.5), (0.0025, 1.0), (0.011, 0.6))  # the direct path, then a stronger reflection 2.5 ms later
    _, rho, _, _ = run(received(1.0, lambda t: np.full_like(t, delay), paths=paths))
    assert np.median(rho) == pytest.approx(C * delay, abs=1e-3)


def taper_noise_factor(alpha: float) -> float:
    """How much a Tukey taper of fraction ``alpha`` over the 0-8 kHz band raises the delay's noise std over an
    untapered peak's: ``sqrt(Σ w² x² / (Σ w x²)²) / sqrt(1 / Σ x²)``, ``x`` the offset from the band's centre
    (1.53 for a Hann window)."""
    from frontends.toa import tukey_band

    f = np.fft.rfftfreq(P, 1 / FS)
    w, x2 = tukey_band(f, 0.0, 8000.0, alpha), (f - 4000.0) ** 2
    return float(np.sqrt(np.sum(w**2 * x2) / np.sum(w * x2) ** 2 * np.sum(x2)))


@pytest.mark.parametrize("taper", [0.0, 1.0])
@pytest.mark.parametrize("periods", [1, 4, 8])
def test_averaging_more_periods_lowers_the_noise_at_0_db(periods, taper):
    times, rho, sigma, _ = run(received(4.0, lambda t: np.full_like(t, 0.004), snr_db=-6.0, seed=3),
                               periods=periods, refine_taper=taper)
    error = rho - C * 0.004
    assert np.std(error) < {1: 3e-3, 4: 1.5e-3, 8: 1.2e-3}[periods] * taper_noise_factor(taper)
    # the stated sigma is of the right size: the errors are within 3 sigma
    assert np.mean(np.abs(error) < 3 * sigma) > 0.95


@pytest.mark.parametrize("speed", [0.04, -0.3, 1.0])
def test_a_moving_robot_is_tracked_without_smearing_the_average(speed):
    # m/s towards the source; the received sweep is time-compressed (Doppler), whose range coupling
    # (5 cm at 1 m/s) the front-end removes
    times, rho, _, frontend = run(received(5.0, lambda t: 0.008 - speed * t / C), periods=8)
    truth = C * 0.008 - speed * times
    assert frontend.acquisitions == 1 and len(times) >= 48
    assert np.max(np.abs(rho - truth)[3:]) < 3e-3 + 0.015 * abs(speed)
    _, uncorrected, _, _ = run(received(5.0, lambda t: 0.008 - speed * t / C), periods=8, doppler_correction=False)
    # uncorrected, an approaching microphone reads short by speed * f_c / k = speed * 0.05 s
    assert np.median((uncorrected - truth)[3:]) == pytest.approx(-speed * 0.05, abs=2e-3 + 0.015 * abs(speed))


def test_a_dropout_restarts_the_average_and_is_reacquired_on_the_same_unwrapped_track():
    speed = 0.2
    audio = received(8.0, lambda t: 0.0995 + speed * t / C)  # crosses the period boundary during the gap
    audio[int(3.0 * FS):int(4.6 * FS)] = 0.0  # 1.6 s of silence
    times, rho, _, frontend = run(audio)
    after = times > 5.0
    truth = C * 0.0995 + speed * times
    before = (times > 0.5) & (times < 3.0)
    assert np.all(np.abs((rho - truth)[after] - np.median((rho - truth)[before])) < 3e-3)
    assert frontend.acquisitions == 2
    assert not np.any((times > 3.1) & (times < 4.5))  # silence gave no measurement


def test_silence_clipping_and_bad_input():
    fe = build_frontend({"type": "toa"})
    ctx = SegmentContext(0.1)
    assert fe.estimate(np.zeros(3200), FS, ctx) is None
    clipped = np.clip(received(0.2, lambda t: np.full_like(t, 0.004)) * 100, -0.5, 0.5)
    assert fe.estimate(clipped, FS, SegmentContext(0.2)) is None
    noise = np.random.default_rng(0).normal(0, 0.1, 3200)
    assert fe.estimate(noise, FS, SegmentContext(0.3)) is None  # no chirp: no arrival
    with pytest.raises(MeasurementError, match="NaN or infinite"):
        fe.estimate(np.full(3200, np.nan), FS, SegmentContext(0.4))
    with pytest.raises(MeasurementError, match=r"needs the segment's time \(context.time"):
        fe.estimate(noise, FS, None)
    with pytest.raises(MeasurementError, match="segment times must increase"):
        fe.estimate(noise, FS, SegmentContext(0.3))


def test_config_errors():
    with pytest.raises(Exception, match="whole number"):
        build_frontend({"type": "toa", "period": 0.10003})
    with pytest.raises(Exception, match="f1 > f0"):
        build_frontend({"type": "toa", "f0": 4000.0, "f1": 2000.0})


@pytest.mark.parametrize(("calibrate_t60", "ppm", "snr_db", "periods"),
                         [(False, 200.0, 10.0, 4), (True, -200.0, 10.0, 4), (False, 60.0, 0.0, 8),
                          (True, -60.0, 0.0, 8)])
def test_on_the_project_simulator_in_both_rir_modes(calibrate_t60, ppm, snr_db, periods):
    # 20 s of the paper's room and circle (0.1 m/s), source at Location A 0.3 m below the microphone: the
    # pseudo-range is the 3-D distance plus an offset and a drift of -c * ppm
    from mono_ssl.sim import simulate_recording
    from mono_ssl.sim.recording import global_to_room
    from mono_ssl.trajectories import circle

    traj = circle(speed=0.1, laps=20 * 0.1 / (2 * np.pi))
    x, y = global_to_room((2.9, 2.0, 0.0), (2.0, 2.5))
    rec = simulate_recording((5.9, 6.9, 2.9), 0.6, (float(x), float(y), 1.2), traj, frame_origin=(2.9, 2.0, 0.0),
                             snr_db=snr_db, seed=11, source_clock_ppm=ppm, calibrate_t60=calibrate_t60)
    frontend = build_frontend({"type": "toa", "periods": periods})
    stream = RangeStream(frontend)
    out = list(replay(stream, rec.audio, traj.times, traj.poses))
    assert len(out) >= 0.95 * stream.stats.segments and frontend.acquisitions == 1
    t = np.array([m.time for m in out])
    excess = np.array([m.range for m in out]) - np.sqrt(rec.distance(t) ** 2 + 0.3**2)
    slope, offset = np.polyfit(t, excess, 1)
    assert slope == pytest.approx(-C * ppm * 1e-6, abs=C * 1e-6)  # within 1 ppm
    residual = excess - (slope * t + offset)
    assert np.std(residual) < 0.004 and np.max(np.abs(residual)) < 0.015
