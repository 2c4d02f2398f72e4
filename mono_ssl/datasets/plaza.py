"""Reader for the Plaza range-only data sets (Djugash, Singh et al., CMU; shipped with GTSAM's examples).

A wheeled robot ranges with a radio to a few fixed beacons while logging wheel/gyro dead reckoning and
surveyed ground truth. A data set is a directory of whitespace-separated text files named
``<prefix>_<part>.txt`` (``#`` starts a comment line):

===========  =========================================================================
part         columns
===========  =========================================================================
``GT``       time (s), x (m), y (m), theta (rad): ground-truth poses
``DRp``      time, x, y, theta: dead-reckoned poses (first row is the start pose)
``DR``       time, distance travelled since the previous row (m), heading change (rad)
``TD``       time (s), sender id (the robot), beacon id, measured range (m)
``TL``       beacon id, x (m), y (m): surveyed beacon positions
===========  =========================================================================

Quirks handled here (measured on Plaza2, see the data set's README): the ground-truth heading points
*opposite* to the direction of travel, so :func:`load_plaza` adds ``heading_offset`` (pi by default) to it;
range and pose timestamps are not aligned, so measurements get poses interpolated to each range's time.
Quirks left to the estimator: the ranges read about 3 m long on average (about 7 % of the distance),
with a spread growing with the distance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from ..errors import MeasurementError, UserError
from ..geometry import between, wrap_angle
from ..trajectories import Trajectory
from ..types import RangeMeasurement

#: Column names of each part, in file order.
COLUMNS: dict[str, tuple[str, ...]] = {
    "GT": ("time", "x", "y", "theta"),
    "DRp": ("time", "x", "y", "theta"),
    "DR": ("time", "distance", "dtheta"),
    "TD": ("time", "sender", "beacon", "range"),
    "TL": ("beacon", "x", "y"),
}
POSE_SOURCES = ("gt", "dr")


def _read_table(path: Path, part: str) -> tuple[np.ndarray, list[int]]:
    """The numeric rows of ``path`` as an (N, columns) array, and each row's 1-based line number."""
    columns = COLUMNS[part]
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"Plaza file not found: {path} (the {part} part: {', '.join(columns)})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"cannot read Plaza file {path}: {exc}") from None
    rows: list[list[float]] = []
    lines: list[int] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != len(columns):
            raise MeasurementError(f"{path}:{number}: expected {len(columns)} columns ({', '.join(columns)}), "
                                   f"got {len(fields)}")
        try:
            values = [float(f) for f in fields]
        except ValueError:
            bad = next(f for f in fields if not _is_float(f))
            raise MeasurementError(f"{path}:{number}: not a number: {bad!r}") from None
        if not all(math.isfinite(v) for v in values):
            raise MeasurementError(f"{path}:{number}: values must be finite, got {line.strip()!r}")
        rows.append(values)
        lines.append(number)
    if not rows:
        raise MeasurementError(f"{path}: no data rows (expected columns {', '.join(columns)})")
    return np.array(rows, dtype=float), lines


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_times(path: Path, table: np.ndarray, lines: list[int], strict: bool) -> None:
    """MeasurementError naming the first row whose time does not follow the previous row's."""
    steps = np.diff(table[:, 0])
    bad = steps <= 0 if strict else steps < 0
    if np.any(bad):
        k = int(np.argmax(bad)) + 1
        order = "after" if strict else "at or after"
        raise MeasurementError(f"{path}:{lines[k]}: time {float(table[k, 0])!r} s is not {order} the previous row's "
                               f"{float(table[k - 1, 0])!r} s (times must {'increase' if strict else 'not decrease'})")


