"""The paper authors' released checkpoint read into the project's network, and the ``paper-room`` model.

Their layout differs from the project's in the input channels' order, in how the attention heads are stored,
in the attention's normalisation (over channels per bin) and in the input front (another reflect padding);
the reference outputs of their own code (``../shared/seed_model/reference_outputs.npz``) fix all four.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from frontends.authors import convert_state_dict  # noqa: E402
from frontends.checkpoint import build_model, load_checkpoint, save_checkpoint  # noqa: E402
from frontends.features import front_frames  # noqa: E402
from frontends.filter_attention import FilterAttentionNet  # noqa: E402
from frontends.fused import AudioBody, fuse  # noqa: E402
from frontends.models import MODELS_DIR, model_path  # noqa: E402
from mono_ssl.errors import ConfigError, UserError  # noqa: E402
from mono_ssl.registry import build_frontend  # noqa: E402

SEED_DIR = Path(os.environ.get("MONO_SSL_SEED_DIR", Path(__file__).resolve().parents[2] / "shared/seed_model"))
THEIRS = SEED_DIR / "single-mic-ssl_real_finetune_epoch300.tar"
REFERENCE = SEED_DIR / "reference_outputs.npz"
needs_seed = pytest.mark.skipif(not (THEIRS.is_file() and REFERENCE.is_file()),
                                reason=f"the authors' checkpoint is not in {SEED_DIR}")
#: The acceptance bound on the difference from their code's outputs (m), per segment and per frame.
TOLERANCE = 1e-4
#: A segment whose output moves by more than this (m) when its samples move by one float32 rounding step
#: (relative 1e-7) depends on rounding noise (a pure tone leaves most STFT bins at rounding level, whose
#: phase features are then noise): no other FFT code can reproduce its reference output.
ILL_CONDITIONED = 1e-4

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def reference():
    return np.load(REFERENCE)


@pytest.fixture(scope="module")
def theirs() -> FilterAttentionNet:
    return build_model(load_checkpoint(THEIRS), str(THEIRS))


def _conditioned(model, x: torch.Tensor) -> np.ndarray:
    """Which segments of ``x`` keep their output (to ILL_CONDITIONED) under a 1e-7 relative perturbation."""
    noise = 1e-7 * torch.randn(x.shape, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        moved = (model(x * (1 + noise)) - model(x)).abs().numpy()
    return moved < ILL_CONDITIONED


@pytest.mark.data
@needs_seed
@pytest.mark.parametrize("samples", [3200, 6400])
@pytest.mark.parametrize("literal", [False, True])
def test_their_checkpoint_reproduces_their_outputs_per_segment_and_frame(theirs, reference, samples, literal):
    x = torch.from_numpy(reference[f"inputs_{samples}"])
    theirs.literal = literal
    try:
        with torch.inference_mode():
            frames = theirs.frame_distances(x).numpy()
        conditioned = _conditioned(theirs, x)
    finally:
        theirs.literal = False
    assert frames.shape == reference[f"frames_{samples}"].shape == (8, front_frames(samples, 512, 128, "authors"))
    # Seven of the eight are room audio and noise; the eighth, the sinusoid, is at the mercy of rounding.
    assert conditioned.tolist() == [True] * 7 + [False]
    frame_error = np.abs(frames - reference[f"frames_{samples}"])[conditioned]
    segment_error = np.abs(frames.mean(axis=1) - reference[f"distance_{samples}"])[conditioned]
    assert frame_error.max() < TOLERANCE and segment_error.max() < TOLERANCE


@pytest.mark.data
@needs_seed
def test_the_front_end_runners_on_their_checkpoint_agree_with_their_outputs(theirs, reference):
    fused = fuse(theirs)
    x = torch.from_numpy(reference["inputs_3200"])
    with torch.inference_mode():
        runs = {"fused": fused(x), "dft": AudioBody(fused)(x)}
    with pytest.warns(UserWarning, match="has no sigma calibration"):
        frontend = build_frontend({"type": "neural", "checkpoint": str(THEIRS)})
    estimates = frontend.estimate_batch(list(reference["inputs_3200"][:7]), 16000)
    runs["front-end"] = torch.tensor([e.range for e in estimates])
    for name, out in runs.items():
        assert np.abs(out.numpy()[:7] - reference["distance_3200"][:7]).max() < TOLERANCE, name
    assert {e.sigma for e in estimates} == {1.0}  # the fallback: their file carries no calibration


@pytest.mark.data
@needs_seed
def test_paper_room_is_their_weights_with_a_calibrated_sigma_and_their_licence():
    shipped = load_checkpoint(model_path("paper-room"))
    converted = load_checkpoint(THEIRS)
    # The test's own writer of their layout (below) uses exactly their file's names.
    their_names = set(torch.load(THEIRS, map_location="cpu", weights_only=True)["model"])
    assert set(_authors_layout(FilterAttentionNet())) == their_names
    assert "optimizer" not in shipped and shipped["epoch"] == 315
    assert shipped["model_args"]["front"] == "authors" and shipped["model_args"]["attention_norm"] == "bin"
    assert shipped["state_dict"].keys() == converted["state_dict"].keys()
    assert all(torch.equal(shipped["state_dict"][k], v) for k, v in converted["state_dict"].items())
    licence = (SEED_DIR / "LICENSE").read_bytes()
    assert (MODELS_DIR / "paper_room.LICENSE").read_bytes() == licence
    assert shipped["licence"] == licence.decode().replace("\r\n", "\n")
    assert "Copyright (c) 2025 JiangWAV" in shipped["licence"]
    info = json.loads((MODELS_DIR / "paper_room.json").read_text())
    assert info["sigma_calibration"] == shipped["sigma_calibration"]
    assert info["metrics"]["sigma_calibration_data"]["dataset"] == "sim4"


def test_paper_room_is_chosen_by_name_and_excludes_a_checkpoint():
    if not model_path("paper-room").is_file():
        pytest.skip("the paper-room model is not installed")
    frontend = build_frontend({"type": "neural", "model": "paper-room", "runner": "eager"})
    assert frontend.checkpoint_path == model_path("paper-room") and frontend.describe()["model"] == "paper-room"
    cal = frontend.calibration
    assert frontend.sigma_calibrated and frontend.sigma_for(2.0) == pytest.approx(cal["intercept"] + 2 * cal["slope"])
    with pytest.raises(ConfigError) as err:
        build_frontend({"type": "neural", "model": "paper-room", "checkpoint": "x.pt"})
    assert str(err.value) == ("<config>: keys 'checkpoint' and 'model' of type 'neural' exclude each other; give one "
                              "(got checkpoint 'x.pt' and model 'paper-room')")
    with pytest.raises(ConfigError, match="key 'model' of type 'neural' must be one of 'shipped', 'paper-room'"):
        build_frontend({"type": "neural", "model": "paper-hall"})


def test_a_file_in_neither_format_is_refused_in_one_line(tmp_path):
    path = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3), "step": 4}, path)
    with pytest.raises(UserError) as err:
        load_checkpoint(path)
    assert str(err.value) == (f"checkpoint {path} is not a mono-ssl checkpoint (format 'mono-ssl-checkpoint') nor "
                              f"the paper authors' release (a dict whose 'model' holds their state dict): found a "
                              f"dict with keys 'weights', 'step'")


def _authors_layout(model: FilterAttentionNet) -> dict[str, torch.Tensor]:
    """The authors' state dict of ``model`` (the inverse of the conversion, written out for the test)."""
    sd = model.state_dict()
    out = {"conv1.weight": torch.empty_like(sd["input_conv.weight"])}
    for k in range(4):
        for n in range(16):
            out["conv1.weight"][:, 4 * n + k] = sd["input_conv.weight"][:, 16 * k + n]
    out.update({"conv1.bias": sd["input_conv.bias"], "PReLU.weight": sd["input_act.weight"],
                "conv_out.weight": sd["output_conv.weight"], "conv_out.bias": sd["output_conv.bias"],
                "linear_out.weight": sd["regressor.weight"], "linear_out.bias": sd["regressor.bias"]})
    out.update({f"bn.{f}": sd[f"input_bn.{f}"] for f in ("weight", "bias", "running_mean", "running_var",
                                                          "num_batches_tracked")})
    out.update({k: v for k, v in sd.items() if k.startswith("gru.")})
    for b in range(4):
        p = f"blocks.{b}."
        for theirs, ours in (("conv1.0", "pointwise"), ("conv1.1", "pointwise_bn"), ("conv1.2", "pointwise_act"),
                             ("conv2.0", "fusion"), ("conv2.1", "fusion_bn"), ("conv2.2", "fusion_act")):
            out.update({f"{p}convs.{theirs}.{k.rsplit('.', 1)[1]}": v for k, v in sd.items()
                        if k.startswith(f"{p}filter.{ours}.")})
        out.update({f"{p}convs.filters.{k[len(p) + 16:]}": v for k, v in sd.items()
                    if k.startswith(f"{p}filter.branches.")})
        for theirs, ours, width in (("Queries", "query", 4), ("Keys", "key", 4), ("Values", "value", 8)):
            a = f"{p}attention.{ours}"
            for h in range(4):
                rows = slice(h * width, (h + 1) * width)
                q = f"{p}att.{theirs}.{h}."
                out.update({q + "conv.weight": sd[a + ".weight"][rows], q + "conv.bias": sd[a + ".bias"][rows],
                            q + "act.weight": sd[a + "_act.weight"][h:h + 1],
                            q + "norm.gamma": sd[a + "_norm.weight"][rows].view(1, -1, 1, 1),
                            q + "norm.beta": sd[a + "_norm.bias"][rows].view(1, -1, 1, 1)})
        q = f"{p}att.attn_concat_proj."
        a = f"{p}attention.project"
        out.update({q + "conv.weight": sd[a + ".weight"], q + "conv.bias": sd[a + ".bias"],
                    q + "act.weight": sd[a + "_act.weight"], q + "norm.gamma": sd[a + "_norm.weight"].view(1, -1, 1, 1),
                    q + "norm.beta": sd[a + "_norm.bias"].view(1, -1, 1, 1),
                    f"{p}norm.gamma": sd[f"{p}norm.weight"].view(1, -1, 1, 1),
                    f"{p}norm.beta": sd[f"{p}norm.bias"].view(1, -1, 1, 1)})
    return out


