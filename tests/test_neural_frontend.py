"""The neural front-ends: segment checks, None cases, errors, resampling, batching and sigma."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy.signal import resample_poly  # noqa: E402

from frontends.audio import SegmentChecks, prepare_segment  # noqa: E402
from frontends.checkpoint import save_checkpoint  # noqa: E402
from frontends.filter_attention import FilterAttentionNet  # noqa: E402
from frontends.neural import SHIPPED_CHECKPOINT, NeuralFrontend  # noqa: E402
from frontends.seldnet import SeldNet  # noqa: E402
from mono_ssl import ConfigError, MeasurementError, RangeEstimate, UserError, build_frontend  # noqa: E402

CALIBRATION = {"kind": "affine", "intercept": 0.3, "slope": 0.1, "min": 0.25}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """Random-weight checkpoints (the shipped model may not exist yet): calibrated, uncalibrated, SeldNet."""
    root = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    model = FilterAttentionNet()
    # One training step so the batch-norm statistics differ from their initial values.
    torch.nn.functional.mse_loss(model(torch.randn(4, 3200)), torch.ones(4)).backward()
    model.eval()
    return {
        "calibrated": str(save_checkpoint(root / "fa.pt", model, extra={"sigma_calibration": CALIBRATION})),
        "plain": str(save_checkpoint(root / "fa_plain.pt", model)),
        "seldnet": str(save_checkpoint(root / "seld.pt", SeldNet().eval(),
                                       extra={"sigma_calibration": CALIBRATION})),
    }


@pytest.fixture(scope="module")
def frontend(checkpoints):
    return build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"]})


def chirp(seconds: float = 0.2, fs: int = 16000, amplitude: float = 0.5) -> np.ndarray:
    t = np.arange(int(round(seconds * fs))) / fs
    return amplitude * np.sin(2 * np.pi * (200 * t + 0.5 * 30000 * t**2)) * np.exp(-t / 0.15)


def full_band_sweep(seconds: float, fs: int = 16000, amplitude: float = 0.5) -> np.ndarray:
    """The system's source signal, dry: a 0-8 kHz linear sweep repeated every 0.1 s."""
    t = (np.arange(int(round(seconds * fs))) / fs) % 0.1
    return amplitude * np.sin(np.pi * (fs / 2) / 0.1 * t**2)


def in_a_room(audio: np.ndarray, t60: float = 0.4, fs: int = 16000) -> np.ndarray:
    """``audio`` through a synthetic reverberant RIR (exponentially decaying noise with a direct path),
    which fills every bin of every frame as a room does."""
    n = int(t60 * fs)
    rir = np.random.default_rng(5).standard_normal(n) * 10 ** (-3 * np.arange(n) / n) * 0.05
    rir[0] = 1.0
    return np.convolve(np.tile(audio, 2), rir)[len(audio):2 * len(audio)]


def test_estimate_gives_a_range_with_the_calibrated_sigma(frontend):
    est = frontend.estimate(chirp(), 16000)
    assert isinstance(est, RangeEstimate)
    assert est.range >= 0
    assert est.sigma == pytest.approx(max(0.25, 0.3 + 0.1 * est.range))
    assert frontend.sigma_calibrated


def test_fused_and_eager_front_ends_agree(checkpoints):
    eager = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "eager"})
    scripted = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "torchscript"})
    for seconds in (0.2, 0.5):
        assert abs(eager.estimate(chirp(seconds), 16000).range - scripted.estimate(chirp(seconds), 16000).range) < 1e-4


def test_onnxruntime_front_end_agrees_with_eager_at_every_length_and_batch(checkpoints):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    eager = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "eager"})
    ort = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "onnxruntime"})
    assert ort.describe()["small_batch_runner"] == "OnnxRunner"
    # The graph's STFT is a DFT convolution: the same values as torch's FFT to float rounding wherever a
    # bin holds signal, as in every frame of the system's 0-8 kHz chirp in a room.
    for seconds in (0.05, 0.2, 0.8):  # one session: batch and sample counts are symbolic in the graph
        audio = in_a_room(full_band_sweep(seconds))
        assert abs(eager.estimate(audio, 16000).range - ort.estimate(audio, 16000).range) < 1e-4
    segments = [in_a_room(full_band_sweep(0.2, amplitude=a)) * np.linspace(1, 0.2, 3200) ** k
                for k, a in enumerate((0.5, 0.3, 0.9))]
    got = [e.range for e in ort.estimate_batch(segments, 16000)]
    assert max(abs(g - e.range) for g, e in zip(got, eager.estimate_batch(segments, 16000))) < 1e-4
    # A bin with no signal holds rounding noise, whose phase differs between any two FFT codes: a dry sweep
    # leaves most bins of each 32 ms frame empty, and the outputs then differ by more (but little).
    for audio in (full_band_sweep(0.2), chirp(0.05)):
        assert abs(eager.estimate(audio, 16000).range - ort.estimate(audio, 16000).range) < 1e-2