def _integer_id(path: Path, line: int, value: float) -> int:
    if value != round(value):
        raise MeasurementError(f"{path}:{line}: beacon id must be an integer, got {float(value)!r}")
    return int(round(value))


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)  # eq=False: arrays have no single truth value; compare by identity
class PlazaData:
    """One Plaza data set, read by :func:`load_plaza`. Units: s, m, rad.

    ``ground_truth`` and ``dead_reckoning`` are :class:`~mono_ssl.trajectories.Trajectory` objects whose
    headings point along the direction of travel. ``odometry`` is the raw DR table ``(N, 3)``: time,
    distance since the previous row, heading change. ``ranges`` is ``(M, 3)``: time, beacon id, measured
    range. ``beacons`` maps each beacon id to its surveyed ``(x, y)``. Arrays are read-only.
    """

    ground_truth: Trajectory
    dead_reckoning: Trajectory
    odometry: np.ndarray
    ranges: np.ndarray
    beacons: Mapping[int, tuple[float, float]]
    source: str = ""

    @property
    def beacon_ids(self) -> list[int]:
        """Beacon ids in order of their first range measurement."""
        _, first = np.unique(self.ranges[:, 1], return_index=True)
        return [int(self.ranges[i, 1]) for i in sorted(first)]

    def poses(self, source: str = "gt") -> Trajectory:
        """The ground-truth (``"gt"``) or dead-reckoned (``"dr"``) trajectory."""
        if source not in POSE_SOURCES:
            raise MeasurementError(f"pose source must be one of {', '.join(POSE_SOURCES)}; got {source!r}")
        return self.ground_truth if source == "gt" else self.dead_reckoning

    def range_poses(self, source: str = "gt") -> np.ndarray:
        """Robot poses ``(M, 3)`` interpolated to each range's time from ``source`` (``"gt"`` or ``"dr"``)."""
        return np.asarray(self.poses(source).at(self.ranges[:, 0])).reshape(-1, 3)

    def true_ranges(self) -> np.ndarray:
        """Distances (m) from the ground-truth position at each range's time to its surveyed beacon."""
        xy = self.range_poses("gt")[:, :2]
        beacons = np.array([self.beacons[int(b)] for b in self.ranges[:, 1]])
        return np.hypot(*(xy - beacons).T)

    def range_measurements(self, poses: str = "gt", sigma: float = 1.5,
                           sensor_offset: tuple[float, float] = (0.0, 0.0)) -> list[RangeMeasurement]:
        """One :class:`RangeMeasurement` per range row, time-ordered, ``landmark`` = beacon id (int).

        ``poses`` picks the trajectory interpolated to each range's time: ``"gt"`` (ground truth) or
        ``"dr"`` (dead reckoning). ``sigma`` (m) is the standard deviation given to every range; the
        default 1.5 m is the spread measured about the mean on Plaza2. ``sensor_offset`` is the radio's
        ``(x, y)`` in the robot frame (m).
        """
        if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0):
            raise MeasurementError(f"sigma must be finite and > 0 m, got {sigma!r}")
        robot = self.range_poses(poses)
        return [RangeMeasurement(float(t), tuple(p), float(r), float(sigma), sensor_offset=sensor_offset,
                                 landmark=int(b))
                for (t, b, r), p in zip(self.ranges, robot, strict=True)]

    def odometry_deltas(self, times: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """SE(2) odometry increments from dead reckoning, for range-only SLAM.

        Returns ``(times (K,), deltas (K, 3))`` where ``deltas[k]`` is the pose at ``times[k]`` in the frame
        of the pose at the previous time (``between``, x and y in m, theta in rad). Without ``times`` the
        increments join consecutive dead-reckoned poses (the first delta starts at the DR start pose); with
        ``times`` (non-decreasing) the DR trajectory is interpolated there, and the first delta runs from
        the DR start pose to ``times[0]`` — so one pose per range time can be linked by odometry.
        """
        dr = self.dead_reckoning
        if times is None:
            out_times = dr.times[1:]
            at = dr.poses
        else:
            out_times = np.asarray(times, dtype=float).reshape(-1)
            if out_times.size == 0 or not np.all(np.isfinite(out_times)) or np.any(np.diff(out_times) < 0):
                raise MeasurementError("odometry times must be a non-empty, finite, non-decreasing array")
            at = np.vstack([dr.poses[:1], np.asarray(dr.at(out_times)).reshape(-1, 3)])
        deltas = np.array([between(a, b) for a, b in zip(at[:-1], at[1:], strict=True)]).reshape(-1, 3)
        return _frozen(out_times), _frozen(deltas)


def load_plaza(directory: str | Path, prefix: str = "Plaza2", heading_offset: float = math.pi) -> PlazaData:
    """Read a Plaza data set from ``directory`` (files ``<prefix>_GT.txt``, ``_DRp``, ``_DR``, ``_TD``, ``_TL``).

    ``heading_offset`` (rad) is added to the ground-truth heading: Plaza2's GT ``theta`` points opposite
    to the direction of travel, and pi makes it point along it like the dead-reckoned one. Raises
    :class:`UserError` for a missing directory or file, :class:`MeasurementError` naming the file and
    line for wrong column counts, non-numbers, non-monotonic times, negative ranges or unknown beacons.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"Plaza data directory not found: {directory}")
    paths = {part: directory / f"{prefix}_{part}.txt" for part in COLUMNS}
    tables = {part: _read_table(path, part) for part, path in paths.items()}

    for part in ("GT", "DRp", "DR"):
        _check_times(paths[part], *tables[part], strict=True)
    _check_times(paths["TD"], *tables["TD"], strict=False)

    gt = tables["GT"][0].copy()
    gt[:, 3] = wrap_angle(gt[:, 3] + heading_offset)
    drp = tables["DRp"][0]

    tl, tl_lines = tables["TL"]
    beacons: dict[int, tuple[float, float]] = {}
    for (bid, x, y), line in zip(tl, tl_lines, strict=True):
        key = _integer_id(paths["TL"], line, bid)
        if key in beacons:
            raise MeasurementError(f"{paths['TL']}:{line}: beacon {key} is listed twice")
        beacons[key] = (float(x), float(y))

    td, td_lines = tables["TD"]
    ranges = np.column_stack([td[:, 0], td[:, 2], td[:, 3]])
    for row, line in zip(ranges, td_lines, strict=True):
        key = _integer_id(paths["TD"], line, row[1])
        if key not in beacons:
            raise MeasurementError(f"{paths['TD']}:{line}: beacon {key} is not in {paths['TL'].name} "
                                   f"(known: {', '.join(str(b) for b in sorted(beacons))})")
        if row[2] < 0:
            raise MeasurementError(f"{paths['TD']}:{line}: range must be >= 0 m, got {float(row[2])!r}")

    return PlazaData(
        ground_truth=Trajectory(gt[:, 0], gt[:, 1:]),
        dead_reckoning=Trajectory(drp[:, 0], drp[:, 1:]),
        odometry=_frozen(tables["DR"][0]),
        ranges=_frozen(ranges),
        beacons=MappingProxyType(beacons),
        source=str(directory),
    )
