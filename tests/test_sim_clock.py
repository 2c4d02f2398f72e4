"""The loudspeaker's clock in the simulators: skew (ppm) and start phase act on the emitted chirp, and
the image-source recording simulator (an independent rendering path) agrees with the geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import sosfiltfilt, sosfreqz

from mono_ssl.errors import ConfigError
from mono_ssl.sim import SPEED_OF_SOUND, chirp, simulate_ism_recording, simulate_recording
from mono_ssl.sim.recording import MAX_CLOCK_PPM, crossfade, global_to_room, skewed_crossfade, source_phase_rng
from mono_ssl.trajectories import Trajectory, circle, through_waypoints

FS, P = 16000, 1600  # the chirp's period in samples
ROOM = (5.9, 6.9, 2.9)
SOURCE = (1.2, 1.5, 1.3)  # room coordinates
SIMULATORS = {"fram": simulate_recording, "ism": simulate_ism_recording}


def _ism_available() -> bool:
    try:
        import pyroomacoustics  # noqa: F401
    except ImportError:
        return False
    return True


needs_ism = pytest.mark.skipif(not _ism_available(), reason="needs pyroomacoustics (the ism extra)")


def _simulators():
    return [pytest.param("fram", id="fram"), pytest.param("ism", id="ism", marks=needs_ism)]


def _still(xy=(1.0, 1.5), seconds=3.0) -> Trajectory:
    """A robot standing at global ``xy`` for ``seconds`` (frame_origin (2, 2, 0): room xy + 2)."""
    return Trajectory([0.0, seconds], [[xy[0], xy[1], 0.0]] * 2)


def _direct_samples(rec, t) -> np.ndarray:
    """The 3-D microphone-source distance / c at time(s) ``t``, in samples."""
    xy = global_to_room(rec.frame_origin, np.atleast_2d(rec.mic_position(t)))
    mic = np.column_stack([xy, np.full(len(xy), rec.mic_height)])
    return np.linalg.norm(mic - np.array(rec.source_xyz), axis=1) / SPEED_OF_SOUND * FS


def _arrivals(audio: np.ndarray, near: np.ndarray | None = None, upsample: int = 32) -> np.ndarray:
    """The arrival's phase (samples, unwrapped) in each whole period of ``audio``: the peak of its
    circular cross-correlation with the chirp (band-limited interpolation and a parabola), the strongest
    one, or with ``near`` (samples, one per period) the strongest within 8 samples of it, which must be
    at least half the strongest (a real arrival: with reflections of the direct sound's strength a
    shoebox can add up images to a stronger peak)."""
    spectrum = np.conj(np.fft.rfft(chirp()))
    out = []
    for k in range(len(audio) // P):
        r = np.fft.irfft(np.fft.rfft(audio[k * P:(k + 1) * P].astype(float)) * spectrum, n=P * upsample)
        i = int(np.argmax(r))
        if near is not None:
            lags = (int(round(near[k] * upsample)) + np.arange(-8 * upsample, 8 * upsample + 1)) % len(r)
            i = int(lags[np.argmax(r[lags])])
            assert r[i] > 0.5 * r.max(), (k, r[i], r.max())
        a, b, c = r[i - 1], r[i], r[(i + 1) % len(r)]
        out.append(((i + 0.5 * (a - c) / (a - 2 * b + c)) / upsample) % P)
    return np.unwrap(np.array(out), period=P)


def _expected(rec, periods: np.ndarray, middle: bool = False) -> np.ndarray:
    """Where the direct sound of each period's chirp start falls, modulo the period, in the windows
    ``periods`` (samples): period k starts at (k P - φ) / (1 + ε) on the microphone clock, and the sound
    takes the 3-D distance / c at the window's start (``middle``: its middle) to arrive."""
    eps = rec.source_clock_ppm * 1e-6
    starts = (periods * P - rec.source_phase * FS) / (1.0 + eps)
    return starts + _direct_samples(rec, (periods + (0.5 if middle else 0.0)) * P / FS)


