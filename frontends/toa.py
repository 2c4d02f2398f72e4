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
envelope's median (the folded tail and the noise) and at most ``peak_ratio_db`` below the main peak,
within ``search_ms`` before it (further back, out to ``far_search_ms``, only one within 6 dB of the main
peak and ``far_threshold_db`` over the median: the previous period's tail folds in before the direct
path, and a strong late reflection there is no arrival): the direct path is the first arrival, not
always the strongest. The candidates are read off the envelope of the correlation tapered by a Hann
window over the chirp's band, whose sidelobes (about −31 dB) do not pass for arrivals.

**Tracking** then predicts the next arrival from the last one and its rate of change (``v``, samples
per second: the robot's radial speed and the clock drift; at acquisition from the segment's first and
last periods, then smoothed from segment to segment) and takes the local maximum of the envelope
nearest the prediction within ``track_window`` samples; one that falls below ``track_threshold_db`` or
outside the window is a miss, and ``max_misses`` misses in a row, or a pause in the segments longer than
``reacquire_after`` s, re-acquire. **Unwrapping**: the arrival lag ``λ ∈ [0, N)`` is continued across the
period boundary by the multiple of ``N`` nearest the prediction, so the tracked lag ``L`` is continuous,
across re-acquisitions too; a fresh front-end (or one after
:meth:`reset`) reports its first segment's ``λ`` itself.

**Blocks cut at the sweep's start**: while tracking, each segment contributes the one whole period that
starts where the prediction puts the received sweep's start, not the periods from the segment's first
sample. A moving microphone's arrival drifts within a period (by ``v P`` samples), so a block cut
elsewhere is not periodic: its circular correlation joins the end of one sweep to the start of the next
at a delay that has moved, and the arrival it gives errs by up to ``v P / 2`` (2 mm of range at 0.04 m/s),
by an amount that depends on where in the block the sweep restarts, that is, on the source's phase. A
block from the sweep's start to its end is the time-scaled sweep whose arrival the coupling below
describes exactly, at every phase. Acquisition, which has no prediction, uses the segment's periods.

**Coherent averaging**: the correlation is averaged over the last ``periods`` chirp periods (while
tracking, one block from each of the last ``periods`` segments; at acquisition the segments' own
periods), each older one first shifted by ``v Δt`` (``Δt`` its age) so that a moving robot does not
smear the peak; a pause or a rejected segment restarts the average.

**Sub-sample refinement**: the envelope is evaluated straight from the spectrum
(``a(τ₀ + δ) = Σ_f 2 C(f) e^{2πi f (τ₀ + δ) / N} / N``) on a 1/4-sample grid over the search window, then on
a 1/16-sample grid around that maximum, and a parabola through the three points at the finer maximum
gives ``τ̂``. Refinement and tracking read the correlation weighted by a Tukey taper over the chirp's band
(``refine_taper``: the tapered fraction, 0 none, 1 a Hann window). Untapered, the envelope's sidelobes fall
off slowly (-13 dB first, about ``1 / (π k)`` at ``k`` lobes), and a reflection a few ms after the direct path
lays its sidelobe across the direct peak, which moves it by a fraction of a sample, by an amount that turns
slowly as the robot moves and so does not average out: millimetres of range. Tapered, the sidelobes fall
faster (a Hann window's as ``k⁻³``) for a main lobe 1.6 times as wide (a larger ``σ_τ``, which the sigma
below accounts for).

**Sigma**: the delay's standard deviation from the envelope's curvature and the correlation's noise,
``σ_τ = σ_n / (A w)``, with ``A`` the peak, ``w² = -|a|²'' / (2 |a|²)`` its curvature (1/samples²) and
``σ_n`` the noise sigma of the (tapered) correlation's real part, ``median |Re a| / 0.6745`` (the reverberant tail
counts as noise, which makes it conservative), combined with ``sigma_floor``:
``σ = sqrt((c σ_τ / fs)² + sigma_floor²)`` m. The floor stands for model errors that the backends cannot
see as such: nearby reflections and the transducers' responses bend the arrival by a millimetre or two,
slowly along the path, so those errors do not average out over consecutive segments the way independent
noise would; ``sigma_floor`` is their independent-equivalent (a few times their per-segment size), which keeps
a backend's final covariance honest over a lap of 1,570 pseudo-ranges.

