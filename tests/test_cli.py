"""The ``mono-ssl demo``, ``localize`` and ``compare`` commands on tiny configs, and their bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mono_ssl.cli import main
from mono_ssl.config import load_config
from mono_ssl.io import write_poses_csv
from mono_ssl.paths import configs_dir
from mono_ssl.trajectories import circle

SOURCE = (2.0, 2.5)
BACKENDS = ["ekf", "ukf", "isam2", "batch"]


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line_error(code: int, err: str, command: str, *fragments: str) -> None:
    assert code == 1
    assert err.startswith(f"mono-ssl {command}: error: ")
    assert err.strip().count("\n") == 0, err  # one line, no traceback
    for fragment in fragments:
        assert fragment in err, err


def write_config(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def tiny_demo_text(**replace: str) -> str:
    text = (configs_dir() / "demo_tiny.yaml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


# -------------------------------------------------------------------------------------------- demo
@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--config", "demo_tiny", "--out", str(out)])
    return code, out


def test_demo_writes_results_and_plots(demo_run):
    code, out = demo_run
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["truth"]["source"] == list(SOURCE)
    assert list(results["backends"]) == BACKENDS
    for name, row in results["backends"].items():
        assert row["final_error_m"] < 0.15, name
        assert row["convergence_time_s"] is not None and 0.0 <= row["convergence_time_s"] < 7.9
        assert np.hypot(*(np.array(row["final_position"]) - SOURCE)) == pytest.approx(row["final_error_m"])
        assert row["update_cost_us"] > 0 and row["updates"] == 78 and row["failures"] == 0
    assert results["stream"]["segments"] == 78 and results["stream"]["rejected"] == 0
    assert results["frontend_runner"] is None  # the oracle runs no network
    assert results["timing"]["simulation_s"] > 0
    for png in ("trajectory.png", "error_vs_time.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    with open(out / "estimates.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 * 78 and {r["backend"] for r in rows} == set(BACKENDS)
    last_ekf = [r for r in rows if r["backend"] == "ekf"][-1]
    assert float(last_ekf["error_m"]) == pytest.approx(results["backends"]["ekf"]["final_error_m"], abs=1e-4)


def test_demo_runs_a_neural_checkpoint_online(tmp_path, capsys):
    # Random weights: the check is the plumbing (checkpoint -> front-end -> every backend), not accuracy.
    pytest.importorskip("frontends.neural")
    torch = pytest.importorskip("torch")
    from frontends.checkpoint import save_checkpoint
    from frontends.filter_attention import FilterAttentionNet

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "random.pt", FilterAttentionNet(),
                           extra={"sigma_calibration": {"kind": "affine", "intercept": 0.3, "slope": 0.1,
                                                        "min": 0.1}})
    text = tiny_demo_text(**{"  type: oracle ": f"  type: neural\n  checkpoint: {ckpt}\n#",
                             "  noise_std: 0.05\n  seed: 0\n": ""})
    cfg = write_config(tmp_path, "neural.yaml", text)
    code, out, err = run_cli(capsys, "demo", "--config", str(cfg), "--out", str(tmp_path / "out"),
                             "--backend", "ekf", "isam2")
    assert code == 0, err
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["frontend"]["type"] == "neural"
    assert results["frontend_runner"] == "OnnxRunner"  # onnxruntime: auto, a dependency
    stream = results["stream"]
    assert stream["segments"] == 78 and stream["measured"] + stream["rejected"] == 78
    assert results["backends"]["ekf"]["updates"] == stream["measured"]
    assert "front-end 'neural'" in out


def test_demo_prints_the_table(tmp_path, capsys):
    code, out, _ = run_cli(capsys, "demo", "--config", "demo_tiny", "--out", str(tmp_path), "--backend", "ekf")
    assert code == 0
    header = next(line for line in out.splitlines() if line.startswith("backend"))
    assert "final error (m)" in header and "converged <= 0.5 m (s)" in header and "cost/update (us)" in header
    rows = [line.split()[0] for line in out.splitlines() if line.startswith(("ekf", "ukf", "isam2", "batch"))]
    assert rows == ["ekf"]
    assert list(json.loads((tmp_path / "results.json").read_text())["backends"]) == ["ekf"]


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--config", "no_such_config"], ["config 'no_such_config' not found", "demo_tiny"]),
        (["--config", "demo_tiny", "--backend", "kalman"], ["--backend kalman: not in the config's backends",
                                                            "ekf, ukf, isam2, batch"]),
    ],
)
def test_demo_bad_arguments(capsys, tmp_path, args, fragments):
    code, _, err = run_cli(capsys, "demo", *args, "--out", str(tmp_path))
    assert_one_line_error(code, err, "demo", *fragments)


@pytest.mark.parametrize(
    ("replace", "fragments"),
    [
        ({"  rt60: 0.6\n": "  rt60: 0.6\n  t60: 0.5\n"}, ["demo.yaml:5: unknown key 't60'", "allowed keys: "]),
        ({"seed: 0\n": "sead: 0\n"}, ["unknown key 'sead'"]),
        ({"  rt60: 0.6\n": "  rt60: -1\n"}, ["key 'rt60'", "must be > 0, got -1"]),
        ({"  type: circle\n": "  type: spiral\n"}, ["key 'type' of section 'trajectory' must be one of circle"]),
        ({"  type: oracle ": "  type: oracel "}, ["unknown frontend type 'oracel'", "oracle"]),
        ({"  ekf: ekf\n": "  ekf: kalman\n"}, ["backend 'ekf': 'kalman' is neither a backend config nor a backend"]),
        ({"  ekf: ekf\n": "  ekf: {type: ekf, initial_position: [1, 2, 3]}\n"}, ["'initial_position'"]),
        ({"  position: [2.0, 2.5]": "  position: [9.0, 2.5]"}, ["source_xyz"]),
        ({"  laps: 0.5 ": "  laps: 3.0 ", "  radius: 1.0\n": "  radius: 2.5\n"}, ["trajectory leaves the room"]),
    ],
)
def test_demo_bad_config(capsys, tmp_path, replace, fragments):
    path = write_config(tmp_path, "demo.yaml", tiny_demo_text(**replace))
    code, _, err = run_cli(capsys, "demo", "--config", str(path), "--out", str(tmp_path / "out"))
    assert_one_line_error(code, err, "demo", *fragments)
    assert err.count(str(path)) <= 1, err  # a message names its file once
    assert not (tmp_path / "out" / "results.json").exists()


def test_shipped_configs_parse_and_every_key_is_declared():
    from mono_ssl.comparison import parse_plan
    from mono_ssl.scene import backend_configs, frontend_configs, parse_demo, split_routes

    toa = ["toa-ekf", "toa-ukf", "toa-isam2", "toa-batch"]
    for name, backends in (("demo", [*BACKENDS, "isam2-scale", *toa, "fused-ekf", "fused-isam2"]),
                           ("demo_tiny", BACKENDS)):
        path = configs_dir() / f"{name}.yaml"
        plan = parse_demo(load_config(path), str(path))
        assert plan["source"]["position"] == SOURCE and plan["room"]["dim"] == (5.9, 6.9, 2.9)
        assert list(plan["backends"]) == backends
    demo = parse_demo(load_config(configs_dir() / "demo.yaml"), "demo.yaml")
    assert {k: v["type"] for k, v in demo["frontends"].items()} == {"neural": "neural", "toa": "toa"}
    assert demo["room"]["rt60"] == 0.6 and demo["audio"]["source_clock_ppm"] == 40.0
    assert demo["routes"]["toa-isam2"] == ["toa"] and demo["routes"]["fused-isam2"] == {"neural": 10.0, "toa": 1.0}
    assert demo["every"] == {"neural": 8}
    assert "frontends" not in demo["backends"]["fused-isam2"]
    assert demo["trajectory"].duration == pytest.approx(2 * np.pi / 0.04, abs=0.1)
    plan = parse_plan(load_config(configs_dir() / "compare.yaml"), "compare.yaml")
    assert set(plan["frontends"]) == {"neural", "toa"} and plan["routes"]["fused-isam2"] == {"neural": 20.0, "toa": 1.0}
    assert {"toa-ekf", "toa-isam2", "fused-isam2"} <= set(plan["backends"])
    shipped = load_config(configs_dir() / "localize.yaml")
    _, routes = split_routes(backend_configs(shipped, "localize.yaml"), list(frontend_configs(shipped, "x")))
    assert routes == {"ekf": {"neural": 3.0}, "isam2-scale": {"neural": 10.0}, "toa-isam2": ["toa"],
                      "fused-isam2": {"neural": 10.0, "toa": 1.0}}
    assert plan["sources"] == {"A": (2.0, 2.5), "B": (2.5, 2.5), "C": (1.5, 2.5), "D": (2.0, 2.0)}
    assert plan["windows"] == [0.2, 0.4, 0.6, 0.8]


def test_help_is_instant():
    code = ("import sys, mono_ssl.cli as c; c.main(['demo', '--help'])")
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True)
    assert "--backend" in proc.stdout
    heavy = [m for m in ("torch", "gtsam", "matplotlib", "mono_ssl.sim") if f" {m}\n" in proc.stderr]
    assert heavy == []


# ---------------------------------------------------------------------------------------- localize
LOCALIZE_CONFIG = """\
audio: {channel: 1, start_time: 100.0}
poses: {format: auto}
microphone: {offset: [0.0, 0.0]}
pipeline: {window: 0.2, hop: 0.1, chunk: null}
frontend: {type: oracle, source: [2.0, 2.5], noise_std: 0.05, seed: 0}
backends: {ekf: ekf, isam2: isam2}
truth: TRUTH
scoring: {radius: 0.5}
"""


@pytest.fixture
def recording(tmp_path):
    """A two-channel WAV (channel 0 silent, channel 1 noise) and its poses as CSV and TUM, clock from 100 s."""
    import soundfile as sf

    traj = circle(speed=0.4, laps=0.5)
    n = int(round(traj.duration * 16000))
    audio = np.zeros((n, 2))
    audio[:, 1] = np.random.default_rng(0).normal(0.0, 0.1, n)
    sf.write(tmp_path / "rec.wav", audio, 16000, subtype="FLOAT")
    write_poses_csv(tmp_path / "poses.csv", traj.times + 100.0, traj.poses)
    with open(tmp_path / "poses.tum", "w") as fh:
        for t, (x, y, th) in zip(traj.times + 100.0, traj.poses):
            fh.write(f"{t:.3f} {x:.6f} {y:.6f} 0.0 0.0 0.0 {np.sin(th / 2):.9f} {np.cos(th / 2):.9f}\n")
    return tmp_path


@pytest.mark.parametrize("poses", ["poses.csv", "poses.tum"])
def test_localize_with_truth(capsys, recording, poses):
    cfg = write_config(recording, "loc.yaml", LOCALIZE_CONFIG.replace("TRUTH", "[2.0, 2.5]"))
    out = recording / "out"
    code, stdout, _ = run_cli(capsys, "localize", "--audio", str(recording / "rec.wav"), "--poses",
                              str(recording / poses), "--config", str(cfg), "--out", str(out))
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["channel"] == 1 and results["stream"]["measured"] == 78
    for row in results["backends"].values():
        assert row["final_error_m"] < 0.15
    assert (out / "error_vs_time.png").exists() and (out / "trajectory.png").exists()
    assert "final error (m)" in stdout


def test_localize_without_truth_reports_no_errors(capsys, recording):
    cfg = write_config(recording, "loc.yaml", LOCALIZE_CONFIG.replace("TRUTH", "null"))
    out = recording / "out"
    code, stdout, _ = run_cli(capsys, "localize", "--audio", str(recording / "rec.wav"), "--poses",
                              str(recording / "poses.csv"), "--config", str(cfg), "--out", str(out))
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["truth"] is None
    for row in results["backends"].values():
        assert "final_error_m" not in row
        assert np.hypot(*(np.array(row["final_position"]) - SOURCE)) < 0.15
    assert (out / "trajectory.png").exists() and not (out / "error_vs_time.png").exists()
    assert "final error" not in stdout and "2-sigma (m)" in stdout


@pytest.mark.parametrize(
    ("change", "fragments"),
    [
        ({"audio": "missing.wav"}, ["audio file not found", "missing.wav"]),
        ({"poses": "missing.csv"}, ["poses file not found"]),
        ({"audio": "garbage.wav"}, ["garbage.wav: not a readable audio file"]),
        ({"poses": "backwards.csv"}, ["backwards.csv:4: pose times must increase strictly"]),
        ({"config": "channel: 1, start_time: 100.0|channel: 5, start_time: 100.0"},
         ["audio channel 5 does not exist", "it has 2 channels"]),
        ({"config": "channel: 1, start_time: 100.0|channel: 0, start_time: 100.0"},
         ["no range measurements", "78 rejected by the front-end"]),
        ({"config": "start_time: 100.0|start_time: 0.0"}, ["do not overlap the audio", "audio.start_time"]),
        ({"config": "format: auto|format: bag"}, ["key 'format' of section 'poses' must be one of"]),
        ({"config": "truth: TRUTH|truht: null"}, ["unknown key 'truht'"]),
        ({"config": "truth: TRUTH|truth: [1, 2, 3]"}, ["key 'truth'", "list of 2 numbers"]),
    ],
)
def test_localize_bad_input(capsys, recording, change, fragments):
    (recording / "garbage.wav").write_bytes(b"this is not audio at all")
    (recording / "backwards.csv").write_text("time,x,y,theta\n0,0,0,0\n1,0,0,0\n0.5,0,0,0\n")
    text = LOCALIZE_CONFIG
    if "config" in change:
        old, new = change["config"].split("|")
        text = text.replace(old, new)
    cfg = write_config(recording, "loc.yaml", text.replace("TRUTH", "null"))
    code, _, err = run_cli(capsys, "localize", "--audio", str(recording / change.get("audio", "rec.wav")),
                           "--poses", str(recording / change.get("poses", "poses.csv")), "--config", str(cfg),
                           "--out", str(recording / "out"))
    assert_one_line_error(code, err, "localize", *fragments)
    assert err.count(str(recording)) <= 1, err  # a path is named once


# ----------------------------------------------------------------------------------------- compare
COMPARE_CONFIG = """\
rooms:
  - {dim: [5.9, 6.9, 2.9], rt60: 0.6}