def test_the_onnxruntime_runner_without_the_package_names_it(checkpoints, monkeypatch):
    import importlib.util

    monkeypatch.setitem(__import__("sys").modules, "onnxruntime", None)
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "onnxruntime" else real_find_spec(name, *a))
    with pytest.raises(UserError, match=r"needs the 'onnxruntime' package.*pip install onnxruntime onnx"):
        build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "onnxruntime"})


@pytest.mark.parametrize("value", ["yes", "onnx", "fused"])
def test_the_runner_is_one_of_its_choices(checkpoints, value):
    with pytest.raises(ConfigError, match=r"key 'runner' of type 'neural' must be one of 'auto', 'onnxruntime', "
                                          r"'torchscript', 'folded', 'eager'; got '" + value + "'"):
        build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": value})


@pytest.mark.parametrize(
    "audio",
    [np.zeros(3200), np.full(3200, 1e-7), np.array([]), chirp()[:511],
     np.clip(chirp(amplitude=3.0), -1.0, 1.0)],
    ids=["zeros", "silence", "empty", "shorter-than-a-frame", "clipped"],
)
def test_unusable_segments_give_none(frontend, audio):
    assert frontend.estimate(audio, 16000) is None


def test_a_short_segment_after_downsampling_gives_none(frontend):
    assert frontend.estimate(chirp(0.1, fs=44100)[:1200], 44100) is None  # 1200 samples -> 436 at 16 kHz


@pytest.mark.parametrize(
    ("audio", "fs", "message"),
    [
        (np.array([0.1, np.nan] * 400), 16000, "1 NaN or infinite samples|400 NaN"),
        (np.array([0.1, np.inf] * 400), 16000, "NaN or infinite"),
        (np.zeros((2, 2, 800)), 16000, "1-D or \\(samples, channels\\)"),
        (np.zeros((3200, 2)), 16000, "multichannel audio with 2 channels: set the front-end's 'channel'"),
        (np.zeros((2, 3200)), 16000, "looks like \\(channels, samples\\)"),
        ("abc", 16000, "array of numbers"),
        (chirp(), 0, "fs must be a positive integer"),
        (chirp(), 16000.5, "fs must be a positive integer"),
        (chirp(), "16k", "fs must be a positive integer"),
    ],
)
def test_malformed_input_raises_a_measurement_error(frontend, audio, fs, message):
    with pytest.raises(MeasurementError, match=message):
        frontend.estimate(audio, fs)


def test_channel_selects_one_column_of_multichannel_input(checkpoints, frontend):
    stereo = np.stack([chirp(), 0.3 * chirp()[::-1]], axis=1)
    fe = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "channel": 1})
    assert fe.estimate(stereo, 16000).range == pytest.approx(frontend.estimate(stereo[:, 1], 16000).range, abs=1e-6)
    fe3 = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "channel": 3})
    with pytest.raises(MeasurementError, match="channel 3 is out of range for audio with 2 channels"):
        fe3.estimate(stereo, 16000)


def test_other_rates_are_resampled_to_16_khz(frontend):
    audio48 = chirp(fs=48000)
    expected = frontend.estimate(resample_poly(audio48, 1, 3), 16000)
    got = frontend.estimate(audio48, 48000)
    assert got.range == pytest.approx(expected.range, abs=1e-5)
    seg, reason = prepare_segment(chirp(fs=22050), 22050)
    assert reason == "" and seg.dtype == np.float32 and len(seg) == 3200  # 0.2 s at 16 kHz


def test_integer_pcm_is_scaled_to_full_scale(frontend):
    pcm = np.round(chirp() * 32767).astype(np.int16)
    assert frontend.estimate(pcm, 16000).range == pytest.approx(frontend.estimate(pcm / 32768.0, 16000).range,
                                                                abs=1e-6)
    seg, _ = prepare_segment(pcm, 16000)
    assert np.max(np.abs(seg)) <= 1.0


