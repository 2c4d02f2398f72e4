"""Localise the four radio beacons of the Plaza2 range-only data set with every backend.

Usage::

    python examples/plaza.py --data ../shared/data/plaza2 [--backends ekf ukf isam2 batch] [--settings gt slam]
                             [--sigma 1.5] [--no-progress]

Two settings, printed as rows of one table of beacon errors (m, from the surveyed positions):

(a) ``gt``: robot poses known, taken from the ground truth interpolated to each range's time.
(b) ``slam``: range-only SLAM from dead reckoning. The smoothers (``isam2``, ``batch``) run with
    ``poses: odometry``: one pose variable per range time, linked by the dead-reckoned SE(2) increment
    since the previous range (:meth:`PlazaData.odometry_deltas`) with the sigmas of :func:`odometry_sigmas`,
    the first pose pinned at the dead-reckoned start pose (which the data set makes equal to the ground
    truth's). The ``traj`` column compares their trajectory with dead reckoning's (``DR``). The filters
    (``ekf``, ``ukf``) cannot estimate poses: they use the dead-reckoned poses *as if they were known*
    (``dr-known`` rows) and inherit its drift.

Range-only SLAM fixes the map's orientation only through the start pose and the integrated odometry
headings, so a SLAM map can be right in shape and still turned about the start pose: ``rot°`` is the
rotation about the start that best fits the surveyed beacons and ``align`` the mean error left after it.

The smoothers also run with ``calibration: scale_offset``: Plaza2's ranges read about 3 m (7 %) long,
which a shared scale and offset absorb; the filters have no calibration state (``-`` in that column).
Every range gets the same sigma (``--sigma``, default 1.5 m: the spread of the raw ranges about their
mean error).

Initial beacon guesses never use the surveyed truth. The smoothers use their own multilateration
initialisation, with no landmark prior (see :func:`smoother_config`). A filter needs a prior mean before
its first update: each beacon's filter starts at the linear multilateration of that beacon's first
measurements, taking the shortest prefix whose sensor positions spread at least ``INIT_SPREAD`` metres in
both directions (about the first 45 s), with an ``INIT_SIGMA``-metre prior standard deviation; it then
fuses all of that beacon's measurements. One filter instance per beacon (a filter's prior is one per
backend, and beacons are independent given the poses).

For reference, GTSAM's own Plaza2 example ends about 4.9 m from the surveyed beacons on average.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mono_ssl import EstimationError, MonoSSLError, UserError, build_backend
from mono_ssl.datasets import PlazaData, load_plaza
from mono_ssl.geometry import multilaterate
from mono_ssl.types import RangeMeasurement

BACKENDS = ("ekf", "ukf", "isam2", "batch")
FILTERS = ("ekf", "ukf")
SMOOTHERS = ("isam2", "batch")
CALIBRATIONS = ("none", "scale_offset")
SETTINGS = ("gt", "slam")
#: Filter initialisation: minimum smaller principal spread (m) of the sensor positions used, and the prior sigma (m).
INIT_SPREAD = 3.0
INIT_SIGMA = 10.0
#: Range standard deviation (m): the spread of Plaza2's ranges about their mean error.
RANGE_SIGMA = 1.5
#: Dead-reckoning noise per odometry increment: sigma_xy = XY_PER_M * distance + XY_FLOOR (m),
#: sigma_theta = TH_PER_RAD * |dtheta| + TH_PER_M * distance + TH_FLOOR (rad).
XY_PER_M, XY_FLOOR = 0.05, 0.005
TH_PER_RAD, TH_PER_M, TH_FLOOR = 0.05, 0.01, 0.001
#: iSAM2 relinearisation threshold (m, rad) and skip used here (see :func:`smoother_config`).
ISAM2_RELINEARIZE_THRESHOLD, ISAM2_RELINEARIZE_SKIP = 0.05, 10


@dataclass(frozen=True)
class PlazaRow:
    """One run: beacon errors (m) by beacon id, their mean, and for SLAM the mean trajectory errors (m)."""

    setting: str
    backend: str
    calibration: str
    errors: dict[int, float]
    mean_error: float
    trajectory_error: float | None = None
    dead_reckoning_error: float | None = None
    calibration_values: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    rotation_deg: float | None = None
    aligned_error: float | None = None


def filter_prior(measurements: Sequence[RangeMeasurement], min_spread: float = INIT_SPREAD) -> np.ndarray:
    """The multilateration of the shortest prefix of ``measurements`` (one beacon) spanning ``min_spread`` m."""
    sensors = np.array([m.sensor_position for m in measurements])
    ranges = np.array([m.range for m in measurements])
    for n in range(3, len(measurements) + 1):
        result = multilaterate(sensors[:n], ranges[:n], min_spread=min_spread)
        if result.ok:
            return result.position
    raise EstimationError(f"the measurements of landmark {measurements[0].landmark!r} never span {min_spread} m in "
                       "two directions; cannot initialise a filter")


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    # delay: the bar appears only if the run lasts longer than 2 s
    return tqdm(total=total, unit="range", desc="plaza", file=sys.stderr, leave=False, delay=2.0)


def run_filter(name: str, data: PlazaData, poses: str, sigma: float, bar=None) -> dict[int, np.ndarray]:
    """Final beacon positions (m) from one ``name`` filter per beacon on ``poses`` ("gt" or "dr")."""
    measurements = data.range_measurements(poses, sigma=sigma)
    out = {}
    for beacon in data.beacon_ids:
        mine = [m for m in measurements if m.landmark == beacon]
        prior = filter_prior(mine)
        backend = build_backend({"type": name, "initial_position": prior.tolist(),
                                 "initial_covariance": [[INIT_SIGMA**2, 0.0], [0.0, INIT_SIGMA**2]]})
        for m in mine:
            backend.update(m)
            if bar is not None:
                bar.update()
        out[beacon] = np.asarray(backend.estimate(beacon).position)
    return out


def odometry_sigmas(delta: np.ndarray) -> tuple[float, float, float]:
    """Standard deviations (m, m, rad) of one dead-reckoned SE(2) increment, growing with its length."""
    dist = math.hypot(delta[0], delta[1])
    sxy = XY_PER_M * dist + XY_FLOOR
    return (sxy, sxy, TH_PER_RAD * abs(delta[2]) + TH_PER_M * dist + TH_FLOOR)


def smoother_config(name: str, slam: bool, calibration: str, data: PlazaData) -> dict:
    """The ``isam2`` / ``batch`` config used here (see the module docstring for each choice)."""
    config = {"type": name, "calibration": calibration,
              # No landmark prior (the default; a prior at a guessed position would pull the beacons towards it).
              "prior": False,
              # Initialise a beacon by multilateration only once its sensor positions spread INIT_SPREAD m.
              "min_spread": INIT_SPREAD}
    if name == "isam2":
        # iSAM2's defaults (1e-3, every update) relinearise hundreds of poses at every SLAM step: 47 s
        # uncalibrated and over 10 min with calibration (measured). These give the same beacons to 1 cm in 10 s / 21 s.
        config.update(relinearize_threshold=ISAM2_RELINEARIZE_THRESHOLD, relinearize_skip=ISAM2_RELINEARIZE_SKIP)
    if slam:
        config.update(poses="odometry", initial_pose=[float(v) for v in data.dead_reckoning.poses[0]])
    return config


def run_smoother(name: str, data: PlazaData, slam: bool, calibration: str, sigma: float,
                 bar=None) -> tuple[dict[int, np.ndarray], dict[str, float], np.ndarray | None]:
    """Beacon positions (m), calibration estimates, and for SLAM the estimated poses (M, 3) at range times.

    ``isam2`` fuses the ranges online (one ``update`` each); ``batch`` queues them all with ``add`` and
    solves once at the end (its ``update`` re-solves from scratch, O(n²) over a log).
    """
    backend = build_backend(smoother_config(name, slam, calibration, data))
    measurements = data.range_measurements("dr" if slam else "gt", sigma=sigma)
    fuse = backend.add if name == "batch" else backend.update
    if slam:  # one pose per range time, linked by the dead-reckoned increment since the previous one
        times, deltas = data.odometry_deltas(data.ranges[:, 0])
    for k, m in enumerate(measurements):
        if slam:
            backend.add_odometry(float(times[k]), deltas[k], odometry_sigmas(deltas[k]))
        fuse(m)
        if bar is not None:
            bar.update()
    out = {b: np.asarray(backend.estimate(b).position) for b in data.beacon_ids}
    values = backend.calibration_estimate() or {}
    trajectory = backend.trajectory()[1][1:] if slam else None  # drop X(0), the start pose before any range
    return out, values, trajectory


def rotation_about(pivot: np.ndarray, estimated: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """The rotation (rad) about ``pivot`` that best maps ``estimated`` points (K, 2) onto ``truth``, and the
    mean error (m) left after applying it.

    Range-only SLAM fixes the map's orientation only through the prior on the first pose and the
    integrated odometry headings, so a map can be right in shape but turned about the start pose; this
    separates that gauge error from the shape error.
    """
    a, b = estimated - pivot, truth - pivot
    angle = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))
    c, s = math.cos(angle), math.sin(angle)
    turned = a @ np.array([[c, s], [-s, c]])
    return angle, float(np.mean(np.hypot(*(turned - b).T)))


def _row(setting: str, backend: str, calibration: str, data: PlazaData, positions: dict[int, np.ndarray],
         seconds: float, values: dict[str, float] | None = None, trajectory: np.ndarray | None = None) -> PlazaRow:
    errors = {b: float(np.hypot(*(positions[b] - np.asarray(data.beacons[b])))) for b in data.beacon_ids}
    traj_err = dr_err = angle = aligned = None
    if setting != "gt":
        truth = data.range_poses("gt")[:, :2]
        dr_err = float(np.mean(np.hypot(*(data.range_poses("dr")[:, :2] - truth).T)))
        traj_err = dr_err if trajectory is None else float(np.mean(np.hypot(*(trajectory[:, :2] - truth).T)))
        ids = data.beacon_ids
        angle, aligned = rotation_about(data.dead_reckoning.poses[0, :2], np.array([positions[b] for b in ids]),
                                        np.array([data.beacons[b] for b in ids]))
        angle = math.degrees(angle)
    return PlazaRow(setting, backend, calibration, errors, float(np.mean(list(errors.values()))), traj_err, dr_err,
                    dict(values or {}), seconds, angle, aligned)


def localise_plaza(data: PlazaData, backends: Sequence[str] = BACKENDS, sigma: float = RANGE_SIGMA,
                   settings: Sequence[str] = SETTINGS, calibrations: Sequence[str] = CALIBRATIONS,
                   progress: bool = False) -> list[PlazaRow]:
    """Every requested backend in each setting (``gt``, ``slam``; see the module docstring), the smoothers with
    each of ``calibrations``; one :class:`PlazaRow` per run, in that order. ``sigma`` is the range sigma (m)."""
    for what, given, allowed in (("backend", backends, BACKENDS), ("setting", settings, SETTINGS),
                                 ("calibration", calibrations, CALIBRATIONS)):
        unknown = [g for g in given if g not in allowed]
        if unknown:
            raise UserError(f"unknown {what}(s) {', '.join(map(str, unknown))}; choices: {', '.join(allowed)}")
    runs = [(setting, b, c) for setting in settings for b in backends
            for c in (calibrations if b in SMOOTHERS else ("-",))]
    bar = _progress(len(runs) * len(data.ranges), progress)
    rows = []
    try:
        for setting, name, calibration in runs:
            start = time.perf_counter()
            if name in FILTERS:
                positions = run_filter(name, data, "gt" if setting == "gt" else "dr", sigma, bar)
                values, trajectory = {}, None
            else:
                positions, values, trajectory = run_smoother(name, data, setting == "slam", calibration, sigma, bar)
            label = "dr-known" if setting == "slam" and name in FILTERS else setting
            rows.append(_row(label, name, calibration, data, positions, time.perf_counter() - start, values,
                             trajectory))
    finally:
        if bar is not None:
            bar.close()
    return rows


def _num(value: float | None, fmt: str = "6.2f") -> str:
    return f"{value:{fmt}}" if value is not None else f"{'-':>6}"


def format_table(rows: Sequence[PlazaRow], beacon_ids: Sequence[int]) -> str:
    """The rows as a text table: per-beacon and mean beacon errors (m), trajectory errors (m), calibration."""
    head = (f"{'setting':<9} {'backend':<7} {'calib':<12} "
            + " ".join(f"{'b' + str(b):>6}" for b in beacon_ids)
            + f" {'mean':>6} {'rot°':>6} {'align':>6} {'traj':>6} {'DR':>6} {'scale':>6} {'offset':>6} {'s':>6}")
    lines = [head]
    for r in rows:
        lines.append(f"{r.setting:<9} {r.backend:<7} {r.calibration:<12} "
                     + " ".join(f"{r.errors[b]:6.2f}" for b in beacon_ids)
                     + f" {r.mean_error:6.2f} {_num(r.rotation_deg, '6.1f')} {_num(r.aligned_error)} "
                     + f"{_num(r.trajectory_error)} {_num(r.dead_reckoning_error)} "
                     + f"{_num(r.calibration_values.get('scale'), '6.3f')} {_num(r.calibration_values.get('offset'))} "
                     + f"{r.seconds:6.1f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, type=Path, help="directory holding Plaza2_*.txt")
    parser.add_argument("--prefix", default="Plaza2", help="file prefix (default Plaza2)")
    parser.add_argument("--backends", nargs="+", default=list(BACKENDS), metavar="NAME",
                        help=f"backends to run (default: {' '.join(BACKENDS)})")
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), metavar="NAME",
                        help="gt: ground-truth poses known; slam: range-only SLAM from dead reckoning (default: both)")
    parser.add_argument("--sigma", type=float, default=RANGE_SIGMA, help=f"range sigma, m (default {RANGE_SIGMA})")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        if not (math.isfinite(args.sigma) and args.sigma > 0):
            raise UserError(f"--sigma must be a finite number > 0 m, got {args.sigma!r}")
        data = load_plaza(args.data, prefix=args.prefix)
        rows = localise_plaza(data, args.backends, args.sigma, args.settings, progress=not args.no_progress)
    except MonoSSLError as exc:
        print(f"plaza: error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.prefix} beacon errors (m) from the surveyed positions; {len(data.ranges)} ranges, "
          f"sigma {args.sigma} m")
    print(format_table(rows, data.beacon_ids))
    print("b<id>, mean: beacon errors. rot°/align: the rotation about the start pose that best fits the map, and the "
          "mean beacon error left after it.\ntraj/DR: mean position error of the estimated / dead-reckoned trajectory "
          "at range times. dr-known: a filter using dead-reckoned poses as if known.\n"
          "Reference: GTSAM's own Plaza2 example ends about 4.9 m from the surveyed beacons on average.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