def test_their_layout_maps_back_to_the_same_weights_and_a_bad_file_is_named(tmp_path):
    torch.manual_seed(1)
    model = FilterAttentionNet(front="authors", attention_norm="bin")
    for p in model.parameters():  # every weight distinct, so that a misplaced one shows
        p.data = torch.randn_like(p)
    state = _authors_layout(model)
    assert len(state) == 372 and sum(v.numel() for k, v in state.items() if "running" not in k
                                     and "num_batches" not in k) == 42_911
    converted = convert_state_dict(state)
    assert all(torch.equal(converted[k], v) for k, v in model.state_dict().items())
    path = tmp_path / "theirs.tar"
    torch.save({"model": {k: v for k, v in state.items() if k != "gru.bias_hh_l0"}, "epoch": 3}, path)
    with pytest.raises(UserError) as err:
        load_checkpoint(path)
    assert str(err.value) == (f"checkpoint {path} looks like the paper authors' release, but its weights lack "
                              f"'gru.bias_hh_l0'")
    torch.save({"model": {**state, "extra.weight": torch.zeros(1)}}, path)
    with pytest.raises(UserError) as err:
        load_checkpoint(path)
    assert str(err.value) == (f"checkpoint {path} looks like the paper authors' release, but its weights do not "
                              f"fit: 1 keys have no place in the network: extra.weight")