def _wrapped(x: np.ndarray) -> np.ndarray:
    return (x + P / 2) % P - P / 2


# --- zero skew, zero phase: today's audio --------------------------------------------------------------

def test_zero_skew_and_phase_is_the_plain_crossfade_bit_for_bit():
    traj = through_waypoints([[0.0, 0.0], [0.6, 0.0]], speed=0.5)
    rec = simulate_recording(ROOM, 0.6, (4.0, 4.5, 1.2), traj, seed=2, source_clock_ppm=0.0, source_phase=0.0)
    plain = crossfade(rec.info["responses"], len(rec.audio), FS * rec.update_interval).astype(np.float32)
    assert rec.audio.tobytes() == plain.tobytes()
    assert rec.source_clock_ppm == 0.0 and rec.source_phase == 0.0
    again = simulate_recording(ROOM, 0.6, (4.0, 4.5, 1.2), traj, seed=2, source_phase=0.0)  # default ppm: 0
    assert again.audio.tobytes() == rec.audio.tobytes()


def test_skewed_crossfade_is_the_band_limited_response_at_the_source_phase():
    # a stationary microphone: every update has the same response y; sample n must be y(n + shift0 + rate n)
    y = np.random.default_rng(0).normal(size=P)  # white: the hardest case for a fractional shift
    spectrum = np.fft.rfft(y)
    m = np.arange(P // 2 + 1)
    weight = np.where((m == 0) | (m == P // 2), 1.0, 2.0) * spectrum
    n = np.arange(4001)
    for shift0, rate in ((0.37, 0.0), (123.4, 1e-4), (5.0, -1e-3), (1599.9, 1e-3)):
        x = n + shift0 + rate * n
        exact = np.real(np.exp(2j * np.pi * np.outer(x, m) / P) @ weight) / P
        got = skewed_crossfade(np.tile(y, (7, 1)), len(n), 1600.0, shift0, rate)
        err = np.linalg.norm(got - exact) / np.linalg.norm(exact)
        assert err < (1e-10 if rate == 0 else 5e-4), (shift0, rate, err)


# --- skew and phase: sign and size ---------------------------------------------------------------------

@pytest.mark.parametrize("name", _simulators())
@pytest.mark.parametrize("ppm", [250.0, -400.0])
def test_fast_source_arrives_earlier_by_eps_period_each_period(name, ppm):
    rec = SIMULATORS[name](ROOM, 0.4, SOURCE, _still(), seed=3, source_clock_ppm=ppm, source_phase=0.0)
    assert rec.source_clock_ppm == ppm and rec.source_phase == 0.0
    periods = np.arange(2, len(rec.audio) // P)  # from 0.2 s: the steady state
    arrival = _arrivals(rec.audio)[2:]
    eps = ppm * 1e-6
    slope = np.polyfit(periods, arrival, 1)[0]
    assert slope == pytest.approx(-eps * P / (1 + eps), rel=2e-3)  # e.g. -0.4 samples (25 µs) per period
    # and where they are: within one period's drift (the window averages it) of the prediction
    resid = _wrapped(arrival - _expected(rec, periods))
    assert np.all(np.abs(resid) < abs(eps) * P + 0.03), resid
    assert np.ptp(resid) < 0.05


@pytest.mark.parametrize("name", _simulators())
def test_source_phase_advances_every_arrival_by_the_phase(name):
    # the source is φ into its period at the first sample, so its chirps start at k P - φ
    base = SIMULATORS[name](ROOM, 0.4, SOURCE, _still(seconds=1.0), seed=3, source_phase=0.0)
    for phase in (0.0123, 0.0987):
        rec = SIMULATORS[name](ROOM, 0.4, SOURCE, _still(seconds=1.0), seed=3, source_phase=phase)
        assert rec.source_phase == phase
        shift = _wrapped(_arrivals(rec.audio)[2:] - _arrivals(base.audio)[2:])
        np.testing.assert_allclose(shift, _wrapped(np.array(-phase * FS)), atol=0.02)
        # and at the 3-D distance / c after the chirp's start
        periods = np.arange(2, len(rec.audio) // P)
        np.testing.assert_allclose(_wrapped(_arrivals(rec.audio)[2:] - _expected(rec, periods)), 0.0, atol=0.03)


# --- the drawn phase --------------------------------------------------------------------------------------

def test_drawn_phase_is_reproducible_and_leaves_the_other_draws_alone():
    traj = through_waypoints([[0.0, 0.0], [0.3, 0.0]], speed=0.3)
    args = (ROOM, 0.6, (4.0, 4.5, 1.2), traj)
    drawn = simulate_recording(*args, seed=5, snr_db=10.0)
    again = simulate_recording(*args, seed=5, snr_db=10.0)
    other = simulate_recording(*args, seed=6, snr_db=10.0)
    assert 0.0 <= drawn.source_phase < 0.1 and drawn.source_phase == again.source_phase
    assert drawn.source_phase == pytest.approx(source_phase_rng(5).uniform(0.0, 0.1))
    np.testing.assert_array_equal(drawn.audio, again.audio)
    assert other.source_phase != drawn.source_phase
    # the images and the level are those of the same seed with any fixed phase ...
    fixed = simulate_recording(*args, seed=5, snr_db=10.0, source_phase=0.0)
    np.testing.assert_array_equal(drawn.info["responses"], fixed.info["responses"])
    assert drawn.source_level_dbfs == fixed.source_level_dbfs
    # ... and so is the noise (the same draw, scaled to the SNR)
    clean = simulate_recording(*args, seed=5, source_phase=drawn.source_phase)
    clean0 = simulate_recording(*args, seed=5, source_phase=0.0)
    noise = drawn.audio.astype(float) - clean.audio
    noise0 = fixed.audio.astype(float) - clean0.audio
    assert np.corrcoef(noise, noise0)[0, 1] > 0.999
    # a Generator seed: the phase comes from a spawned child, the Generator's own stream is untouched
    g1, g2 = np.random.default_rng(11), np.random.default_rng(11)
    a = simulate_recording(*args, seed=g1, source_phase=None)
    b = simulate_recording(*args, seed=g2, source_phase=0.0)
    assert a.source_level_dbfs == b.source_level_dbfs
    np.testing.assert_array_equal(a.info["responses"], b.info["responses"])
    assert g1.random() == g2.random()


@needs_ism
def test_ism_draws_the_same_level_and_phase_as_the_fram_simulator_for_a_seed():
    fram = simulate_recording(ROOM, 0.4, SOURCE, _still(seconds=0.5), seed=21, snr_db=20.0)
    ism = simulate_ism_recording(ROOM, 0.4, SOURCE, _still(seconds=0.5), seed=21, snr_db=20.0)
    again = simulate_ism_recording(ROOM, 0.4, SOURCE, _still(seconds=0.5), seed=21, snr_db=20.0)
    assert ism.source_phase == fram.source_phase and ism.source_level_dbfs == fram.source_level_dbfs
    np.testing.assert_array_equal(ism.audio, again.audio)
    rms = 10 * np.log10(np.mean(ism.audio.astype(float) ** 2))
    assert np.isfinite(rms) and ism.info["method"] == "ism"


# --- the image-source recording ------------------------------------------------------------------------

@needs_ism
def test_ism_direct_arrivals_are_the_3d_distances_over_c():
    for xy, height in (((1.0, 1.5), 1.5), ((-1.5, 3.0), 0.4), ((2.5, -0.5), 2.2)):
        rec = simulate_ism_recording(ROOM, 0.3, SOURCE, _still(xy, seconds=0.6), mic_height=height, seed=4,
                                     source_phase=0.031)
        periods = np.arange(2, len(rec.audio) // P)
        resid = _wrapped(_arrivals(rec.audio)[2:] - _expected(rec, periods))
        assert np.all(np.abs(resid) < 0.05), (xy, height, resid)  # 0.05 samples: 3 µs, 1 mm


@needs_ism
def test_ism_rir_is_pyroomacoustics_own_below_7_khz():
    import pyroomacoustics as pra

    from mono_ssl.sim.ism import GUARD, ImageSet, even_fast_len, ism_rir, rir_highpass

    dims, src, mic, t60 = np.array(ROOM), np.array([4.0, 4.5, 1.2]), np.array([2.0, 2.5, 1.5]), 0.3
    absorption, order = pra.inverse_sabine(t60, ROOM, c=SPEED_OF_SOUND)
    cutoff = np.linalg.norm(mic - src) + SPEED_OF_SOUND * t60
    images = ImageSet.from_room(pra, dims, FS, src, mic[None], absorption, order, cutoff)
    n = int(np.ceil(cutoff / SPEED_OF_SOUND * FS))
    nfft = even_fast_len(n + 2 * GUARD)
    ours = np.fft.irfft(images.synthesiser(nfft)(mic)[0], nfft)[GUARD:GUARD + n]
    theirs = ism_rir(dims, t60, src, mic[None], fs=FS)[0]  # pyroomacoustics' compute_rir, at full length
    # the recording applies pyroomacoustics' high-pass to the source; here to the RIR, as compute_rir does
    ours = sosfiltfilt(rir_highpass(pra, FS), np.r_[ours, np.zeros(len(theirs) - n)])
    a, b = np.fft.rfft(ours[:n]), np.fft.rfft(theirs[:n])
    band = np.fft.rfftfreq(n, 1 / FS) < 7000  # apart from the roll-offs at Nyquist
    assert np.linalg.norm(a[band] - b[band]) / np.linalg.norm(b[band]) < 0.005
    assert int(np.argmax(np.abs(ours))) == int(round(np.linalg.norm(mic - src) / SPEED_OF_SOUND * FS))


@needs_ism
def test_ism_still_microphone_is_the_steady_state_of_its_rir():
    # the time-varying convolution with a still microphone and a synchronous source is the RIR's
    # steady-state periodic response, once the source has played for an RIR's length
    import pyroomacoustics as pra

    from mono_ssl.sim import periodic_response
    from mono_ssl.sim.ism import GUARD, ImageSet, even_fast_len, rir_highpass

    rec = simulate_ism_recording(ROOM, 0.3, SOURCE, _still(seconds=0.8), seed=2, source_phase=0.0)
    mic, src = np.array([3.0, 3.5, 1.5]), np.array(SOURCE)
    absorption, order = pra.inverse_sabine(0.3, ROOM, c=SPEED_OF_SOUND)
    cutoff = np.linalg.norm(mic - src) + SPEED_OF_SOUND * 0.3
    images = ImageSet.from_room(pra, np.array(ROOM), FS, src, mic[None], absorption, order, cutoff)
    nfft = even_fast_len(rec.info["rir_samples"] + 20000)
    # the band-limited RIR, its kernel's tails before the direct sound wrapped to negative times
    rir = np.roll(np.fft.irfft(images.synthesiser(nfft)(mic)[0], nfft), -GUARD)
    gain = 10 ** (rec.source_level_dbfs / 20) * np.sqrt(2)
    highpass = np.abs(sosfreqz(rir_highpass(pra, FS), worN=2 * np.pi * np.arange(P // 2 + 1) / P)[1]) ** 2
    steady = periodic_response(rir, gain * chirp(), highpass)  # forwards and backwards: |H|²
    tail = rec.audio[4 * P:].astype(float)  # from 0.4 s: longer than the RIR
    expected = np.tile(steady, len(tail) // P + 1)[:len(tail)]
    assert np.max(np.abs(tail - expected)) < 1e-6 * np.max(np.abs(expected))


@needs_ism
def test_ism_moving_microphone_follows_the_path():
    traj = through_waypoints([[0.5, 1.5], [1.1, 1.5]], speed=0.3)  # 2 s away from the source, 1 cm per update
    rec = simulate_ism_recording(ROOM, 0.3, SOURCE, traj, seed=8, source_clock_ppm=50.0, source_phase=0.02)
    assert rec.update_interval == pytest.approx(0.01 / 0.3)
    periods = np.arange(len(rec.audio) // P)
    predicted = _expected(rec, periods, middle=True)
    arrival = _arrivals(rec.audio, near=predicted)
    resid = _wrapped(arrival - predicted)  # the arrival moves 1.4 samples a period
    assert np.ptp(_direct_samples(rec, periods * 0.1)) > 10  # the path lengthened by 10 cm
    assert np.all(np.abs(resid[2:]) < 50e-6 * P + 0.05), resid


@pytest.mark.slow
@pytest.mark.parametrize("name", _simulators())
def test_quarter_lap_arrivals_follow_the_geometry(name):
    traj = circle(laps=0.25)  # 39 s at 0.04 m/s, 1 m radius
    rec = SIMULATORS[name](ROOM, 0.6, (4.0, 4.5, 1.2), traj, mic_offset=(0.1, 0.0), seed=1,
                           source_clock_ppm=120.0)
    periods = np.arange(len(rec.audio) // P)
    predicted = _expected(rec, periods, middle=True)
    resid = _wrapped(_arrivals(rec.audio, near=predicted) - predicted)[2:]
    assert np.all(np.abs(resid) < 0.25), np.abs(resid).max()  # the arrival moves up to 0.19 samples a period


# --- bad arguments ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", _simulators())
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"source_clock_ppm": float("nan")}, "source_clock_ppm must be finite, got nan"),
        ({"source_clock_ppm": float("inf")}, "source_clock_ppm must be finite, got inf"),
        ({"source_clock_ppm": 1000.5}, "source_clock_ppm must be within ±1000 ppm, got 1000.5"),
        ({"source_clock_ppm": -2000}, "source_clock_ppm must be within ±1000 ppm, got -2000"),
        ({"source_clock_ppm": "fast"}, "source_clock_ppm must be a number, got 'fast'"),
        ({"source_phase": -0.01}, "source_phase must be in [0, period) = [0, 0.1) s, got -0.01"),
        ({"source_phase": 0.1}, "source_phase must be in [0, period) = [0, 0.1) s, got 0.1"),
        ({"source_phase": float("nan")}, "source_phase must be in [0, period) = [0, 0.1) s, got nan"),
        ({"source_phase": 0.06, "period": 0.05}, "source_phase must be in [0, period) = [0, 0.05) s, got 0.06"),
        ({"source_phase": "late"}, "source_phase must be a number of seconds or None, got 'late'"),
    ],
)
def test_bad_clock_arguments_are_config_errors(name, kwargs, message):
    with pytest.raises(ConfigError) as info:
        SIMULATORS[name](ROOM, 0.4, SOURCE, _still(seconds=0.3), seed=0, **kwargs)
    assert message in str(info.value)


def test_clock_limits_are_inclusive():
    for ppm in (MAX_CLOCK_PPM, -MAX_CLOCK_PPM):
        rec = simulate_recording(ROOM, 0.4, SOURCE, _still(seconds=0.3), seed=0, source_clock_ppm=ppm,
                                 source_phase=0.0999)
        assert rec.source_clock_ppm == ppm and np.all(np.isfinite(rec.audio))


@needs_ism
def test_ism_bad_arguments():
    with pytest.raises(ConfigError, match=r"max_order must be a non-negative integer or None, got -1"):
        simulate_ism_recording(ROOM, 0.4, SOURCE, _still(seconds=0.3), max_order=-1)
    with pytest.raises(ConfigError, match=r"update_interval must be in \(0, 0.1\] s, got 0.2"):
        simulate_ism_recording(ROOM, 0.4, SOURCE, _still(seconds=0.3), update_interval=0.2)


def test_ism_without_pyroomacoustics_is_a_clear_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pyroomacoustics", None)  # makes the import fail
    with pytest.raises(ConfigError, match=r"simulate_ism_recording needs pyroomacoustics: pip install"):
        simulate_ism_recording(ROOM, 0.4, SOURCE, _still(seconds=0.3))