frame_origin: [2.9, 2.0, 0.0]
sources: {A: [2.0, 2.5], B: [2.5, 2.5]}
source_height: 1.2
microphone: {offset: [0.0, 0.0], height: 1.5}
trajectories:
  half: {type: circle, radius: 1.0, speed: 0.4, laps: 0.5}
seeds: [0]
windows: [0.2, 0.4]
audio: {fs: 16000, snr_db: 30.0, update_interval: 0.1}
pipeline: {hop: 0.1}
frontend: {type: oracle, noise_std: 0.1}
backends: {ekf: ekf, isam2: isam2}
scoring: {radius: 0.5}
"""


def test_compare_runs_in_parallel_workers(capsys, tmp_path):
    cfg = write_config(tmp_path, "cmp.yaml", COMPARE_CONFIG)
    out = tmp_path / "out"
    code, stdout, _ = run_cli(capsys, "compare", "--config", str(cfg), "--out", str(out), "--workers", "2")
    assert code == 0
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 2 * 2  # sources x windows x backends
    assert [(r["source"], r["window_s"], r["backend"]) for r in rows[:4]] == [
        ("A", "0.2", "ekf"), ("A", "0.2", "isam2"), ("A", "0.4", "ekf"), ("A", "0.4", "isam2")]
    for r in rows:
        assert float(r["final_error_m"]) < 0.25 and int(r["updates"]) > 70
        assert (float(r["source_x"]), float(r["source_y"])) == {"A": (2.0, 2.5), "B": (2.5, 2.5)}[r["source"]]
    summary = (out / "summary.md").read_text()
    table = [line for line in summary.splitlines() if line.startswith("| ekf") or line.startswith("| isam2")]
    assert len(table) == 4 + 2 and "| ekf | 0.2 | 2 |" in summary  # backend x window, then backend x source
    assert "| backend | A (2, 2.5) | B (2.5, 2.5) |" in summary and "0.2 s: 0.786 m, 0.4 s: 0.585 m" in summary
    assert (out / "boxes.png").read_bytes()[:4] == b"\x89PNG"
    assert "| backend | window (s) |" in stdout


def test_compare_routes_backends_to_their_frontends(capsys, tmp_path):
    text = COMPARE_CONFIG.replace("frontend: {type: oracle, noise_std: 0.1}",
                                  "frontends: {oracle: {type: oracle, noise_std: 0.1}, toa: {type: toa}}").replace(
        "backends: {ekf: ekf, isam2: isam2}",
        "backends: {ekf: {type: ekf, frontends: [oracle]}, toa-ekf: {type: ekf, frontends: [toa]}}").replace(
        "windows: [0.2, 0.4]", "windows: [0.2]").replace("sources: {A: [2.0, 2.5], B: [2.5, 2.5]}",
                                                         "sources: {A: [2.0, 2.5]}").replace(
        "half: {type: circle, radius: 1.0, speed: 0.4, laps: 0.5}", "lap: {type: circle, radius: 1.0, speed: 0.1}")
    cfg = write_config(tmp_path, "cmp.yaml", text)
    out = tmp_path / "out"
    code, _, _ = run_cli(capsys, "compare", "--config", str(cfg), "--out", str(out))
    assert code == 0
    with open(out / "runs.csv") as fh:
        rows = {r["backend"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"ekf", "toa-ekf"}
    assert float(rows["toa-ekf"]["final_error_m"]) < 0.03 and int(rows["toa-ekf"]["updates"]) >= 620
    assert float(rows["ekf"]["final_error_m"]) < 0.25


@pytest.mark.parametrize(
    ("old", "new", "fragments"),
    [
        ("windows: [0.2, 0.4]", "windows: [0.2, -0.4]", ["key 'windows'", "list of numbers > 0"]),
        ("seeds: [0]", "seeds: []", ["key 'seeds'", "non-empty list"]),
        ("sources: {A: [2.0, 2.5], B: [2.5, 2.5]}", "sources: {A: [2.0]}", ["sources.A", "list of 2 numbers"]),
        ("pipeline: {hop: 0.1}", "pipeline: {hop: 0.1, window: 0.3}", ["takes its windows from 'windows:'"]),
        ("backends: {ekf: ekf, isam2: isam2}", "backends: {ekf: {type: ekf, gate: 2.0}}", ["'gate'"]),
        ("rooms:\n", "roms:\n", ["unknown key 'roms'"]),
    ],
)
def test_compare_bad_config(capsys, tmp_path, old, new, fragments):
    assert old in COMPARE_CONFIG
    cfg = write_config(tmp_path, "cmp.yaml", COMPARE_CONFIG.replace(old, new))
    code, _, err = run_cli(capsys, "compare", "--config", str(cfg), "--out", str(tmp_path / "out"))
    assert_one_line_error(code, err, "compare", *fragments)


def test_compare_bad_arguments(capsys, tmp_path):
    cfg = write_config(tmp_path, "cmp.yaml", COMPARE_CONFIG)
    code, _, err = run_cli(capsys, "compare", "--config", str(cfg), "--workers", "0")
    assert_one_line_error(code, err, "compare", "--workers must be >= 1, got 0")
    code, _, err = run_cli(capsys, "compare", "--config", str(tmp_path / "nope.yaml"))
    assert_one_line_error(code, err, "compare", "nope.yaml")


@pytest.mark.slow
def test_localize_a_simulated_recording_with_the_toa_frontend(capsys, tmp_path):
    # A lap of the paper's circle at 0.1 m/s (63 s) in the demo's room, loudspeaker clock 50 ppm fast.
    import soundfile as sf

    from mono_ssl.sim import simulate_recording
    from mono_ssl.sim.recording import global_to_room

    traj = circle(speed=0.1, laps=1.0)
    x, y = global_to_room((2.9, 2.0, 0.0), SOURCE)
    rec = simulate_recording((5.9, 6.9, 2.9), 0.6, (float(x), float(y), 1.2), traj, frame_origin=(2.9, 2.0, 0.0),
                             snr_db=20.0, seed=4, source_clock_ppm=50.0)
    sf.write(tmp_path / "rec.wav", rec.audio, 16000, subtype="FLOAT")
    write_poses_csv(tmp_path / "poses.csv", traj.times, traj.poses)
    cfg = write_config(tmp_path, "loc.yaml", LOCALIZE_CONFIG.replace("TRUTH", "[2.0, 2.5]").replace(
        "audio: {channel: 1, start_time: 100.0}", "audio: {channel: 0, start_time: 0.0}").replace(
        "frontend: {type: oracle, source: [2.0, 2.5], noise_std: 0.05, seed: 0}", "frontend: {type: toa}").replace(
        "backends: {ekf: ekf, isam2: isam2}", "backends: {toa-ekf: ekf, toa-isam2: isam2}"))
    out = tmp_path / "out"
    code, stdout, _ = run_cli(capsys, "localize", "--audio", str(tmp_path / "rec.wav"), "--poses",
                              str(tmp_path / "poses.csv"), "--config", str(cfg), "--out", str(out))
    assert code == 0
    results = json.loads((out / "results.json").read_text())
    assert results["frontend"]["type"] == "toa" and set(results["backends"]) == {"toa-ekf", "toa-isam2"}
    for row in results["backends"].values():
        assert row["final_error_m"] < 0.03 and row["initialised"]
        assert row["clock"]["source_clock_ppm"] == pytest.approx(50.0, abs=1.0)
    assert "front-end 'toa'" in stdout


def test_an_uninitialised_backend_is_reported_as_such_without_error_figures():
    from mono_ssl.pipeline import BackendTrace, RecordingResult, StreamReport, StreamStats
    from mono_ssl.scene import results_table, score_traces

    waiting = BackendTrace("isam2", times=[1.0, 2.0], positions=[np.ones(2), np.ones(2)],
                           covariances=[np.eye(2), np.eye(2)], update_seconds=[1e-4, 1e-4],
                           final_info={"initialised": False})
    done = BackendTrace("ekf", times=[1.0, 2.0], positions=[np.ones(2), np.array([2.0, 2.4])],
                        covariances=[np.eye(2), 0.01 * np.eye(2)], update_seconds=[1e-5, 1e-5])
    result = RecordingResult({"isam2": waiting, "ekf": done}, [], StreamReport(StreamStats(), ()), 2.0)
    scores = score_traces(result, SOURCE, 0.5)
    assert scores["isam2"]["initialised"] is False and scores["isam2"]["final_error_m"] is None
    assert scores["isam2"]["final_nees"] is None and scores["isam2"]["mean_error_m"] is None
    assert scores["ekf"]["initialised"] is True and scores["ekf"]["final_error_m"] == pytest.approx(0.1)
    table = results_table(scores, 0.5)
    row = next(line for line in table.splitlines() if line.startswith("isam2"))
    assert "not initialised" in row and "never" not in row and "1.00" not in row


def test_simulate_writes_a_recording_and_poses_that_localize_reads(capsys, tmp_path):
    import soundfile as sf

    from mono_ssl import scene
    from mono_ssl.io import read_poses

    wav, poses = tmp_path / "rec" / "rec.wav", tmp_path / "rec" / "poses.csv"
    code, out, _ = run_cli(capsys, "simulate", "--config", "demo_tiny", "--recording", str(wav), "--poses", str(poses))
    assert code == 0
    assert f"next: mono-ssl localize --audio {wav} --poses {poses}" in out
    plan = scene.parse_demo(load_config(configs_dir() / "demo_tiny.yaml"), "demo_tiny")
    expected = scene.simulate_plan(plan)
    audio, fs = sf.read(str(wav), dtype="float64")
    assert fs == expected.fs and audio.shape == expected.audio.shape
    np.testing.assert_allclose(audio, expected.audio, atol=1e-7)  # float32 on disk
    trajectory = read_poses(poses)
    assert trajectory.times[0] == 0.0
    np.testing.assert_allclose(trajectory.times, expected.trajectory.times - expected.trajectory.times[0])
    np.testing.assert_allclose(trajectory.poses, expected.trajectory.poses)
    cfg = write_config(tmp_path, "loc.yaml", LOCALIZE_CONFIG.replace("TRUTH", "[2.0, 2.5]").replace(
        "audio: {channel: 1, start_time: 100.0}", "audio: {channel: 0, start_time: 0.0}").replace(
        "backends: {ekf: ekf, isam2: isam2}", "backends: {ekf: ekf}"))
    code, _, _ = run_cli(capsys, "localize", "--audio", str(wav), "--poses", str(poses), "--config", str(cfg),
                         "--out", str(tmp_path / "out"))
    assert code == 0
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["backends"]["ekf"]["final_error_m"] < 0.1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--recording", "r.wav"], "a recording needs both --recording OUT.wav and --poses OUT.csv"),
        (["--recording", "r.wav", "--poses", "p.csv", "--limit", "3"],
         "--limit belong to data sets, not to --recording/--poses"),
        (["--recording", ".", "--poses", "p.csv"], "--recording .: is a directory, not a file"),
        (["--out", "x"], "give --config and --out for a data set, or --recording and --poses for a recording"),
    ],
)
def test_simulate_bad_arguments(capsys, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, "simulate", *args)
    assert_one_line_error(code, err, "simulate", message)
    assert not (tmp_path / "r.wav").exists() and not (tmp_path / "p.csv").exists()


def test_demo_refuses_an_output_path_that_is_a_file_before_simulating(capsys, tmp_path):
    target = tmp_path / "results.json"
    target.write_text("{}")
    code, out, err = run_cli(capsys, "demo", "--out", str(target))
    assert_one_line_error(code, err, "demo", f"--out {target}: is a file, not a directory")
    assert "simulating" not in out and target.read_text() == "{}"


def test_demo_backend_is_repeatable_and_the_wrote_line_names_every_file(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "demo", "--config", "demo_tiny", "--out", str(tmp_path), "--backend", "ekf",
                           "--backend", "isam2")
    assert code == 0
    assert list(json.loads((tmp_path / "results.json").read_text())["backends"]) == ["ekf", "isam2"]
    wrote = out.strip().splitlines()[-1].split("wrote ", 1)[1].split(", ")
    assert wrote[0] == str(tmp_path / "results.json")
    assert sorted(Path(name).name for name in wrote) == sorted(p.name for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--audio", "missing.wav", "--poses", "poses.csv"], "audio file not found: missing.wav"),
        (["--audio", "rec.wav", "--poses", "backwards.csv"],
         "backwards.csv:4: pose times must increase strictly; time 0.5 after 1.0 on line 3"),
        (["--audio", "rec.wav", "--poses", "poses.csv", "--threads", "0"], "--threads must be >= 1, got 0"),
        (["--audio", "rec.wav", "--poses", "poses.csv", "--out", "rec.wav"], "--out rec.wav: is a file, not a "
                                                                              "directory"),
    ],
)
def test_localize_reports_bad_input_before_building_the_neural_frontend(recording, args, message):
    # The shipped localize.yaml runs the neural front-end, whose construction loads torch: a bad input
    # must be reported before that.
    (recording / "backwards.csv").write_text("time,x,y,theta\n0,0,0,0\n1,0,0,0\n0.5,0,0,0\n")
    script = ("import sys; from mono_ssl.cli import main; code = main(sys.argv[1:]); "
              "print('torch' in sys.modules, code)")
    proc = subprocess.run([sys.executable, "-c", script, "localize", *args], cwd=recording, capture_output=True,
                          text=True, timeout=120)
    assert proc.stdout.split() == ["False", "1"], proc.stdout + proc.stderr
    assert proc.stderr.strip() == f"mono-ssl localize: error: {message}"


def test_the_tables_report_nees_and_mark_an_inconsistent_run():
    from mono_ssl.comparison import summary_table
    from mono_ssl.scene import results_table

    rows = {"honest": {"final_error_m": 0.3, "mean_error_m": 0.4, "convergence_time_s": 5.0, "final_nees": 2.0,
                       "consistent": True, "update_cost_us": 10.0, "final_position": [2.3, 2.5], "updates": 9},
            "overconfident": {"final_error_m": 2.8, "mean_error_m": 2.2, "convergence_time_s": None,
                              "final_nees": 723.0, "consistent": False, "update_cost_us": 10.0,
                              "final_position": [-0.8, 2.3], "updates": 9}}
    lines = results_table(rows, 0.5).splitlines()
    assert "final NEES" in lines[0]
    assert " 2  " in lines[2] and "inconsistent" not in lines[2]
    assert "723 inconsistent" in lines[3]
    runs = [{"backend": "ekf", "window_s": 0.2, "final_error_m": e, "mean_error_m": e, "convergence_time_s": 1.0,
             "final_nees": n} for e, n in ((0.1, 1.0), (0.2, 3.0), (0.3, 50.0))]
    table = summary_table(runs, 0.5).splitlines()
    assert table[0].endswith("| median final NEES | NEES <= 9.21 |")
    assert table[2].endswith("| 3 | 2/3 |")


def test_a_backend_config_scales_the_sigmas_of_the_frontends_it_names():
    from mono_ssl.config import parse_config_text
    from mono_ssl.errors import ConfigError
    from mono_ssl.scene import split_routes

    configs = {"fused": {"type": "isam2", "frontends": ["neural", "toa"], "sigma_scale": {"neural": 10}},
               "toa": {"type": "isam2", "frontends": ["toa"]}, "all": {"type": "ekf"}}
    cleaned, routes = split_routes(configs, ["neural", "toa"])
    assert routes == {"fused": {"neural": 10.0, "toa": 1.0}, "toa": ["toa"]}
    assert cleaned["fused"] == {"type": "isam2"} and cleaned["all"] == {"type": "ekf"}
    for text, message in (("b: {type: ekf, sigma_scale: {neural: 2}}", "key 'sigma_scale' of backend 'b' needs "
                                                                         "'frontends'"),
                          ("b: {type: ekf, frontends: [toa], sigma_scale: {neural: 2}}",
                           "key 'sigma_scale' of backend 'b' must map some of its front-ends 'toa' to factors > 0"),
                          ("b: {type: ekf, frontends: [toa], sigma_scale: {toa: -1}}", "to factors > 0; got")):
        with pytest.raises(ConfigError, match=message):
            split_routes(parse_config_text(text, "x.yaml"), ["neural", "toa"])


def test_a_frontend_entry_says_how_often_it_runs_and_the_frontend_never_sees_the_key():
    from mono_ssl.config import parse_config_text
    from mono_ssl.errors import ConfigError
    from mono_ssl.scene import build_frontends, frontend_every

    configs = {"neural": {"type": "oracle", "source": [2.0, 2.5], "every": 4}, "toa": {"type": "toa"}}
    assert frontend_every(configs) == {"neural": 4}
    built = build_frontends(configs)  # the oracle would refuse an unknown key 'every'
    assert set(built) == {"neural", "toa"} and configs["neural"]["every"] == 4
    for bad in ("0", "2.5", "true", "'4'"):
        with pytest.raises(ConfigError, match=r"x.yaml.*key 'every' of front-end 'neural' must be a whole number of "
                                              r"segments >= 1 \(the front-end runs on every k-th segment\), got"):
            frontend_every(parse_config_text(f"neural: {{type: neural, every: {bad}}}", "x.yaml"))


@pytest.mark.parametrize("truth", ["[2.0, 2.5]", "null"])
def test_localize_backend_is_repeatable_and_the_wrote_line_names_every_file(capsys, recording, truth):
    cfg = write_config(recording, "loc.yaml", LOCALIZE_CONFIG.replace("TRUTH", truth).replace(
        "backends: {ekf: ekf, isam2: isam2}", "backends: {ekf: ekf, ukf: ukf, isam2: isam2}"))
    out = recording / "out"
    code, stdout, _ = run_cli(capsys, "localize", "--audio", str(recording / "rec.wav"), "--poses",
                              str(recording / "poses.csv"), "--config", str(cfg), "--out", str(out),
                              "--backend", "isam2", "--backend", "ekf")
    assert code == 0
    assert list(json.loads((out / "results.json").read_text())["backends"]) == ["isam2", "ekf"]
    wrote = stdout.strip().splitlines()[-1].split("wrote ", 1)[1].split(", ")
    assert wrote[0] == str(out / "results.json")
    assert sorted(Path(name).name for name in wrote) == sorted(p.name for p in out.iterdir())
    assert ("error_vs_time.png" in wrote) == (truth != "null")
