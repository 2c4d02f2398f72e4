"""Moving-robot recordings: what a robot-mounted microphone hears of a static chirping source.

The source plays the periodic chirp continuously (it started long before the recording), so for a
fixed microphone position the signal is the steady-state periodic response (:func:`periodic_response`).
The microphone moves: the RIR is re-simulated every ``update_interval`` seconds (at most 0.1 s) at the
microphone's position then, and consecutive responses are cross-faded linearly, which equals
convolving with a linearly interpolated RIR and leaves no clicks at the updates. All updates reuse the
same random images (:class:`~mono_ssl.sim.fram.ImageDraws`), so the RIR changes smoothly along the path.

The loudspeaker has its own clock. Its clock runs fast by ``source_clock_ppm`` (ε = ppm * 1e-6) relative to
the microphone's, and at the recording's first sample it is ``source_phase`` (φ, seconds) into a period:
its phase at microphone time ``t`` is ``ψ(t) = (1 + ε) (t - start_time) + φ``, so its periods last
``P / (1 + ε)`` on the microphone clock and period ``k`` starts at ``start_time + (k P - φ) / (1 + ε)``
(a fast source starts each period ``ε P / (1 + ε)`` earlier; its direct sound arrives ``d / c`` later).
The exact received signal is ``sum_τ h(τ) s(ψ(t - τ)) = sum_τ h(τ) s(ψ(t) - (1 + ε) τ)``; the simulator
evaluates the steady-state response ``y(x) = sum_τ h(τ) s(x - τ)`` at ``x = ψ(t)`` instead. That keeps
the drift ``ε t``, which grows without bound, exactly and drops ``ε τ``, which the RIR's length bounds:
it misplaces each path of delay ``τ`` by ``ε τ / (1 + ε)`` (a relative error ε in the RIR's delays,
1e-4 at 100 ppm), at most ``|ε| d / c`` for the direct path (1.5 µs,
0.5 mm, for ε = 1e-4 and d = 5 m) and ``|ε| L / fs`` over an RIR of ``L`` samples (60 µs for 0.6 s and
ε = 1e-4). ``ψ(t) - t`` changes by ``ε * update_interval`` between RIR updates;
each update's response is shifted by that advance exactly (a phase ramp on its ``rfft``: a band-limited
circular fractional shift) at sub-steps fine enough that consecutive shifts differ by at most
:data:`MAX_SHIFT_STEP` samples, and the shifted responses are cross-faded as without skew.

Frames: room coordinates have the origin in a room corner; the global frame (that of the trajectory,
the paper's start pose) sits at ``frame_origin = (x, y, theta)`` in room coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError, MeasurementError
from mono_ssl.geometry import sensor_positions
from mono_ssl.trajectories import Trajectory
from mono_ssl.types import finite_float

from . import validate
from .fram import SPEED_OF_SOUND, ImageDraws, as_rng, draw_images, highpass_response, render, rir_length
from .signals import LEVEL_DBFS, chirp, periodic_response

_CHUNK = 16  # RIR updates rendered per batch: keeps the (updates, images, taps) arrays in cache
_SHIFT_CHUNK = 256  # shifted responses computed per batch by the skewed cross-fade

#: The largest source clock skew accepted, in ppm (ordinary audio clocks are within about 100 ppm).
MAX_CLOCK_PPM = 1000.0
#: The largest change (samples) of the source-phase shift between two cross-faded responses; the
#: cross-fade of two copies ``Δ`` samples apart attenuates frequency ``f`` by at most
#: ``1 - cos(π f Δ / fs)`` (5e-4 at the Nyquist frequency).
MAX_SHIFT_STEP = 0.02


@dataclass(frozen=True)
class Recording:
    """A simulated mono recording and its ground truth.

    ``audio`` float32 (n,) at ``fs`` Hz, sample 0 at ``start_time`` s (the trajectory's first stamp);
    ``trajectory`` the robot poses given, in the global frame; ``source`` the source's (x, y) in the
    global frame (m); ``source_xyz`` its position in room coordinates (m); ``mic_offset`` the
    microphone's (x, y) on the robot (m) and ``mic_height`` its height (m); ``frame_origin`` the global
    frame's (x, y, theta) in room coordinates (m, rad); ``source_clock_ppm`` how fast the source's clock
    runs relative to the microphone's (ppm) and ``source_phase`` how far (s) into a period the source was
    at ``start_time``: the source's period ``k`` starts at microphone time
    ``start_time + (k * period - source_phase) / (1 + source_clock_ppm * 1e-6)`` (``period`` is
    ``info["chirp"]["period"]``; see the module docstring).
    """

    audio: np.ndarray
    fs: int
    trajectory: Trajectory
    source: tuple[float, float]
    source_xyz: tuple[float, float, float]
    mic_offset: tuple[float, float]
    mic_height: float
    frame_origin: tuple[float, float, float]
    room_dim: tuple[float, float, float]
    rt60: float
    calibrate_t60: bool
    start_time: float
    update_interval: float
    source_level_dbfs: float
    snr_db: float | None = None
    info: dict[str, Any] = field(default_factory=dict)
    source_clock_ppm: float = 0.0
    source_phase: float = 0.0

    @property
    def duration(self) -> float:
        """Length of the audio in seconds."""
        return len(self.audio) / self.fs

    @property
    def times(self) -> np.ndarray:
        """The time (s) of every audio sample."""
        return self.start_time + np.arange(len(self.audio)) / self.fs

    def mic_position(self, t: float | np.ndarray) -> np.ndarray:
        """The microphone's global (x, y) at time(s) ``t`` (s): shape (2,) or (n, 2), metres."""
        return sensor_positions(self.trajectory.at(t), self.mic_offset)

    def distance(self, t: float | np.ndarray) -> float | np.ndarray:
        """The true horizontal (2-D) microphone-source distance (m) at time(s) ``t`` (s)."""
        d = np.linalg.norm(self.mic_position(t) - np.asarray(self.source), axis=-1)
        return float(d) if np.ndim(t) == 0 else d

    def segment(self, t_start: float, seconds: float) -> np.ndarray:
        """The audio from ``t_start`` s for ``seconds`` s (clipped to the recording)."""
        a = max(int(round((t_start - self.start_time) * self.fs)), 0)
        return self.audio[a:a + int(round(seconds * self.fs))]


def room_to_global(frame_origin: tuple[float, float, float], xy: np.ndarray) -> np.ndarray:
    """Room (x, y) -> global frame (x, y), for points (..., 2)."""
    ox, oy, th = frame_origin
    c, s = math.cos(th), math.sin(th)
    d = np.asarray(xy, dtype=float) - np.array([ox, oy])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def global_to_room(frame_origin: tuple[float, float, float], xy: np.ndarray) -> np.ndarray:
    """Global frame (x, y) -> room (x, y), for points (..., 2)."""
    ox, oy, th = frame_origin
    c, s = math.cos(th), math.sin(th)
    g = np.asarray(xy, dtype=float)
    return np.stack([ox + c * g[..., 0] - s * g[..., 1], oy + s * g[..., 0] + c * g[..., 1]], axis=-1)


def _vector(name: str, value: Any, length: int) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {length} numbers, got {value!r}") from None
    if len(out) != length or not all(math.isfinite(v) for v in out):
        raise ConfigError(f"{name} must be {length} finite numbers, got {value!r}")
    return out


def _trajectory(trajectory: Any) -> Trajectory:
    if isinstance(trajectory, Trajectory):
        traj = trajectory
    elif isinstance(trajectory, tuple) and len(trajectory) == 2:
        traj = Trajectory(*trajectory)  # raises MeasurementError for empty or non-monotonic input
    else:
        raise MeasurementError(f"trajectory must be a mono_ssl.trajectories.Trajectory or (times, poses), "
                               f"got {type(trajectory).__name__}")
    if len(traj) < 2:
        raise MeasurementError(f"trajectory must have at least 2 poses spanning > 0 s, got {len(traj)} pose(s)")
    return traj


@dataclass(frozen=True)
class _Scene:
    """Checked inputs and the update schedule shared by the simulators (see :func:`scene`)."""

    dims: np.ndarray
    t60: float
    fs: int
    src: np.ndarray
    offset: tuple[float, float]
    height: float
    origin: tuple[float, float, float]
    traj: Trajectory
    one: np.ndarray
    interval: float
    t0: float
    n_samples: int
    t_upd: np.ndarray
    mic_room: np.ndarray
    ppm: float


def scene(room_dim: Any, rt60: Any, source_xyz: Any, trajectory: Any, mic_offset: Any, mic_height: Any,
          frame_origin: Any, fs: Any, snr_db: Any, update_interval: Any, max_step: Any, f0: float, f1: float,
          period: float, source_clock_ppm: Any, source_phase: Any) -> _Scene:
    """Check a recording's inputs (ConfigError / MeasurementError naming the parameter) and lay out its
    RIR updates: ``update_interval`` shortened so that the microphone moves at most ``max_step`` m
    between updates, ``t_upd`` the update times (one spare after the last sample), ``mic_room`` (n, 3)
    the microphone's room position at each."""
    dims = validate.room_dims(room_dim)
    t60 = validate.rt60_value(rt60, dims)
    fs = validate.sample_rate(fs)
    src = validate.points_in_room("source_xyz", source_xyz, dims)[0]
    offset = _vector("mic_offset", mic_offset, 2)
    origin = _vector("frame_origin", frame_origin, 3)
    height = _vector("mic_height", (mic_height,), 1)[0]
    if not 0.0 < height < dims[2]:
        raise ConfigError(f"mic_height={mic_height!r} m is outside room height {float(dims[2])!r} m")
    interval = float(update_interval)
    if not (math.isfinite(interval) and 0.0 < interval <= 0.1):
        raise ConfigError(f"update_interval must be in (0, 0.1] s, got {update_interval!r}")
    if snr_db is not None and not math.isfinite(float(snr_db)):
        raise ConfigError(f"snr_db must be a finite number of dB or None, got {snr_db!r}")
    step = float(max_step)
    if not (math.isfinite(step) and step > 0.0):
        raise ConfigError(f"max_step must be > 0 m, got {max_step!r}")
    ppm = clock_ppm(source_clock_ppm)
    traj = _trajectory(trajectory)
    one = chirp(fs, f0, f1, period)
    phase_value(source_phase, period)
    mic_track = sensor_positions(traj.poses, offset)
    speed = float(np.max(np.linalg.norm(np.diff(mic_track, axis=0), axis=1) / np.diff(traj.times)))
    if speed * interval > step:
        interval = step / speed

    t0 = float(traj.times[0])
    n_samples = int(math.floor(traj.duration * fs)) + 1
    n_updates = int(math.ceil((n_samples - 1) / fs / interval)) + 1
    t_upd = t0 + np.arange(n_updates + 1) * interval  # one spare so every sample has a right neighbour
    mic_room = _mic_in_room(traj, t_upd, offset, height, origin, dims)
    return _Scene(dims, t60, fs, src, offset, height, origin, traj, one, interval, t0, n_samples, t_upd,
                  mic_room, ppm)


def clock_ppm(source_clock_ppm: Any) -> float:
    """``source_clock_ppm`` as a float: finite, at most :data:`MAX_CLOCK_PPM` in magnitude."""
    try:
        ppm = finite_float("source_clock_ppm", source_clock_ppm)
    except MeasurementError as exc:
        raise ConfigError(str(exc)) from None
    if abs(ppm) > MAX_CLOCK_PPM:
        raise ConfigError(f"source_clock_ppm must be within ±{MAX_CLOCK_PPM:g} ppm, got {source_clock_ppm!r}")
    return ppm


def phase_value(source_phase: Any, period: float) -> float | None:
    """``source_phase`` (s) as a float in [0, ``period``), or None (to be drawn)."""
    if source_phase is None:
        return None
    try:
        phase = float(source_phase)
    except (TypeError, ValueError):
        raise ConfigError(f"source_phase must be a number of seconds or None, got {source_phase!r}") from None
    if not (math.isfinite(phase) and 0.0 <= phase < period):
        raise ConfigError(f"source_phase must be in [0, period) = [0, {period:g}) s, got {source_phase!r}")
    return phase


def source_phase_rng(seed: Any) -> np.random.Generator:
    """The generator the source phase is drawn from: derived from ``seed`` but independent of the
    stream ``as_rng(seed)`` gives, so drawing the phase changes no other draw. An int or a sequence of
    ints ``seed`` gives ``SeedSequence(seed, spawn_key=(1,))`` (the seed's second spawned child), a
    SeedSequence or Generator its next spawned child, None fresh entropy."""
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, np.random.Generator):
        return seed.spawn(1)[0]
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed.spawn(1)[0])
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))


