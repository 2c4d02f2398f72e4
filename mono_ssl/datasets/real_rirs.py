"""Measured room impulse responses with known distances: reading a set, and hearing the periodic chirp through it.

A set is a folder of WAV files (one impulse response each, any rate: resampled to 16 kHz) and a ``metadata.csv``
with at least the columns ``file,distance_m,room`` (more are allowed and ignored). :func:`load_rir_set` reads
it, with a one-line :class:`~mono_ssl.errors.UserError` for every problem (no folder, no metadata, a bad row,
a missing or unreadable WAV). :func:`load_recording_set` reads a folder of recordings of the source heard at
known distances (columns ``file,distance_m``) the same way.

What a microphone hears of the periodic source through a RIR is its steady state (:func:`play`): the RIR folded
modulo one period P and circularly convolved with one period of the source
(:func:`mono_ssl.sim.signals.periodic_response`), tiled, scaled to a peak of ``level`` and with white noise of
power ``mean(y^2) / 10^(snr/10)`` added.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError

FS = 16000
REQUIRED_COLUMNS = ("file", "distance_m", "room")


@dataclass(frozen=True)
class MeasuredRir:
    """One measured impulse response (16 kHz, float64) with its loudspeaker-microphone distance (m) and room."""

    file: str
    distance: float
    room: str
    rir: np.ndarray


def _read_wav(path: Path, what: str) -> tuple[np.ndarray, int]:
    """The first channel of a WAV file as float64 and its rate; UserError naming ``what`` if it cannot be read."""
    import soundfile as sf

    try:
        data, fs = sf.read(path, dtype="float64", always_2d=True)
    except (RuntimeError, OSError, sf.LibsndfileError) as exc:
        raise UserError(f"{what}: cannot read {path.name} as audio ({str(exc).splitlines()[0][:120]})") from None
    if data.shape[0] == 0:
        raise UserError(f"{what}: {path.name} holds no samples")
    return data[:, 0], int(fs)


def _to_model_rate(x: np.ndarray, fs: int) -> np.ndarray:
    if fs == FS:
        return x
    from scipy.signal import resample_poly

    ratio = Fraction(FS, fs)
    return resample_poly(x, ratio.numerator, ratio.denominator)


def load_rir_set(folder: str | Path) -> list[MeasuredRir]:
    """Every RIR listed in ``folder/metadata.csv``, in file order, at 16 kHz."""
    return [MeasuredRir(name, distance, extra["room"], rir)
            for name, distance, extra, rir in _read_listed_wavs(folder, REQUIRED_COLUMNS, "RIR")]


@dataclass(frozen=True)
class KnownDistanceRecording:
    """A recording (16 kHz, float64) of the periodic source as heard at a known source-microphone distance (m)."""

    file: str
    distance: float
    audio: np.ndarray


#: Columns a folder of recordings at known distances must have in its ``metadata.csv``.
RECORDING_COLUMNS = ("file", "distance_m")


def load_recording_set(folder: str | Path) -> list[KnownDistanceRecording]:
    """Every recording listed in ``folder/metadata.csv`` (columns ``file,distance_m``; more are allowed and
    ignored), in file order, at 16 kHz, with the same one-line UserErrors as :func:`load_rir_set`."""
    return [KnownDistanceRecording(name, distance, audio)
            for name, distance, _, audio in _read_listed_wavs(folder, RECORDING_COLUMNS, "recording")]


def recordings_along_a_path(audio: np.ndarray, fs: int, times: np.ndarray, poses: np.ndarray,
                            source: tuple[float, float], positions: int = 5, seconds: float = 3.0,
                            start_time: float = 0.0, sensor_offset: tuple[float, float] = (0.0, 0.0),
                            name: str = "recording") -> list[KnownDistanceRecording]:
    """``positions`` recordings at known distances cut from one recording of a moving robot: pieces of
    ``seconds`` centred at evenly spaced times of the span both the audio (sample ``n`` at ``start_time + n /
    fs``) and the poses cover, each labelled with the horizontal sensor-source distance at its centre (the
    sensor at ``sensor_offset`` in the robot frame, the source at ``source``, m). Resampled to 16 kHz. Over a
    piece the distance changes by at most the path length driven in it, which the label leaves as its error.
    UserError when the audio and poses overlap by less than one piece."""
    from ..geometry import interpolate_poses, sensor_positions

    times = np.asarray(times, dtype=float)
    begin = max(float(times[0]), start_time) + seconds / 2
    end = min(float(times[-1]), start_time + len(audio) / fs) - seconds / 2
    if positions < 1 or not seconds > 0:
        raise UserError(f"need one or more positions and pieces longer than 0 s; got {positions} and {seconds!r} s")
    if end < begin:
        raise UserError(f"the audio ({start_time:.3f}..{start_time + len(audio) / fs:.3f} s) and the poses "
                        f"({times[0]:.3f}..{times[-1]:.3f} s) overlap by less than one {seconds:g} s piece")
    centres = np.linspace(begin, end, positions) if positions > 1 else np.array([(begin + end) / 2])
    sensors = sensor_positions(np.atleast_2d(interpolate_poses(times, np.asarray(poses, dtype=float), centres)),
                               sensor_offset)
    half = int(round(seconds * fs / 2))
    out = []
    for centre, sensor in zip(centres, sensors):
        mid = int(round((centre - start_time) * fs))
        piece = np.asarray(audio[mid - half:mid + half], dtype=np.float64)
        distance = float(np.hypot(*(np.asarray(sensor) - np.asarray(source, dtype=float))))
        out.append(KnownDistanceRecording(f"{name}@{centre:.1f}s", distance, _to_model_rate(piece, fs)))
    return out


def _read_listed_wavs(folder: str | Path, columns: tuple[str, ...], noun: str
                      ) -> list[tuple[str, float, dict[str, str], np.ndarray]]:
    """(file, distance, the row's other required columns, 16 kHz samples) of every row of ``folder/metadata.csv``
    with the required ``columns`` (``file``, ``distance_m`` and maybe more, each of them non-empty)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"{noun} folder {folder} not found" if not folder.exists() else f"{folder} is not a folder")
    meta = folder / "metadata.csv"
    if not meta.is_file():
        raise UserError(f"{folder} has no metadata.csv (with columns {','.join(columns)})")
    with meta.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            raise UserError(f"{meta}: missing column(s) {', '.join(missing)} (need {','.join(columns)})")
        rows = list(reader)
    if not rows:
        raise UserError(f"{meta} lists no {noun}s")
    out = []
    for line, row in enumerate(rows, start=2):  # line 1 is the header
        where = f"{meta} line {line}"
        name, text = (row.get(c) or "" for c in ("file", "distance_m"))
        if not name.strip():
            raise UserError(f"{where}: empty file name")
        extra = {c: (row.get(c) or "").strip() for c in columns if c not in ("file", "distance_m")}
        for column, value in extra.items():
            if not value:
                raise UserError(f"{where}: empty {column}")
        try:
            distance = float(text)
        except ValueError:
            distance = math.nan
        if not (math.isfinite(distance) and distance > 0):
            raise UserError(f"{where}: distance_m must be a positive number of metres, got {text!r}")
        path = folder / name.strip()
        if not path.is_file():
            raise UserError(f"{where}: {name.strip()} not found in {folder}")
        samples, fs = _read_wav(path, where)
        if not np.all(np.isfinite(samples)):
            raise UserError(f"{where}: {path.name} holds NaN or infinite samples")
        out.append((name.strip(), distance, extra, _to_model_rate(samples, fs)))
    return out


