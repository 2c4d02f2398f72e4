"""The Filter-Attention network, SeldNet, inference folding, checkpoints, model-info and export."""

from __future__ import annotations

import pickle
import sys

import pytest

torch = pytest.importorskip("torch")

from frontends.checkpoint import (  # noqa: E402
    FORMAT,
    MODEL_CLASSES,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from frontends.filter_attention import FilterAttentionNet, count_parameters  # noqa: E402
from frontends.fused import fuse  # noqa: E402
from frontends.seldnet import SeldNet  # noqa: E402
from mono_ssl.cli import main as cli_main  # noqa: E402
from mono_ssl.cli.model_info import model_report  # noqa: E402
from mono_ssl.errors import UserError  # noqa: E402

CALIBRATION = {"kind": "affine", "intercept": 0.2, "slope": 0.05, "min": 0.1}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _audio(batch: int, samples: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(batch, samples, generator=gen) * torch.rand(batch, 1, generator=gen)


@pytest.fixture(scope="module")
def trained_model() -> FilterAttentionNet:
    """A model after a few Adam steps at a high rate: weights and BN statistics away from their init."""
    torch.manual_seed(0)
    model = FilterAttentionNet()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for step in range(3):
        audio = _audio(6, 3200, seed=step)
        opt.zero_grad()
        torch.nn.functional.mse_loss(model(audio), torch.linspace(0.5, 4.0, 6)).backward()
        opt.step()
    return model.eval()


# ----------------------------------------------------------------------------- architecture
def test_parameter_count_is_the_hand_count():
    model = FilterAttentionNet()
    assert count_parameters(model) == 42_911
    assert abs(count_parameters(model) / 43_000 - 1) < 0.01  # the paper's 43k


def test_macs_for_a_0p2_s_segment_are_in_the_paper_band():
    rep = model_report(FilterAttentionNet(), 0.2)
    assert rep["frames"] == 26
    assert 16e6 <= rep["macs"]["total"] <= 18e6
    assert rep["gru_counted"]  # the CPU GRU runs as matrix products the counter sees
    assert rep["fused_macs"] < rep["macs"]["total"]  # 7x15 taps replace 1x3 + 3x7 + 7x15 + fusion


@pytest.mark.parametrize("samples", [512, 1000, 3200, 8000])
def test_output_shapes_follow_the_input_length(samples):
    model = FilterAttentionNet().eval()
    with torch.no_grad():
        frames = model.frame_distances(_audio(2, samples))
        dist = model(_audio(2, samples))
    assert frames.shape == (2, 1 + samples // 128)
    assert dist.shape == (2,)
    assert torch.all(frames >= 0)  # ReLU output


def test_one_dimensional_input_is_a_batch_of_one_and_short_input_is_refused():
    model = FilterAttentionNet().eval()
    with torch.no_grad():
        assert model(torch.randn(3200)).shape == (1,)
    with pytest.raises(ValueError, match="at least n_fft=512 samples"):
        model(torch.randn(1, 511))


def test_output_does_not_depend_on_the_input_level(trained_model):
    audio = _audio(2, 3200)
    with torch.no_grad():
        torch.testing.assert_close(trained_model(audio), trained_model(audio * 37.0), atol=1e-5, rtol=0)


def test_fast_path_equals_literal_path_with_the_same_gradients():
    torch.manual_seed(1)
    model = FilterAttentionNet()
    audio = _audio(4, 3200, seed=3)
    target = torch.tensor([1.0, 2.0, 3.0, 4.0])
    outputs, grads = [], []
    for literal in (True, False):
        model.literal = literal
        model.zero_grad()
        out = model(audio)
        torch.nn.functional.mse_loss(out, target).backward()
        outputs.append(out.detach())
        grads.append({n: p.grad.clone() for n, p in model.named_parameters()})
    torch.testing.assert_close(outputs[0], outputs[1], atol=1e-5, rtol=0)
    for name, g in grads[0].items():
        torch.testing.assert_close(grads[1][name], g, atol=1e-4, rtol=1e-3, msg=name)


@pytest.mark.parametrize("channels_last_grad", [True, False])
def test_depthwise_conv_backward_is_the_exact_gradient(channels_last_grad):
    from frontends.filter_attention import depthwise

    gen = torch.Generator().manual_seed(4)
    # A time-major (B, T, F, C) tensor seen as channels-last (B, C, T, F), as in the fast path.
    x = torch.randn(2, 9, 6, 3, dtype=torch.float64, generator=gen).permute(0, 3, 1, 2).requires_grad_()
    weight = torch.randn(3, 1, 5, 3, dtype=torch.float64, generator=gen, requires_grad=True)
    bias = torch.randn(3, dtype=torch.float64, generator=gen, requires_grad=True)
    probe = torch.randn(2, 3, 9, 6, dtype=torch.float64, generator=gen)
    if channels_last_grad:
        probe = probe.contiguous(memory_format=torch.channels_last)
    (depthwise(x, weight, bias, (2, 1)) * probe).sum().backward()
    expected = torch.autograd.grad((torch.nn.functional.conv2d(x, weight, bias, padding=(2, 1), groups=3)
                                    * probe).sum(), (x, weight, bias))
    for got, want in zip((x.grad, weight.grad, bias.grad), expected):
        torch.testing.assert_close(got, want, atol=1e-10, rtol=0)
    assert torch.autograd.gradcheck(lambda a, w, b: depthwise(a, w, b, (2, 1)),
                                    (x.detach().requires_grad_(), weight, bias))


@pytest.mark.parametrize(("batch", "samples"), [(1, 3200), (3, 5000)])
def test_fused_network_equals_the_eager_one(trained_model, batch, samples):
    fused = fuse(trained_model)
    audio = _audio(batch, samples, seed=7)
    with torch.no_grad():
        eager = trained_model(audio)
        trained_model.literal = True
        literal = trained_model(audio)
        trained_model.literal = False
        folded = fused(audio)
    assert float((folded - eager).abs().max()) < 1e-4
    assert float((folded - literal).abs().max()) < 1e-4


@pytest.mark.parametrize("hop", [128, 160])  # 512 / 128: the radix-4 split; 512 / 160: one DFT conv
def test_dft_features_equal_the_fft_features(hop):
    fused = fuse(FilterAttentionNet(hop=hop).eval())
    assert fused.radix4 == (hop == 128)
    for batch, samples in [(1, 3200), (2, 3263), (3, 700)]:
        audio = _audio(batch, samples, seed=samples)
        with torch.no_grad():
            fft, dft = fused.features(audio), fused.features_dft(audio)
        assert dft.shape == fft.shape == (batch, samples // hop + 1, 16, 64)
        # Features reach ~3 here. sin/cos of the weakest bins amplify float rounding (max ~5e-5 radix-4,
        # ~2e-4 dense); the typical entry agrees to ~2e-7.
        assert float((dft - fft).abs().max()) < 1e-3
        assert float((dft - fft).abs().mean()) < 1e-6


def test_fusing_refuses_a_training_mode_model():
    with pytest.raises(ValueError, match="eval-mode"):
        fuse(FilterAttentionNet().train())


def test_seldnet_counts_and_variable_length():
    model = SeldNet().eval()
    assert count_parameters(model) == 665_641  # the paper's 649k + 2.6 %
    with torch.no_grad():
        for samples in (512, 3200, 7000):
            assert model.frame_distances(_audio(2, samples)).shape == (2, 1 + samples // 256)
            assert model(_audio(2, samples)).shape == (2,)


# ----------------------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip_rebuilds_the_same_model(trained_model, tmp_path):
    opt = torch.optim.Adam(trained_model.parameters())
    path = save_checkpoint(tmp_path / "m.pt", trained_model,
                           extra={"sigma_calibration": CALIBRATION, "optimizer": opt.state_dict(), "epoch": 3,
                                  "history": {"val_mae": [0.5, 0.4]}, "train_config": {"batch": 84}})
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temporary file left behind
    ckpt = load_checkpoint(path)
    assert ckpt["format"] == FORMAT and ckpt["version"] == 1
    assert ckpt["model_class"] == "FilterAttentionNet"
    assert ckpt["sigma_calibration"] == CALIBRATION
    assert ckpt["epoch"] == 3 and ckpt["history"] == {"val_mae": [0.5, 0.4]}
    assert set(ckpt["versions"]) >= {"torch", "mono_ssl"}
    model = build_model(ckpt)
    assert not model.training
    audio = _audio(2, 3200)
    with torch.no_grad():
        torch.testing.assert_close(model(audio), trained_model(audio), atol=0, rtol=0)
    torch.optim.Adam(model.parameters()).load_state_dict(ckpt["optimizer"])


def test_checkpoint_of_seldnet_round_trips(tmp_path):
    torch.manual_seed(0)
    model = SeldNet().eval()
    ckpt = load_checkpoint(save_checkpoint(tmp_path / "s.pt", model))
    assert ckpt["sigma_calibration"] is None
    assert MODEL_CLASSES[ckpt["model_class"]] is SeldNet
    audio = _audio(1, 3200)
    with torch.no_grad():
        torch.testing.assert_close(build_model(ckpt)(audio), model(audio))


def _write_checkpoint_dict(path, **changes):
    model = FilterAttentionNet()
    save_checkpoint(path, model)
    ckpt = torch.load(path, weights_only=True)
    ckpt.update(changes)
    for key in [k for k, v in changes.items() if v is _DROP]:
        del ckpt[key]
    torch.save(ckpt, path)
    return path


_DROP = object()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_text("not a checkpoint\n"), "is not a torch checkpoint"),
        (lambda p: p.write_bytes(b""), "is empty"),
        (lambda p: torch.save({"weights": torch.zeros(3)}, p), "is not a mono-ssl checkpoint"),
        (lambda p: torch.save([1, 2, 3], p), "is not a mono-ssl checkpoint"),
        (lambda p: torch.save(torch.nn.Linear(2, 2), p), "weights_only loading refuses"),
        (lambda p: p.write_bytes(pickle.dumps({"format": FORMAT})), "is not a torch checkpoint"),
        (lambda p: _write_checkpoint_dict(p, version=2), "format version 2"),
        (lambda p: _write_checkpoint_dict(p, model_class="ResNet"), "unknown model_class 'ResNet'"),
        (lambda p: _write_checkpoint_dict(p, state_dict=_DROP), "missing keys: state_dict"),
        (lambda p: _write_checkpoint_dict(p, sigma_calibration={"kind": "affine", "intercept": 0.1,
                                                                 "slope": 0.1, "min": 0.0}), "min must be > 0"),
    ],
)
def test_foreign_or_broken_files_give_a_clear_error_naming_the_path(tmp_path, make, message):
    path = tmp_path / "bad.pt"
    make(path)
    with pytest.raises(UserError, match=message) as info:
        load_checkpoint(path)
    assert str(path) in str(info.value)


def test_truncated_checkpoint_is_reported(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", FilterAttentionNet())
    path.write_bytes(path.read_bytes()[:5000])
    with pytest.raises(UserError, match=r"m\.pt cannot be read \(corrupted, truncated"):
        load_checkpoint(path)


def test_missing_file_and_directory_are_reported(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(UserError, match="is not a file"):
        load_checkpoint(tmp_path)


def test_weights_or_arguments_that_do_not_fit_are_reported(tmp_path):
    path = _write_checkpoint_dict(tmp_path / "a.pt", model_args={"channels": 16})
    with pytest.raises(UserError, match="weights do not fit FilterAttentionNet"):
        build_model(load_checkpoint(path), str(path))
    path = _write_checkpoint_dict(tmp_path / "b.pt", model_args={"layers": 3})
    with pytest.raises(UserError, match="model_args do not fit FilterAttentionNet"):
        build_model(load_checkpoint(path), str(path))


def test_save_rejects_unknown_keys(tmp_path):
    with pytest.raises(ValueError, match="unknown checkpoint keys"):
        save_checkpoint(tmp_path / "m.pt", FilterAttentionNet(), extra={"notes": "x"})


# ----------------------------------------------------------------------------- command line
def test_model_info_prints_parameters_and_macs(capsys, tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", FilterAttentionNet(), extra={"sigma_calibration": CALIBRATION})
    assert cli_main(["model-info", "--checkpoint", str(path)]) == 0
    out = capsys.readouterr().out
    assert "42,911 trainable" in out
    macs = float(out.split("MACs")[1].split()[0])
    assert 16.0 <= macs <= 18.0
    assert "max(0.1, 0.2 + 0.05 * range)" in out
    assert cli_main(["model-info", "--model", "seldnet"]) == 0
    assert "665,641 trainable" in capsys.readouterr().out


def test_model_info_reports_a_bad_checkpoint_in_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("hello")
    assert cli_main(["model-info", "--checkpoint", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not a torch checkpoint" in err


def test_torchscript_export_matches_the_model(trained_model, tmp_path, capsys):
    path = save_checkpoint(tmp_path / "m.pt", trained_model)
    out = tmp_path / "model.ts"
    assert cli_main(["export", "--format", "torchscript", "--checkpoint", str(path), "--out", str(out)]) == 0
    scripted = torch.jit.load(str(out))
    audio = _audio(2, 4000)
    with torch.no_grad():
        assert float((scripted(audio) - trained_model(audio)).abs().max()) < 1e-4


@pytest.mark.parametrize(("model", "missing", "advice"), [
    (FilterAttentionNet, "onnxruntime", "pip install onnxruntime"),
    (SeldNet, "onnxscript", "pip install 'mono-ssl[onnx]'"),  # torch.export's writer; not the FA graph's
])
def test_onnx_export_without_a_package_names_it(tmp_path, capsys, monkeypatch, model, missing, advice):
    monkeypatch.setitem(sys.modules, missing, None)  # import raises ModuleNotFoundError
    path = save_checkpoint(tmp_path / "m.pt", model())
    out = tmp_path / "m.onnx"
    assert cli_main(["export", "--format", "onnx", "--checkpoint", str(path), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"needs the {missing!r} package" in err and advice in err
    assert not out.exists()


@pytest.mark.slow
def test_onnx_export_runs_in_onnxruntime_with_the_same_output(trained_model, tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")
    path = save_checkpoint(tmp_path / "m.pt", trained_model)
    out = tmp_path / "model.onnx"
    assert cli_main(["export", "--format", "onnx", "--checkpoint", str(path), "--out", str(out),
                     "--seconds", "0.3"]) == 0
    assert "wrote" in capsys.readouterr().out
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].shape == ["batch", "samples"]  # any batch, any length
    for seed, (batch, samples) in enumerate([(1, 4800), (1, 3200), (4, 7000)]):
        audio = _audio(batch, samples, seed=seed)
        got = session.run(None, {"audio": audio.numpy()})[0]
        with torch.no_grad():
            expected = trained_model(audio).numpy()
        assert got.shape == (batch,)
        assert float(abs(got - expected).max()) < 1e-4