def resolve_phase(source_phase: Any, period: float, seed: Any) -> float:
    """``source_phase`` checked, or, when None, drawn uniformly in [0, ``period``) from
    :func:`source_phase_rng` of ``seed``."""
    phase = phase_value(source_phase, period)
    if phase is None:
        phase = float(source_phase_rng(seed).uniform(0.0, period))
        if phase >= period:  # uniform's rounding can reach the upper end
            phase = 0.0
    return phase


def simulate_recording(room_dim: Any, rt60: Any, source_xyz: Any, trajectory: Trajectory,
                       mic_offset: Any = (0.0, 0.0), mic_height: float = 1.5,
                       frame_origin: Any = (2.0, 2.0, 0.0), fs: int = 16000, snr_db: float | None = None,
                       seed: Any = None, calibrate_t60: bool = False, update_interval: float = 0.1,
                       max_step: float = 0.01, f0: float = 0.0, f1: float = 8000.0, period: float = 0.1,
                       source_clock_ppm: float = 0.0, source_phase: float | None = None) -> Recording:
    """Simulate the robot microphone's recording of a static chirping source (see the module docstring).

    ``room_dim`` (Lx, Ly, Lz) m; ``rt60`` s; ``source_xyz`` in room coordinates (m); ``trajectory`` the
    robot's poses in the global frame (stamps >= 10 Hz recommended; poses are interpolated);
    ``mic_offset`` (x, y) on the robot (m) and ``mic_height`` (m); ``frame_origin`` (x, y, theta) of the
    global frame in room coordinates; ``snr_db`` adds white sensor noise at that SNR (None: none);
    ``seed`` fixes the images, the source level (RMS drawn in -25..-20 dBFS) and the noise;
    ``update_interval`` s between RIR updates, in (0, 0.1], shortened so that the microphone moves at
    most ``max_step`` m between updates (the reverberant field decorrelates over a few centimetres at
    high frequencies; finer updates keep consecutive RIRs alike); ``f0``, ``f1`` (Hz), ``period`` (s) the
    chirp. ``Recording.update_interval`` is the interval used. The microphone must stay inside the
    room: MeasurementError naming the first pose outside.

    ``source_clock_ppm`` (finite, |ppm| <= 1000) is how fast the source's clock runs relative to the
    microphone's and ``source_phase`` (s, in [0, ``period``)) how far into a period the source is at the
    first sample; None draws it uniformly from a generator derived from ``seed`` apart from the other
    draws (:func:`source_phase_rng`), so it leaves the images, level and noise of a seed unchanged.
    Both are in the Recording. ``info["responses"]`` holds each update's steady-state response indexed
    by source phase (unshifted). With ``source_clock_ppm=0`` and ``source_phase=0`` the audio is the
    plain cross-fade of those responses.
    """
    sc = scene(room_dim, rt60, source_xyz, trajectory, mic_offset, mic_height, frame_origin, fs, snr_db,
               update_interval, max_step, f0, f1, period, source_clock_ppm, source_phase)
    dims, t60, fs, src, one, interval, t_upd, mic_room = (sc.dims, sc.t60, sc.fs, sc.src, sc.one, sc.interval,
                                                          sc.t_upd, sc.mic_room)
    n_samples = sc.n_samples

    rng = as_rng(seed)
    phase = resolve_phase(source_phase, period, seed)
    level = float(rng.uniform(*LEVEL_DBFS))
    source_signal = one * (10.0 ** (level / 20.0) * math.sqrt(2.0))  # a full-band sine sweep has RMS 1/sqrt(2)
    draws = draw_images(rng, 1, directions=False)  # each update renders at its own anchor
    distances = np.linalg.norm(mic_room - src, axis=1)
    if SPEED_OF_SOUND * t60 <= 2.0 * distances.max():
        raise ConfigError(f"rt60={t60!r} s is too short for a source-microphone distance of "
                          f"{distances.max():.2f} m (needs c * rt60 > 2 * distance)")
    length = rir_length(t60, fs, float(distances.max()), bool(calibrate_t60))
    transfer = highpass_response(fs, len(one))
    responses = np.empty((len(t_upd), len(one)))
    for a in range(0, len(t_upd), _CHUNK):
        mics = mic_room[a:a + _CHUNK]
        n = len(mics)
        shared = ImageDraws(np.repeat(draws.count, n), np.repeat(draws.quantile, n, axis=0), None,
                            np.repeat(draws.perturb, n, axis=0))
        rirs = render(dims, t60, np.repeat(src[None], n, axis=0), mics, np.arange(n), mics, shared, fs,
                      bool(calibrate_t60), length=length, highpass_hz=None)
        responses[a:a + n] = periodic_response(rirs, source_signal, transfer)

    if sc.ppm == 0.0 and phase == 0.0:
        audio = crossfade(responses, n_samples, fs * interval)
    else:
        audio = skewed_crossfade(responses, n_samples, fs * interval, phase * fs, sc.ppm * 1e-6)
    if snr_db is not None:
        noise_power = np.mean(audio**2) / 10.0 ** (float(snr_db) / 10.0)
        audio = audio + rng.normal(0.0, math.sqrt(noise_power), n_samples)

    source_global = room_to_global(sc.origin, src[:2])
    return Recording(audio=audio.astype(np.float32), fs=fs, trajectory=sc.traj,
                     source=(float(source_global[0]), float(source_global[1])),
                     source_xyz=tuple(float(v) for v in src), mic_offset=sc.offset, mic_height=sc.height,
                     frame_origin=sc.origin, room_dim=tuple(float(v) for v in dims), rt60=t60,
                     calibrate_t60=bool(calibrate_t60), start_time=sc.t0, update_interval=interval,
                     source_level_dbfs=level, snr_db=None if snr_db is None else float(snr_db),
                     info={"n_updates": len(t_upd), "rir_samples": length, "update_times": t_upd,
                           "responses": responses, "chirp": {"f0": f0, "f1": f1, "period": period}},
                     source_clock_ppm=sc.ppm, source_phase=phase)


