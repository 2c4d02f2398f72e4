"""Resumable training: the data position in ``last.pt``, exact continuation, the budget across sessions, and
starting from other weights. Every run uses configs/train/tiny.yaml (3 batches of 16 per epoch)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from frontends.checkpoint import load_checkpoint
from mono_ssl.cli import main
from mono_ssl.errors import ConfigError, UserError
from mono_ssl.training import (
    EpochSubsetSampler,
    build_network,
    load_train_config,
    machine_description,
    save_checkpoint_atomic,
    ship_model,
    train,
)
from mono_ssl.training.networks import load_initial_weights

REPO = Path(__file__).resolve().parent.parent
TINY = REPO / "configs" / "train" / "tiny.yaml"
CLI = ["train", "--config", str(TINY), "--no-finalize", "--quiet", "--device", "cpu"]
#: Rows of the history that depend on the clock, not on the numbers trained.
CLOCK = ("seconds", "samples_per_s", "time")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _numbers(history):
    return [{k: v for k, v in row.items() if k not in CLOCK} for row in history]


def test_n_steps_in_one_go_equal_half_then_resume_then_half(tmp_path, capsys):
    # 5 steps end within epoch 2, 2 steps within epoch 1: both stops and the resume are mid-epoch.
    assert main(CLI + ["--out", str(tmp_path / "straight"), "--steps", "5"]) == 0
    assert main(CLI + ["--out", str(tmp_path / "broken"), "--steps", "2"]) == 0
    half = load_checkpoint(tmp_path / "broken" / "last.pt")
    assert (half["epoch"], half["resume"]["epoch"], half["resume"]["batch"], half["resume"]["step"]) == (0, 1, 2, 2)
    assert main(CLI + ["--out", str(tmp_path / "broken"), "--steps", "5", "--resume"]) == 0
    assert "resuming" in capsys.readouterr().err
    a = load_checkpoint(tmp_path / "straight" / "last.pt")
    b = load_checkpoint(tmp_path / "broken" / "last.pt")
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key in a["state_dict"]:
        assert torch.equal(a["state_dict"][key], b["state_dict"][key]), key
    for key, value in a["optimizer"]["adam"]["state"].items():
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(value[name], b["optimizer"]["adam"]["state"][key][name])
    assert (b["epoch"], b["resume"]["epoch"], b["resume"]["batch"], b["resume"]["step"]) == (1, 2, 2, 5)
    assert b["resume"]["loss_sum"] == a["resume"]["loss_sum"] and b["resume"]["n_seen"] == 32
    assert _numbers(a["history"]) == _numbers(b["history"]) and len(b["history"]) == 1
    # the budget adds up the two sessions: 2 + 3 steps of 16 segments
    assert [s["segments"] for s in b["budget"]["sessions"]] == [32, 48]
    assert b["budget"]["segments_seen"] == a["budget"]["segments_seen"] == 80
    assert b["budget"]["machines"] == [machine_description()]
    assert b["budget"]["wall_hours"] == pytest.approx(sum(s["hours"] for s in b["budget"]["sessions"]))


def test_last_checkpoint_of_the_papers_network_is_under_one_megabyte(tmp_path):
    cfg = dict(load_train_config(TINY), model_args={})
    train(cfg, tmp_path, steps=1, progress=False, finalize_after=False, log=lambda msg: None)
    last = load_checkpoint(tmp_path / "last.pt")
    assert sum(v.numel() for v in last["state_dict"].values()) > 40_000  # the paper's network, not tiny's
    assert set(last["optimizer"]) == {"adam", "scheduler"} and last["resume"]["step"] == 1
    assert (tmp_path / "last.pt").stat().st_size < 1_000_000


def test_checkpoint_minutes_writes_last_within_epochs(tmp_path, monkeypatch):
    written = []

    def record(path, model, extra):
        written.append((Path(path).name, extra["resume"]["epoch"], extra["resume"]["batch"]))
        return save_checkpoint_atomic(path, model, extra)

    monkeypatch.setattr("mono_ssl.training.loop.save_checkpoint_atomic", record)
    cfg = dict(load_train_config(TINY), checkpoint_minutes=1e-9)  # due after every batch
    train(cfg, tmp_path, progress=False, finalize_after=False, log=lambda msg: None)
    last = [(epoch, batch) for name, epoch, batch in written if name == "last.pt"]
    # within an epoch after batches 1 and 2; its end (batch 3) writes the start of the next epoch
    assert last == [(1, 1), (1, 2), (2, 0), (2, 1), (2, 2), (3, 0)]
    assert ("best.pt", 2, 0) in written


def test_resume_of_a_finished_run_trains_nothing_more(tmp_path):
    cfg = load_train_config(TINY)
    first = train(cfg, tmp_path, progress=False, finalize_after=False, log=lambda msg: None)
    before = load_checkpoint(tmp_path / "last.pt")["state_dict"]
    again = train(cfg, tmp_path, resume=True, progress=False, finalize_after=False, log=lambda msg: None)
    assert _numbers(again.history) == _numbers(first.history)
    after = load_checkpoint(tmp_path / "last.pt")
    assert all(torch.equal(before[k], v) for k, v in after["state_dict"].items())
    assert len(after["budget"]["sessions"]) == 1  # nothing trained, nothing written


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"steps": 0}, "--steps must be > 0, got 0"),
        ({"minutes": -1.0}, "--minutes must be > 0, got -1.0"),
        ({"resume": True}, "--resume: no checkpoint to resume from at "),
    ],
)
def test_bad_limits_and_a_missing_last_checkpoint_are_user_errors(kwargs, message, tmp_path):
    with pytest.raises(UserError) as err:
        train(load_train_config(TINY), tmp_path, progress=False, finalize_after=False, log=lambda msg: None,
              **kwargs)
    assert str(err.value).startswith(message)


def test_sampler_skip_leaves_out_the_global_batches_already_trained():
    one = EpochSubsetSampler(500, 96, seed=4)
    one.set_epoch(3)
    full = one.indices()
    one.set_epoch(3, skip=32)
    np.testing.assert_array_equal(one.indices(), full[32:])
    assert len(one) == 64
    # 2 global batches of 16 trained: one rank skips 32, each of two ranks 16; the rest is the same draw
    two = [EpochSubsetSampler(500, 96, seed=4, rank=r, world=2) for r in range(2)]
    for s in two:
        s.set_epoch(3, skip=16)
    assert sorted(np.concatenate([s.indices() for s in two]).tolist()) == sorted(full[32:].tolist())
    with pytest.raises(ValueError, match="skip must be between 0 and this rank's 48 indices, got 49"):
        two[0].set_epoch(3, skip=49)


def test_init_copies_weights_of_the_same_network_and_names_a_mismatch(tmp_path):
    cfg = load_train_config(TINY)
    torch.manual_seed(1)
    source = build_network(cfg["model"], cfg["model_args"])
    save_checkpoint_atomic(tmp_path / "source.pt", source, {})
    torch.manual_seed(2)
    target = build_network(cfg["model"], cfg["model_args"])
    assert not torch.equal(next(target.parameters()), next(source.parameters()))
    load_initial_weights(target, str(tmp_path / "source.pt"))
    for a, b in zip(target.state_dict().values(), source.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ConfigError) as err:
        load_initial_weights(target, "shipped")
    assert str(err.value).startswith("init 'shipped' is a FilterAttentionNet with model_args {'n_fft': 512")
    assert "the recipe builds a FilterAttentionNet with model_args {'n_fft': 512" in str(err.value)


def test_a_run_started_from_init_begins_at_its_weights(tmp_path):
    cfg = load_train_config(TINY)
    first = train(cfg, tmp_path / "a", progress=False, finalize_after=False, log=lambda msg: None)
    warm = dict(cfg, init=str(tmp_path / "a" / "last.pt"), lr=1e-12)  # a step of 1e-12 barely moves it
    second = train(warm, tmp_path / "b", steps=1, progress=False, finalize_after=False, log=lambda msg: None)
    # the parameters (not the batch-norm statistics, which a training step updates whatever the rate)
    for a, b in zip(first.model.parameters(), second.model.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)
    torch.manual_seed(cfg["seed"])
    fresh = build_network(cfg["model"], cfg["model_args"])
    assert not torch.equal(next(fresh.parameters()), next(second.model.parameters()))


def test_shipped_description_carries_the_budget(tmp_path):
    cfg = load_train_config(TINY)
    train(cfg, tmp_path, steps=4, progress=False, finalize_after=False, log=lambda msg: None)
    train(cfg, tmp_path, resume=True, progress=False, log=lambda msg: None)  # then finalised
    pt, js = ship_model(tmp_path / "best.pt", tmp_path / "model.pt")
    info = json.loads(js.read_text())["training"]
    assert info["sessions"] == 2 and info["machines"] == [machine_description()]
    assert info["segments_seen"] == 2 * cfg["epoch_samples"] and info["wall_hours"] > 0
    assert "resume" not in load_checkpoint(pt) and "optimizer" not in load_checkpoint(pt)


def test_a_model_started_from_shipped_weights_records_their_budget_too():
    from frontends.models import model_path
    from mono_ssl.training import model_lineage

    def segments(name: str) -> int:
        return json.loads(model_path(name).with_suffix(".json").read_text())["training"]["segments_seen"]

    chain = model_lineage("distilled-wide")
    assert [c["model"] for c in chain] == ["distilled-wide", "distilled", "shipped"]
    assert [c["segments_seen"] for c in chain] == [segments(n) for n in ("distilled-wide", "distilled", "shipped")]
    assert model_lineage("paper-room") == [{"model": "paper-room", "segments_seen": None, "minutes": None}]
    assert model_lineage(None) == model_lineage("runs/x/last.pt") == []
    wide = json.loads(model_path("distilled-wide").with_suffix(".json").read_text())["training"]
    assert wide["cumulative_segments_seen"] == wide["segments_seen"] + segments("distilled") + segments("shipped")
    omni = json.loads(model_path("distilled-omni").with_suffix(".json").read_text())["training"]
    assert [c["model"] for c in omni["started_from"]] == ["distilled-wide", "distilled", "shipped"]
    assert omni["cumulative_segments_seen"] == omni["segments_seen"] + wide["cumulative_segments_seen"]