@pytest.mark.parametrize("samples", [3200, 6400])
def test_the_authors_layout_runs_alike_on_every_path(tmp_path, samples):
    torch.manual_seed(2)
    model = FilterAttentionNet(front="authors", attention_norm="bin")
    with torch.no_grad():
        for bn in [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]:
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.5, 2.0)
        for name, p in model.named_parameters():
            if "norm" in name or "act" in name:
                p.add_(0.3 * torch.randn_like(p))
        model.regressor.bias.fill_(3.0)  # distances well above the ReLU's floor
    model.eval()
    audio = torch.randn(3, samples, generator=torch.Generator().manual_seed(3))
    with torch.inference_mode():
        fast = model(audio)
        model.literal = True
        literal = model(audio)
        fused = fuse(model)
        folded, dft = fused(audio), AudioBody(fused)(audio)
        frames = model.frame_distances(audio)
    assert frames.shape == (3, front_frames(samples, 512, 128, "authors")) == (3, {3200: 29, 6400: 54}[samples])
    for out in (fast, folded, dft):
        assert float((out - literal).abs().max()) < 1e-4
    # The per-bin normalisation is a different function from the per-frame one with the same weights.
    saved = save_checkpoint(tmp_path / "m.pt", model)
    frame_norm = build_model({**load_checkpoint(saved), "model_args": {"front": "authors"}})
    with torch.inference_mode():
        assert float((frame_norm(audio) - literal).abs().max()) > 1e-3
