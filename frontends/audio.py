"""Checks that turn one raw audio segment into what a neural front-end may run on, or say why not.

:func:`prepare_segment` returns a float32 mono segment at the model's rate (16 kHz), or ``None``
with a reason when the segment carries no usable signal:

* empty, or shorter than one STFT frame (512 samples at 16 kHz) -> ``None`` (a pipeline's short
  tail segment is "no measurement", not an error);
* silence: peak absolute amplitude below ``silence_level`` (all zeros included) -> ``None``;
* heavy clipping: more than ``clip_fraction`` of the samples sit on the peak (a flat top: within
  ``clip_tolerance`` of it, relative) -> ``None``.

Malformed input raises :class:`~mono_ssl.errors.MeasurementError` naming the problem: NaN or inf
samples, a non-numeric array, more than two dimensions, multichannel input without a ``channel``
(or with one out of range), a non-positive or non-integer sampling rate. A rate other than 16 kHz
is resampled with ``scipy.signal.resample_poly``. Two-dimensional input is ``(samples, channels)``,
the layout ``soundfile.read`` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from scipy.signal import resample_poly

from mono_ssl.errors import MeasurementError

MODEL_FS = 16000
#: One STFT frame of the networks (32 ms at 16 kHz).
MIN_SAMPLES = 512


@dataclass(frozen=True)
class SegmentChecks:
    """Thresholds of :func:`prepare_segment`. ``silence_level`` is an absolute amplitude (full scale 1.0
    for float audio; integer audio is scaled to that first); ``clip_fraction`` a fraction of samples."""

    silence_level: float = 1e-5
    clip_fraction: float = 0.05
    clip_tolerance: float = 1e-4
    min_samples: int = MIN_SAMPLES


def _as_float_array(audio: object) -> np.ndarray:
    if isinstance(audio, np.ndarray) and np.issubdtype(audio.dtype, np.integer):
        info = np.iinfo(audio.dtype)
        return audio.astype(np.float64) / max(abs(info.min), info.max)  # integer PCM -> full scale 1.0
    try:
        arr = np.asarray(audio, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeasurementError(f"audio must be an array of numbers, got {type(audio).__name__}") from None
    return arr


def check_fs(fs: object) -> int:
    """The sampling rate as a positive int (Hz); MeasurementError otherwise."""
    if isinstance(fs, bool) or not isinstance(fs, (int, float, np.integer, np.floating)):
        raise MeasurementError(f"fs must be a positive integer sampling rate in Hz, got {fs!r}")
    if not math.isfinite(float(fs)) or float(fs) <= 0 or float(fs) != int(fs):
        raise MeasurementError(f"fs must be a positive integer sampling rate in Hz, got {fs!r}")
    return int(fs)


def select_channel(arr: np.ndarray, channel: int | None) -> np.ndarray:
    """A 1-D signal from 1-D or (samples, channels) input; MeasurementError for other shapes."""
    if arr.ndim == 1:
        return arr
    if arr.ndim != 2:
        raise MeasurementError(f"audio must be 1-D or (samples, channels), got shape {arr.shape}")
    n, channels = arr.shape
    if channels > n and n > 0:
        raise MeasurementError(f"audio of shape {arr.shape} looks like (channels, samples); pass "
                               f"(samples, channels) as soundfile.read returns, e.g. audio.T")
    if channel is None:
        if channels == 1:
            return arr[:, 0]
        raise MeasurementError(f"multichannel audio with {channels} channels: set the front-end's 'channel' "
                               f"parameter to pick one (0..{channels - 1})")
    if not -channels <= channel < channels:
        raise MeasurementError(f"channel {channel} is out of range for audio with {channels} channels")
    return arr[:, channel]


def resample(signal: np.ndarray, fs: int, target_fs: int = MODEL_FS) -> np.ndarray:
    """``signal`` resampled from ``fs`` to ``target_fs`` Hz with a polyphase filter (scipy)."""
    if fs == target_fs:
        return signal
    ratio = Fraction(target_fs, fs)
    return resample_poly(signal, ratio.numerator, ratio.denominator)


def prepare_segment(audio: object, fs: object, channel: int | None = None,
                    checks: SegmentChecks | None = None) -> tuple[np.ndarray | None, str]:
    """``(float32 mono segment at 16 kHz, "")`` or ``(None, reason)``; MeasurementError for bad input."""
    checks = checks or SegmentChecks()
    rate = check_fs(fs)
    arr = _as_float_array(audio)
    original = select_channel(arr, channel)
    if original.size == 0:
        return None, "empty segment"
    # One pass finds the peak and any NaN or infinity (the maximum is then not finite): this runs on
    # every hop of the online loop.
    magnitude = np.abs(original)
    top = float(magnitude.max())
    if not math.isfinite(top):
        bad = int(np.count_nonzero(~np.isfinite(original)))
        raise MeasurementError(f"audio has {bad} NaN or infinite samples out of {original.size}")
    signal = resample(original, rate)
    if signal.size < checks.min_samples:
        return None, (f"segment of {signal.size} samples at {MODEL_FS} Hz is shorter than one STFT frame "
                      f"({checks.min_samples})")
    peak = top if signal is original else float(np.max(np.abs(signal)))
    if peak < checks.silence_level:
        return None, f"silence (peak {peak:.3g} < {checks.silence_level:g})"
    # Clipping before resampling shows as a flat top at the peak; count samples on it.
    on_peak = np.count_nonzero(magnitude >= (1.0 - checks.clip_tolerance) * top)
    fraction = on_peak / original.size
    if fraction > checks.clip_fraction:
        return None, f"clipped ({fraction:.1%} of samples at the peak > {checks.clip_fraction:.0%})"
    return signal.astype(np.float32), ""