def test_estimate_batch_matches_single_estimates_and_keeps_order(frontend):
    segments = [chirp(0.2), np.zeros(3200), chirp(0.3, amplitude=0.2), chirp(0.2, amplitude=0.1)[::-1], chirp()[:10]]
    batch = frontend.estimate_batch(segments, 16000)
    assert batch[1] is None and batch[4] is None
    for seg, est in zip(segments, batch):
        single = frontend.estimate(seg, 16000)
        assert (est is None) == (single is None)
        if est is not None:
            assert est.range == pytest.approx(single.range, abs=1e-5)


def test_without_calibration_the_fallback_sigma_is_stated_and_flagged(checkpoints):
    with pytest.warns(UserWarning, match="no sigma calibration"):
        fe = build_frontend({"type": "neural", "checkpoint": checkpoints["plain"], "fallback_sigma": 0.8})
    assert not fe.sigma_calibrated
    assert fe.estimate(chirp(), 16000).sigma == 0.8
    assert fe.describe()["sigma"] == "fallback constant"


def test_seldnet_front_end_runs_seldnet_checkpoints_only(checkpoints):
    fe = build_frontend({"type": "seldnet", "checkpoint": checkpoints["seldnet"]})
    est = fe.estimate(chirp(), 16000)
    assert est is not None and est.sigma >= 0.25
    assert fe.estimate(np.zeros(3200), 16000) is None
    with pytest.raises(UserError, match="holds a FilterAttentionNet, but the 'seldnet' front-end runs a SeldNet"):
        build_frontend({"type": "seldnet", "checkpoint": checkpoints["calibrated"]})
    with pytest.raises(ConfigError, match="missing required key 'checkpoint'"):
        build_frontend({"type": "seldnet"})


def test_config_errors_name_the_key(checkpoints):
    with pytest.raises(ConfigError, match="unknown key 'checkpiont'"):
        build_frontend({"type": "neural", "checkpiont": "x.pt"})
    with pytest.raises(ConfigError, match="key 'device'"):
        build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "device": "gpu7"})
    with pytest.raises(ConfigError, match="key 'fallback_sigma'.*> 0"):
        build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "fallback_sigma": 0.0})
    with pytest.raises(UserError, match="not found"):
        build_frontend({"type": "neural", "checkpoint": "/nonexistent/model.pt"})


def test_default_checkpoint_is_the_shipped_model():
    if SHIPPED_CHECKPOINT.is_file():
        fe = build_frontend({"type": "neural"})
        assert fe.checkpoint_path == SHIPPED_CHECKPOINT
        assert fe.sigma_calibrated  # the shipped model states a calibrated sigma
        assert fe.estimate(chirp(), 16000) is not None
    else:
        with pytest.raises(UserError, match="shipped model .* is not installed"):
            NeuralFrontend()


def test_clipping_threshold_is_relative_to_the_peak():
    checks = SegmentChecks()
    sine = 0.9 * np.sin(2 * np.pi * 440 * np.arange(3200) / 16000)
    assert prepare_segment(sine, 16000, checks=checks)[0] is not None  # a clean sine is not clipped
    seg, reason = prepare_segment(np.clip(2 * sine, -0.9, 0.9), 16000, checks=checks)
    assert seg is None and reason.startswith("clipped")
    assert math.isclose(checks.clip_fraction, 0.05)


def test_large_batches_run_the_eager_network_with_the_same_ranges(checkpoints, frontend):
    segments = [chirp(0.2, amplitude=a) * np.cos(np.arange(3200) * a) for a in np.linspace(0.1, 0.9, 6)]
    assert len(segments) > 4  # beyond SMALL_BATCH: the eager network runs
    batch = frontend.estimate_batch(segments, 16000)
    eager = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "eager"})
    for seg, est in zip(segments, batch):
        assert abs(est.range - eager.estimate(seg, 16000).range) < 1e-4
    assert frontend.describe()["small_batch_runner"] == "OnnxRunner"  # onnxruntime: auto, and it is installed
    scripted = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "torchscript"})
    assert scripted.describe()["small_batch_runner"] == "RecursiveScriptModule"
    assert abs(scripted.estimate(segments[0], 16000).range - batch[0].range) < 1e-4
    plain = build_frontend({"type": "neural", "checkpoint": checkpoints["calibrated"], "runner": "folded"})
    assert plain.describe()["small_batch_runner"] == "FusedFilterAttentionNet"
    assert abs(plain.estimate(segments[0], 16000).range - batch[0].range) < 1e-4
