"""Room adaptation (the paper's fine-tuning on recordings at a few known positions of the target room).

Given a starting network (a checkpoint file, or a shipped model's name) and recordings of the periodic source
heard at known source-microphone distances ``d_k`` in the target room, :func:`finetune`:

1. splits every recording in time: its last ``max(window, holdout * length)`` samples are held out, the rest
   is the training part (so the two never share a sample, nor the noise in it);
2. takes ``steps`` Adam steps (learning rate ``lr``, gradient-norm clipping at ``grad_clip``) on the MSE
   ``mean_i (mean_t f(x_i)_t - d_i)^2`` of the mean per-frame output, the training loss of
   :mod:`~mono_ssl.training.loop`, over batches of ``batch_size`` windows of ``window`` s, each at a uniformly
   random place of a training part, the recordings taken in turn so that each position weighs the same;
   ``layers="all"`` trains every parameter, ``layers="head"`` only the output convolution, the GRU and the
   regressor. BatchNorm layers keep their running statistics (eval mode): a few positions of one room are too
   few to re-estimate them;
3. every ``eval_every`` steps measures the MSE on fixed held-out windows (``eval_windows`` per recording, evenly
   spaced over the held-out part) and keeps the weights of the lowest held-out MSE, the start included: an
   early stop that never returns a network worse on the held-out windows than the one it was given;
4. refits the sigma calibration ``sigma(r) = max(sigma_min, a + b r)`` by maximum likelihood
   (:func:`mono_ssl.evaluation.fit_sigma_calibration`, as :func:`~mono_ssl.training.calibration.finalize`
   fits a trained network's) on residuals of the held-out windows. ``sigma="heldout"``: the chosen network's
   own, which know the positions it was trained at and so understate the error at any other place of the
   room. ``sigma="cv"`` (the default): leave one position out; for each distinct distance, a network
   fine-tuned as above on the other positions predicts that position's held-out windows, and the pooled
   residuals (one per window of every position) are fitted. It costs one more fine-tuning per position.
   ``sigma="start"``: the start network's calibration, kept. Positions of one recording, or of one source, cannot
   tell the adapted network's error at another source position of the room, which can exceed the start's there;
   the start's sigma, fitted across many rooms, stays an honest bound where the others understate it.

:func:`write_finetuned` writes the result in the project's checkpoint format (loadable with
``{"type": "neural", "checkpoint": PATH}``), the start checkpoint's training record and licence kept, its
optimiser state, data position and metrics dropped, and an ``adaptation`` entry describing the fine-tuning.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mono_ssl.errors import UserError

from .checkpoints import checkpoint_extras, network_from_checkpoint, read_checkpoint, save_checkpoint_atomic, utc_now
from .networks import eval_mode, init_checkpoint_path

FS = 16000
#: Parameter-name prefixes that ``layers="head"`` trains (the rest stay as they are).
HEAD_PREFIXES = ("output_conv.", "gru.", "regressor.")
LAYER_CHOICES = ("all", "head")
#: Where the sigma calibration's residuals come from (module docstring, step 4).
SIGMA_CHOICES = ("cv", "heldout", "start")


@dataclass(frozen=True)
class FinetuneSettings:
    """The knobs of :func:`finetune` (module docstring)."""

    #: The optimiser: Adam steps, learning rate, gradient-norm clip (0: none), windows per batch.
    steps: int = 200
    lr: float = 1e-4
    grad_clip: float = 5.0
    batch_size: int = 32
    #: What is trained: ``all`` layers or the ``head`` (:data:`HEAD_PREFIXES`).
    layers: Literal["all", "head"] = "all"
    #: The windows: length (s), held-out fraction of each recording, seed of the draws.
    window: float = 0.2
    holdout: float = 0.25
    seed: int = 0
    #: The sigma calibration's residuals (:data:`SIGMA_CHOICES`) and its floor (m).
    sigma: Literal["cv", "heldout", "start"] = "cv"
    sigma_min: float = 0.02
    #: The early stop: held-out check every ``eval_every`` steps, on ``eval_windows`` windows per recording.
    eval_every: int = 25
    eval_windows: int = 16

    def check(self) -> None:
        """UserError naming the first setting out of its range."""
        if self.steps < 0:
            raise UserError(f"steps must be >= 0, got {self.steps}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise UserError(f"lr must be > 0, got {self.lr}")
        if self.layers not in LAYER_CHOICES:
            raise UserError(f"layers must be one of {', '.join(LAYER_CHOICES)}, got {self.layers!r}")
        for name in ("batch_size", "eval_every", "eval_windows"):
            if getattr(self, name) < 1:
                raise UserError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (math.isfinite(self.window) and self.window * FS >= 512):
            raise UserError(f"window must be at least one 512-sample frame (0.032 s), got {self.window}")
        if not 0 < self.holdout < 1:
            raise UserError(f"holdout must be between 0 and 1, got {self.holdout}")
        if self.sigma not in SIGMA_CHOICES:
            raise UserError(f"sigma must be one of {', '.join(SIGMA_CHOICES)}, got {self.sigma!r}")


@dataclass
class FinetuneResult:
    """The adapted network (eval mode, CPU), its sigma calibration, the held-out history
    (``{"step", "heldout_mse", "heldout_mae"}`` rows) and the ``adaptation`` record written with it."""

    model: Any
    sigma_calibration: dict[str, Any]
    history: list[dict[str, float]]
    adaptation: dict[str, Any]
    start: dict[str, Any] = field(repr=False, default_factory=dict)


def load_start(start: str | Path) -> tuple[dict[str, Any], str]:
    """The checkpoint dict of ``start`` (a shipped model's name, e.g. ``shipped``, or a path) and its file."""
    path = init_checkpoint_path(str(start))
    ckpt = read_checkpoint(path)
    if ckpt["model_class"] != "FilterAttentionNet":
        raise UserError(f"fine-tuning needs a FilterAttentionNet checkpoint; {path} holds a {ckpt['model_class']}")
    return ckpt, str(path)


def _split(recordings: Sequence[Any], settings: FinetuneSettings) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The training part and held-out part of every recording (module docstring, step 1)."""
    n = int(round(settings.window * FS))
    train, held = [], []
    for rec in recordings:
        audio = np.asarray(rec.audio, dtype=np.float32)
        tail = max(n, int(round(settings.holdout * len(audio))))
        if len(audio) - tail < n:
            raise UserError(f"recording {rec.file} is {len(audio) / FS:.3f} s long; fine-tuning on "
                            f"{settings.window:g} s windows needs at least {2 * n / FS:g} s "
                            f"(a training part and a held-out part)")
        train.append(audio[:len(audio) - tail])
        held.append(audio[len(audio) - tail:])
    return train, held


def _heldout_windows(held: list[np.ndarray], distances: np.ndarray, n: int, count: int) -> tuple[Any, Any]:
    import torch

    xs, ys = [], []
    for audio, d in zip(held, distances):
        for s in np.linspace(0, len(audio) - n, count).round().astype(int):
            xs.append(audio[s:s + n])
            ys.append(d)
    return torch.from_numpy(np.stack(xs)), torch.tensor(ys, dtype=torch.float32)


def _predict(model: Any, x: Any) -> np.ndarray:
    import torch

    with eval_mode(model), torch.inference_mode():
        return model(x).reshape(x.shape[0], -1).mean(dim=1).double().numpy()


def _trainable(model: Any, layers: str) -> list[Any]:
    params = []
    for name, p in model.named_parameters():
        p.requires_grad_(layers == "all" or name.startswith(HEAD_PREFIXES))
        if p.requires_grad:
            params.append(p)
    return params


def _train_mode_frozen_bn(model: Any) -> None:
    import torch

    model.train()
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


def _adapt(model: Any, train_parts: list[np.ndarray], distances: np.ndarray, x_held: Any, y_held: Any,
           settings: FinetuneSettings, desc: str, progress: bool) -> tuple[list[dict[str, float]], dict[str, float]]:
    """Fine-tune ``model`` in place on ``train_parts`` (module docstring, steps 2 and 3), ending with the weights
    of the lowest held-out MSE; returns the held-out history and its best row."""
    import torch
    from tqdm import tqdm

    n = int(round(settings.window * FS))

    def held_out(step: int) -> dict[str, float]:
        err = _predict(model, x_held) - y_held.double().numpy()
        return {"step": step, "heldout_mse": float(np.mean(err**2)), "heldout_mae": float(np.mean(np.abs(err)))}

    history = [held_out(0)]
    best_state, best = copy.deepcopy(model.state_dict()), history[0]
    params = _trainable(model, settings.layers)
    optimizer = torch.optim.Adam(params, lr=settings.lr)
    rng = np.random.default_rng([settings.seed, 0x46])
    torch.manual_seed(settings.seed)
    loss_fn = torch.nn.MSELoss()
    order = np.arange(settings.batch_size) % len(train_parts)
    bar = tqdm(total=settings.steps, desc=desc, unit="step", disable=not progress, leave=False)
    for step in range(1, settings.steps + 1):
        _train_mode_frozen_bn(model)
        picks = rng.permutation(len(train_parts))[order]
        starts = [int(rng.integers(0, len(train_parts[k]) - n + 1)) for k in picks]
        x = torch.from_numpy(np.stack([train_parts[k][s:s + n] for k, s in zip(picks, starts)]))
        y = torch.from_numpy(distances[picks].astype(np.float32))
        optimizer.zero_grad(set_to_none=True)
        loss = loss_fn(model(x).reshape(x.shape[0], -1).mean(dim=1), y)
        if not torch.isfinite(loss):
            raise UserError(f"fine-tuning step {step}: the loss became {loss.item()}; lower the learning rate "
                            f"(now {settings.lr:g})")
        loss.backward()
        if settings.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, settings.grad_clip)
        optimizer.step()
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.4f}", refresh=False)
        if step % settings.eval_every == 0 or step == settings.steps:
            history.append(held_out(step))
            if history[-1]["heldout_mse"] < best["heldout_mse"]:
                best_state, best = copy.deepcopy(model.state_dict()), history[-1]
    bar.close()
    for p in model.parameters():
        p.requires_grad_(True)
    model.load_state_dict(best_state)
    model.eval()
    return history, best


def finetune(start: str | Path, recordings: Sequence[Any], settings: FinetuneSettings | None = None, *,
             progress: bool = False) -> FinetuneResult:
    """Adapt the network of ``start`` to the room of ``recordings`` (objects with ``file``, ``distance`` in m
    and ``audio`` at 16 kHz, e.g. :class:`mono_ssl.datasets.real_rirs.KnownDistanceRecording`) as the module
    docstring describes. UserError for fewer than 2 distinct distances or a recording too short to split."""
    from mono_ssl.evaluation import fit_sigma_calibration

    settings = settings or FinetuneSettings()
    settings.check()
    if not recordings:
        raise UserError("fine-tuning needs recordings; none given")
    distances = np.array([float(r.distance) for r in recordings])
    distinct = np.unique(distances)
    if len(distinct) < 2:
        raise UserError(f"fine-tuning needs recordings at 2 or more distinct distances; all "
                        f"{len(recordings)} are at {distinct[0]:g} m")
    ckpt, start_path = load_start(start)
    if settings.sigma == "start" and not ckpt.get("sigma_calibration"):
        raise UserError(f"sigma 'start' keeps the start network's sigma calibration; {start_path} has none")
    n = int(round(settings.window * FS))
    train_parts, held_parts = _split(recordings, settings)
    w = settings.eval_windows
    x_held, y_held = _heldout_windows(held_parts, distances, n, w)
    model = network_from_checkpoint(ckpt, start_path).cpu()
    history, best = _adapt(model, train_parts, distances, x_held, y_held, settings, "fine-tuning", progress)
    if settings.sigma == "start":
        calibration = dict(ckpt["sigma_calibration"])
    else:
        if settings.sigma == "cv":  # each position predicted by a network fine-tuned without it
            pred, truth = np.zeros(len(y_held)), y_held.double().numpy()
            for k, d in enumerate(distinct):
                fold = network_from_checkpoint(ckpt, start_path).cpu()
                keep = [i for i in range(len(recordings)) if distances[i] != d]
                rows = np.concatenate([np.arange(i * w, (i + 1) * w) for i in keep])
                _adapt(fold, [train_parts[i] for i in keep], distances[keep], x_held[rows], y_held[rows], settings,
                       f"sigma fold {k + 1}/{len(distinct)}", progress)
                out = np.concatenate([np.arange(i * w, (i + 1) * w) for i in range(len(recordings))
                                      if i not in keep])
                pred[out] = _predict(fold, x_held[out])
        else:
            pred, truth = _predict(model, x_held), y_held.double().numpy()
        calibration = fit_sigma_calibration(pred, truth, min_sigma=settings.sigma_min).to_dict()
    adaptation = {
        "start": str(start), "start_file": start_path, "date": utc_now(),
        "recordings": [{"file": r.file, "distance_m": float(r.distance), "seconds": len(r.audio) / FS}
                       for r in recordings],
        "positions": int(len(distinct)), "settings": asdict(settings),
        "best_step": int(best["step"]), "heldout_before": history[0], "heldout_after": best,
        "sigma_calibration_before": ckpt.get("sigma_calibration"), "history": history,
    }
    return FinetuneResult(model, calibration, history, adaptation, ckpt)


def write_finetuned(result: FinetuneResult, out: str | Path) -> Path:
    """Write ``result`` as a checkpoint at ``out`` (module docstring); returns the path."""
    extra = checkpoint_extras(result.start, drop=("optimizer", "resume", "metrics", "sigma_calibration",
                                                  "adaptation"))
    extra["sigma_calibration"] = result.sigma_calibration
    extra["adaptation"] = result.adaptation
    return save_checkpoint_atomic(out, result.model, extra)
