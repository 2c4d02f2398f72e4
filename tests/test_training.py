"""Training, checkpoints, resume, DDP and the train / evaluate command lines, on the tiny recipe.

Every run here uses configs/train/tiny.yaml: a small Filter-Attention network on the synthetic stand-in
data set, a few batches per epoch, so that the file runs in seconds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from frontends.checkpoint import load_checkpoint
from mono_ssl.cli import main
from mono_ssl.config import parse_config_text
from mono_ssl.errors import ConfigError
from mono_ssl.sim import DistanceDataset
from mono_ssl.training import (
    EpochSubsetSampler,
    SyntheticDistanceDataset,
    build_network,
    load_train_config,
    parse_train_config,
    save_checkpoint_atomic,
    train,
)

REPO = Path(__file__).resolve().parent.parent
TINY = REPO / "configs" / "train" / "tiny.yaml"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny recipe trained for its 2 epochs, finalised (sigma calibration + test metrics)."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("tiny")
    cfg = load_train_config(TINY)
    result = train(cfg, out, progress=False, log=lambda msg: None)
    return cfg, out, result


def _fixed_batch(cfg, n=32):
    data = SyntheticDistanceDataset("train", cfg["segment_seconds"], 64, cfg["seed"])
    audio, dist = zip(*(data[i] for i in range(n)))
    return torch.stack(audio), torch.stack(dist)


def _mse(model, batch):
    model.eval()
    with torch.no_grad():
        return float(torch.mean((model(batch[0]) - batch[1]) ** 2))


def test_tiny_training_lowers_the_loss_on_a_fixed_batch(tiny_run):
    cfg, _, result = tiny_run
    torch.manual_seed(cfg["seed"])
    untrained = build_network(cfg["model"], cfg["model_args"])
    batch = _fixed_batch(cfg)
    assert _mse(result.model, batch) < 0.8 * _mse(untrained, batch)
    assert [h["epoch"] for h in result.history] == [1, 2]
    assert result.history[1]["train_loss"] < result.history[0]["train_loss"]


def test_distillation_trains_toward_the_teachers_mean(tiny_run, tmp_path):
    # Two teachers (the tiny run's network and a random one of the same shape); the student starts from the
    # first and barely moves (lr 1e-12; its batch norms' statistics still do), so its validation MAE against
    # the teachers' mean is about half their mean gap, exactly its distance from that mean.
    cfg, out, _ = tiny_run
    torch.manual_seed(7)
    other = build_network(cfg["model"], cfg["model_args"])
    extra = {k: v for k, v in load_checkpoint(out / "best.pt").items()
             if k not in ("format", "version", "model_class", "model_args", "state_dict")}
    save_checkpoint_atomic(tmp_path / "other.pt", other, extra)
    teachers = [str(out / "best.pt"), str(tmp_path / "other.pt")]
    distil = dict(cfg, init=teachers[0], teachers=teachers, lr=1e-12, epochs=1)
    result = train(distil, tmp_path / "student", progress=False, log=lambda msg: None, finalize_after=False)
    first = load_checkpoint(out / "best.pt")
    a = build_network(cfg["model"], cfg["model_args"])
    a.load_state_dict(first["state_dict"])
    val = SyntheticDistanceDataset("val", cfg["segment_seconds"], cfg["val_samples"], cfg["seed"])
    audio = torch.stack([val[i][0] for i in range(len(val))])
    truth = torch.stack([val[i][1] for i in range(len(val))]).reshape(-1)
    with torch.no_grad():
        pa, pb, ps = (net.eval()(audio).reshape(len(val), -1).mean(dim=1) for net in (a, other, result.model))
    row = result.history[0]
    assert row["target_mae"] == pytest.approx(float(torch.mean(torch.abs(ps - (pa + pb) / 2))), rel=1e-4)
    assert row["target_mae"] == pytest.approx(float(torch.mean(torch.abs(pa - pb))) / 2, rel=0.1)
    assert row["val_mae"] == pytest.approx(float(torch.mean(torch.abs(ps - truth))), rel=1e-4)
    assert row["val_mae"] != pytest.approx(row["target_mae"], rel=0.05)  # the truth is another target
    assert 0.0 < row["train_loss"] < 10 * row["target_mse"]
    with pytest.raises(ConfigError, match="key 'teachers' of the training config must be a non-empty list"):
        parse_train_config({**cfg, "teachers": "shipped"})


def test_teachers_can_hear_an_omnidirectional_loudspeaker_while_the_student_hears_a_directional_one(
        tiny_run, tmp_path):
    # One teacher (the tiny run's network), the student starting from it at lr 1e-12: its validation target is
    # the teacher's reading of each validation segment from an omnidirectional loudspeaker, not of the
    # directional audio the student hears.
    cfg, out, _ = tiny_run
    teacher = str(out / "best.pt")
    distil = dict(cfg, init=teacher, teachers=[teacher], teachers_hear="omnidirectional", dataset="directional",
                  calibrate_t60=None, lr=1e-12, epochs=1, epoch_samples=8, batch_size=4, val_samples=8,
                  eval_batch_size=8, data_cache_mb=0)
    result = train(distil, tmp_path / "student", progress=False, log=lambda msg: None, finalize_after=False)
    net = build_network(cfg["model"], cfg["model_args"])
    net.load_state_dict(load_checkpoint(teacher)["state_dict"])
    val = DistanceDataset("directional", "val", cfg["segment_seconds"], 8, calibrate_t60=None,
                          teacher_view="omnidirectional")
    audio, _, heard = (torch.stack(x) for x in zip(*(val[i] for i in range(len(val)))))
    with torch.no_grad():
        student, on_omni, on_directional = (m.eval()(x).reshape(len(val), -1).mean(dim=1)
                                            for m, x in ((result.model, audio), (net, heard), (net, audio)))
    row = result.history[0]
    assert row["target_mae"] == pytest.approx(float(torch.mean(torch.abs(student - on_omni))), rel=1e-4)
    assert row["target_mae"] != pytest.approx(float(torch.mean(torch.abs(student - on_directional))), rel=0.05)
    with pytest.raises(ConfigError, match=r"^the training config: teachers_hear 'omnidirectional' needs teachers"):
        parse_train_config({**cfg, "teachers_hear": "omnidirectional"})
    with pytest.raises(ConfigError, match="the synthetic data set has no loudspeaker directivity"):
        train(dict(distil, dataset="synthetic"), tmp_path / "synthetic", progress=False, log=lambda msg: None)


def test_checkpoints_hold_what_resume_and_rebuild_need(tiny_run):
    cfg, out, result = tiny_run
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "last.pt"]  # no temporary files left
    last = load_checkpoint(out / "last.pt")
    assert last["model_class"] == "FilterAttentionNet"
    assert last["model_args"]["channels"] == 8
    assert last["epoch"] == 2 and len(last["history"]) == 2
    assert set(last["optimizer"]) == {"adam", "scheduler"}
    assert {"torch", "numpy", "python", "mono_ssl"} <= set(last["versions"])
    assert last["train_config"]["dataset"] == "synthetic"
    best = load_checkpoint(out / "best.pt")
    best_epoch = min(result.history, key=lambda h: h["val_mae"])["epoch"]
    assert best["epoch"] == best_epoch
    calib = best["sigma_calibration"]
    assert calib["kind"] == "affine" and calib["min"] == pytest.approx(cfg["sigma_min"])
    test = best["metrics"]["test"]["synthetic"]
    assert test["n"] == cfg["test_samples"] and 0.0 <= test["coverage_1sigma"] <= test["coverage_2sigma"] <= 1.0


def test_a_failed_write_keeps_the_previous_checkpoint(tiny_run, tmp_path, monkeypatch):
    _, out, result = tiny_run
    target = tmp_path / "last.pt"
    save_checkpoint_atomic(target, result.model, {"epoch": 1})
    before = target.read_bytes()

    def broken_save(obj, fh, *args, **kwargs):
        fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr("frontends.checkpoint.torch.save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint_atomic(target, result.model, {"epoch": 2})
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_resume_continues_epochs_and_history_as_an_unbroken_run(tiny_run, tmp_path):
    cfg, _, _ = tiny_run
    broken, unbroken = tmp_path / "broken", tmp_path / "unbroken"
    first = train(cfg, broken, epochs=1, progress=False, finalize_after=False, log=lambda msg: None)
    resumed = train(cfg, broken, epochs=2, resume=True, progress=False, finalize_after=False,
                    log=lambda msg: None)
    straight = train(cfg, unbroken, epochs=2, progress=False, finalize_after=False, log=lambda msg: None)
    assert [h["epoch"] for h in resumed.history] == [1, 2]
    assert resumed.history[0] == first.history[0]
    assert resumed.history[1]["val_mae"] == pytest.approx(straight.history[1]["val_mae"], rel=1e-5)
    for a, b in zip(resumed.model.state_dict().values(), straight.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert load_checkpoint(broken / "last.pt")["epoch"] == 2


def test_epoch_sampler_draws_fresh_disjoint_shards():
    a = [EpochSubsetSampler(1000, 90, seed=3, rank=r, world=2) for r in range(2)]
    for s in a:
        s.set_epoch(5)
    r0, r1 = a[0].indices(), a[1].indices()
    assert len(r0) == len(a[0]) == 45 and len(r1) == 45
    assert not set(r0) & set(r1)
    a[0].set_epoch(6)
    assert set(a[0].indices()) != set(r0)
    again = EpochSubsetSampler(1000, 90, seed=3, rank=0, world=2)
    again.set_epoch(5)
    np.testing.assert_array_equal(again.indices(), r0)


DDP_SCRIPT = """
import sys, torch
from mono_ssl.training import load_train_config, train
torch.set_num_threads(1)
cfg = load_train_config(sys.argv[1])
result = train(cfg, sys.argv[2], epochs=1, progress=False, finalize_after=False, device="cpu")
rank = torch.distributed.get_rank()
torch.save({k: v for k, v in result.model.named_parameters()}, f"{sys.argv[2]}/params{rank}.pt")
torch.save(result.history, f"{sys.argv[2]}/history{rank}.pt")
"""


def test_ddp_two_gloo_processes_agree_on_the_weights(tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(textwrap.dedent(DDP_SCRIPT))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(script), str(TINY), str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    p0 = torch.load(tmp_path / "params0.pt", weights_only=True)
    p1 = torch.load(tmp_path / "params1.pt", weights_only=True)
    assert p0.keys() == p1.keys()
    for key in p0:
        torch.testing.assert_close(p0[key], p1[key], rtol=0, atol=1e-7)
    h0 = torch.load(tmp_path / "history0.pt", weights_only=True)
    assert h0 == torch.load(tmp_path / "history1.pt", weights_only=True)  # all-reduced figures agree
    assert load_checkpoint(tmp_path / "last.pt")["epoch"] == 1


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("modle: seldnet\n", "<t>:1: unknown key 'modle' for the training config; allowed keys:"),
        ("model: resnet\n", "<t>:1: key 'model' of the training config must be one of 'filter_attention', "
                            "'seldnet'; got 'resnet'"),
        ("calibrate_t60: sometimes\n", "<t>:1: key 'calibrate_t60' of the training config must be false, "
                                       "true, null or 'mix', got 'sometimes'"),
        ("batch_size: 0\n", "<t>:1: key 'batch_size' of the training config must be > 0, got 0"),
        ("omp_wait_policy: spin\n", "<t>:1: key 'omp_wait_policy' of the training config must be 'active' or "
                                    "'passive', got 'spin'"),
        ("data_cache_mb: -5\n", "<t>:1: key 'data_cache_mb' of the training config must be >= 0, got -5"),
    ],
)
def test_bad_config_names_the_key(yaml_text, message):
    with pytest.raises(ConfigError) as err:
        parse_train_config(parse_config_text(yaml_text, source="<t>"))
    assert str(err.value).startswith(message)


def test_omp_wait_policy_is_set_before_torch_loads_and_warns_after():
    # A fresh interpreter: the policy must reach the environment before torch (and OpenMP) loads.
    code = ("import os, sys; from mono_ssl.training import apply_omp_wait_policy; "
            "apply_omp_wait_policy('active'); import torch; "
            "print(os.environ['OMP_WAIT_POLICY'], 'torch' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["ACTIVE", "True"]
    # Here torch is loaded already: the setting cannot act, and says so.
    from mono_ssl.training import apply_omp_wait_policy

    policy = os.environ.get("OMP_WAIT_POLICY", "").lower()
    other = "passive" if policy == "active" else "active"
    with pytest.warns(UserWarning, match=f"omp_wait_policy '{other}' has no effect: torch is already loaded"):
        apply_omp_wait_policy(other)
    assert os.environ.get("OMP_WAIT_POLICY", "").lower() == policy


def test_bad_model_args_name_the_model():
    with pytest.raises(ConfigError, match="model_args {'width': 3} do not fit model 'filter_attention'"):
        build_network("filter_attention", {"width": 3})


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--config", "no/such.yaml"], "mono-ssl train: error: config 'no/such.yaml' not found"),
        (["train", "--config", "{bad}"], "mono-ssl train: error: {bad}:2: unknown key 'epochz'"),
        (["evaluate", "--checkpoint", "missing.pt", "--dataset", "synthetic"],
         "mono-ssl evaluate: error: checkpoint missing.pt not found"),
    ],
)
def test_cli_errors_are_one_line_and_exit_1(args, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: filter_attention\nepochz: 3\n")
    args = [str(bad) if a == "{bad}" else a for a in args]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert err.startswith(message.replace("{bad}", str(bad)))


def test_evaluate_cli_prints_and_saves(tiny_run, tmp_path, capsys):
    _, out, _ = tiny_run
    rc = main(["evaluate", "--checkpoint", str(out / "best.pt"), "--dataset", "synthetic", "--limit", "24",
               "--out", str(tmp_path / "eval")])
    assert rc == 0
    printed = capsys.readouterr().out
    saved = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert saved["n"] == 24 and f"MAE {saved['mae']:.3f} m" in printed
    assert "sigma coverage" in printed and saved["coverage_1sigma"] is not None
    assert (tmp_path / "eval" / "error_distribution.png").read_bytes()[:4] == b"\x89PNG"


def test_shipped_model_is_weights_only_with_its_description(tiny_run, tmp_path):
    from mono_ssl.training import ship_model

    _, out, result = tiny_run
    pt, js = ship_model(out / "best.pt", tmp_path / "models" / "filter_attention.pt")
    ckpt = load_checkpoint(pt)
    assert "optimizer" not in ckpt and ckpt["sigma_calibration"]["kind"] == "affine"
    assert pt.stat().st_size < (out / "best.pt").stat().st_size
    info = json.loads(js.read_text())
    assert info["training"]["epochs_run"] == len(result.history) == 2
    assert info["training"]["segments_seen"] == 2 * info["train_config"]["epoch_samples"]
    assert info["metrics"]["test"]["synthetic"]["n"] == info["train_config"]["test_samples"]
    assert info["parameters"] == sum(p.numel() for p in result.model.parameters())


def test_compare_frontends_trains_both_with_one_recipe(tmp_path, capsys):
    rc = main(["compare-frontends", "--config", str(TINY), "--out", str(tmp_path), "--quiet", "--epochs", "1",
               "--device", "cpu"])
    assert rc == 0
    printed = capsys.readouterr().out
    rows = {r["model"]: r for r in json.loads((tmp_path / "comparison.json").read_text())["rows"]}
    assert set(rows) == {"filter_attention", "seldnet"}
    assert rows["filter_attention"]["parameters"] == sum(
        p.numel() for p in build_network("filter_attention", load_train_config(TINY)["model_args"]).parameters())
    assert rows["seldnet"]["parameters"] > 100 * rows["filter_attention"]["parameters"]
    assert all(r["epochs"] == 1 and r["test_samples"] == 32 and r["macs"] > 0 for r in rows.values())
    assert "Table II comparison on synthetic" in printed and "seldnet" in printed
