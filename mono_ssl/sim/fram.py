"""FRAM-RIR: fast random approximation of (multi-channel) room impulse responses.

After Luo, Gu et al., "Fast random approximation of multi-channel room impulse response" (the paper's
[luo2024fast]). A shoebox room (Lx, Ly, Lz) in metres and a target T60 in seconds give

* ``R = V / S = 1 / (2 (1/Lx + 1/Ly + 1/Lz))`` and a reflection coefficient
  ``beta = sqrt(1 - (1 - exp(-0.16 R / T60))**2)``;
* the direct path at the true source-microphone distance ``d0``;
* 1,024-4,096 virtual image sources at uniformly random 3-D directions around the (nearest) microphone,
  at distances ``ratio * d0`` with ``ratio`` between 1 and ``c T60 / d0 - 1``, drawn with a probability
  that grows linearly with ``ratio``;
* per image a reflection count that grows linearly with its distance up to the count that gives 60 dB
  of decay at ``c T60``, plus a perturbation ``U(-2, 2) * ratio**0.25``, clamped to at least 1;
* an impulse ``beta**n / distance`` at each image's delay.

Impulses are placed with a 16-tap Hann-windowed-sinc fractional delay (tabulated at 1/512 sample) and
accumulated with ``np.bincount``, so coincident impulses add; an 80 Hz high-pass follows, as in the
original (which up-samples 64x instead of interpolating).

**The published recipe's T60 is not the T60 it produces.** Image density grows only linearly with delay
while each amplitude carries both ``beta**n`` and ``1/distance``, so the energy envelope decays slower
than intended and is cut off at the nominal T60 before it has fallen 60 dB. Measured by Schroeder
integration (T20 fit) the faithful RIRs have T60 about 2.2-2.5x the nominal one (see
``tests/test_sim.py`` and ``benchmarks/rir.py``). Its reverberant energy also grows with the random
image count (1,024-4,096), which spreads the direct-to-reverberant ratio by several dB at a given
distance. ``calibrate_t60=True`` keeps the random-image construction but makes the decay physical:

* the number of reflections of an image at distance ``r`` is ``r / (4 R)`` (``4 R = 4 V / S`` is the
  mean free path) plus the same perturbation, with ``beta_c = 10 ** (-3 * 4 R / (c T60))`` so that
  ``beta_c ** n`` falls 60 dB at ``r = c T60``;
* distances on ``[d1, d0 + c T60]`` (``d1`` the shortest one-wall reflection path, so no echo lands on
  the direct sound) are drawn half with a real room's image density ``4 pi r**2 / V`` (up to where half
  the images suffice: about the first 100 ms, the early reflections) and half with density proportional
  to ``r`` (as published) for the tail, each image carrying the importance weight
  ``sqrt(4 pi r**2 / (V K p(r)))`` (see :func:`_calibrated_radii`): the energy envelope is then exactly
  exponential (the measured T60 matches the requested one) and the reverberant energy, hence the
  direct-to-reverberant ratio, is that of the room;
* the RIR runs until the envelope has decayed 60 dB (``d0 / c + T60``).

Amplitudes are relative to a source that gives 1 at 1 m (the direct path is ``1 / d0``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import validate

#: Speed of sound (m/s) used everywhere in the simulator (the original FRAM-RIR uses 340).
SPEED_OF_SOUND = 343.0
#: Inclusive range of the number of random images per RIR (the published recipe).
N_IMAGES = (1024, 4096)
#: Reflection-count perturbation ``U(a, b) * ratio**tau`` (the published recipe).
PERTURB = (-2.0, 2.0)
TAU = 0.25
#: High-pass cut-off (Hz) applied to every RIR, as in the published recipe.
HIGHPASS_HZ = 80.0
#: The early part used for evaluation: from 6 ms before to 50 ms after the direct peak (seconds).
EARLY_RANGE = (-0.006, 0.050)

_BATCH = 8  # pairs rendered at once by fram_rirs: keeps the working set in cache
_FD_TAPS = 16  # fractional-delay filter length (samples)
_FD_PHASES = 512  # fractional-delay resolution: 1/512 sample
_FD_CUTOFF = 0.95  # fraction of Nyquist: keeps the truncated sinc's ripple out of the top band


@dataclass(frozen=True)
class ImageDraws:
    """The random draws of the random-image construction for ``G`` groups of images.

    ``count`` (G,) images used per group; ``quantile`` (G, K) uniform in [0, 1), mapped to an image
    distance; ``direction`` (G, K, 3) unit vectors (or None when not needed); ``perturb`` (G, K) the reflection-count
    perturbation before scaling by ``ratio**tau``. Kept apart from the geometry so a moving microphone
    can reuse the same draws at every update (the RIR then changes smoothly).
    """

    count: np.ndarray
    quantile: np.ndarray
    direction: np.ndarray | None
    perturb: np.ndarray

    def __len__(self) -> int:
        return len(self.count)


def as_rng(seed: Any) -> np.random.Generator:
    """A numpy Generator from an int seed, a sequence of ints, None, or a Generator (used as is)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def draw_images(rng: np.random.Generator, n_groups: int = 1, n_images: tuple[int, int] = N_IMAGES,
                directions: bool = True) -> ImageDraws:
    """Draw the random images of ``n_groups`` independent RIR groups (one group per source).

    ``directions=False`` skips the directions, which only matter when a group renders to microphones
    other than its anchor (``direction`` is then None); the other draws are the same either way.
    """
    lo, hi = n_images
    k = hi
    count = rng.integers(lo, hi + 1, size=n_groups)
    quantile = rng.random((n_groups, k))
    perturb = rng.uniform(PERTURB[0], PERTURB[1], (n_groups, k))
    direction = None
    if directions:  # uniform on the sphere: z uniform in [-1, 1], azimuth uniform
        z = rng.uniform(-1.0, 1.0, (n_groups, k))
        az = rng.uniform(-np.pi, np.pi, (n_groups, k))
        s = np.sqrt(1.0 - z * z)
        direction = np.stack([s * np.cos(az), s * np.sin(az), z], axis=-1)
    return ImageDraws(count, quantile, direction, perturb)


