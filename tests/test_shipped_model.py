"""The shipped Filter-Attention model on simulated room audio: its accuracy, its sigma, and its runners.

The audio is the paper's chirp through Sim1's room (FRAM-RIR, T60 0.6 s): 200 segments of 0.2 s drawn
with a fixed seed from the test split (microphones never used in training), as the ``neural`` front-end
receives them.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from frontends.neural import SHIPPED_CHECKPOINT  # noqa: E402
from mono_ssl import build_frontend  # noqa: E402
from mono_ssl.sim.datasets import DistanceDataset  # noqa: E402

N_SEGMENTS = 200
#: Mean absolute error (m) of the shipped model on the segments below is 0.559 m: the bound is 25 % above.
MAE_BOUND = 0.70
#: Fraction of the segments whose error is within the front-end's 2 sigma is 0.96 (a Gaussian: 0.954).
COVERAGE_2SIGMA_MIN = 0.90
#: Largest difference (m) between the runners' ranges on room audio (measured: 1.4e-6 m).
RUNNER_TOLERANCE = 1e-5

pytestmark = [pytest.mark.usefixtures("one_torch_thread"),
              pytest.mark.skipif(not SHIPPED_CHECKPOINT.is_file(), reason="the shipped model is not installed")]


@pytest.fixture(scope="module")
def sim1_test() -> tuple[list[np.ndarray], np.ndarray]:
    """``N_SEGMENTS`` 0.2 s segments of Sim1's test split (a fixed draw) and their distances (m)."""
    data = DistanceDataset("sim1", "test", length=N_SEGMENTS)
    items = [data.item(i) for i in range(N_SEGMENTS)]
    return [audio for audio, _ in items], np.array([info["distance"] for _, info in items])


def test_the_draw_spreads_over_the_split(sim1_test):
    _, truth = sim1_test
    assert len(truth) == N_SEGMENTS
    assert truth.min() < 0.5 and truth.max() > 5.0


def test_shipped_model_accuracy_and_sigma_on_sim1_test_segments(sim1_test, record_property):
    audio, truth = sim1_test
    estimates = build_frontend({"type": "neural"}).estimate_batch(audio, 16000)
    assert all(e is not None for e in estimates)
    pred = np.array([e.range for e in estimates])
    sigma = np.array([e.sigma for e in estimates])
    error = np.abs(pred - truth)
    mae, coverage = float(error.mean()), float(np.mean(error <= 2 * sigma))
    print(f"\nshipped model on {N_SEGMENTS} Sim1 test segments: MAE {mae:.3f} m (bound {MAE_BOUND}), "
          f"2-sigma coverage {coverage:.3f}")
    record_property("mae_m", mae)
    record_property("coverage_2sigma", coverage)
    assert mae <= MAE_BOUND
    assert coverage >= COVERAGE_2SIGMA_MIN


def test_onnxruntime_and_torchscript_runners_give_the_eager_ranges_on_room_audio(sim1_test):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    audio, _ = sim1_test
    long = DistanceDataset("sim1", "test", length=3, segment_seconds=0.8)
    segments = audio[:12] + [long.item(i)[0] for i in range(3)]
    eager = build_frontend({"type": "neural", "runner": "eager"})
    ort = build_frontend({"type": "neural", "runner": "onnxruntime"})
    scripted = build_frontend({"type": "neural", "runner": "torchscript"})
    assert ort.describe()["small_batch_runner"] == "OnnxRunner"
    expected = np.array([eager.estimate(a, 16000).range for a in segments])
    for runner in (ort, scripted):
        single = np.array([runner.estimate(a, 16000).range for a in segments])
        np.testing.assert_allclose(single, expected, rtol=0, atol=RUNNER_TOLERANCE)
    batch = np.array([e.range for e in ort.estimate_batch(audio[:8], 16000)])  # one onnxruntime call
    np.testing.assert_allclose(batch, expected[:8], rtol=0, atol=RUNNER_TOLERANCE)


@pytest.mark.parametrize(("student", "to_mean_bound"), [("distilled", 0.15), ("distilled-wide", 0.2)])
def test_a_distilled_model_follows_its_teachers_mean_with_a_calibrated_sigma(sim1_test, student, to_mean_bound):
    # Trained toward the mean of the shipped and paper-room models (configs/train/distilled.yaml, and from there
    # on the directional rooms, configs/train/distilled_wide.yaml), they read these segments 0.086 m and 0.134 m
    # from that mean, where either teacher is 0.375 m from it; their sigma covers 96 % and 100 % within 2σ (the
    # wide one's is calibrated on rooms up to halls, where its errors are larger: 98 % within 1σ here).
    audio, truth = sim1_test
    ranges = {}
    for name in ("shipped", "paper-room", student):
        fe = build_frontend({"type": "neural", "model": name})
        assert fe.sigma_calibrated
        ranges[name] = fe.estimate_batch(audio, 16000)
    pred = {name: np.array([e.range for e in est]) for name, est in ranges.items()}
    mean = 0.5 * (pred["shipped"] + pred["paper-room"])
    assert np.abs(pred[student] - mean).mean() < to_mean_bound
    assert np.abs(pred["shipped"] - mean).mean() > 0.3
    sigma = np.array([e.sigma for e in ranges[student]])
    assert np.mean(np.abs(pred[student] - truth) <= 2 * sigma) >= COVERAGE_2SIGMA_MIN


def test_the_omni_distilled_model_reads_a_facing_loudspeaker_as_its_teachers_read_an_omnidirectional_one():
    # 48 segments of the directional data set's validation rooms, 45 of them from a loudspeaker facing the
    # microphone, each also heard from an omnidirectional one (teacher_view). The teachers' mean reads the facing
    # loudspeaker at 0.82 x its reading of the omnidirectional one (0.59 m apart on average), distilled-wide
    # (distilled toward that mean on the directional audio) at 0.81 x; distilled-omni at 1.00 x (0.18 m apart).
    data = DistanceDataset("directional", "val", teacher_view="omnidirectional")
    items = [data[i] for i in range(48)]
    facing = np.array([data.item(i)[1]["direct_gain"] > 1.0 for i in range(48)])
    heard = {"directional": [a.numpy() for a, _, _ in items], "omnidirectional": [o.numpy() for _, _, o in items]}
    reads = {}
    for name in ("shipped", "paper-room", "distilled-wide", "distilled-omni"):
        fe = build_frontend({"type": "neural", "model": name})
        for view, audio in heard.items():
            reads[name, view] = np.array([e.range for e in fe.estimate_batch(audio, 16000)])
    mean = {view: 0.5 * (reads["shipped", view] + reads["paper-room", view]) for view in heard}
    target = mean["omnidirectional"]
    assert facing.sum() >= 40
    assert np.median(mean["directional"][facing] / target[facing]) < 0.9
    assert np.median(reads["distilled-wide", "directional"][facing] / target[facing]) < 0.9
    assert 0.95 < np.median(reads["distilled-omni", "directional"][facing] / target[facing]) < 1.05
    gap = {name: np.abs(reads[name, "directional"] - target).mean() for name in ("distilled-wide", "distilled-omni")}
    assert gap["distilled-omni"] < 0.5 * gap["distilled-wide"]
