"""Reading recordings: robot poses (CSV ``time,x,y,theta`` or TUM trajectory files) and WAV audio.

Poses are returned as a :class:`~mono_ssl.trajectories.Trajectory` (s; m; rad). A missing file is a
:class:`~mono_ssl.errors.UserError`; malformed contents are a :class:`~mono_ssl.errors.MeasurementError`
naming the file and line.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .errors import ConfigError, MeasurementError, UserError
from .trajectories import Trajectory

POSE_FORMATS = ("auto", "csv", "tum")
CSV_COLUMNS = ("time", "x", "y", "theta")


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise UserError(f"{what} file not found: {path}") from None
    except IsADirectoryError:
        raise UserError(f"{what} path is a directory, not a file: {path}") from None
    except UnicodeDecodeError:
        raise MeasurementError(f"{path}: not a text file (cannot decode it as text)") from None
    except OSError as exc:
        raise UserError(f"cannot read {what} file {path}: {exc.strerror}") from None


def _to_trajectory(path: Path, rows: list[tuple[int, list[float]]]) -> Trajectory:
    if not rows:
        raise MeasurementError(f"{path}: no poses in the file")
    for (line_a, a), (line_b, b) in zip(rows, rows[1:]):
        if b[0] <= a[0]:
            raise MeasurementError(f"{path}:{line_b}: pose times must increase strictly; time {b[0]!r} after "
                                   f"{a[0]!r} on line {line_a}")
    data = np.array([r for _, r in rows], dtype=float)
    return Trajectory(data[:, 0], data[:, 1:4])


def _numbers(path: Path, line: int, fields: list[str], names: tuple[str, ...]) -> list[float]:
    out = []
    for name, text in zip(names, fields):
        try:
            value = float(text)
        except ValueError:
            raise MeasurementError(f"{path}:{line}: column {name!r} must be a number, got {text.strip()!r}") from None
        if not math.isfinite(value):
            raise MeasurementError(f"{path}:{line}: column {name!r} must be finite, got {text.strip()!r}")
        out.append(value)
    return out


def read_poses_csv(path: str | Path) -> Trajectory:
    """Poses from a CSV file with a header naming ``time, x, y, theta`` (s, m, m, rad; any column order,
    extra columns ignored)."""
    path = Path(path)
    text = _read_text(path, "poses")
    reader = csv.reader(text.splitlines())
    header: list[str] | None = None
    rows: list[tuple[int, list[float]]] = []
    for line, fields in enumerate(reader, start=1):
        if not fields or not "".join(fields).strip() or fields[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [f.strip().lower() for f in fields]
            missing = [c for c in CSV_COLUMNS if c not in header]
            if missing:
                raise MeasurementError(f"{path}:{line}: the CSV header must name the columns "
                                       f"{', '.join(CSV_COLUMNS)}; missing {', '.join(missing)} "
                                       f"(header: {','.join(fields)})")
            idx = [header.index(c) for c in CSV_COLUMNS]
            continue
        if len(fields) < len(header):
            raise MeasurementError(f"{path}:{line}: expected {len(header)} columns, got {len(fields)}")
        rows.append((line, _numbers(path, line, [fields[i] for i in idx], CSV_COLUMNS)))
    if header is None:
        raise MeasurementError(f"{path}: empty poses file (expected a header time,x,y,theta and rows)")
    return _to_trajectory(path, rows)


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading (rad) about the z axis of the rotation given by a unit quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def read_poses_tum(path: str | Path) -> Trajectory:
    """Poses from a TUM trajectory file: ``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments;
    the planar pose is ``(tx, ty, yaw)``."""
    path = Path(path)
    text = _read_text(path, "poses")
    names = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")
    rows: list[tuple[int, list[float]]] = []
    for line, raw in enumerate(text.splitlines(), start=1):
        stripped = raw.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.replace(",", " ").split()
        if len(fields) != 8:
            raise MeasurementError(f"{path}:{line}: a TUM line has 8 numbers (timestamp tx ty tz qx qy qz qw), "
                                   f"got {len(fields)}")
        t, x, y, _z, qx, qy, qz, qw = _numbers(path, line, fields, names)
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if norm < 1e-9:
            raise MeasurementError(f"{path}:{line}: the quaternion (qx qy qz qw) is zero")
        rows.append((line, [t, x, y, yaw_from_quaternion(qx / norm, qy / norm, qz / norm, qw / norm)]))
    return _to_trajectory(path, rows)


def read_poses(path: str | Path, format: str = "auto") -> Trajectory:
    """Poses from ``path``: ``csv``, ``tum``, or ``auto`` (CSV when the first non-comment line has a comma
    and a letter, i.e. a header; TUM otherwise)."""
    if format not in POSE_FORMATS:
        raise ConfigError(f"poses format must be one of {', '.join(POSE_FORMATS)}; got {format!r}")
    path = Path(path)
    if format == "auto":
        text = _read_text(path, "poses")
        first = next((ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")), "")
        format = "csv" if ("," in first and any(c.isalpha() for c in first)) or path.suffix.lower() == ".csv" \
            else "tum"
    return read_poses_csv(path) if format == "csv" else read_poses_tum(path)


def write_poses_csv(path: str | Path, times: np.ndarray, poses: np.ndarray) -> None:
    """Write poses (N, 3) stamped ``times`` (N,) as a ``time,x,y,theta`` CSV file."""
    times = np.asarray(times, dtype=float)
    poses = np.asarray(poses, dtype=float)
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_COLUMNS)
        for t, (x, y, th) in zip(times, poses):
            writer.writerow([repr(float(t)), repr(float(x)), repr(float(y)), repr(float(th))])


def read_wav(path: str | Path, channel: int = 0) -> tuple[np.ndarray, int]:
    """Read an audio file (any soundfile format) as float64 in [-1, 1]: ``(samples (N,), fs in Hz)``.

    A multichannel file gives channel ``channel`` (0-based).
    """
    import soundfile as sf

    path = Path(path)
    if not path.exists():
        raise UserError(f"audio file not found: {path}")
    if path.is_dir():
        raise UserError(f"audio path is a directory, not a file: {path}")
    try:
        data, fs = sf.read(str(path), dtype="float64", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError) as exc:
        reason = getattr(exc, "error_string", None) or str(exc)  # libsndfile's own text, without the path
        raise MeasurementError(f"{path}: not a readable audio file ({reason.rstrip('.')})") from None
    n_channels = data.shape[1]
    if isinstance(channel, bool) or not isinstance(channel, int) or not 0 <= channel < n_channels:
        raise ConfigError(f"audio channel {channel!r} does not exist in {path}: it has {n_channels} "
                          f"channel{'s' if n_channels != 1 else ''} (0..{n_channels - 1})")
    audio = np.ascontiguousarray(data[:, channel])
    if len(audio) == 0:
        raise MeasurementError(f"{path}: the audio file has no samples")
    if not np.all(np.isfinite(audio)):
        raise MeasurementError(f"{path}: the audio has non-finite samples")
    return audio, int(fs)
