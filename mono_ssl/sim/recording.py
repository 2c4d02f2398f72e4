"""Moving-robot recordings: what a robot-mounted microphone hears of a static chirping source.

The source plays the periodic chirp continuously (it started long before the recording), so for a
fixed microphone position the signal is the steady-state periodic response (:func:`periodic_response`).
The microphone moves: the RIR is re-simulated every ``update_interval`` seconds (at most 0.1 s) at the
microphone's position then, and consecutive responses are cross-faded linearly, which equals
convolving with a linearly interpolated RIR and leaves no clicks at the updates. All updates reuse the
same random images (:class:`~mono_ssl.sim.fram.ImageDraws`), so the RIR changes smoothly along the path.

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

from . import validate
from .fram import SPEED_OF_SOUND, ImageDraws, as_rng, draw_images, highpass_response, render, rir_length
from .signals import LEVEL_DBFS, chirp, periodic_response

_CHUNK = 16  # RIR updates rendered per batch: keeps the (updates, images, taps) arrays in cache


@dataclass(frozen=True)
class Recording:
    """A simulated mono recording and its ground truth.

    ``audio`` float32 (n,) at ``fs`` Hz, sample 0 at ``start_time`` s (the trajectory's first stamp);
    ``trajectory`` the robot poses given, in the global frame; ``source`` the source's (x, y) in the
    global frame (m); ``source_xyz`` its position in room coordinates (m); ``mic_offset`` the
    microphone's (x, y) on the robot (m) and ``mic_height`` its height (m); ``frame_origin`` the global
    frame's (x, y, theta) in room coordinates (m, rad).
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


def simulate_recording(room_dim: Any, rt60: Any, source_xyz: Any, trajectory: Trajectory,
                       mic_offset: Any = (0.0, 0.0), mic_height: float = 1.5,
                       frame_origin: Any = (2.0, 2.0, 0.0), fs: int = 16000, snr_db: float | None = None,
                       seed: Any = None, calibrate_t60: bool = False, update_interval: float = 0.1,
                       max_step: float = 0.01, f0: float = 0.0, f1: float = 8000.0, period: float = 0.1) -> Recording:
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
    """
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
    traj = _trajectory(trajectory)
    one = chirp(fs, f0, f1, period)
    mic_track = sensor_positions(traj.poses, offset)
    speed = float(np.max(np.linalg.norm(np.diff(mic_track, axis=0), axis=1) / np.diff(traj.times)))
    if speed * interval > step:
        interval = step / speed

    t0 = float(traj.times[0])
    n_samples = int(math.floor(traj.duration * fs)) + 1
    n_updates = int(math.ceil((n_samples - 1) / fs / interval)) + 1
    t_upd = t0 + np.arange(n_updates + 1) * interval  # one spare so every sample has a right neighbour
    mic_room = _mic_in_room(traj, t_upd, offset, height, origin, dims)

    rng = as_rng(seed)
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

    audio = crossfade(responses, n_samples, fs * interval)
    if snr_db is not None:
        noise_power = np.mean(audio**2) / 10.0 ** (float(snr_db) / 10.0)
        audio = audio + rng.normal(0.0, math.sqrt(noise_power), n_samples)

    source_global = room_to_global(origin, src[:2])
    return Recording(audio=audio.astype(np.float32), fs=fs, trajectory=traj,
                     source=(float(source_global[0]), float(source_global[1])),
                     source_xyz=tuple(float(v) for v in src), mic_offset=offset, mic_height=height,
                     frame_origin=origin, room_dim=tuple(float(v) for v in dims), rt60=t60,
                     calibrate_t60=bool(calibrate_t60), start_time=t0, update_interval=interval,
                     source_level_dbfs=level, snr_db=None if snr_db is None else float(snr_db),
                     info={"n_updates": len(t_upd), "rir_samples": length, "update_times": t_upd,
                           "responses": responses, "chirp": {"f0": f0, "f1": f1, "period": period}})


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
