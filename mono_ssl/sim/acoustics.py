"""Room-acoustic measures of impulse responses: Schroeder T60 and the direct-to-reverberant ratio."""

from __future__ import annotations

import math

import numpy as np

from mono_ssl.errors import MeasurementError


def energy_decay_curve(rir: np.ndarray) -> np.ndarray:
    """Schroeder backward integral in dB re. the total energy, shape of ``rir`` (last axis is time)."""
    rir = np.asarray(rir, dtype=float)
    energy = np.cumsum((rir**2)[..., ::-1], axis=-1)[..., ::-1]
    total = energy[..., :1]
    if np.any(total <= 0):
        raise MeasurementError("energy_decay_curve needs an RIR with non-zero energy")
    return 10.0 * np.log10(np.maximum(energy / total, 1e-300))


def schroeder_t60(rir: np.ndarray, fs: int, fit_db: tuple[float, float] = (-5.0, -25.0)) -> float | np.ndarray:
    """T60 (s) from a least-squares line through the Schroeder curve between ``fit_db`` (T20 by default).

    ``rir`` (n,) or (P, n). The fit starts at the first sample below ``fit_db[0]`` and ends at the last
    above ``fit_db[1]``; an RIR whose curve never reaches ``fit_db[1]`` gives NaN.
    """
    edc = np.atleast_2d(energy_decay_curve(rir))
    hi, lo = fit_db
    out = np.full(len(edc), np.nan)
    t = np.arange(edc.shape[1]) / fs
    for i, curve in enumerate(edc):
        below_hi = np.nonzero(curve <= hi)[0]
        below_lo = np.nonzero(curve <= lo)[0]
        if len(below_hi) == 0 or len(below_lo) == 0:
            continue
        a, b = int(below_hi[0]), int(below_lo[0])
        if b - a < 2:
            continue
        slope = np.polyfit(t[a:b], curve[a:b], 1)[0]
        if slope < 0:
            out[i] = -60.0 / slope
    return float(out[0]) if np.ndim(rir) == 1 else out


def drr_db(rir: np.ndarray, fs: int, direct_delay: float | np.ndarray | None = None,
           half_window: float = 0.0025) -> float | np.ndarray:
    """Direct-to-reverberant ratio (dB): energy within ``half_window`` s of the direct peak over the rest.

    ``direct_delay`` in samples (per RIR), else the largest-magnitude sample.
    """
    flat = np.atleast_2d(np.asarray(rir, dtype=float))
    if direct_delay is None:
        peak = np.argmax(np.abs(flat), axis=1)
    else:
        peak = np.rint(np.broadcast_to(np.asarray(direct_delay, dtype=float), (len(flat),))).astype(np.intp)
    half = int(math.ceil(half_window * fs))
    n = np.arange(flat.shape[1])[None, :]
    near = np.abs(n - peak[:, None]) <= half
    e = flat**2
    direct = np.sum(np.where(near, e, 0.0), axis=1)
    rest = np.sum(np.where(near, 0.0, e), axis=1)
    out = 10.0 * np.log10(np.maximum(direct, 1e-300) / np.maximum(rest, 1e-300))
    return float(out[0]) if np.ndim(rir) == 1 else out
