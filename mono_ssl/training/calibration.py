"""After training: the sigma calibration of a network on its validation split and its test-split metrics."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mono_ssl.errors import UserError

from .checkpoints import checkpoint_extras, network_from_checkpoint, read_checkpoint, save_checkpoint_atomic
from .data import make_dataset, make_loader
from .distributed import logger
from .networks import predict


def evaluate_network(model: Any, cfg: Mapping[str, Any], dataset: str, split: str, limit: int | None,
                     device: str = "cpu", num_workers: int = 0, calibrate_t60: Any = "config") -> tuple[Any, Any]:
    """Predictions and truths (m) of ``model`` on the first ``limit`` segments of ``split`` of ``dataset``.

    ``calibrate_t60="config"`` uses the training config's RIR mode.
    """
    from torch.utils.data import Subset

    mode = cfg.get("calibrate_t60", False) if calibrate_t60 == "config" else calibrate_t60
    data = make_dataset(dataset, split, cfg.get("segment_seconds", 0.2), limit, mode, cfg.get("seed", 0))
    if limit is not None and len(data) > limit:
        data = Subset(data, range(limit))
    loader = make_loader(data, int(cfg.get("eval_batch_size", 256)), num_workers=num_workers)
    return predict(model, loader, device)


def finalize(checkpoint: str | Path, *, device: str = "cpu", log: Callable[[str], None] | None = None,
             progress: bool = True, test_datasets: tuple[str, ...] | None = None,
             test_samples: int | None = None) -> dict[str, Any]:
    """Fit the sigma calibration of ``checkpoint`` on its validation split and measure its test metrics.

    The calibration (:func:`mono_ssl.evaluation.fit_sigma_calibration` on the validation predictions) and the
    test-split metrics (of the training data set, or each of ``test_datasets``) are written back into the
    checkpoint (atomically). Returns the metrics dict stored there.
    """
    say = logger(log)
    ckpt = read_checkpoint(checkpoint)
    cfg = dict(ckpt.get("train_config") or {})
    if not cfg:
        raise UserError(f"{checkpoint} has no train_config: cannot tell which validation data to calibrate on")
    model = network_from_checkpoint(ckpt).to(device)
    calibration, metrics = calibrate_and_measure(model, cfg, dict(ckpt.get("metrics") or {}), device=device, say=say,
                                                 test_datasets=test_datasets, test_samples=test_samples)
    extra = checkpoint_extras(ckpt)
    extra["sigma_calibration"] = calibration.to_dict()
    extra["metrics"] = metrics
    save_checkpoint_atomic(checkpoint, model.cpu(), extra)
    return metrics


def calibrate_and_measure(model: Any, cfg: Mapping[str, Any], metrics: dict[str, Any], *, device: str = "cpu",
                          say: Callable[[str], None] = print, test_datasets: tuple[str, ...] | None = None,
                          test_samples: int | None = None) -> tuple[Any, dict[str, Any]]:
    """The sigma calibration of :func:`finalize` and its test metrics, for ``model`` and the data keys of ``cfg``.

    Predictions on the first ``val_samples`` segments of the ``val`` split of ``cfg["dataset"]`` (RIR mode
    ``calibrate_t60``) fit ``sigma(d) = max(sigma_min, a + b d)`` by maximum likelihood
    (:func:`mono_ssl.evaluation.fit_sigma_calibration`); then ``test_samples`` segments of the ``test`` split of
    each of ``test_datasets`` (default ``cfg["test_datasets"]``, else the data set) are measured with it.
    Returns the calibration and ``metrics`` with ``val`` and ``test`` entries filled in.
    """
    from mono_ssl.evaluation import distance_metrics, fit_sigma_calibration

    workers = min(int(cfg.get("num_workers", 0)), 2)
    val_pred, val_truth = evaluate_network(model, cfg, cfg["dataset"], "val", cfg.get("val_samples"), device,
                                           workers)
    calibration = fit_sigma_calibration(val_pred, val_truth, min_sigma=float(cfg.get("sigma_min", 0.02)))
    val = distance_metrics(val_pred, val_truth, calibration.sigma(val_pred))
    metrics["val"] = {cfg["dataset"]: val.summary()}
    say(f"sigma calibration on {val.n} validation segments: sigma = max({calibration.min:.3f}, "
        f"{calibration.intercept:.4f} + {calibration.slope:.4f} d) m; validation MAE {val.mae:.4f} m")
    n_test = int(cfg.get("test_samples", 1000)) if test_samples is None else int(test_samples)
    metrics.setdefault("test", {})
    if n_test > 0:
        for name in test_datasets or cfg.get("test_datasets") or (cfg["dataset"],):
            pred, truth = evaluate_network(model, cfg, name, "test", n_test, device, workers)
            m = distance_metrics(pred, truth, calibration.sigma(pred))
            metrics["test"][name] = m.summary()
            say(f"test {name}: {m.n} segments, MAE {m.mae:.4f} m, median {m.median:.4f} m, p90 {m.p90:.4f} m, "
                f"within 1 sigma {100 * m.coverage_1sigma:.1f} %, 2 sigma {100 * m.coverage_2sigma:.1f} %")
    return calibration, metrics
