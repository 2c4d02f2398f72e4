"""The source signal against independent definitions of the paper's chirp: 0 -> 8 kHz linearly in 0.1 s."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import hilbert

from mono_ssl.sim.datasets import load_dataset_spec
from mono_ssl.sim.signals import chirp, chirp_train

FS = 16000
PERIOD = 0.1
F0, F1 = 0.0, 8000.0
RATE = (F1 - F0) / PERIOD  # Hz/s


def instantaneous_frequency(x: np.ndarray, fs: int = FS) -> tuple[np.ndarray, np.ndarray]:
    """Times (s, between samples) and frequencies (Hz) from the phase derivative of the analytic signal of
    ``x``, one period of a periodic signal (the FFT-based Hilbert transform treats it as periodic)."""
    phase = np.unwrap(np.angle(hilbert(x)))
    return (np.arange(len(x) - 1) + 0.5) / fs, np.diff(phase) * fs / (2 * np.pi)


def test_the_default_chirp_is_one_0_1_s_period_at_16_khz_of_unit_amplitude():
    x = chirp()
    assert x.dtype == np.float64 and x.shape == (1600,)
    assert np.abs(x).max() == pytest.approx(1.0, abs=1e-3)
    assert np.sqrt(np.mean(x**2)) == pytest.approx(1 / np.sqrt(2), rel=0.01)


def test_instantaneous_frequency_sweeps_0_to_8_khz_linearly():
    t, f = instantaneous_frequency(chirp())
    inner = (t > 0.01) & (t < 0.09)  # away from the 8 kHz -> 0 jump where one period wraps to the next
    rate, start = np.polyfit(t[inner], f[inner], 1)
    assert rate == pytest.approx(RATE, rel=1e-3)
    assert abs(start - F0) < 5.0
    assert start + rate * PERIOD == pytest.approx(F1, abs=10.0)
    assert np.abs(f[inner] - (F0 + RATE * t[inner])).max() < 200.0  # a ripple from the wrap, not a drift


def test_the_samples_are_the_analytic_sweep():
    t = np.arange(int(PERIOD * FS)) / FS
    expected = np.sin(2 * np.pi * (F0 * t + RATE * t**2 / 2))
    np.testing.assert_allclose(chirp(), expected, rtol=0, atol=1e-9)
    # Another band and period follow the same definition.
    t = np.arange(800) / FS
    np.testing.assert_allclose(chirp(FS, 500.0, 4000.0, 0.05), np.sin(2 * np.pi * (500 * t + 70000 * t**2 / 2)),
                               rtol=0, atol=1e-9)


def test_the_train_repeats_the_period_from_the_offset():
    one = chirp()
    train = chirp_train(0.35, offset=123)
    assert train.shape == (5600,)
    np.testing.assert_array_equal(train, one[(123 + np.arange(5600)) % 1600])


@pytest.mark.parametrize("name", ["sim1", "sim2", "sim3", "sim4"])
def test_the_shipped_data_sets_use_the_papers_chirp(name):
    spec = load_dataset_spec(name)
    assert (spec.fs, spec.f0, spec.f1, spec.period) == (FS, F0, F1, PERIOD)