def crossfade(responses: np.ndarray, n_samples: int, samples_per_update: float, hard: bool = False) -> np.ndarray:
    """Join steady-state periodic responses (n_updates, P): sample n between updates k and k+1 mixes
    responses k and k+1 linearly (``hard=True`` switches abruptly instead, which clicks: for tests)."""
    n = np.arange(n_samples)
    pos = n / samples_per_update
    k = np.minimum(np.floor(pos).astype(np.intp), len(responses) - 2)
    phase = n % responses.shape[1]
    if hard:
        return responses[np.minimum(np.rint(pos).astype(np.intp), len(responses) - 1), phase]
    lam = pos - k
    return (1.0 - lam) * responses[k, phase] + lam * responses[k + 1, phase]


def skewed_crossfade(responses: np.ndarray, n_samples: int, samples_per_update: float, shift0: float,
                     rate: float) -> np.ndarray:
    """:func:`crossfade` of steady-state periodic responses (n_updates, P) heard through a source clock
    whose phase at sample ``n`` leads the microphone's by ``shift0 + rate * n`` samples: sample ``n`` is
    the mixed response evaluated at phase ``n + shift0 + rate * n``.

    The updates' grid is divided into ``S = ceil(|rate| * samples_per_update / MAX_SHIFT_STEP)`` sub-steps;
    at each sub-step ``j`` (sample ``n_j``) the linear mix of the two neighbouring responses is advanced by
    ``shift0 + rate * n_j`` samples exactly (multiplying its ``rfft`` bin ``m`` by
    ``exp(2πi m shift / P)``) and consecutive sub-steps are cross-faded linearly. Between sub-steps the
    shift is thus interpolated linearly (exact to first order in the shift step, whose size is at most
    :data:`MAX_SHIFT_STEP`); with ``rate == 0`` every response is shifted by ``shift0`` exactly.
    """
    n_upd, p = responses.shape
    subs = max(1, math.ceil(abs(rate) * samples_per_update / MAX_SHIFT_STEP))
    spacing = samples_per_update / subs
    n_points = (n_upd - 1) * subs + 1
    spectra = np.fft.rfft(responses, axis=1)
    ramp = 2j * np.pi * np.arange(p // 2 + 1) / p
    n = np.arange(n_samples)
    pos = n / spacing
    j_all = np.minimum(np.floor(pos).astype(np.intp), n_points - 2)
    mu = pos - j_all
    phase = n % p
    out = np.empty(n_samples)
    bounds = np.searchsorted(j_all, np.arange(0, n_points, _SHIFT_CHUNK))
    bounds = np.append(bounds, n_samples)
    for c, a in enumerate(range(0, n_points - 1, _SHIFT_CHUNK)):
        lo, hi = bounds[c], bounds[c + 1]
        if lo == hi:
            continue
        j = np.arange(a, min(a + _SHIFT_CHUNK, n_points - 1) + 1)
        k, i = np.divmod(j, subs)
        lam = (i / subs)[:, None]
        mixed = (1.0 - lam) * spectra[k] + lam * spectra[np.minimum(k + 1, n_upd - 1)]
        shift = np.mod(shift0 + rate * (j * spacing), p)
        sub = np.fft.irfft(mixed * np.exp(ramp[None, :] * shift[:, None]), n=p, axis=1)
        jj = j_all[lo:hi] - a
        ph = phase[lo:hi]
        out[lo:hi] = (1.0 - mu[lo:hi]) * sub[jj, ph] + mu[lo:hi] * sub[jj + 1, ph]
    return out


def _mic_in_room(traj: Trajectory, t_upd: np.ndarray, offset: tuple[float, float], height: float,
                 origin: tuple[float, float, float], dims: np.ndarray) -> np.ndarray:
    """Microphone room positions (n, 3) at the update times; MeasurementError if any pose leaves the room."""
    for times in (traj.times, t_upd):
        xy = global_to_room(origin, sensor_positions(traj.at(times), offset))
        outside = np.any((xy <= 0.0) | (xy >= dims[:2]), axis=1)
        if np.any(outside):
            i = int(np.argmax(outside))
            raise MeasurementError(f"trajectory leaves the room: at t={times[i]:.2f} s the microphone is at room "
                                   f"(x, y)=({xy[i, 0]:.2f}, {xy[i, 1]:.2f}) m, outside room {tuple(dims.tolist())!r} "
                                   f"(frame_origin={origin!r})")
    xy = global_to_room(origin, sensor_positions(traj.at(t_upd), offset))
    return np.column_stack([xy, np.full(len(xy), height)])
