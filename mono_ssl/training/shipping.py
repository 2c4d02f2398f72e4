"""Package models: a trained checkpoint, or weights trained elsewhere, written as a weights-only ``.pt`` with a
``.json`` description of where it came from and how well it does."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mono_ssl.config import plain
from mono_ssl.errors import UserError

from .calibration import calibrate_and_measure
from .checkpoints import (
    Budget,
    checkpoint_extras,
    machine_description,
    network_from_checkpoint,
    read_checkpoint,
    save_checkpoint_atomic,
    utc_now,
    write_json,
)
from .distributed import logger


def strip_for_shipping(src: str | Path, dst: str | Path) -> Path:
    """Copy checkpoint ``src`` to ``dst`` without the optimiser and scheduler state and the data position
    (weights, constructor arguments, sigma calibration, history, budget, config and metrics kept): a few
    hundred kB."""
    ckpt = read_checkpoint(src)
    model = network_from_checkpoint(ckpt, str(src))
    return save_checkpoint_atomic(dst, model, checkpoint_extras(ckpt, drop=("optimizer", "resume")))


def _describe_network(ckpt: Mapping[str, Any], model: Any) -> dict[str, Any]:
    return {"model_class": ckpt["model_class"], "model_args": ckpt["model_args"],
            "parameters": int(sum(p.numel() for p in model.parameters() if p.requires_grad))}


def _publish(dst: Path) -> None:
    os.chmod(dst, 0o644)  # a package file, readable by everyone (the temporary file was private)


def model_lineage(init: Any) -> list[dict[str, Any]]:
    """The shipped models a run started from, nearest first (``init`` a name of
    :data:`frontends.models.NAMED_MODELS`), each with its training segments and minutes as its description
    records them (None for weights trained elsewhere); empty for random weights or a checkpoint file."""
    import json

    from frontends.models import NAMED_MODELS, model_path

    chain: list[dict[str, Any]] = []
    while isinstance(init, str) and init in NAMED_MODELS and init not in [c["model"] for c in chain]:
        description = model_path(init).with_suffix(".json")
        info = json.loads(description.read_text()) if description.is_file() else {}
        training = info.get("training") or {}
        chain.append({"model": init, "segments_seen": training.get("segments_seen"),
                      "minutes": training.get("minutes")})
        init = (info.get("train_config") or {}).get("init")
    return chain


def ship_model(src: str | Path, dst: str | Path, notes: str = "") -> tuple[Path, Path]:
    """Write the package model ``dst`` (``.pt``, weights only) and its description ``dst`` with ``.json``.

    The description holds the config that trained it, the sigma calibration, the measured validation and test
    metrics (with their sample counts), the training budget (epochs, segments seen, minutes, and over all
    resumed sessions the wall-clock hours and the machines; for a run started from a shipped model, that
    model's budget and its own starts' too, and the segments of them all), the date and the machine, and
    ``notes`` (caveats of the figures). ``src`` should have been through
    :func:`~mono_ssl.training.calibration.finalize`.
    """
    dst = Path(dst).with_suffix(".pt")
    ckpt = read_checkpoint(src)
    if ckpt.get("sigma_calibration") is None:
        raise UserError(f"{src} has no sigma calibration; run finalize on it first")
    model = network_from_checkpoint(ckpt, str(src))
    cfg = dict(ckpt.get("train_config") or {})
    # The whole run's budget is in last.pt (best.pt's history stops at the best epoch).
    last_path = Path(src).with_name("last.pt")
    last = read_checkpoint(last_path) if last_path.is_file() else ckpt
    history = list(last.get("history") or [])
    budget = Budget.from_dict(last.get("budget"))
    info = {
        **_describe_network(ckpt, model),
        "train_config": cfg,
        "sigma_calibration": ckpt["sigma_calibration"],
        "metrics": ckpt.get("metrics"),
        "training": {
            "epochs_run": len(history),
            "best_epoch": int(ckpt.get("epoch", 0)),
            "segments_seen": budget.segments_seen if budget.sessions else int(len(history) *
                                                                              cfg.get("epoch_samples", 0)),
            "minutes": round(sum(h.get("seconds", 0.0) for h in history) / 60, 1),
            "wall_hours": budget.wall_hours if budget.sessions else None,
            "machines": budget.machines,
            "sessions": len(budget.sessions),
            "mean_samples_per_s": round(float(np.mean([h["samples_per_s"] for h in history])), 1)
            if history else None,
            "torch_threads": cfg.get("threads"),
            "data_workers": cfg.get("num_workers"),
        },
        "date": utc_now(),
        "machine": machine_description(),
        "versions": ckpt.get("versions"),
        "notes": notes or cfg.get("notes", ""),
    }
    chain = model_lineage(cfg.get("init"))
    if chain:  # the budget of the weights it started from, added up where each one records it
        info["training"]["started_from"] = chain
        known = [c["segments_seen"] for c in chain if c["segments_seen"] is not None]
        info["training"]["cumulative_segments_seen"] = info["training"]["segments_seen"] + sum(known)
    strip_for_shipping(src, dst)
    _publish(dst)
    return dst, write_json(dst.with_suffix(".json"), info)


def ship_external_model(src: str | Path, dst: str | Path, calibration_data: Mapping[str, Any], *, source: str,
                        licence: str, notes: str = "", device: str = "cpu",
                        log: Callable[[str], None] | None = None) -> tuple[Path, Path]:
    """Ship a model trained elsewhere (e.g. the paper authors' released file) as the package model ``dst``.

    ``dst`` (``.pt``) holds the weights, ``licence`` (the weights' licence notice), the source's ``epoch``
    and a sigma calibration fitted here exactly as :func:`~mono_ssl.training.calibration.finalize` fits a
    trained model's (:func:`~mono_ssl.training.calibration.calibrate_and_measure`), on the data keys of
    ``calibration_data`` (``dataset``, ``val_samples``, ``calibrate_t60``, ``segment_seconds``, ``sigma_min``,
    ``test_samples``, ``test_datasets``, ``eval_batch_size``, ``seed``); no optimiser state. ``dst`` with
    ``.json`` describes it: ``source``, the calibration data, the calibration and its metrics, date, machine,
    ``licence`` and ``notes``.
    """
    from frontends.checkpoint import package_versions

    say = logger(log)
    dst = Path(dst).with_suffix(".pt")
    ckpt = read_checkpoint(src)
    model = network_from_checkpoint(ckpt, str(src)).to(device)
    cfg = dict(calibration_data)
    calibration, metrics = calibrate_and_measure(model, cfg, {}, device=device, say=say)
    metrics["sigma_calibration_data"] = plain(cfg)
    extra: dict[str, Any] = {"sigma_calibration": calibration.to_dict(), "metrics": metrics, "licence": licence}
    if isinstance(ckpt.get("epoch"), int):
        extra["epoch"] = ckpt["epoch"]
    save_checkpoint_atomic(dst, model.cpu(), extra)
    _publish(dst)
    info = {
        **_describe_network(ckpt, model),
        "source": source,
        "sigma_calibration": calibration.to_dict(),
        "metrics": metrics,
        "date": utc_now(),
        "machine": machine_description(),
        "versions": package_versions(),
        "licence": licence,
        "notes": notes,
    }
    return dst, write_json(dst.with_suffix(".json"), info)
