"""What a data set varies beyond the room: the sweep's starting phase, the loudspeaker's directivity, the
loudspeaker's and microphone's frequency response, and background noise (``augment:`` of a data-set spec).

Every draw takes an explicit ``numpy`` Generator, so a sample stays a pure function of its seeds.

* **Sweep phase** ``phi``: the source plays ``sin(theta(t) + phi)`` with ``theta`` the chirp's phase
  (:func:`mono_ssl.sim.signals.chirp`); ``phi = 0`` is the project's sine sweep, ``pi / 2`` the cosine sweep
  of the paper authors' source file. Since ``sin(theta + phi) = cos(phi) sin(theta) + sin(phi) cos(theta)``,
  one period for any ``phi`` is a mix of the two quadrature periods (:func:`phased_period`).
* **Directivity**: a first-order loudspeaker pattern ``g(a, psi) = a + (1 - a) cos(psi)`` (``a = 1``
  omnidirectional, ``0.5`` cardioid), ``psi`` the angle between the loudspeaker's axis (a random horizontal
  direction, or for a fraction ``aim_probability`` of the samples the microphone's) and the direction to the
  microphone. The direct sound is scaled by ``g``, the diffuse
  reverberation by the pattern's root-mean-square over the sphere ``sqrt(a**2 + (1 - a)**2 / 3)``;
  rendered as one gain on the direct path, their ratio (:func:`direct_gain`), since a segment's level is
  set afterwards anyway. A real loudspeaker is omnidirectional at low frequencies and narrows as the
  wavelength falls below its size; with a crossover frequency ``f_c`` (``directivity_hz``) the direct gain
  ``g`` holds at high frequencies only: ``G(f) = 1 + (g - 1) w(f)``, ``w = x**2 / (1 + x**2)``,
  ``x = f / f_c`` (:func:`directivity_weight`).
* **Frequency response** of loudspeaker and microphone together (:func:`device_response`): a second-order
  Butterworth high-pass and low-pass at band edges drawn log-uniformly, times a random smooth equaliser:
  ``EQ_BUMPS`` Gaussian bumps in log-frequency (centres log-uniform in 100 Hz..``fs``/2, widths
  0.3..1.5 octaves, gains uniform in ``+-eq_db``), made minimum-phase (causal, as a real transducer's
  response) by folding its real cepstrum.
* **Noise** (:func:`noise`) of unit RMS, mixed at an SNR re. the segment's RMS: ``white``; ``pink`` and
  ``brown`` (power falling as 1/f and 1/f**2); ``babble`` (4-8 voiced talkers: harmonics of a pitch in
  85-255 Hz under three random formants, with an aspiration-noise floor); ``hum`` (mains at 50 or 60 Hz,
  +-1 %, with 10 harmonics falling as k**-p, p in 0.5..2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

#: Noise kinds :func:`noise` makes.
NOISE_KINDS = ("white", "pink", "brown", "babble", "hum")
#: How far (degrees, uniform either way) an aimed loudspeaker's axis is off the microphone's azimuth.
AIM_JITTER_DEG = 20.0
#: Gaussian bumps of the random smooth equaliser.
EQ_BUMPS = 4
#: Order of the Butterworth band edges of :func:`device_response`.
BAND_EDGE_ORDER = 2


def phased_period(sine: np.ndarray, cosine: np.ndarray, phase: float) -> np.ndarray:
    """One period of ``sin(theta + phase)`` from the periods ``sin(theta)`` and ``cos(theta)`` of a sweep."""
    return math.cos(phase) * sine + math.sin(phase) * cosine


def direct_gain(rng: np.random.Generator, omni_range: tuple[float, float], source: np.ndarray,
                mic: np.ndarray, aim_probability: float = 0.0) -> float:
    """The direct path's gain re. the reverberation for a loudspeaker at ``source`` whose pattern's omni part
    ``a`` is drawn uniformly in ``omni_range`` and whose axis points in a uniformly random horizontal
    direction, or with probability ``aim_probability`` at the microphone's azimuth within
    ``AIM_JITTER_DEG``: ``(a + (1 - a) cos psi) / sqrt(a**2 + (1 - a)**2 / 3)``, up to 6 dB (``a = 0.25``
    on axis)."""
    a = float(rng.uniform(*omni_range))
    to_mic = np.asarray(mic, dtype=float) - np.asarray(source, dtype=float)
    if aim_probability > 0.0 and rng.uniform() < aim_probability:
        jitter = math.radians(AIM_JITTER_DEG)
        azimuth = math.atan2(to_mic[1], to_mic[0]) + float(rng.uniform(-jitter, jitter))
    else:
        azimuth = float(rng.uniform(-math.pi, math.pi))
    axis = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    cos_psi = float(axis @ to_mic / max(np.linalg.norm(to_mic), 1e-9))
    return (a + (1.0 - a) * cos_psi) / math.sqrt(a * a + (1.0 - a) ** 2 / 3.0)


def directivity_weight(fs: int, n: int, crossover_hz: float) -> np.ndarray:
    """How much of a loudspeaker's high-frequency pattern holds at each ``rfft`` bin of ``n`` points:
    ``w = x**2 / (1 + x**2)``, ``x = f / crossover_hz`` (0 at DC, 1/2 at the crossover, -> 1 above)."""
    x2 = (np.fft.rfftfreq(n, 1.0 / fs) / float(crossover_hz)) ** 2
    return x2 / (1.0 + x2)


def minimum_phase(log_magnitude: np.ndarray, n: int) -> np.ndarray:
    """The minimum-phase response on the ``rfft`` grid of ``n`` points whose natural-log magnitude is
    ``log_magnitude`` (``n // 2 + 1`` values): the real cepstrum's negative-time half folded onto its
    positive half."""
    full = np.concatenate([log_magnitude, log_magnitude[1:(n + 1) // 2][::-1]])
    cepstrum = np.fft.ifft(full).real
    fold = np.zeros(n)
    fold[0] = cepstrum[0]
    fold[1:(n + 1) // 2] = 2.0 * cepstrum[1:(n + 1) // 2]
    if n % 2 == 0:
        fold[n // 2] = cepstrum[n // 2]
    return np.exp(np.fft.rfft(fold))


def device_response(rng: np.random.Generator, fs: int, n: int, eq_db: float,
                    highpass_hz: tuple[float, float] | None, lowpass_hz: tuple[float, float] | None) -> np.ndarray:
    """A random loudspeaker-and-microphone response on the ``rfft`` grid of ``n`` points at ``fs`` (complex,
    ``n // 2 + 1``): band edges drawn log-uniformly in ``highpass_hz`` and ``lowpass_hz`` (None: no edge; a
    low-pass at or above ``fs / 2`` is left out) times a minimum-phase smooth equaliser of up to ``eq_db``."""
    from scipy.signal import butter, sosfreqz

    f = np.arange(n // 2 + 1) * (fs / n)
    centre = np.exp(rng.uniform(math.log(100.0), math.log(fs / 2), EQ_BUMPS))
    width = rng.uniform(0.3, 1.5, EQ_BUMPS)
    gain = rng.uniform(-eq_db, eq_db, EQ_BUMPS)
    octaves = np.log2(np.maximum(f, 1.0)[:, None] / centre[None, :])
    gain_db = (gain[None, :] * np.exp(-0.5 * (octaves / width[None, :]) ** 2)).sum(axis=1)
    response = minimum_phase(gain_db * (math.log(10.0) / 20.0), n)
    w = 2.0 * math.pi * f / fs
    for edge, kind in ((highpass_hz, "highpass"), (lowpass_hz, "lowpass")):
        if edge is None:
            continue
        corner = math.exp(rng.uniform(math.log(edge[0]), math.log(edge[1])))
        if kind == "lowpass" and corner >= 0.999 * fs / 2:
            continue
        response = response * sosfreqz(butter(BAND_EDGE_ORDER, corner, btype=kind, fs=fs, output="sos"), worN=w)[1]
    return response


def choose(rng: np.random.Generator, weights: Mapping[str, float]) -> str:
    """A key of ``weights`` drawn with probability proportional to its (non-negative) weight."""
    names = list(weights)
    p = np.array([float(weights[k]) for k in names])
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _shaped(rng: np.random.Generator, n: int, exponent: float) -> np.ndarray:
    """Gaussian noise whose power spectrum falls as ``f**-exponent`` (no DC)."""
    spectrum = np.fft.rfft(rng.standard_normal(n))
    k = np.arange(len(spectrum), dtype=float)
    spectrum[0] = 0.0
    spectrum[1:] /= k[1:] ** (exponent / 2.0)
    return np.fft.irfft(spectrum, n=n)


def _babble(rng: np.random.Generator, n: int, fs: int) -> np.ndarray:
    f = np.arange(n // 2 + 1) * (fs / n)
    spectrum = np.zeros(len(f), dtype=complex)
    for _ in range(int(rng.integers(4, 9))):
        pitch = rng.uniform(85.0, 255.0)
        formants = np.array([rng.uniform(300, 900), rng.uniform(900, 2500), rng.uniform(2400, 3500)])
        harmonics = pitch * np.arange(1, int(4000 / pitch) + 1)
        envelope = np.exp(-0.5 * ((harmonics[:, None] - formants[None, :]) / 150.0) ** 2).sum(axis=1) + 0.05
        amplitude = envelope / np.arange(1, len(harmonics) + 1) * rng.uniform(0.3, 1.0)
        bins = np.rint(harmonics * n / fs).astype(int)
        spectrum[bins] += amplitude * np.exp(2j * np.pi * rng.random(len(bins)))
    voiced = np.fft.irfft(spectrum, n=n)
    breath = _shaped(rng, n, 1.0)
    return voiced / _rms(voiced) + 0.1 * breath / _rms(breath)


def _rms(x: np.ndarray) -> float:
    return max(float(np.sqrt(np.mean(x**2))), 1e-12)


def _hum(rng: np.random.Generator, n: int, fs: int) -> np.ndarray:
    mains = (50.0 if rng.random() < 0.5 else 60.0) * rng.uniform(0.99, 1.01)
    k = np.arange(1, 11)
    amplitude = k ** -rng.uniform(0.5, 2.0)
    phase = 2.0 * np.pi * rng.random(len(k))
    t = np.arange(n) / fs
    return (amplitude[:, None] * np.sin(2.0 * np.pi * mains * k[:, None] * t[None, :] + phase[:, None])).sum(axis=0)


def noise(rng: np.random.Generator, kind: str, n: int, fs: int) -> np.ndarray:
    """``n`` samples of noise ``kind`` (one of :data:`NOISE_KINDS`) at ``fs``, scaled to unit RMS."""
    if kind == "white":
        out = rng.standard_normal(n)
    elif kind in ("pink", "brown"):
        out = _shaped(rng, n, 1.0 if kind == "pink" else 2.0)
    elif kind == "babble":
        out = _babble(rng, n, fs)
    elif kind == "hum":
        out = _hum(rng, n, fs)
    else:
        raise ValueError(f"noise kind must be one of {', '.join(NOISE_KINDS)}; got {kind!r}")
    return out / _rms(out)