def reflection_coefficient(dims: np.ndarray, rt60: float) -> float:
    """The published recipe's ``beta = sqrt(1 - (1 - exp(-0.16 R / T60))**2)``."""
    alpha = 1.0 - math.exp(-0.16 * validate.mean_free_radius(dims) / rt60)
    return math.sqrt(1.0 - alpha * alpha)


def rir_length(rt60: float, fs: int, max_distance: float, calibrate_t60: bool) -> int:
    """Samples in an RIR: the nominal T60 (faithful) or until 60 dB of decay after the direct path."""
    if calibrate_t60:
        return int(math.ceil(fs * (max_distance / SPEED_OF_SOUND + rt60))) + _FD_TAPS // 2
    return int(math.ceil(fs * rt60))


@functools.lru_cache(maxsize=4)
def _fd_table() -> np.ndarray:
    """(phases + 1, taps) windowed-sinc fractional-delay filters; row p delays by p / phases samples."""
    half = _FD_TAPS // 2
    frac = np.arange(_FD_PHASES + 1) / _FD_PHASES
    x = np.arange(_FD_TAPS)[None, :] - (half - 1) - frac[:, None]  # tap time minus impulse time
    window = 0.5 * (1.0 + np.cos(np.pi * np.clip(x / half, -1.0, 1.0)))
    return _FD_CUTOFF * np.sinc(_FD_CUTOFF * x) * window


def highpass_response(fs: int, n: int, cutoff: float = HIGHPASS_HZ) -> np.ndarray:
    """The RIR high-pass's complex response on the ``rfft`` grid of ``n`` points (for periodic signals)."""
    return _highpass_response(int(fs), int(n), float(cutoff)).copy()


