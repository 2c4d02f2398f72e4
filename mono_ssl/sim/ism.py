"""The image-source method (pyroomacoustics, an optional extra) behind the FRAM-RIR interface, and an
independent moving-microphone recording simulator on it (:func:`simulate_ism_recording`).

Lets a model trained on FRAM-RIR, or a localiser tuned on :func:`~mono_ssl.sim.simulate_recording`, be
tested on rooms and recordings from a different simulator. For :func:`ism_rir`, wall absorption and the
reflection order come from Sabine's formula for the requested T60 (``pyroomacoustics.inverse_sabine``),
at full order. The output is aligned with :func:`~mono_ssl.sim.fram.fram_rir`: the direct path arrives at
``distance / c`` (pyroomacoustics' fractional-delay lead-in is removed) with amplitude ``1 / distance``,
as pyroomacoustics scales it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError

from . import validate
from .fram import SPEED_OF_SOUND, as_rng
from .recording import Recording, resolve_phase, room_to_global, scene
from .signals import LEVEL_DBFS


def available() -> bool:
    """Whether pyroomacoustics can be imported."""
    try:
        import pyroomacoustics  # noqa: F401
    except ImportError:
        return False
    return True


def _sabine(t60: float, dims: np.ndarray, what: str) -> tuple[Any, float, int]:
    """pyroomacoustics, and the wall absorption and image order that give ``t60`` in ``dims`` by Sabine's
    formula; ConfigError without pyroomacoustics (naming ``what``) or for a T60 the room cannot have."""
    try:
        import pyroomacoustics as pra
    except ImportError:
        raise ConfigError(f"{what} needs pyroomacoustics: pip install 'mono-ssl[ism]'") from None
    try:
        absorption, order = pra.inverse_sabine(t60, dims.tolist(), c=SPEED_OF_SOUND)
    except ValueError as exc:
        raise ConfigError(f"rt60={t60!r} s is not reachable in room {tuple(dims.tolist())!r}: {exc}") from None
    return pra, absorption, order


def ism_rir(room_dim: Any, rt60: Any, source: Any, mics: Any, fs: int = 16000,
            max_order: int | None = None) -> np.ndarray:
    """Image-source RIRs (n_mics, n) from one ``source`` (x, y, z) to ``mics`` (n_mics, 3), metres.

    ``max_order`` defaults to the order pyroomacoustics derives for ``rt60`` (full order).
    """
    dims = validate.room_dims(room_dim)
    t60 = validate.rt60_value(rt60, dims)
    fs = validate.sample_rate(fs)
    src = validate.points_in_room("source", source, dims)
    if len(src) != 1:
        raise ConfigError(f"source must be one (x, y, z) position, got {len(src)}")
    mic = validate.points_in_room("mics", mics, dims)
    pra, absorption, order = _sabine(t60, dims, "method='ism'")
    room = pra.ShoeBox(dims.tolist(), fs=fs, materials=pra.Material(absorption),
                       max_order=order if max_order is None else int(max_order))
    room.set_sound_speed(SPEED_OF_SOUND)
    room.add_source(src[0].tolist())
    room.add_microphone_array(pra.MicrophoneArray(mic.T, fs))
    room.compute_rir()
    lead = pra.constants.get("frac_delay_length") // 2
    rirs = [np.asarray(room.rir[m][0], dtype=float)[lead:] for m in range(len(mic))]
    n = max(len(r) for r in rirs)
    out = np.zeros((len(mic), n))
    for m, r in enumerate(rirs):
        out[m, :len(r)] = r
    return out


#: Updates whose RIRs are synthesised and convolved per batch by :func:`simulate_ism_recording`.
_ISM_CHUNK = 16
#: Oversampling of the grid the image impulses are spread onto (linear interpolation) before the FFT.
_OVERSAMPLE = 16
#: The RIR spectrum is tapered (raised cosine) from this fraction of the Nyquist frequency to zero at it.
_TAPER_FROM = 0.95
#: Samples of silence kept before the direct sound and after the last image (the kernel's tails).
GUARD = 128


def simulate_ism_recording(room_dim: Any, rt60: Any, source_xyz: Any, trajectory: Any,
                           mic_offset: Any = (0.0, 0.0), mic_height: float = 1.5,
                           frame_origin: Any = (2.0, 2.0, 0.0), fs: int = 16000, snr_db: float | None = None,
                           seed: Any = None, source_clock_ppm: float = 0.0, source_phase: float | None = None,
                           f0: float = 0.0, f1: float = 8000.0, period: float = 0.1,
                           update_interval: float = 0.1, max_step: float = 0.01,
                           max_order: int | None = None) -> Recording:
    """A moving-microphone recording on pyroomacoustics' image-source method, rendered independently of
    :func:`~mono_ssl.sim.recording.simulate_recording` (same arguments, same :class:`Recording`).

    **Source.** The signal is generated directly in time on the source's clock,
    ``s(t) = A chirp(((1 + ε) (t - start_time) + φ) mod period)``, with ε = ``source_clock_ppm`` * 1e-6,
    φ = ``source_phase`` (s; None: drawn as by ``simulate_recording``, from a generator apart from the
    other draws), ``chirp(u) = sin(2π (f0 u + (f1 - f0) u² / (2 period)))`` the analytic sweep and
    ``A`` from an RMS level drawn in -25..-20 dBFS from ``seed`` (which also draws the noise, as in
    ``simulate_recording``). It plays from long before the first sample. The clock is exact here: the
    start of the source's period ``k`` reaches the microphone through a path of delay ``τ`` at
    ``start_time + τ + (k period - φ) / (1 + ε)``.

    **Room.** Wall absorption and the reflection order (``max_order``, default the order
    ``pyroomacoustics.inverse_sabine`` gives for ``rt60``) come from Sabine's formula; pyroomacoustics'
    image-source model gives the image sources and their wall attenuations ``β`` once (in a shoebox they
    do not depend on the microphone). At a microphone position the RIR is
    ``h(t) = sum_i β_i / d_i δ(t - d_i / c)`` over the images within ``max_d + c rt60`` (``max_d`` the
    largest direct distance on the path: the RIR has decayed 60 dB by then), ``d_i`` the 3-D
    distances and ``c`` = SPEED_OF_SOUND, so the direct sound arrives at ``distance / c`` exactly. It is
    band-limited by synthesising its spectrum on the FFT grid: every impulse is spread onto a grid
    ``_OVERSAMPLE`` times finer by linear interpolation, the grid's FFT is divided by the spreading
    kernel's transform ``sinc²`` (a type-1 non-uniform FFT; its aliasing leaves a relative error of
    about ``(f / (_OVERSAMPLE fs))²``, under 1e-3 in the band) and tapered by a raised cosine from 0.95
    of the Nyquist frequency to zero at it (pyroomacoustics' 81-tap windowed-sinc builder rolls off
    there too). pyroomacoustics' RIR high-pass, which its ``compute_rir`` applies forwards and
    backwards to every RIR, is applied so to the source signal instead (the same, as the filter
    commutes with the convolution and the interpolation).

    **Moving microphone.** The recording is the time-varying convolution ``y(n) = sum_m h_n(m) s(n - m)``
    with ``h_n`` interpolated linearly between RIRs computed every ``update_interval`` s (shortened so
    that the microphone moves at most ``max_step`` m between updates) at the microphone's position then:
    each update's linear convolution (FFT, overlap-save) is weighted by a triangle spanning its two
    neighbouring updates.

    ``Recording.info``: ``method`` ("ism"), ``max_order``, ``n_images`` (the most images one RIR used),
    ``rir_samples``, ``n_updates``, ``update_times``, ``chirp``. ConfigError for bad arguments (as
    ``simulate_recording``) or without pyroomacoustics.
    """
    sc = scene(room_dim, rt60, source_xyz, trajectory, mic_offset, mic_height, frame_origin, fs, snr_db,
               update_interval, max_step, f0, f1, period, source_clock_ppm, source_phase)
    if max_order is not None and (isinstance(max_order, bool) or not isinstance(max_order, (int, np.integer))
                                  or max_order < 0):
        raise ConfigError(f"max_order must be a non-negative integer or None, got {max_order!r}")
    fs, dims, t60 = sc.fs, sc.dims, sc.t60
    pra, absorption, order = _sabine(t60, dims, "simulate_ism_recording")
    order = int(order if max_order is None else max_order)

    rng = as_rng(seed)
    phase = resolve_phase(source_phase, period, seed)
    level = float(rng.uniform(*LEVEL_DBFS))
    amplitude = 10.0 ** (level / 20.0) * math.sqrt(2.0)  # a full-band sine sweep has RMS 1/sqrt(2)

    direct = np.linalg.norm(sc.mic_room - sc.src, axis=1)
    cutoff = float(direct.max()) + SPEED_OF_SOUND * t60
    images = ImageSet.from_room(pra, dims, fs, sc.src, sc.mic_room, absorption, order, cutoff)
    length = int(math.ceil(cutoff / SPEED_OF_SOUND * fs)) + 2 * GUARD  # RIR samples, guards included

    spu = fs * sc.interval
    n_samples, n_upd = sc.n_samples, len(sc.t_upd)
    width = int(math.ceil(2.0 * spu)) + 2  # samples with a non-zero weight for one update, with margin
    seg = width + length - 1
    nfft = even_fast_len(seg)
    spectrum = images.synthesiser(nfft)
    left = int(math.ceil(spu)) + 2  # output samples kept before sample 0 (update 0's left half)
    right = left + width + 2  # and after the last one (the last update's window starts up to spu after it)
    out = np.zeros(left + n_samples + right)
    src_first = -left - length  # the source signal from this sample on, to the last window's end
    source = amplitude * _emitted(np.arange(src_first, n_samples + right + GUARD), fs, f0, f1, period,
                                  sc.ppm * 1e-6, phase, rir_highpass(pra, fs))
    windows = np.lib.stride_tricks.sliding_window_view(source, seg)
    n_used = 0
    cache: tuple[bytes, np.ndarray] | None = None
    for a in range(0, n_upd, _ISM_CHUNK):
        ks = np.arange(a, min(a + _ISM_CHUNK, n_upd))
        spectra = np.empty((len(ks), nfft // 2 + 1), dtype=complex)
        for r, k in enumerate(ks):
            key = sc.mic_room[k].tobytes()
            if cache is None or cache[0] != key:  # a stationary microphone reuses its RIR
                h, used = spectrum(sc.mic_room[k])
                cache = (key, h)
                n_used = max(n_used, used)
            spectra[r] = cache[1]
        starts = np.floor((ks - 1) * spu).astype(np.intp) + 1  # first sample after update k - 1
        # the RIR is delayed by GUARD samples, so the source window is advanced by as many
        x = windows[starts - (length - 1) + GUARD - src_first]
        y = np.fft.irfft(np.fft.rfft(x, nfft, axis=1) * spectra, nfft, axis=1)
        y = y[:, length - 1:length - 1 + width]  # the linear convolution at samples starts .. starts + width - 1
        n = starts[:, None] + np.arange(width)[None, :]
        weight = np.maximum(0.0, 1.0 - np.abs(n / spu - ks[:, None]))
        for r in range(len(ks)):
            out[left + starts[r]:left + starts[r] + width] += weight[r] * y[r]
    audio = out[left:left + n_samples]
    if snr_db is not None:
        noise_power = np.mean(audio**2) / 10.0 ** (float(snr_db) / 10.0)
        audio = audio + rng.normal(0.0, math.sqrt(noise_power), n_samples)

    source_global = room_to_global(sc.origin, sc.src[:2])
    return Recording(audio=audio.astype(np.float32), fs=fs, trajectory=sc.traj,
                     source=(float(source_global[0]), float(source_global[1])),
                     source_xyz=tuple(float(v) for v in sc.src), mic_offset=sc.offset, mic_height=sc.height,
                     frame_origin=sc.origin, room_dim=tuple(float(v) for v in dims), rt60=t60,
                     calibrate_t60=False, start_time=sc.t0, update_interval=sc.interval,
                     source_level_dbfs=level, snr_db=None if snr_db is None else float(snr_db),
                     info={"method": "ism", "max_order": order, "n_images": n_used, "rir_samples": length,
                           "n_updates": n_upd, "update_times": sc.t_upd,
                           "chirp": {"f0": f0, "f1": f1, "period": period}},
                     source_clock_ppm=sc.ppm, source_phase=phase)


def _skewed_chirp(samples: np.ndarray, fs: int, f0: float, f1: float, period: float, eps: float,
                  phase: float) -> np.ndarray:
    """The chirp on the source's clock at microphone samples ``samples``: the analytic sweep at source
    phase ``((1 + eps) n / fs + phase) mod period`` (computed in samples, so integer phases are exact)."""
    p = int(round(period * fs))
    u = np.mod(samples * (1.0 + eps) + phase * fs, p) / fs
    return np.sin(2.0 * np.pi * (f0 * u + 0.5 * (f1 - f0) / period * u * u))


def _emitted(samples: np.ndarray, fs: int, f0: float, f1: float, period: float, eps: float, phase: float,
             highpass: np.ndarray | None) -> np.ndarray:
    """:func:`_skewed_chirp` at consecutive ``samples``, passed forwards and backwards through
    ``highpass`` (second-order sections; None: none). Filtering the source equals filtering every RIR
    (and their interpolation); the signal is generated that much longer on both sides that the
    filter's start and end transients have decayed below 1e-9 where it is used."""
    if highpass is None:
        return _skewed_chirp(samples, fs, f0, f1, period, eps, phase)
    from scipy.signal import sosfilt, sosfiltfilt

    impulse = np.abs(sosfilt(highpass, np.r_[1.0, np.zeros(2 * fs - 1)]))
    margin = int(np.nonzero(impulse > 1e-9 * impulse.max())[0][-1]) + 1
    wide = np.arange(samples[0] - margin, samples[-1] + margin + 1)
    x = sosfiltfilt(highpass, _skewed_chirp(wide, fs, f0, f1, period, eps, phase))
    return x[margin:margin + len(samples)]


