"""The source signal: a periodic linear chirp (the paper: 0-8,000 Hz, 0.1 s period, 16 kHz)."""

from __future__ import annotations

import math

import numpy as np

from mono_ssl.errors import ConfigError

from . import validate

#: The source level range (dBFS RMS) samples and recordings are drawn from.
LEVEL_DBFS = (-25.0, -20.0)


def period_samples(fs: int, period: float) -> int:
    """Samples in one chirp period; ConfigError unless ``period * fs`` is a positive whole number."""
    n = period * fs
    if not (math.isfinite(n) and n >= 2 and abs(n - round(n)) < 1e-6):
        raise ConfigError(f"period must be > 0 s and a whole number of samples at fs={fs} Hz, got {period!r}")
    return int(round(n))


def chirp(fs: int = 16000, f0: float = 0.0, f1: float = 8000.0, period: float = 0.1, phase: float = 0.0
          ) -> np.ndarray:
    """One period of a linear chirp sweeping ``f0`` -> ``f1`` Hz in ``period`` s, unit amplitude (float64):
    ``sin(2 pi (f0 t + (f1 - f0) t**2 / (2 period)) + phase)``; ``phase`` 0 is a sine sweep, ``pi / 2`` a
    cosine sweep."""
    fs = validate.sample_rate(fs)
    for name, f in (("f0", f0), ("f1", f1)):
        if not (math.isfinite(f) and 0.0 <= f <= fs / 2):
            raise ConfigError(f"{name} must be between 0 and fs/2 = {fs / 2:g} Hz, got {f!r}")
    n = period_samples(fs, period)
    t = np.arange(n) / fs
    theta = 2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) / period * t * t)
    return np.sin(theta + phase)


def chirp_train(duration: float, fs: int = 16000, f0: float = 0.0, f1: float = 8000.0, period: float = 0.1,
                offset: int = 0) -> np.ndarray:
    """The chirp repeated for ``duration`` s, starting ``offset`` samples into a period (float64)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be > 0 s, got {duration!r}")
    one = chirp(fs, f0, f1, period)
    n = int(round(duration * fs))
    return one[(offset + np.arange(n)) % len(one)]


def set_rms_dbfs(x: np.ndarray, level_dbfs: float) -> np.ndarray:
    """``x`` scaled to an RMS of ``level_dbfs`` dB re. full scale (1.0); all-zero input stays zero."""
    rms = float(np.sqrt(np.mean(np.square(x)))) if len(x) else 0.0
    if rms == 0.0:
        return x
    return x * (10.0 ** (level_dbfs / 20.0) / rms)


def periodic_response(rir: np.ndarray, one_period: np.ndarray, transfer: np.ndarray | None = None) -> np.ndarray:
    """Steady-state response to a periodic source: RIR(s) (..., n) folded modulo the period, circularly
    convolved with ``one_period`` (P,) -> (..., P). Exact for any RIR length. ``transfer`` (P//2 + 1,)
    is an extra filter's complex response on the ``rfft`` grid (e.g. the RIR high-pass)."""
    p = len(one_period)
    rir = np.asarray(rir, dtype=float)
    n = rir.shape[-1]
    pad = (-n) % p
    if pad:
        rir = np.concatenate([rir, np.zeros(rir.shape[:-1] + (pad,))], axis=-1)
    folded = rir.reshape(rir.shape[:-1] + (-1, p)).sum(axis=-2)
    spec = np.fft.rfft(folded, axis=-1) * np.fft.rfft(one_period)
    if transfer is not None:
        spec = spec * transfer
    return np.fft.irfft(spec, n=p, axis=-1)
