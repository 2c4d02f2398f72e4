"""The Plaza reader (on small files written here, and on Plaza2 when present) and the Plaza example."""

from __future__ import annotations

import importlib.util
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from mono_ssl import MeasurementError, RangeMeasurement, UserError
from mono_ssl.datasets import load_plaza
from mono_ssl.geometry import compose, wrap_angle

PLAZA_DIR = Path(os.environ.get("MONO_SSL_PLAZA_DIR", Path(__file__).resolve().parents[2] / "shared/data/plaza2"))
needs_plaza = pytest.mark.skipif(not (PLAZA_DIR / "Plaza2_TD.txt").is_file(),
                                 reason=f"Plaza2 data not found in {PLAZA_DIR} (set MONO_SSL_PLAZA_DIR)")


# --- small synthetic data sets ---------------------------------------------------------------------------

def _write_small(directory: Path, prefix: str = "Plaza2") -> Path:
    """A tiny valid data set: a robot driving +x at 1 m/s, GT heading stored with the pi offset."""
    times = np.arange(0.0, 5.01, 0.5)
    xs = times.copy()
    files = {
        "GT": ["# time x y theta"] + [f"{t:.3f} {x:.3f} 0.0 {math.pi:.6f}" for t, x in zip(times, xs)],
        "DRp": ["# time x y theta"] + [f"{t:.3f} {x:.3f} 0.0 0.0" for t, x in zip(times, xs)],
        "DR": [f"  {t:.3f}\t0.5\t0.0\t\r" for t in times[1:]],
        "TD": [f"{t + 0.25:.3f} 2 {b} {math.hypot(x + 0.25 - bx, by):.4f}"
               for t, x in zip(times[:-1], xs[:-1]) for b, (bx, by) in ((0, (0.0, 3.0)), (5, (4.0, -2.0)))],
        "TL": ["# beacon_id x y", "0 0.0 3.0", "5.000000 4.0 -2.0"],
    }
    for part, lines in files.items():
        (directory / f"{prefix}_{part}.txt").write_text("\n".join(lines) + "\n")
    return directory