class ImageSet:
    """A shoebox's image sources (relative to a centre, m) and their wall attenuations, within reach."""

    def __init__(self, images: np.ndarray, attenuation: np.ndarray, centre: np.ndarray, cutoff: float, fs: int):
        self.images, self.attenuation, self.centre, self.cutoff, self.fs = images, attenuation, centre, cutoff, fs

    @classmethod
    def from_room(cls, pra: Any, dims: np.ndarray, fs: int, src: np.ndarray, mics: np.ndarray, absorption: float,
                  order: int, cutoff: float) -> ImageSet:
        """pyroomacoustics' image sources of ``src``, keeping those within ``cutoff`` m of some of ``mics``."""
        room = pra.ShoeBox(dims.tolist(), fs=fs, materials=pra.Material(absorption), max_order=order)
        room.set_sound_speed(SPEED_OF_SOUND)
        room.add_source(src.tolist())
        room.add_microphone_array(pra.MicrophoneArray(mics[0][:, None], fs))
        room.image_source_model()
        source = room.sources[0]
        damping = np.asarray(source.damping, dtype=float)
        if damping.ndim == 2:
            if damping.shape[0] != 1:
                raise ConfigError(f"expected one frequency band of wall attenuation, got {damping.shape[0]}")
            damping = damping[0]
        images = np.asarray(source.images, dtype=float).T
        centre = 0.5 * (mics.min(axis=0) + mics.max(axis=0))
        reach = float(np.max(np.linalg.norm(mics - centre, axis=1)))
        near = np.linalg.norm(images - centre, axis=1) <= cutoff + reach + 1e-9
        return cls(images[near] - centre, damping[near], centre, cutoff, fs)

    def synthesiser(self, nfft: int):
        """A function mic (3,) -> (RIR spectrum on the ``rfft`` grid of ``nfft`` points, images used); the
        RIR is delayed by ``GUARD`` samples (see :func:`simulate_ism_recording`)."""
        grid = _OVERSAMPLE * nfft
        k = np.arange(nfft // 2 + 1)
        correction = 1.0 / np.sinc(k / grid) ** 2  # the linear-interpolation kernel's transform
        f = k / nfft  # cycles per sample
        taper = np.clip((0.5 - f) / (0.5 * (1.0 - _TAPER_FROM)), 0.0, 1.0)
        correction = correction * np.sin(0.5 * np.pi * taper) ** 2
        scale = self.fs / SPEED_OF_SOUND * _OVERSAMPLE

        def spectrum(mic: np.ndarray) -> tuple[np.ndarray, int]:
            rel = self.images - (mic - self.centre)
            dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
            keep = dist <= self.cutoff
            d = dist[keep]
            pos = d * scale + GUARD * _OVERSAMPLE
            i0 = np.floor(pos).astype(np.intp)
            frac = pos - i0
            amp = self.attenuation[keep] / d
            train = np.bincount(i0, amp * (1.0 - frac), minlength=grid)
            train[1:] += np.bincount(i0, amp * frac, minlength=grid - 1)[:grid - 1]
            return np.fft.rfft(train)[:nfft // 2 + 1] * correction, int(keep.sum())

        return spectrum


def rir_highpass(pra: Any, fs: int) -> np.ndarray | None:
    """The high-pass (second-order sections) pyroomacoustics' ``compute_rir`` applies, or None if off."""
    try:
        enabled = bool(pra.constants.get("rir_hpf_enable"))
        from pyroomacoustics.utilities import design_highpass_filter_sos
    except (ImportError, KeyError, AttributeError):
        return None
    if not enabled:
        return None
    return design_highpass_filter_sos(fs, pra.constants.get("rir_hpf_fc"), **pra.constants.get("rir_hpf_kwargs"))


def even_fast_len(n: int) -> int:
    """The smallest even 5-smooth length >= ``n`` (fast real FFTs)."""
    from scipy.fft import next_fast_len

    m = int(next_fast_len(int(n), real=True))
    while m % 2:
        m = int(next_fast_len(m + 1, real=True))
    return m
