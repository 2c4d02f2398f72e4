"""``toa``: the chirp's time of arrival as a pseudo-range, tracked from segment to segment.

The source repeats one chirp of period ``P`` (``period`` s, ``N = P fs`` samples). A segment ``x`` whose
first sample is at time ``t₁`` on the microphone's clock, folded modulo the period and circularly
correlated with one chirp period ``s``, gives the room's impulse response folded modulo the period
(the chirp's autocorrelation is nearly an impulse of width ``1 / (f1 - f0)``):

    C(f) = X_fold(f) · conj(S(f)) · exp(-2πi f s₀ / N),   s₀ = (t₁ fs) mod N,

where the last factor places lag 0 at the start of a period *of the microphone's clock*, so every
segment's correlation is on one time axis whatever its start. The correlation's analytic envelope
``|a(τ)|``, ``a = IFFT(2 C)`` over the positive frequencies, does not depend on the sweep's starting phase
(a sine and a cosine sweep give the same envelope).

**Acquisition** takes the earliest local maximum of the envelope that is ``threshold_db`` above the
envelope's median (the folded tail and the noise) within ``search_ms`` before the main peak: the direct
path is the first arrival, not always the strongest. **Tracking** then predicts the next arrival from
the last one and its rate of change (``v``, samples per second: the robot's radial speed and the
clock drift) and takes the envelope's maximum within ``track_window`` samples of the prediction;
one that falls below ``track_threshold_db`` or outside the window is a miss, and ``max_misses`` misses in a row,
or a pause in the segments longer than ``reacquire_after`` s, re-acquire. **Unwrapping**: the arrival lag
``λ ∈ [0, N)`` is continued across the period boundary by the multiple of ``N`` nearest the prediction,
so the tracked lag ``L`` is continuous; a fresh front-end reports its first segment's ``λ`` itself.

**Coherent averaging**: the correlation is averaged over the segments that together cover the last
``periods`` chirp periods (with 0.2 s segments of a 0.1 s chirp, ``periods: 4`` averages three
segments), each older one first shifted by ``v Δt`` (``Δt`` its age) so that a moving robot does not
smear the peak; a pause or a rejected segment restarts the average.

**Sub-sample refinement**: the envelope is evaluated on a 1/8-sample grid over ±1 sample around the
integer peak straight from the spectrum (``a(τ₀ + δ) = Σ_f 2 C(f) e^{2πi f (τ₀ + δ) / N}``) and a parabola
through the three grid points at its maximum gives ``τ̂``.

**Sigma**: the delay's standard deviation from the envelope's curvature and the correlation's noise,
``σ_τ = σ_n / (A w)``, with ``A`` the peak, ``w² = -|a|²'' / (2 |a|²)`` its curvature (1/samples²) and
``σ_n`` the noise sigma of the correlation's real part, ``median |Re a| / 0.6745`` (the reverberant tail
counts as noise, which makes it conservative), combined with ``sigma_floor``:
``σ = sqrt((c σ_τ / fs)² + sigma_floor²)`` m.

The result is :class:`~mono_ssl.types.RangeEstimate` ``(ρ = c L / fs, σ, kind="pseudorange")``: the
3-D source-microphone distance plus the source's unknown clock offset and drift, which the backends
estimate (:mod:`backends.clock`). ``None`` for silence, clipping, a segment shorter than one period, or
no detectable arrival; malformed audio raises
:class:`~mono_ssl.errors.MeasurementError` (:func:`frontends.audio.prepare_segment`).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from mono_ssl.config import Param, positive
from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.types import PSEUDORANGE, RangeEstimate, SegmentContext

from .audio import MODEL_FS, SegmentChecks, prepare_segment
from .base import RangeFrontend

#: Gain of the arrival-rate tracker: each new rate measurement moves the rate this fraction of the way.
RATE_GAIN = 0.3

#: Sub-sample refinement grid: this many points per sample over ±1 sample around the integer peak.
REFINE_STEPS = 8


def _at_least_one(x: Any) -> bool:
    return x >= 1


def chirp_period(fs: int, f0: float, f1: float, period: float) -> np.ndarray:
    """One period of the linear sweep ``f0 → f1`` Hz over ``period`` s at ``fs`` Hz (a sine sweep)."""
    n = int(round(period * fs))
    t = np.arange(n) / fs
    return np.sin(2.0 * np.pi * (f0 * t + 0.5 * (f1 - f0) / period * t * t))


class ToaFrontend(RangeFrontend):
    """Time-of-arrival pseudo-ranges from the periodic chirp; see the module docstring."""

    type_name = "toa"
    params = {
        "period": Param(0.1, "float", "chirp period, s (a whole number of samples at 16 kHz)", check=positive,
                        check_doc="> 0"),
        "f0": Param(0.0, "float", "chirp start frequency, Hz", check=lambda f: 0 <= f <= MODEL_FS / 2,
                    check_doc=f"in [0, {MODEL_FS // 2}]"),
        "f1": Param(8000.0, "float", "chirp end frequency, Hz", check=lambda f: 0 <= f <= MODEL_FS / 2,
                    check_doc=f"in [0, {MODEL_FS // 2}]"),
        "speed_of_sound": Param(343.0, "float", "m/s", check=positive, check_doc="> 0"),
        "periods": Param(4, "int", "coherent averaging span, chirp periods (the segment's own included)",
                         check=_at_least_one, check_doc=">= 1"),
        "threshold_db": Param(20.0, "float", "acquisition: an arrival must stand this far above the envelope's "
                              "median, dB", check=positive, check_doc="> 0"),
        "track_threshold_db": Param(10.0, "float", "tracking: the tracked arrival must stand this far above "
                                    "the envelope's median, dB", check=positive, check_doc="> 0"),
        "search_ms": Param(30.0, "float", "acquisition: how far before the main peak to look for the first "
                           "arrival, ms", check=lambda x: x >= 0, check_doc=">= 0"),
        "track_window": Param(1.0, "float", "tracking: half-width of the search around the predicted "
                              "arrival, samples", check=positive, check_doc="> 0"),
        "max_misses": Param(3, "int", "tracking: misses in a row before re-acquiring", check=_at_least_one,
                            check_doc=">= 1"),
        "reacquire_after": Param(1.0, "float", "re-acquire after a pause in the segments longer than this, s",
                                 check=positive, check_doc="> 0"),
        "sigma_floor": Param(0.002, "float", "added in quadrature to the stated sigma, m (model errors: "
                             "nearby reflections, the microphone's and loudspeaker's own responses)",
                             check=positive, check_doc="> 0"),
        "silence_level": Param(1e-5, "float", "peak amplitude below which a segment is silence",
                               check=positive, check_doc="> 0"),
        "clip_fraction": Param(0.05, "float", "fraction of samples at the peak above which a segment is "
                               "clipped", check=positive, check_doc="> 0"),
    }

    def __init__(self, period: float = 0.1, f0: float = 0.0, f1: float = 8000.0, speed_of_sound: float = 343.0,
                 periods: int = 4, threshold_db: float = 20.0, track_threshold_db: float = 10.0,
                 search_ms: float = 30.0, track_window: float = 1.0,
                 max_misses: int = 3, reacquire_after: float = 1.0, sigma_floor: float = 0.002,
                 silence_level: float = 1e-5, clip_fraction: float = 0.05) -> None:
        n = period * MODEL_FS
        if abs(n - round(n)) > 1e-6 or round(n) < 16:
            raise ConfigError(f"<config>: key 'period' of type 'toa' must be a whole number (>= 16) of samples "
                              f"at {MODEL_FS} Hz, got {period!r} s")
        if not f1 > f0:
            raise ConfigError(f"<config>: type 'toa' needs f1 > f0, got f0={f0!r} Hz, f1={f1!r} Hz")
        self.period = float(period)
        self.n = int(round(n))
        self.f0, self.f1 = float(f0), float(f1)
        self.speed_of_sound = float(speed_of_sound)
        self.periods = int(periods)
        self.threshold = 10.0 ** (float(threshold_db) / 20.0)
        self.track_threshold = 10.0 ** (float(track_threshold_db) / 20.0)
        self.search = int(round(float(search_ms) * 1e-3 * MODEL_FS))
        self.track_window = float(track_window)
        self.max_misses = int(max_misses)
        self.reacquire_after = float(reacquire_after)
        self.sigma_floor = float(sigma_floor)
        self.checks = SegmentChecks(silence_level=silence_level, clip_fraction=clip_fraction, min_samples=self.n)
        spectrum = np.fft.rfft(chirp_period(MODEL_FS, self.f0, self.f1, self.period))
        self._template = np.conj(spectrum)
        self._bins = np.arange(len(spectrum))
        self._analytic_weight = np.full(len(spectrum), 2.0)  # one-sided: 2 C(f), DC and Nyquist once
        self._analytic_weight[0] = 1.0
        if self.n % 2 == 0:
            self._analytic_weight[-1] = 1.0
        grid = np.arange(-REFINE_STEPS, REFINE_STEPS + 1) / REFINE_STEPS
        self._grid = grid
        self._refine = np.exp(2j * np.pi * np.outer(grid, self._bins) / self.n) / self.n
        self._roots = np.exp(-2j * np.pi * np.arange(self.n) / self.n)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the track and the averaging history (the next segment acquires afresh)."""
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self._lag: float | None = None  # tracked, unwrapped arrival lag (samples) at self._time
        self._time = -math.inf  # time of the tracked lag
        self._last_segment = -math.inf
        self._rate = 0.0  # samples per second
        self._misses = 0
        self.acquisitions = 0
        self.misses = 0

    @property
    def tracking(self) -> bool:
        """True while an arrival is tracked."""
        return self._lag is not None

    # ------------------------------------------------------------------ RangeFrontend
    def estimate(self, audio: np.ndarray, fs: int, context: SegmentContext | None = None) -> RangeEstimate | None:
        """The pseudo-range (m) of one segment whose centre is at ``context.time`` on the microphone's clock,
        or None when the segment has no usable signal or no detectable arrival."""
        if context is None:
            raise MeasurementError("the 'toa' front-end needs the segment's time (context.time; the pipeline "
                                   "sets it)")
        segment, _ = prepare_segment(audio, fs, None, self.checks)
        if segment is None:
            self._drop()
            return None
        t_centre = float(context.time)
        if not math.isfinite(t_centre):
            raise MeasurementError(f"context.time must be finite, got {context.time!r}")
        if t_centre <= self._last_segment:
            raise MeasurementError(f"segment times must increase: t={t_centre:.6f} s after "
                                   f"t={self._last_segment:.6f} s")
        if t_centre - self._last_segment > self.reacquire_after:
            self._lag = None
            self._history.clear()
        self._last_segment = t_centre
        spectrum = self._correlation(segment, t_centre - 0.5 * len(segment) / MODEL_FS)
        averaged = self._average(t_centre, spectrum, len(segment) / MODEL_FS)
        found = self._track(averaged, t_centre) if self._lag is not None else None
        if found is None:
            if self._lag is not None:
                self._misses += 1
                self.misses += 1
                if self._misses < self.max_misses:
                    return None
            found = self._acquire(averaged, t_centre)
            if found is None:
                self._drop(keep_track=False)
                return None
        lag, sigma_samples = found
        if self._lag is not None and self._misses == 0:
            rate = (lag - self._lag) / (t_centre - self._time)
            self._rate += RATE_GAIN * (rate - self._rate)
        self._lag, self._time, self._misses = lag, t_centre, 0
        scale = self.speed_of_sound / MODEL_FS
        sigma = math.hypot(scale * sigma_samples, self.sigma_floor)
        return RangeEstimate(scale * lag, sigma, kind=PSEUDORANGE)

    def describe(self) -> dict[str, Any]:
        return {"type": self.type_name, "period_s": self.period, "f0_hz": self.f0, "f1_hz": self.f1,
                "periods_averaged": self.periods, "acquisitions": self.acquisitions, "misses": self.misses}

    # ------------------------------------------------------------------ internals
    def _history_len(self) -> int:
        return len(self._history)

    def _drop(self, keep_track: bool = True) -> None:
        """A segment without a usable signal: the average restarts; the track survives unless told."""
        self._history.clear()
        if not keep_track:
            self._lag = None

    def _ramp(self, shift: float) -> np.ndarray:
        """``exp(-2πi f shift / N)`` on the rfft bins: a circular delay of ``shift`` samples."""
        whole = round(shift)
        if abs(shift - whole) < 1e-6:  # a whole number of samples: a lookup in the N-th roots of unity
            return self._roots[(self._bins * (int(whole) % self.n)) % self.n]
        step = np.full(len(self._bins), complex(math.cos(-2 * math.pi * shift / self.n),
                                                 math.sin(-2 * math.pi * shift / self.n)))
        step[0] = 1.0
        return np.cumprod(step)

    def _correlation(self, segment: np.ndarray, t_first: float) -> np.ndarray:
        """The segment's folded correlation spectrum with lag 0 at a period start of the microphone clock."""
        n = self.n
        whole = (len(segment) // n) * n
        folded = segment[:whole].reshape(-1, n).sum(axis=0, dtype=np.float64)
        if whole < len(segment):
            folded[:len(segment) - whole] += segment[whole:]
        return np.fft.rfft(folded) * self._template * self._ramp((t_first * MODEL_FS) % n)

    def _average(self, t_centre: float, spectrum: np.ndarray, window: float) -> np.ndarray:
        """The motion-compensated mean of the correlation spectra of the segments (``window`` s long) that
        cover the last ``periods`` periods."""
        span = max(self.periods * self.period - window, 0.0)
        history = self._history
        while history and t_centre - history[0][0] > span + 1e-6:
            history.popleft()
        total = spectrum.copy()
        for t_old, old in history:
            total += old * self._ramp(self._rate * (t_centre - t_old))  # the arrival moved since then
        history.append((t_centre, spectrum))
        return total / len(history)

    def _noise(self, spectrum: np.ndarray) -> float:
        """The correlation's noise standard deviation, from the median absolute value of its real part
        (a Gaussian's is 0.6745 sigma; every fourth lag suffices)."""
        real = np.fft.irfft(spectrum, n=self.n)
        return float(np.median(np.abs(real[::4]))) / 0.6745

    def _envelope(self, spectrum: np.ndarray) -> np.ndarray:
        full = np.zeros(self.n, dtype=complex)
        full[:len(spectrum)] = spectrum * self._analytic_weight
        return np.abs(np.fft.ifft(full))

    def _refined(self, spectrum: np.ndarray, tau0: int, noise: float) -> tuple[float, float, float] | None:
        """``(τ̂ in [0, N), peak amplitude, delay sigma in samples)`` near the integer lag ``tau0`` given the
        correlation's noise sigma; None without a maximum within ±1 sample."""
        weighted = spectrum * self._analytic_weight * self._ramp(-tau0)
        power = np.abs(self._refine @ weighted) ** 2
        i = int(np.argmax(power))
        if i == 0 or i == len(power) - 1:
            return None  # no maximum inside ±1 sample
        y0, y1, y2 = float(power[i - 1]), float(power[i]), float(power[i + 1])
        h = 1.0 / REFINE_STEPS
        denominator = y0 - 2.0 * y1 + y2
        if not denominator < 0.0:
            return None
        offset = 0.5 * (y0 - y2) / denominator  # in grid steps, within ±0.5
        peak_power = y1 - 0.25 * (y0 - y2) * offset
        w2 = -denominator / (h * h) / (2.0 * peak_power)  # -(|a|²)'' / (2 |a|²), 1/samples²
        sigma = noise / math.sqrt(peak_power * w2) if w2 > 0 and peak_power > 0 else math.inf
        tau = (tau0 + self._grid[i] + offset * h) % self.n
        return tau, math.sqrt(max(peak_power, 0.0)), sigma

    def _level(self, noise: float) -> float:
        """The tracking level of the envelope: ``track_threshold`` times its median for Gaussian noise of
        sigma ``noise`` in the real part (the median of a complex Gaussian's modulus is 1.177 sigma)."""
        return self.track_threshold * math.sqrt(2.0 * math.log(2.0)) * noise

    def _acquire(self, spectrum: np.ndarray, t_centre: float) -> tuple[float, float] | None:
        env = self._envelope(spectrum)
        floor = float(np.median(env))
        noise = floor / math.sqrt(2.0 * math.log(2.0))
        main = int(np.argmax(env))
        level = self.threshold * floor
        if not env[main] > level:
            return None
        n = self.n
        first = main
        # local maxima above the level within `search` samples before the main peak, earliest first
        for back in range(self.search, 0, -1):
            k = (main - back) % n
            value = env[k]
            if value > level and value >= env[(k - 1) % n] and value >= env[(k + 1) % n]:
                first = k
                break
        refined = self._refined(spectrum, first, noise)
        if refined is None:
            return None
        tau, _, sigma = refined
        self.acquisitions += 1
        lag = self._unwrap(tau, t_centre) if self._lag is not None else tau
        return lag, sigma

    def _track(self, spectrum: np.ndarray, t_centre: float) -> tuple[float, float] | None:
        assert self._lag is not None
        predicted = self._lag + self._rate * (t_centre - self._time)
        noise = self._noise(spectrum)
        refined = self._refined(spectrum, int(round(predicted)) % self.n, noise)
        if refined is None:
            return None
        tau, amplitude, sigma = refined
        lag = self._unwrap(tau, t_centre)
        if abs(lag - predicted) > self.track_window or not amplitude > self._level(noise):
            return None
        return lag, sigma

    def _unwrap(self, tau: float, t_centre: float) -> float:
        """``tau`` (in [0, N)) plus the multiple of N nearest the predicted lag."""
        assert self._lag is not None
        predicted = self._lag + self._rate * (t_centre - self._time)
        return tau + self.n * round((predicted - tau) / self.n)