@functools.lru_cache(maxsize=16)
def _highpass_response(fs: int, n: int, cutoff: float) -> np.ndarray:
    from scipy.signal import sosfreqz

    return sosfreqz(_highpass_sos(fs, cutoff), worN=np.arange(n // 2 + 1) * (2 * np.pi / n))[1]


@functools.lru_cache(maxsize=16)
def _highpass_sos(fs: int, cutoff: float) -> np.ndarray:
    from scipy.signal import butter

    return butter(2, cutoff, btype="highpass", fs=fs, output="sos")


def place_impulses(delays: np.ndarray, amplitudes: np.ndarray, length: int) -> np.ndarray:
    """Sum of band-limited impulses: ``delays`` (P, N) in samples, ``amplitudes`` (P, N) -> (P, length).

    Delays must be >= 0; filter taps outside ``[0, length)`` are dropped; coincident impulses add.
    """
    n_pairs = delays.shape[0]
    half = _FD_TAPS // 2
    # write into a buffer padded by a filter length on both sides, so no tap needs a bounds check;
    # impulses wholly beyond the end are parked at delay 0 with zero amplitude
    stride = length + 2 * _FD_TAPS
    late = delays >= length + half
    delays = np.where(late, 0.0, delays)
    amplitudes = np.where(late, 0.0, amplitudes)
    base = np.floor(delays)
    phase = np.rint((delays - base) * _FD_PHASES).astype(np.intp)
    first = base.astype(np.intp) + (_FD_TAPS - (half - 1)) + (np.arange(n_pairs) * stride)[:, None]
    idx = first[..., None] + np.arange(_FD_TAPS)  # (P, N, taps)
    weights = amplitudes[..., None] * _fd_table()[phase]
    out = np.bincount(idx.ravel(), weights=weights.ravel(), minlength=n_pairs * stride)
    return out.reshape(n_pairs, stride)[:, _FD_TAPS:_FD_TAPS + length]


def render(dims: np.ndarray, rt60: float, sources: np.ndarray, mics: np.ndarray, group: np.ndarray,
           anchors: np.ndarray, draws: ImageDraws, fs: int, calibrate_t60: bool, length: int | None = None,
           highpass_hz: float | None = HIGHPASS_HZ, direct_gain: float | np.ndarray = 1.0) -> np.ndarray:
    """RIRs (P, length) of P (source, microphone) pairs from already-drawn images (no input checks).

    ``sources``, ``mics`` (P, 3) in metres; pair ``p`` uses image group ``group[p]``, whose images sit
    around ``anchors[group[p]]`` (the microphone nearest to the group's source) at distances scaled by
    that anchor's distance to the source. ``length`` defaults to :func:`rir_length`. The direct path is
    ``direct_gain / d0`` (scalar or (P,)): a directional loudspeaker's gain towards the microphone re. its
    reverberation (1: omnidirectional).
    """
    c = SPEED_OF_SOUND
    group = np.asarray(group, dtype=np.intp)
    direct = np.linalg.norm(mics - sources, axis=1)  # (P,)
    direct = np.maximum(direct, 1e-3)  # a source on the microphone: avoid 1/0
    group_source = sources[_first_of_group(group, len(anchors))]
    d0 = np.maximum(np.linalg.norm(anchors - group_source, axis=1), 1e-3)
    d0p = d0[group][:, None]  # (P, 1)
    if length is None:
        length = rir_length(rt60, fs, float(direct.max()), calibrate_t60)
    q = draws.quantile[group]  # (P, K)
    k_max = q.shape[1]
    reach = c * rt60
    count = draws.count[group][:, None]
    volume = float(np.prod(dims))
    if calibrate_t60:
        # reflections start at the shortest first-order (one-wall) path: no echo right on the direct sound
        r_first = first_reflection_distance(dims, group_source, anchors)[group][:, None]
        radius, weight = _calibrated_radii(q, r_first, d0p + reach, volume, count)
    else:
        radius = d0p * (1.0 + np.sqrt(q) * (reach / d0p - 2.0))  # density proportional to ratio - 1
    ratio = radius / d0p
    # distance from each microphone to the images placed around its group's anchor
    offset = mics - anchors[group]  # (P, 3)
    if np.any(offset):
        if draws.direction is None:
            raise ValueError("rendering to microphones away from the anchor needs image directions")
        u_dot = np.einsum("pkj,pj->pk", draws.direction[group], offset)
        dist = np.sqrt(np.maximum(radius**2 - 2.0 * radius * u_dot + np.sum(offset**2, axis=1)[:, None], 1e-6))
    else:  # every microphone is its group's anchor: image distance is the radius
        dist = radius
    pert = draws.perturb[group] * ratio**TAU
    if calibrate_t60:
        mfp = 4.0 * validate.mean_free_radius(dims)
        log_beta = -3.0 * math.log(10.0) * mfp / reach
        n_refl = np.maximum(dist / mfp + pert, 1.0)
        amp = weight * np.exp(n_refl * log_beta) / dist
    else:
        beta = reflection_coefficient(dims, rt60)
        n_max = (math.log10(reach) - 3.0) / math.log10(beta)
        n_refl = np.maximum(dist / reach * (n_max - 1.0) + 1.0 + pert, 1.0)
        amp = np.exp(n_refl * math.log(beta)) / dist
    amp = np.where(np.arange(k_max)[None, :] < count, amp, 0.0)
    delays = np.concatenate([direct[:, None], dist], axis=1) * (fs / c)
    amps = np.concatenate([np.reshape(np.broadcast_to(direct_gain, direct.shape), (-1, 1)) / direct[:, None], amp],
                          axis=1)
    rir = place_impulses(delays, amps, length)
    if highpass_hz:
        from scipy.signal import sosfilt

        rir = sosfilt(_highpass_sos(fs, float(highpass_hz)), rir, axis=-1)
    return rir


def first_reflection_distance(dims: np.ndarray, sources: np.ndarray, mics: np.ndarray) -> np.ndarray:
    """Length (m) of the shortest one-wall reflection path between paired ``sources`` and ``mics`` (P, 3)."""
    d = mics - sources
    best = np.full(len(d), np.inf)
    for axis in range(3):
        for mirrored in (-sources[:, axis], 2.0 * dims[axis] - sources[:, axis]):
            delta = d.copy()
            delta[:, axis] = mics[:, axis] - mirrored
            best = np.minimum(best, np.linalg.norm(delta, axis=1))
    return best


def _calibrated_radii(q: np.ndarray, r_lo: np.ndarray, r_hi: np.ndarray, volume: float, count: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Image distances (m) from quantiles ``q`` for the calibrated mode, with their importance weights.

    A real room has ``4 pi r**2 / V`` image sources per metre of distance. Half of the ``count`` images
    follow that density from ``r_lo`` up to ``r_c``, where ``count / 2`` images are exactly the room's
    (weight 1: the early reflections have a real room's density and strength); the other half cover
    ``r_c .. r_hi`` with density proportional to ``r`` (as the published recipe) and weights
    ``sqrt(4 pi r**2 / (V count p(r)))`` that restore the room's energy. If ``r_c >= r_hi`` all images
    follow the room's density up to ``r_hi``.
    """
    k = count.astype(float)
    r_c = np.cbrt(r_lo**3 + 3.0 * volume * (k / 2.0) / (4.0 * math.pi))
    physical_only = r_c >= r_hi
    r_c = np.minimum(r_c, r_hi)
    f_early = np.where(physical_only, 1.0, 0.5)
    early = q < f_early
    u_early = np.minimum(q / f_early, 1.0)
    u_late = np.clip((q - f_early) / np.maximum(1.0 - f_early, 1e-12), 0.0, 1.0)
    r_early = np.cbrt(r_lo**3 + u_early * (r_c**3 - r_lo**3))
    r_late = np.sqrt(r_c**2 + u_late * (r_hi**2 - r_c**2))
    radius = np.where(early, r_early, r_late)
    # weight^2 = room density / sampled density: (4 pi r^2 / V) / (count * pdf(r))
    w2_early = 4.0 * math.pi * (r_c**3 - r_lo**3) / (3.0 * volume * k * f_early)
    w2_late = 4.0 * math.pi * radius * (r_hi**2 - r_c**2) / (2.0 * volume * k * np.maximum(1.0 - f_early, 1e-12))
    weight = np.sqrt(np.where(early, w2_early, w2_late))
    return radius, weight


def _first_of_group(group: np.ndarray, n_groups: int) -> np.ndarray:
    """Index of the first pair of each group (its source is the group's source)."""
    first = np.full(n_groups, -1, dtype=np.intp)
    order = np.arange(len(group))[::-1]
    first[group[order]] = order
    return first


def fram_rirs(room_dim: Any, rt60: Any, sources: Any, mics: Any, fs: int = 16000, seed: Any = None,
              calibrate_t60: bool = False, length: int | None = None, return_early: bool = False
              ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Batched FRAM-RIR of B independent (source, microphone) pairs: ``sources``, ``mics`` (B, 3) -> (B, n).

    Each pair gets its own random images; ``seed`` (int, sequence, None or Generator) makes the batch
    reproducible. ``length`` overrides the number of samples. With ``return_early`` also returns the
    early parts (:func:`early_part`), same shape.
    """
    dims = validate.room_dims(room_dim)
    t60 = validate.rt60_value(rt60, dims)
    fs = validate.sample_rate(fs)
    src = validate.points_in_room("source", sources, dims)
    mic = validate.points_in_room("mic", mics, dims)
    if len(src) == 1 and len(mic) > 1:
        src = np.repeat(src, len(mic), axis=0)
    if len(src) != len(mic):
        raise validate.ConfigError(f"sources and mics must pair up: {len(src)} sources, {len(mic)} mics")
    _check_reach(t60, src, mic)
    draws = draw_images(as_rng(seed), len(src), directions=False)
    if length is None:
        length = rir_length(t60, fs, float(np.max(np.linalg.norm(mic - src, axis=1))), bool(calibrate_t60))
    rir = np.empty((len(src), length))
    for a in range(0, len(src), _BATCH):  # bounded chunks: the tap arrays are (chunk, images, taps)
        part = slice(a, a + _BATCH)
        chunk = ImageDraws(draws.count[part], draws.quantile[part], None, draws.perturb[part])
        n = len(chunk)
        rir[part] = render(dims, t60, src[part], mic[part], np.arange(n), mic[part], chunk, fs, bool(calibrate_t60),
                           length)
    if return_early:
        return rir, early_part(rir, fs, direct_delay_samples(src, mic, fs))
    return rir


def fram_rir(room_dim: Any, rt60: Any, source: Any, mics: Any, fs: int = 16000, seed: Any = None,
             calibrate_t60: bool = False) -> np.ndarray:
    """Multi-channel FRAM-RIR of one source to M microphones -> (M, n); images shared by all channels."""
    dims = validate.room_dims(room_dim)
    t60 = validate.rt60_value(rt60, dims)
    fs = validate.sample_rate(fs)
    src = validate.points_in_room("source", source, dims)
    if len(src) != 1:
        raise validate.ConfigError(f"source must be one (x, y, z) position, got {len(src)}")
    mic = validate.points_in_room("mics", mics, dims)
    src = np.repeat(src, len(mic), axis=0)
    _check_reach(t60, src, mic)
    nearest = int(np.argmin(np.linalg.norm(mic - src, axis=1)))
    draws = draw_images(as_rng(seed), 1)
    return render(dims, t60, src, mic, np.zeros(len(mic), dtype=np.intp), mic[nearest:nearest + 1], draws, fs,
                  bool(calibrate_t60))


def _check_reach(rt60: float, sources: np.ndarray, mics: np.ndarray) -> None:
    """The image distances span ``d0 .. c T60 - d0``: the longest pair must leave that range non-empty."""
    longest = float(np.max(np.linalg.norm(mics - sources, axis=1)))
    if SPEED_OF_SOUND * rt60 <= 2.0 * longest:
        raise validate.ConfigError(f"rt60={rt60!r} s is too short for a source-microphone distance of "
                                   f"{longest:.2f} m (needs c * rt60 > 2 * distance)")


def direct_path(sources: Any, mics: Any, fs: int) -> np.ndarray:
    """The direct path alone of paired positions (P, 3), as :func:`render` places it with ``direct_gain`` 1:
    ``1 / d`` at delay ``d / c`` (band-limited) -> (P, n), ``n`` just past the latest tap."""
    distance = np.maximum(np.linalg.norm(np.asarray(mics, dtype=float) - np.asarray(sources, dtype=float), axis=1),
                          1e-3)
    delays = distance * (fs / SPEED_OF_SOUND)
    return place_impulses(delays[:, None], (1.0 / distance)[:, None], int(delays.max()) + _FD_TAPS + 1)


def direct_delay_samples(sources: Any, mics: Any, fs: int) -> np.ndarray:
    """Direct-path delay ``distance / c`` in samples for paired positions (..., 3)."""
    d = np.linalg.norm(np.asarray(mics, dtype=float) - np.asarray(sources, dtype=float), axis=-1)
    return np.atleast_1d(d * fs / SPEED_OF_SOUND)


def early_part(rir: np.ndarray, fs: int, direct_delay: Any = None, window: tuple[float, float] = EARLY_RANGE
               ) -> np.ndarray:
    """The RIR zeroed outside ``window`` (s, default -6 ms .. +50 ms) around the direct peak.

    ``rir`` (n,) or (P, n); ``direct_delay`` (P,) in samples, else the largest-magnitude sample.
    """
    rir = np.asarray(rir, dtype=float)
    flat = np.atleast_2d(rir)
    if direct_delay is None:
        peak = np.argmax(np.abs(flat), axis=1)
    else:
        peak = np.rint(np.broadcast_to(np.asarray(direct_delay, dtype=float), (len(flat),))).astype(np.intp)
    n = np.arange(flat.shape[1])[None, :]
    lo = peak[:, None] + int(math.floor(window[0] * fs))
    hi = peak[:, None] + int(math.ceil(window[1] * fs))
    out = np.where((n >= lo) & (n < hi), flat, 0.0)
    return out.reshape(rir.shape)