**Range-Doppler coupling**: a microphone moving at radial speed ``v`` hears the sweep time-scaled by
``1 + v/c``: a frequency shift of about ``f_c v / c`` (``f_c = (f0 + f1) / 2``), which the matched filter of a
linear sweep (rate ``k = (f1 - f0) / P``) reads as a delay shift of ``(dτ/dt) f_c / k``: an approaching
microphone's higher frequencies come from later in the sweep, so the arrival looks early (5 cm at 1 m/s
for the 0-8 kHz, 0.1 s chirp). With ``doppler_correction`` the reported lag subtracts ``(dL/dt) f_c / k``,
from the tracked rate ``v`` (a clock drift scales the sweep the same way and is corrected alike).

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

from mono_ssl.config import Param, at_least_one, positive
from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.types import PSEUDORANGE, RangeEstimate, SegmentContext

from .audio import MODEL_FS, SegmentChecks, prepare_segment
from .base import RangeFrontend

#: Gain of the arrival-rate tracker: each new rate measurement moves the rate this fraction of the way. The
#: rate aligns the averaged blocks and enters the coupling correction, so its noise feeds back into the
#: arrival; at 0.15 that loop stays quiet at -6 dB with 8 periods averaged (a gain of 0.3 doubles the error there).
RATE_GAIN = 0.15

#: Acquisition: beyond ``search_ms`` (out to ``far_search_ms``) an earlier arrival must be within this
#: amplitude ratio of the main peak (6 dB).
FAR_PEAK_RATIO = 10.0 ** (6.0 / 20.0)

#: Acquisition: a first arrival is a local maximum at least this many samples before the main peak (any
#: local maximum of the tapered envelope is a separate arrival: its sidelobes sit below the peak ratio).
MAIN_LOBE = 1

#: Sub-sample refinement: a coarse grid of this many points per sample over the search window, then a
#: fine one of ``FINE_STEPS`` points each side within one coarse step of its maximum.
COARSE_STEPS = 4
FINE_STEPS = 4

#: Tracking and refinement: local maxima this much weaker than the strongest in the window are not
#: arrivals (the untapered envelope's first sidelobes are at -13 dB), dB; as a power ratio.
NEAR_PEAK_DB = 6.0
NEAR_PEAK_POWER = 10.0 ** (-NEAR_PEAK_DB / 10.0)

#: Acquisition: how far (samples) either side of the arrival each period's own peak is looked for to
#: measure the arrival's rate (a radial speed of 1.7 m/s at 0.1 s periods).
RATE_WINDOW = 8

#: Tracking: the correlation's noise floor (which moves slowly) is re-measured every this many segments.
NOISE_EVERY = 4

#: Tracked updates after an acquisition before older segments join the average (the arrival's rate,
#: which aligns them, is not known before).
RATE_SETTLE = 3