#: The direct sound of a measured RIR (:func:`direct_sound`): its onset is the first sample within this many dB
#: of the RIR's peak magnitude, and it lasts from ``DIRECT_BEFORE_S`` before to ``DIRECT_AFTER_S`` after it.
DIRECT_ONSET_DB = -20.0
DIRECT_BEFORE_S, DIRECT_AFTER_S = 0.001, 0.002


def direct_sound(rir: np.ndarray, fs: int = FS) -> slice:
    """The samples of ``rir`` that hold its direct sound: from ``DIRECT_BEFORE_S`` before to ``DIRECT_AFTER_S``
    after the onset, the first sample whose magnitude is within ``DIRECT_ONSET_DB`` of the peak; everything after
    it is the reflections and the reverberation."""
    magnitude = np.abs(np.asarray(rir, dtype=np.float64))
    onset = int(np.nonzero(magnitude >= magnitude.max() * 10 ** (DIRECT_ONSET_DB / 20))[0][0])
    return slice(max(onset - int(round(DIRECT_BEFORE_S * fs)), 0), onset + int(round(DIRECT_AFTER_S * fs)))


def segment_starts(total: int, n: int, count: int, seed: Any) -> np.ndarray:
    """``count`` start samples of ``n``-sample windows in a ``total``-sample signal, uniform over the places a
    whole window fits, from ``numpy.random.default_rng(seed)``."""
    return np.random.default_rng(seed).integers(0, total - n + 1, size=count)