def _replace_line(path: Path, number: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[number - 1] = text
    path.write_text("\n".join(lines) + "\n")


def test_small_dataset_reads_and_fixes_gt_heading(tmp_path):
    data = load_plaza(_write_small(tmp_path))
    assert len(data.ground_truth) == 11 and len(data.dead_reckoning) == 11
    assert data.odometry.shape == (10, 3) and data.ranges.shape == (20, 3)
    assert dict(data.beacons) == {0: (0.0, 3.0), 5: (4.0, -2.0)}
    assert data.beacon_ids == [0, 5]
    np.testing.assert_allclose(wrap_angle(data.ground_truth.poses[:, 2]), 0.0, atol=1e-6)  # pi removed
    assert not data.ranges.flags.writeable
    # poses interpolated to each range's time (0.25 s after a pose row): x = t
    np.testing.assert_allclose(data.range_poses("gt")[:, 0], data.ranges[:, 0], atol=1e-9)
    np.testing.assert_allclose(data.true_ranges(), data.ranges[:, 2], atol=1e-3)


def test_small_dataset_measurements_and_odometry(tmp_path):
    data = load_plaza(_write_small(tmp_path))
    ms = data.range_measurements("dr", sigma=0.7)
    assert len(ms) == 20 and all(isinstance(m, RangeMeasurement) for m in ms)
    assert [m.landmark for m in ms[:2]] == [0, 5] and ms[0].sigma == 0.7
    assert ms[0].robot_pose == pytest.approx((0.25, 0.0, 0.0))
    times, deltas = data.odometry_deltas()
    assert times.shape == (10,) and deltas.shape == (10, 3)
    np.testing.assert_allclose(deltas, [[0.5, 0.0, 0.0]] * 10, atol=1e-12)
    at, deltas = data.odometry_deltas(data.ranges[::2, 0])
    np.testing.assert_allclose(deltas[0], [0.25, 0.0, 0.0], atol=1e-12)  # from the start pose to the first range
    np.testing.assert_allclose(deltas[1:, 0], 0.5, atol=1e-12)
    with pytest.raises(MeasurementError, match="sigma must be finite and > 0 m, got 0"):
        data.range_measurements(sigma=0)
    with pytest.raises(MeasurementError, match="pose source must be one of gt, dr; got 'odom'"):
        data.range_measurements(poses="odom")


def test_missing_directory_and_file(tmp_path):
    with pytest.raises(UserError, match="Plaza data directory not found: .*nowhere"):
        load_plaza(tmp_path / "nowhere")
    _write_small(tmp_path)
    (tmp_path / "Plaza2_TL.txt").unlink()
    with pytest.raises(UserError, match=r"Plaza file not found: .*Plaza2_TL\.txt \(the TL part: beacon, x, y\)"):
        load_plaza(tmp_path)
    with pytest.raises(UserError, match=r"Plaza file not found: .*Other_GT\.txt"):
        load_plaza(tmp_path, prefix="Other")


@pytest.mark.parametrize(
    ("part", "line", "text", "message"),
    [
        ("TD", 3, "1.0 2 0", r"Plaza2_TD\.txt:3: expected 4 columns \(time, sender, beacon, range\), got 3"),
        ("GT", 2, "0.0 0.0 0.0", r"Plaza2_GT\.txt:2: expected 4 columns \(time, x, y, theta\), got 3"),
        ("DR", 4, "2.0 0.5 0.0 7", r"Plaza2_DR\.txt:4: expected 3 columns \(time, distance, dtheta\), got 4"),
        ("GT", 5, "0.2 3.0 0.0 3.14", r"Plaza2_GT\.txt:5: time 0.2 s is not after the previous row's 1.0 s"),
        ("DRp", 3, "0.5 0.5 abc 0.0", r"Plaza2_DRp\.txt:3: not a number: 'abc'"),
        ("DRp", 3, "0.5 0.5 nan 0.0", r"Plaza2_DRp\.txt:3: values must be finite"),
        ("TD", 4, "0.1 2 5 3.0", r"Plaza2_TD\.txt:4: time 0.1 s is not at or after the previous row's 0.75 s"),
        ("TD", 2, "0.25 2 7 3.0", r"Plaza2_TD\.txt:2: beacon 7 is not in Plaza2_TL\.txt \(known: 0, 5\)"),
        ("TD", 2, "0.25 2 0.5 3.0", r"Plaza2_TD\.txt:2: beacon id must be an integer, got 0\.5"),
        ("TD", 2, "0.25 2 0 -1.0", r"Plaza2_TD\.txt:2: range must be >= 0 m, got -1\.0"),
        ("TL", 3, "0 1.0 1.0", r"Plaza2_TL\.txt:3: beacon 0 is listed twice"),
    ],
)
def test_malformed_files_name_file_and_line(tmp_path, part, line, text, message):
    _write_small(tmp_path)
    _replace_line(tmp_path / f"Plaza2_{part}.txt", line, text)
    with pytest.raises(MeasurementError, match=message):
        load_plaza(tmp_path)


def test_file_with_only_comments_is_rejected(tmp_path):
    _write_small(tmp_path)
    (tmp_path / "Plaza2_TL.txt").write_text("# beacon_id x y\n\n")
    with pytest.raises(MeasurementError, match=r"Plaza2_TL\.txt: no data rows"):
        load_plaza(tmp_path)


# --- the real Plaza2 data set ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plaza():
    return load_plaza(PLAZA_DIR)


def _travel_agreement(trajectory) -> float:
    """Mean cosine between the heading and the direction of travel over moving steps."""
    step = np.diff(trajectory.poses[:, :2], axis=0)
    moving = np.hypot(*step.T) > 0.02
    travel = np.arctan2(step[:, 1], step[:, 0])
    return float(np.mean(np.cos(trajectory.poses[:-1, 2] - travel)[moving]))


@pytest.mark.data
@needs_plaza
def test_plaza2_row_counts(plaza):
    assert len(plaza.ground_truth) == 4091 and len(plaza.dead_reckoning) == 4091
    assert plaza.odometry.shape == (4090, 3) and plaza.ranges.shape == (1816, 3)
    assert sorted(plaza.beacons) == [0, 1, 5, 6]
    ids, counts = np.unique(plaza.ranges[:, 1], return_counts=True)
    assert dict(zip(ids.astype(int).tolist(), counts.tolist())) == {0: 424, 1: 472, 5: 488, 6: 432}
    assert 405 < plaza.ground_truth.duration < 415


@pytest.mark.data
@needs_plaza
def test_plaza2_headings_point_along_travel(plaza):
    assert _travel_agreement(plaza.ground_truth) > 0.99
    assert _travel_agreement(plaza.dead_reckoning) > 0.99
    raw = load_plaza(PLAZA_DIR, heading_offset=0.0)
    assert _travel_agreement(raw.ground_truth) < -0.99  # the file's GT heading points backwards


@pytest.mark.data
@needs_plaza
def test_plaza2_ranges_read_long_and_drift(plaza):
    error = plaza.ranges[:, 2] - plaza.true_ranges()
    assert 2.5 < error.mean() < 3.5  # about 3 m long on average
    assert 1.2 < error.std() < 2.0
    scale = np.linalg.lstsq(plaza.true_ranges()[:, None], plaza.ranges[:, 2], rcond=None)[0][0]
    assert 1.05 < scale < 1.09  # the bias is mostly proportional to the distance
    drift = np.hypot(*(plaza.dead_reckoning.poses[-1, :2] - plaza.ground_truth.poses[-1, :2]))
    assert 15.0 < drift < 25.0


@pytest.mark.data
@needs_plaza
def test_plaza2_odometry_deltas_rebuild_dead_reckoning(plaza):
    times, deltas = plaza.odometry_deltas()
    np.testing.assert_allclose(times, plaza.odometry[:, 0], atol=1e-5)  # DR rows are stamped like DRp[1:]
    np.testing.assert_allclose(np.hypot(deltas[:, 0], deltas[:, 1]), plaza.odometry[:, 1], atol=2e-3)
    pose = plaza.dead_reckoning.poses[0]
    for delta in deltas:
        pose = compose(pose, delta)
    np.testing.assert_allclose(pose[:2], plaza.dead_reckoning.poses[-1, :2], atol=1e-6)
    ms = plaza.range_measurements("gt")
    assert len(ms) == 1816 and {m.landmark for m in ms} == {0, 1, 5, 6}
    assert all(b.time >= a.time for a, b in zip(ms, ms[1:]))


def _beacon_errors(plaza, config, order="sorted"):
    """Beacon errors (m) by id of ``build_backend(config)`` fed Plaza2's ranges with ground-truth poses (sigma
    1.5 m) in time order or shuffled, ``batch`` by ``add`` and one solve, the others online; and the backend."""
    from mono_ssl import build_backend

    measurements = plaza.range_measurements("gt")
    if order == "unsorted":
        measurements = [measurements[i] for i in np.random.default_rng(0).permutation(len(measurements))]
    backend = build_backend(config)
    fuse = backend.add if config["type"] == "batch" else backend.update
    for m in measurements:
        fuse(m)
    return {b: backend.estimate(b).error_to(plaza.beacons[b]) for b in plaza.beacon_ids}, backend


@pytest.mark.data
@needs_plaza
@pytest.mark.parametrize("order", ["sorted", "unsorted"])
@pytest.mark.parametrize("name", ["batch", "isam2"])
def test_plaza2_default_smoothers_with_a_range_scale_locate_the_beacons(plaza, name, order):
    # the defaults: no landmark prior, each beacon started by multilateration; Plaza's log interleaves beacons
    errors, backend = _beacon_errors(plaza, {"type": name, "calibration": "scale"}, order)
    assert np.mean(list(errors.values())) <= 0.1, errors  # measured 0.050 either order
    assert max(errors.values()) < 0.15, errors
    assert backend.calibration_estimate()["scale"] == pytest.approx(1.069, abs=0.005)
    for b in plaza.beacon_ids:
        assert backend.estimate(b).info["consistency"]["consistent"], b  # the scale leaves white innovations


@pytest.mark.data
@needs_plaza
@pytest.mark.filterwarnings("ignore:isam2. solver step failed:RuntimeWarning")  # no offset prior: the first
@pytest.mark.parametrize("name", ["batch", "isam2"])                          # steps are indeterminate, retried
def test_plaza2_scale_offset_is_not_dragged_by_a_prior(plaza, name):
    errors, backend = _beacon_errors(plaza, {"type": name, "calibration": "scale_offset"})
    assert np.mean(list(errors.values())) <= 0.1, errors  # measured 0.053
    free, _ = _beacon_errors(plaza, {"type": name, "calibration": "scale_offset", "offset_prior_sigma": None})
    assert all(abs(errors[b] - free[b]) < 1e-3 for b in plaza.beacon_ids)  # the offset's 1 m prior: no pull
    # asked for, the paper's landmark prior (1, 1) ± 1 m pulls every beacon (tens of metres away) by decimetres+
    dragged, _ = _beacon_errors(plaza, {"type": name, "calibration": "scale_offset", "prior": True})
    assert np.mean(list(dragged.values())) > 0.5, dragged  # measured 1.08


@pytest.mark.data
@needs_plaza
@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_plaza2_filters_start_from_the_ranges_with_initial_position_auto(plaza, name):
    paper, _ = _beacon_errors(plaza, {"type": name})
    assert np.mean(list(paper.values())) > 10.0, paper  # from (1, 1) with P = I: measured 20.3
    plain, _ = _beacon_errors(plaza, {"type": name, "initial_position": "auto"})
    assert 2.0 < np.mean(list(plain.values())) < 3.5, plain  # measured 2.85: the ranges' 7 % bias, as uncalibrated
    errors, backend = _beacon_errors(plaza, {"type": name, "initial_position": "auto", "calibration": "scale"})
    assert np.mean(list(errors.values())) <= 0.5, errors  # measured 0.042
    for b in plaza.beacon_ids:
        est = backend.estimate(b)
        assert est.info["range_calibration"]["scale"] == pytest.approx(1.069, abs=0.01), b
        e = np.asarray(est.position) - plaza.beacons[b]
        assert e @ np.linalg.solve(est.covariance, e) < 9.21, b


def _load_example():
    """examples/plaza.py as a module (examples/ is not a package); registered so that dataclasses work."""
    if "plaza_example" in sys.modules:
        return sys.modules["plaza_example"]
    path = Path(__file__).resolve().parents[1] / "examples" / "plaza.py"
    spec = importlib.util.spec_from_file_location("plaza_example", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["plaza_example"] = module
    spec.loader.exec_module(module)
    return module


def test_example_module_loads_and_rejects_missing_data(tmp_path, capsys):
    example = _load_example()
    assert example.main(["--data", str(tmp_path / "nowhere")]) == 1
    assert re.search(r"Plaza data directory not found: .*nowhere", capsys.readouterr().err)


@pytest.fixture(scope="module")
def example():
    return _load_example()


def _by_key(rows):
    return {(r.setting, r.backend, r.calibration): r for r in rows}


@pytest.mark.data
@pytest.mark.slow
@needs_plaza
def test_plaza2_known_poses_calibration_removes_the_range_bias(plaza, example):
    rows = _by_key(example.localise_plaza(plaza, ["ekf", "isam2", "batch"], settings=["gt"]))
    assert len(rows) == 5
    # measured (2-core CPU): 2.85 (ekf), 2.83 (isam2, batch) uncalibrated; 0.05 with scale_offset
    for key in (("gt", "ekf", "-"), ("gt", "isam2", "none"), ("gt", "batch", "none")):
        assert 2.0 < rows[key].mean_error < 3.5, key  # the ~7 % long ranges push every beacon outwards
    for name in ("isam2", "batch"):
        cal = rows[("gt", name, "scale_offset")]
        assert cal.mean_error < 0.2 and max(cal.errors.values()) < 0.3, name
        assert cal.mean_error < rows[("gt", name, "none")].mean_error / 10, name
        assert abs(cal.calibration_values["scale"] - 1.069) < 0.005, name
        assert abs(cal.calibration_values["offset"]) < 3 * cal.calibration_values["offset_sigma"] + 0.05, name
    online, offline = rows[("gt", "isam2", "scale_offset")], rows[("gt", "batch", "scale_offset")]
    assert all(abs(online.errors[b] - offline.errors[b]) < 0.05 for b in plaza.beacon_ids)


@pytest.mark.data
@pytest.mark.slow
@needs_plaza
def test_plaza2_range_only_slam_beats_dead_reckoning(plaza, example):
    rows = _by_key(example.localise_plaza(plaza, ["ekf", "batch"], settings=["slam"]))
    dr_known, slam, cal = rows[("dr-known", "ekf", "-")], rows[("slam", "batch", "none")], rows[("slam", "batch",
                                                                                                  "scale_offset")]
    # measured: DR-known EKF 33.0 m (DR trajectory 27.0 m); SLAM 3.70 m (trajectory 2.45 m); calibrated SLAM
    # 6.46 m but only 0.11 m once turned 9.9 degrees about the start pose
    assert dr_known.mean_error > 20.0 and dr_known.trajectory_error == dr_known.dead_reckoning_error
    assert slam.mean_error < 4.9  # GTSAM's own Plaza2 example: about 4.9 m
    assert slam.trajectory_error < slam.dead_reckoning_error / 5
    assert cal.aligned_error < 0.3 and 5.0 < abs(cal.rotation_deg) < 15.0  # right shape, turned: heading gauge
    assert abs(cal.calibration_values["scale"] - 1.069) < 0.01


@pytest.mark.data
@needs_plaza
def test_plaza2_example_main_prints_the_table(capsys):
    example = _load_example()
    assert example.main(["--data", str(PLAZA_DIR), "--backends", "ekf", "--settings", "gt", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^gt\s+ekf\s+-\s+3\.\d\d\s+3\.\d\d\s+0\.\d\d\s+3\.\d\d\s+2\.\d\d\s", out, re.MULTILINE)
    assert "about 4.9 m" in out


def test_example_rejects_unknown_names(tmp_path, capsys):
    example = _load_example()
    data = load_plaza(_write_small(tmp_path))
    with pytest.raises(UserError, match="unknown backend\\(s\\) kalman; choices: ekf, ukf, isam2, batch"):
        example.localise_plaza(data, ["kalman"])
    assert example.main(["--data", str(tmp_path), "--settings", "odometry"]) == 1
    assert "unknown setting(s) odometry; choices: gt, slam" in capsys.readouterr().err
    assert example.main(["--data", str(tmp_path), "--sigma", "-1"]) == 1
    assert "--sigma must be a finite number > 0 m, got -1.0" in capsys.readouterr().err