def tukey_band(freqs: np.ndarray, f0: float, f1: float, alpha: float) -> np.ndarray:
    """A Tukey window over ``f0..f1`` Hz at ``freqs``: 1 in the middle, raised-cosine edges over the fraction
    ``alpha`` of the band (half each side; 0: flat, 1: Hann), 0 outside the band."""
    x = (np.asarray(freqs, dtype=float) - f0) / (f1 - f0)
    w = np.where((x >= 0.0) & (x <= 1.0), 1.0, 0.0)
    if alpha > 0.0:
        edge = np.minimum(x, 1.0 - x)
        ramp = (edge >= 0.0) & (edge < alpha / 2)
        w[ramp] = 0.5 - 0.5 * np.cos(2.0 * np.pi * edge[ramp] / alpha)
    return w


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
                         check=at_least_one, check_doc=">= 1"),
        "threshold_db": Param(15.0, "float", "acquisition: an arrival must stand this far above the envelope's "
                              "median, dB", check=positive, check_doc="> 0"),
        "track_threshold_db": Param(10.0, "float", "tracking: the tracked arrival must stand this far above "
                                    "the envelope's median, dB", check=positive, check_doc="> 0"),
        "peak_ratio_db": Param(10.0, "float", "acquisition: a first arrival may be this much weaker than the "
                               "strongest, dB (a direct path weaker still is rare: it takes an obstacle)",
                               check=positive, check_doc="> 0"),
        "search_ms": Param(20.0, "float", "acquisition: how far before the main peak to look for the first "
                           "arrival, ms", check=lambda x: x >= 0, check_doc=">= 0"),
        "far_search_ms": Param(50.0, "float", "acquisition: further back, out to this many ms before the main "
                               "peak, only an arrival within 6 dB of it and far_threshold_db over the median "
                               "counts", check=lambda x: x >= 0, check_doc=">= 0"),
        "far_threshold_db": Param(20.0, "float", "acquisition: the level over the envelope's median of an "
                                  "arrival beyond search_ms, dB", check=positive, check_doc="> 0"),
        "track_window": Param(2.0, "float", "tracking: half-width of the search around the predicted "
                              "arrival, samples", check=positive, check_doc="> 0"),
        "max_misses": Param(3, "int", "tracking: misses in a row before re-acquiring", check=at_least_one,
                            check_doc=">= 1"),
        "reacquire_after": Param(1.0, "float", "re-acquire after a pause in the segments longer than this, s",
                                 check=positive, check_doc="> 0"),
        "refine_taper": Param(1.0, "float", "refinement and tracking: fraction of the chirp's band tapered by a "
                              "Tukey window (0: none, 1: Hann), which keeps nearby reflections' sidelobes off the "
                              "direct path's peak", check=lambda x: 0.0 <= x <= 1.0, check_doc="in [0, 1]"),
        "sigma_floor": Param(0.006, "float", "added in quadrature to the stated sigma, m: model errors (nearby "
                             "reflections, the loudspeaker's and microphone's responses) that vary slowly "
                             "along the path, as their independent-equivalent",
                             check=positive, check_doc="> 0"),
        "doppler_correction": Param(True, "bool", "remove the linear sweep's range-Doppler coupling (the peak of "
                                    "a time-compressed chirp moves by its Doppler shift over the sweep rate)"),
        "silence_level": Param(1e-5, "float", "peak amplitude below which a segment is silence",
                               check=positive, check_doc="> 0"),
        "clip_fraction": Param(0.05, "float", "fraction of samples at the peak above which a segment is "
                               "clipped", check=positive, check_doc="> 0"),
    }

    def __init__(self, *, period: float, f0: float, f1: float, speed_of_sound: float, periods: int,
                 threshold_db: float, track_threshold_db: float, peak_ratio_db: float, search_ms: float,
                 far_search_ms: float, far_threshold_db: float, track_window: float, max_misses: int,
                 reacquire_after: float, refine_taper: float, sigma_floor: float, doppler_correction: bool,
                 silence_level: float, clip_fraction: float) -> None:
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
        self.peak_ratio = 10.0 ** (float(peak_ratio_db) / 20.0)
        self.search = int(round(float(search_ms) * 1e-3 * MODEL_FS))
        self.far_search = int(round(float(far_search_ms) * 1e-3 * MODEL_FS))
        self.far_threshold = 10.0 ** (float(far_threshold_db) / 20.0)
        self.track_window = float(track_window)
        self.max_misses = int(max_misses)
        self.reacquire_after = float(reacquire_after)
        self.sigma_floor = float(sigma_floor)
        # range-Doppler coupling of a linear sweep: the peak moves by (dτ/dt) f_c / k seconds
        self._coupling = (0.5 * (self.f0 + self.f1) * self.period / (self.f1 - self.f0)) if doppler_correction else 0.0
        self.checks = SegmentChecks(silence_level=silence_level, clip_fraction=clip_fraction, min_samples=self.n)
        spectrum = np.fft.rfft(chirp_period(MODEL_FS, self.f0, self.f1, self.period))
        self._template = np.conj(spectrum)
        self._bins = np.arange(len(spectrum))
        self._analytic_weight = np.full(len(spectrum), 2.0)  # one-sided: 2 C(f), DC and Nyquist once
        self._analytic_weight[0] = 1.0
        if self.n % 2 == 0:
            self._analytic_weight[-1] = 1.0
        # A Hann taper over the chirp's band for acquisition: sidelobes of the correlation fall to ~-31 dB.
        freqs = np.arange(len(spectrum)) * MODEL_FS / self.n
        self._taper = tukey_band(freqs, self.f0, self.f1, 1.0)
        # The refinement's Tukey taper, and what it leaves of white noise's sigma in the correlation.
        self.refine_taper = float(refine_taper)
        self._refine_taper = tukey_band(freqs, self.f0, self.f1, self.refine_taper)
        self._refine_weight = self._analytic_weight * self._refine_taper
        self._refine_noise = float(np.sqrt(np.sum(self._refine_weight**2) / np.sum(self._analytic_weight**2)))
        half = math.ceil(self.track_window * COARSE_STEPS) + 1
        self._coarse_grid = np.arange(-half, half + 1) / COARSE_STEPS
        self._coarse = np.exp(2j * np.pi * np.outer(self._coarse_grid, self._bins) / self.n) / self.n
        self._fine_grid = np.arange(-FINE_STEPS, FINE_STEPS + 1) / (FINE_STEPS * COARSE_STEPS)
        self._fine = np.exp(2j * np.pi * np.outer(self._fine_grid, self._bins) / self.n) / self.n
        self._roots = np.exp(-2j * np.pi * np.arange(self.n) / self.n)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the track and the averaging history (the next segment acquires afresh)."""
        self._history: deque[tuple[float, np.ndarray]] = deque()
        self._lag: float | None = None  # last unwrapped arrival lag (samples) at self._time
        self._locked = False  # tracking (else the next segment acquires, unwrapped against self._lag)
        self._time = -math.inf  # time of the tracked lag
        self._last_segment = -math.inf
        self._rate = 0.0  # samples per second
        self._periods_seen: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 1)), np.zeros(1))
        self._settled = 0  # rate measurements since the last acquisition
        self._noise_value: float | None = None  # the correlation's noise sigma while tracking
        self._noise_age = 0
        self._misses = 0
        self.acquisitions = 0
        self.misses = 0

    @property
    def tracking(self) -> bool:
        """True while an arrival is tracked."""
        return self._locked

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
            self._locked = False
            self._history.clear()
        self._last_segment = t_centre
        t_first = t_centre - 0.5 * len(segment) / MODEL_FS
        aligned = self._aligned_block(segment, t_first, t_centre) if self._locked else None
        if aligned is not None:  # one period, cut where the predicted sweep starts
            spectrum = aligned
            averaged = self._average(t_centre, spectrum, self.period)
        else:
            spectrum = self._correlation(segment, t_first)
            averaged = self._average(t_centre, spectrum, len(segment) / MODEL_FS)
        found = self._track(averaged, t_centre) if self._locked else None
        if found is None:
            if self._locked:
                self._misses += 1
                self.misses += 1
                if self._misses < self.max_misses:
                    return None
            found = self._acquire(averaged, t_centre)
            if found is not None and len(segment) >= 2 * self.n and self._rate != 0.0:
                # Again on the segment's periods aligned with the rate just measured: at speed, the
                # unaligned periods' arrivals are apart and the earlier of them is not the first arrival.
                # Kept only if it lands where the two periods' arrivals spanned; else the rate was not
                # the arrival's (a reflection's peak in one period) and the first look stands, at rate 0.
                first_look, rate = found, self._rate
                self._history.clear()
                again = self._acquire(self._correlation(segment, t_centre - 0.5 * len(segment) / MODEL_FS),
                                      t_centre)
                spread = abs(rate) * (len(segment) / MODEL_FS) + 1.0
                if again is not None and abs(again[0] - first_look[0]) <= spread:
                    found = again
                else:
                    found, self._rate = first_look, 0.0
            if found is None:
                self._locked = False
                self._history.clear()
                return None
            self.acquisitions += 1
            self._noise_value = None
        lag, sigma_samples = found
        if self._locked and self._misses == 0:
            rate = (lag - self._lag) / (t_centre - self._time)
            self._rate += RATE_GAIN * (rate - self._rate)
            self._settled += 1
        else:
            self._settled = 0
        self._lag, self._time, self._misses, self._locked = lag, t_centre, 0, True
        scale = self.speed_of_sound / MODEL_FS
        sigma = math.hypot(scale * sigma_samples, self.sigma_floor)
        return RangeEstimate(scale * (lag - self._coupling * self._rate), sigma, kind=PSEUDORANGE)

    def describe(self) -> dict[str, Any]:
        return {"type": self.type_name, "period_s": self.period, "f0_hz": self.f0, "f1_hz": self.f1,
                "periods_averaged": self.periods, "acquisitions": self.acquisitions, "misses": self.misses}

    # ------------------------------------------------------------------ internals
    def _drop(self) -> None:
        """A segment without a usable signal: the average restarts; the track survives."""
        self._history.clear()

    def _ramp(self, shift: float) -> np.ndarray:
        """``exp(-2πi f shift / N)`` on the rfft bins: a circular delay of ``shift`` samples."""
        whole = round(shift)
        if abs(shift - whole) < 1e-6:  # a whole number of samples: a lookup in the N-th roots of unity
            return self._roots[(self._bins * (int(whole) % self.n)) % self.n]
        step = np.full(len(self._bins), complex(math.cos(-2 * math.pi * shift / self.n),
                                                 math.sin(-2 * math.pi * shift / self.n)))
        step[0] = 1.0
        return np.cumprod(step)

    def _ramps(self, shifts: np.ndarray) -> np.ndarray:
        """:meth:`_ramp` of each of ``shifts`` (samples), shape (len(shifts), bins), by one cumulative product."""
        angle = (-2.0 * np.pi / self.n) * np.asarray(shifts, dtype=float)
        steps = np.repeat((np.cos(angle) + 1j * np.sin(angle))[:, None], len(self._bins), axis=1)
        steps[:, 0] = 1.0
        return np.cumprod(steps, axis=1)

    def _correlation(self, segment: np.ndarray, t_first: float) -> np.ndarray:
        """The segment's correlation spectrum, lag 0 at a period start of the microphone clock: each whole
        period's, shifted by the tracked rate to the segment's centre (a moving robot does not smear two
        arrivals into one), plus the leftover samples folded onto the first period."""
        n = self.n
        periods = len(segment) // n
        whole = periods * n
        blocks = segment[:whole].reshape(periods, n).astype(np.float64)
        if whole < len(segment):
            blocks[0, :len(segment) - whole] += segment[whole:]
        spectra = np.fft.rfft(blocks, axis=1)
        # period i's arrival is rate * age_i samples before the segment centre's (age_i in s); each is
        # shifted onto the last period's, and the common shift joins the one to the clock's period start
        ages = 0.5 * len(segment) / MODEL_FS - (np.arange(periods) + 0.5) * self.period
        if periods > 1 and self._rate != 0.0:
            spectra[:-1] *= self._ramps(self._rate * (ages[:-1] - ages[-1]))
        ramp = self._template * self._ramp((t_first * MODEL_FS) % n + self._rate * ages[-1])
        self._periods_seen = (spectra, ramp)
        return spectra.sum(axis=0) * ramp

    def _aligned_block(self, segment: np.ndarray, t_first: float, t_centre: float) -> np.ndarray | None:
        """The correlation spectrum (lag 0 at a period start of the microphone clock, referred to the
        segment's centre by the tracked rate) of the one period of the segment that starts where the
        tracked arrival predicts the sweep to start; None when the segment holds no such whole period.

        A moving microphone's arrival drifts within a period block, so a block cut elsewhere is not
        periodic and its circular correlation errs by up to ``v P / 2`` of range, depending on where in
        the block the sweep restarts; cut at the sweep's start, the block is the time-scaled sweep whose
        arrival the range-Doppler coupling (module docstring) describes exactly."""
        n = self.n
        start = int(round((self._predicted(t_centre) - t_first * MODEL_FS) % n)) % n
        if start + n > len(segment):
            return None
        spectrum = np.fft.rfft(segment[start:start + n].astype(np.float64))
        age = t_centre - (t_first + (start + 0.5 * n) / MODEL_FS)
        return spectrum * self._template * self._ramp((t_first * MODEL_FS + start) % n + self._rate * age)

    def _average(self, t_centre: float, spectrum: np.ndarray, window: float) -> np.ndarray:
        """The motion-compensated mean of the correlation spectra of the segments (``window`` s long) that
        cover the last ``periods`` periods."""
        span = max(self.periods * self.period - window, 0.0)
        history = self._history
        while history and t_centre - history[0][0] > span + 1e-6:
            history.popleft()
        if self._settled < RATE_SETTLE:
            history.clear()
        total = spectrum.copy()
        if history:  # each older one shifted by how far the arrival moved since then
            ages = np.array([t_centre - t_old for t_old, _ in history])
            total += np.einsum("ij,ij->j", np.array([old for _, old in history]), self._ramps(self._rate * ages))
        history.append((t_centre, spectrum))
        return total / len(history)

    def _noise(self, spectrum: np.ndarray) -> float:
        """The correlation's noise standard deviation, from the median absolute value of its real part
        (a Gaussian's is 0.6745 sigma; every fourth lag suffices)."""
        real = np.fft.irfft(spectrum * self._refine_taper, n=self.n)
        return float(np.median(np.abs(real[::4]))) / 0.6745

    def _envelope(self, spectrum: np.ndarray) -> np.ndarray:
        full = np.zeros(self.n, dtype=complex)
        full[:len(spectrum)] = spectrum * self._analytic_weight
        return np.abs(np.fft.ifft(full))

    def _refined(self, spectrum: np.ndarray, tau0: float, noise: float, fine_first: bool = False
                 ) -> tuple[float, float, float] | None:
        """``(τ̂ in [0, N), peak amplitude, delay sigma in samples)``: of the envelope's local maxima within
        ``track_window`` samples of ``tau0`` and within ``NEAR_PEAK_DB`` of the strongest of them, the one
        nearest ``tau0``, given the (tapered) correlation's noise sigma; None without one. The envelope is the
        tapered one (``refine_taper``)."""
        weighted = spectrum * self._refine_weight
        if fine_first:  # a prediction good to a quarter sample: the fine grid alone, if it holds the maximum
            centre = float(round(tau0 * FINE_STEPS * COARSE_STEPS) / (FINE_STEPS * COARSE_STEPS))
            power = np.abs(np.einsum("ij,j->i", self._fine, weighted * self._ramp(-centre))) ** 2
            j = int(np.argmax(power))
            if 0 < j < len(power) - 1:
                return self._parabola(power, j, centre, noise)
        centre = float(round(tau0 * COARSE_STEPS) / COARSE_STEPS)
        coarse = np.abs(np.einsum("ij,j->i", self._coarse, weighted * self._ramp(-centre))) ** 2
        inner = coarse[1:-1]
        peaks = np.flatnonzero((inner >= coarse[:-2]) & (inner > coarse[2:])) + 1
        if len(peaks) == 0:
            return None  # no maximum inside the window
        # the maximum nearest tau0 among those within NEAR_PEAK_DB of the strongest (not a sidelobe)
        peaks = peaks[coarse[peaks] >= coarse[peaks].max() * NEAR_PEAK_POWER]
        i = int(peaks[np.argmin(np.abs(self._coarse_grid[peaks]))])
        centre += self._coarse_grid[i]
        power = np.abs(np.einsum("ij,j->i", self._fine, weighted * self._ramp(-centre))) ** 2
        j = int(np.argmax(power))
        if j == 0 or j == len(power) - 1:
            return None
        return self._parabola(power, j, centre, noise)

    def _parabola(self, power: np.ndarray, j: int, centre: float, noise: float
                  ) -> tuple[float, float, float] | None:
        """The parabola through the fine grid's maximum ``j`` and its neighbours: (τ̂, amplitude, sigma)."""
        y0, y1, y2 = float(power[j - 1]), float(power[j]), float(power[j + 1])
        h = self._fine_grid[1] - self._fine_grid[0]
        denominator = y0 - 2.0 * y1 + y2
        if not denominator < 0.0:
            return None
        offset = 0.5 * (y0 - y2) / denominator  # in grid steps, within ±0.5
        peak_power = y1 - 0.25 * (y0 - y2) * offset
        w2 = -denominator / (h * h) / (2.0 * peak_power)  # -(|a|²)'' / (2 |a|²), 1/samples²
        sigma = noise / math.sqrt(peak_power * w2) if w2 > 0 and peak_power > 0 else math.inf
        tau = (centre + self._fine_grid[j] + offset * h) % self.n
        return tau, math.sqrt(max(peak_power, 0.0)), sigma

    def _level(self, noise: float) -> float:
        """The tracking level of the envelope: ``track_threshold`` times its median for Gaussian noise of
        sigma ``noise`` in the real part (the median of a complex Gaussian's modulus is 1.177 sigma)."""
        return self.track_threshold * math.sqrt(2.0 * math.log(2.0)) * noise

    def _acquire(self, spectrum: np.ndarray, t_centre: float) -> tuple[float, float] | None:
        env = self._envelope(spectrum)
        floor = float(np.median(env))
        noise = floor / math.sqrt(2.0 * math.log(2.0)) * self._refine_noise  # in the tapered correlation
        main = int(np.argmax(env))
        if not env[main] > self.threshold * floor:
            return None
        # Candidates on the tapered envelope, whose sidelobes sit below the peak ratio: an arrival must
        # stand above the floor and within `peak_ratio` of the main peak.
        env = self._envelope(spectrum * self._taper)
        main = int(np.argmax(env))
        level = max(self.threshold * float(np.median(env)), env[main] / self.peak_ratio)
        n = self.n
        first = main
        # local maxima before the main peak, earliest first: within `search` samples above the level, and
        # out to `far_search` samples only if nearly as strong as the main peak (the tail of the previous
        # period folds in before the direct path, and a strong late reflection there is no arrival)
        far_level = max(env[main] / FAR_PEAK_RATIO, self.far_threshold * float(np.median(env)))
        for back in range(max(self.search, self.far_search), MAIN_LOBE, -1):
            k = (main - back) % n
            value = env[k]
            if (value > (level if back <= self.search else far_level) and value >= env[(k - 1) % n]
                    and value >= env[(k + 1) % n]):
                first = k
                break
        refined = self._refined(spectrum, first, noise)
        if refined is None and first != main:  # a weak first arrival whose maximum the taper moved: look again
            refined = self._refined(spectrum, (first + 1) % n, noise) or self._refined(spectrum, (first - 1) % n, noise)
        if refined is None:
            return None
        tau, _, sigma = refined
        lag = self._unwrap(tau, self._predicted(t_centre)) if self._lag is not None else tau
        self._rate = self._acquisition_rate(tau, noise)
        return lag, sigma

    def _acquisition_rate(self, tau: float, noise: float) -> float:
        """The arrival's rate (samples/s) from the segment's first and last whole periods, each refined near
        ``tau``: the rate they were aligned with plus what is left between them (that rate alone for a
        one-period segment or where either has no peak there)."""
        spectra, ramp = self._periods_seen
        if len(spectra) < 2:
            return self._rate
        near = (int(round(tau)) + np.arange(-RATE_WINDOW, RATE_WINDOW + 1)) % self.n
        found = []
        for spectrum in (spectra[0] * ramp, spectra[-1] * ramp):
            env = self._envelope(spectrum * self._taper)
            found.append(self._refined(spectrum, float(near[int(np.argmax(env[near]))]), noise))
        first, last = found
        if first is None or last is None:
            return self._rate
        step = (last[0] - first[0] + 0.5 * self.n) % self.n - 0.5 * self.n
        return self._rate + step / ((len(spectra) - 1) * self.period)

    def _track(self, spectrum: np.ndarray, t_centre: float) -> tuple[float, float] | None:
        predicted = self._predicted(t_centre)
        if self._noise_age % NOISE_EVERY == 0 or self._noise_value is None:
            self._noise_value = self._noise(spectrum)
        self._noise_age += 1
        noise = self._noise_value
        refined = self._refined(spectrum, predicted % self.n, noise, fine_first=True)
        if refined is None:
            return None
        tau, amplitude, sigma = refined
        lag = self._unwrap(tau, predicted)
        if abs(lag - predicted) > self.track_window or not amplitude > self._level(noise):
            return None
        return lag, sigma

    def _predicted(self, t_centre: float) -> float:
        """The tracked lag (samples) extrapolated to ``t_centre`` at the tracked rate."""
        assert self._lag is not None
        return self._lag + self._rate * (t_centre - self._time)

    def _unwrap(self, tau: float, predicted: float) -> float:
        """``tau`` (in [0, N)) plus the multiple of N nearest the ``predicted`` lag."""
        return tau + self.n * round((predicted - tau) / self.n)