def source_period(wav: str | Path | None = None, period: float = 0.1) -> np.ndarray:
    """One period (``period`` s at 16 kHz) of the periodic source: the project's chirp
    (:func:`mono_ssl.sim.signals.chirp`, a sine sweep 0-8 kHz) or, from ``wav``, its first period."""
    from ..sim.signals import chirp

    if wav is None:
        return chirp(FS, period=period)
    path = Path(wav)
    if not path.is_file():
        raise UserError(f"source WAV {path} not found")
    x, fs = _read_wav(path, "source WAV")
    x = _to_model_rate(x, fs)
    n = int(round(period * FS))
    if len(x) < n:
        raise UserError(f"source WAV {path} is shorter ({len(x)} samples) than one {period:g} s period ({n})")
    return x[:n]


def play(rir: np.ndarray, seconds: float, snr_db: float | None, seed: int, one_period: np.ndarray | None = None,
         level: float = 0.05) -> np.ndarray:
    """``seconds`` of the periodic source (one period ``one_period``, default :func:`source_period`) through
    ``rir`` in steady state, peak ``level``, with white noise at ``snr_db`` dB (None: none), seeded by ``seed``."""
    from ..sim.signals import periodic_response

    one = source_period() if one_period is None else np.asarray(one_period, dtype=float)
    response = periodic_response(rir, one)
    n = int(round(seconds * FS))
    audio = level * response[np.arange(n) % len(response)] / np.max(np.abs(response))
    if snr_db is None:
        return audio
    rng = np.random.default_rng(seed)
    return audio + rng.normal(0.0, np.sqrt(np.mean(audio**2) / 10 ** (snr_db / 10)), n)


@dataclass(frozen=True)
class RirPredictions:
    """A front-end's ranges (m) and sigmas (m) on segments of a RIR set, with each segment's truth, room and file.

    ``skipped`` counts the segments the front-end returned no range for (silence, clipping).
    """

    pred: np.ndarray
    sigma: np.ndarray
    truth: np.ndarray
    room: list[str]
    file: list[str]
    skipped: int


def predict_rirs(frontend: object, rirs: list[MeasuredRir], *, segments: int = 20, window: float = 0.2,
                 seconds: float = 3.0, snr_db: float | None = 30.0, seed: int = 0,
                 one_period: np.ndarray | None = None, progress: bool = False) -> RirPredictions:
    """Run ``frontend`` (``estimate_batch(segments, fs)``) on ``segments`` segments of ``window`` s per RIR.

    RIR i is played for ``seconds`` s (:func:`play`, noise seeded by ``seed + i``); the segments start at
    sample offsets drawn uniformly (seeded by ``seed + i`` too) over the played signal, so they meet the
    source at every phase of its period, as a robot's do.
    """
    from tqdm import tqdm

    n = int(round(window * FS))
    total = int(round(seconds * FS))
    if n > total:
        raise UserError(f"a {window:g} s window does not fit in {seconds:g} s of audio")
    pred, sigma, truth, room, file = [], [], [], [], []
    skipped = 0
    for i, entry in enumerate(tqdm(rirs, desc="RIRs", unit="rir", disable=not progress)):
        audio = play(entry.rir, seconds, snr_db, seed + i, one_period)
        starts = segment_starts(total, n, segments, [seed, i])
        estimates = frontend.estimate_batch([audio[s:s + n] for s in starts], FS)  # type: ignore[attr-defined]
        for est in estimates:
            if est is None:
                skipped += 1
                continue
            pred.append(est.range)
            sigma.append(est.sigma)
            truth.append(entry.distance)
            room.append(entry.room)
            file.append(entry.file)
    return RirPredictions(np.array(pred), np.array(sigma), np.array(truth), room, file, skipped)
