"""The training loop (paper Section III-B): MSE on the mean of the per-frame distances, Adam, gradient-norm
clipping, the learning rate cut on a validation plateau, ``last.pt`` every epoch (and every
``checkpoint_minutes`` within one) and ``best.pt`` at every new best validation MAE (against the training
target: the true distances, or the ``teachers``' mean).

A run stops at the config's ``epochs``, before an epoch that would overrun ``max_minutes`` (counted over
every call that trained it), after ``steps`` optimiser steps in all, or after ``minutes`` of the current
call; wherever it stops, ``last.pt`` holds the data position, and ``resume`` goes on from it exactly: the
same batches, in the same order, through the same optimiser state, as an unbroken run.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError, UserError

from .calibration import finalize
from .checkpoints import (
    Budget,
    DataPosition,
    machine_description,
    network_from_checkpoint,
    read_checkpoint,
    save_checkpoint_atomic,
    utc_now,
)
from .data import EpochIndexed, EpochSubsetSampler, make_dataset, make_loader
from .distributed import DistContext, all_reduce_max, all_reduce_sum, barrier, logger, place
from .networks import build_network, init_checkpoint_path, load_initial_weights, predict
from .schema import parse_train_config


@dataclass
class TrainResult:
    """What a training run produced: the checkpoint paths, the per-epoch history and the trained network."""

    out_dir: Path
    last: Path
    best: Path
    history: list[dict[str, Any]]
    model: Any = field(repr=False, default=None)
    stopped_early: bool = False


def apply_omp_wait_policy(policy: str | None) -> None:
    """Set ``OMP_WAIT_POLICY`` to ``policy`` (``active``/``passive``; None: leave it). OpenMP reads it once,
    when torch loads, so it is set only while torch is not loaded yet, else a warning says it had no effect."""
    if policy is None or os.environ.get("OMP_WAIT_POLICY", "").lower() == policy:
        return
    if "torch" in sys.modules:
        warnings.warn(f"omp_wait_policy {policy!r} has no effect: torch is already loaded with OMP_WAIT_POLICY="
                      f"{os.environ.get('OMP_WAIT_POLICY', 'unset')}; set it in the environment before starting "
                      f"Python", stacklevel=3)
        return
    os.environ["OMP_WAIT_POLICY"] = policy.upper()


def train(config: Mapping[str, Any], out_dir: str | Path, *, resume: bool = False, device: str | None = None,
          epochs: int | None = None, steps: int | None = None, minutes: float | None = None,
          progress: bool = True, finalize_after: bool = True,
          log: Callable[[str], None] | None = None) -> TrainResult:
    """Train the network of ``config`` (a mapping of :data:`~mono_ssl.training.schema.TRAIN_PARAMS` keys)
    into ``out_dir``.

    ``epochs`` overrides the config's epoch count and ``steps`` caps the optimiser steps (both totals of the
    run, also when resuming); ``minutes`` caps this call's wall-clock time, checked after every batch. With
    ``resume`` the run continues from ``out_dir/last.pt`` (same network required) at the batch where it
    stopped. ``finalize_after`` runs :func:`~mono_ssl.training.calibration.finalize` on the best checkpoint
    at the end (sigma calibration and test metrics).
    """
    cfg = _run_config(config, epochs, steps, minutes)
    apply_omp_wait_policy(cfg["omp_wait_policy"])
    job = _Job.start(cfg, Path(out_dir), device, log, progress, steps, minutes)
    run = _Run.create(cfg, job.device)
    data = _Data.build(cfg, job.ctx, job.device)
    if job.teachers is not None:
        data.val_teachers = job.teachers.on_loader(data.val_teacher_loader or data.val_loader, job.device)
    if resume:
        run.restore(job, data.batches_per_epoch)
    elif cfg["init"] is not None:
        load_initial_weights(run.model, cfg["init"])
    run.budget.open_session(machine_description())
    stopped_early = _train_epochs(job, run, data)
    if finalize_after and job.ctx.is_main and job.best_path.is_file():
        finalize(job.best_path, device=job.device, log=job.say, progress=progress)
    barrier(job.ctx)
    return TrainResult(job.out, job.last_path, job.best_path, run.history, run.model, stopped_early)


def _run_config(config: Mapping[str, Any], epochs: int | None, steps: int | None, minutes: float | None
                ) -> dict[str, Any]:
    """The parsed config with ``epochs`` in place of its own; the limits checked."""
    cfg = parse_train_config(config)
    for name, value in (("epochs", epochs), ("steps", steps), ("minutes", minutes)):
        if value is not None and not value > 0:
            raise UserError(f"--{name} must be > 0, got {value}")
    if epochs is not None:
        cfg["epochs"] = int(epochs)
    return cfg


@dataclass
class _Job:
    """One call of :func:`train`: its config, output, device, process, log and limits."""

    cfg: dict[str, Any]
    out: Path
    device: str
    ctx: DistContext
    say: Callable[[str], None]
    progress: bool
    steps: int | None
    minutes: float | None
    teachers: _Teachers | None = None  # the distillation targets (``teachers``), built by :meth:`start`
    started: float = field(default_factory=time.perf_counter)
    saved: float = field(default_factory=time.perf_counter)

    @classmethod
    def start(cls, cfg: dict[str, Any], out: Path, device: str | None, log: Callable[[str], None] | None,
              progress: bool, steps: int | None, minutes: float | None) -> _Job:
        """Place this process (device, torchrun group, threads) and create the output folder."""
        import torch

        device, ctx = place(device)
        if cfg["threads"] > 0:
            torch.set_num_threads(cfg["threads"])
        if cfg["batch_size"] % ctx.world:
            raise ConfigError(f"batch_size {cfg['batch_size']} must be divisible by the {ctx.world} processes")
        if ctx.is_main:
            out.mkdir(parents=True, exist_ok=True)
        teachers = _Teachers(cfg["teachers"], device) if cfg["teachers"] else None
        return cls(cfg, out, device, ctx, logger(log, ctx), progress, steps, minutes, teachers)

    @property
    def last_path(self) -> Path:
        return self.out / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.out / "best.pt"


class _Teachers:
    """Distillation targets (``teachers``): the mean over the teacher networks of each one's segment prediction
    (the mean of its per-frame outputs), each network with its own input front, in inference mode."""

    def __init__(self, names: list[str], device: str) -> None:
        self.nets = [network_from_checkpoint(read_checkpoint(init_checkpoint_path(name)), name).to(device).eval()
                     for name in names]

    def target(self, audio: Any) -> Any:
        """The teachers' mean segment prediction (m) for a batch of audio (batch, samples), without gradient."""
        import torch

        with torch.no_grad():  # not inference_mode: the target enters the student's loss
            preds = [net(audio).reshape(audio.shape[0], -1).mean(dim=1) for net in self.nets]
            return torch.stack(preds).mean(dim=0)

    def on_loader(self, loader: Any, device: str) -> np.ndarray:
        """The teachers' mean prediction (m) of every sample of ``loader``, in loader order."""
        return np.mean([predict(net, loader, device)[0] for net in self.nets], axis=0)


@dataclass
class _Data:
    """The training split behind its per-epoch sampler, and the validation shard of this rank."""

    train_set: Any
    val_set: Any
    sampler: EpochSubsetSampler
    train_loader: Any
    val_loader: Any
    batches_per_epoch: int
    val_teacher_loader: Any = None  # the validation samples as the teachers hear them, where not the same audio
    val_teachers: np.ndarray | None = None  # the teachers' predictions of the validation samples (distillation)

    @classmethod
    def build(cls, cfg: Mapping[str, Any], ctx: DistContext, device: str) -> _Data:
        from torch.utils.data import Subset

        view = None if cfg["teachers_hear"] == "same" else cfg["teachers_hear"]
        train_set = make_dataset(cfg["dataset"], "train", cfg["segment_seconds"], None, cfg["calibrate_t60"],
                                 cfg["seed"], cfg["data_cache_mb"], teacher_view=view)
        val_set = make_dataset(cfg["dataset"], "val", cfg["segment_seconds"], cfg["val_samples"],
                               cfg["calibrate_t60"], cfg["seed"], cfg["data_cache_mb"])
        per_rank_batch = cfg["batch_size"] // ctx.world
        sampler = EpochSubsetSampler(len(train_set), cfg["epoch_samples"], cfg["seed"], ctx.rank, ctx.world)
        if len(sampler) < per_rank_batch:
            raise ConfigError(f"epoch_samples {cfg['epoch_samples']} is smaller than one batch of "
                              f"{cfg['batch_size']}")
        pin = device.startswith("cuda")
        train_loader = make_loader(EpochIndexed(train_set), per_rank_batch, sampler=sampler,
                                   num_workers=cfg["num_workers"], prefetch_factor=cfg["prefetch_factor"],
                                   drop_last=True, pin_memory=pin)

        def val_loader(dataset: Any) -> Any:  # this rank's shard of the validation segments
            return make_loader(Subset(dataset, range(ctx.rank, len(dataset), ctx.world)), cfg["eval_batch_size"],
                               num_workers=min(cfg["num_workers"], 1), prefetch_factor=cfg["prefetch_factor"],
                               pin_memory=pin)

        teacher_loader = None
        if view is not None:  # the same validation segments (same indices), as the teachers hear them
            teacher_loader = val_loader(make_dataset(cfg["dataset"], "val", cfg["segment_seconds"],
                                                     cfg["val_samples"], cfg["calibrate_t60"], cfg["seed"], 0.0,
                                                     view=view))
        return cls(train_set, val_set, sampler, train_loader, val_loader(val_set), len(sampler) // per_rank_batch,
                   teacher_loader)

    def start_epoch(self, position: DataPosition) -> None:
        """Point the sampler at ``position``: its epoch, after the batches already trained."""
        self.sampler.set_epoch(position.epoch, position.batch * self.train_loader.batch_size)


@dataclass
class _Run:
    """What a checkpoint carries: the network, optimiser, scheduler, history, data position and budget."""

    model: Any
    optimizer: Any
    scheduler: Any
    history: list[dict[str, Any]] = field(default_factory=list)
    position: DataPosition = field(default_factory=DataPosition)
    budget: Budget = field(default_factory=Budget)
    metrics: dict[str, Any] = field(default_factory=dict)  # the last validation's

    @classmethod
    def create(cls, cfg: Mapping[str, Any], device: str) -> _Run:
        import torch

        torch.manual_seed(cfg["seed"])
        model = build_network(cfg["model"], cfg["model_args"]).to(device)
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
        scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimizer, mode="min", factor=cfg["lr_factor"],
                                                               patience=cfg["lr_patience"])
        return cls(model, optimizer, scheduler)

    @property
    def best_mae(self) -> float:
        """The lowest validation MAE against the training target (the true distances, or the teachers')."""
        return min((h.get("target_mae", h["val_mae"]) for h in self.history), default=math.inf)

    def restore(self, job: _Job, batches_per_epoch: int) -> None:
        """Load the state of ``job``'s ``last.pt``."""
        if not job.last_path.is_file():
            raise UserError(f"--resume: no checkpoint to resume from at {job.last_path}")
        ckpt = read_checkpoint(job.last_path)
        if ckpt.get("train_config", {}).get("model") not in (None, job.cfg["model"]):
            raise UserError(f"--resume: {job.last_path} trained model {ckpt['train_config']['model']!r}, "
                            f"the config asks for {job.cfg['model']!r}")
        self.model.load_state_dict(ckpt["state_dict"])
        state = ckpt.get("optimizer") or {}
        if "adam" in state:
            self.optimizer.load_state_dict(state["adam"])
        if "scheduler" in state:
            self.scheduler.load_state_dict(state["scheduler"])
        self.history = list(ckpt.get("history") or [])
        self.position = DataPosition.restore(ckpt, batches_per_epoch)
        if not job.ctx.is_main:  # the unfinished epoch's sums are the group's, kept once (on the first rank)
            self.position.loss_sum, self.position.n_seen = 0.0, 0
        self.budget = Budget.from_dict(ckpt.get("budget"))
        self.metrics = dict(ckpt.get("metrics") or {})
        best = f"best validation MAE {self.best_mae:.4f} m" if self.history else "no epoch finished yet"
        job.say(f"resuming {job.last_path} at epoch {self.position.epoch}, batch {self.position.batch} "
                f"(step {self.position.step}; {best})")

    def save(self, job: _Job, best: bool = False) -> None:
        """Write ``last.pt`` (and ``best.pt`` with ``best``) on the first rank, with the budget brought up to
        date; the group's loss sums of an unfinished epoch are gathered first (every rank must call this)."""
        loss_sum, n_seen = all_reduce_sum([self.position.loss_sum, float(self.position.n_seen)], job.ctx)
        self.budget.record(self.position.step * job.cfg["batch_size"], (time.perf_counter() - job.started) / 3600)
        job.saved = time.perf_counter()
        if job.ctx.is_main:
            position = {**self.position.to_dict(), "loss_sum": loss_sum, "n_seen": int(n_seen)}
            extra = {"optimizer": {"adam": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict()},
                     "epoch": self.position.epoch - 1,
                     "history": self.history, "train_config": job.cfg, "sigma_calibration": None,
                     "metrics": dict(self.metrics), "resume": position, "budget": self.budget.to_dict()}
            save_checkpoint_atomic(job.last_path, self.model, extra)
            if best:
                save_checkpoint_atomic(job.best_path, self.model, extra)
        barrier(job.ctx)


# Stop codes of a batch, ordered so that the group's maximum is the strictest: go on, write last.pt, stop.
_GO, _SAVE, _STOP = 0, 1, 2


def _train_epochs(job: _Job, run: _Run, data: _Data) -> bool:
    """Train epoch after epoch from the run's position; True when a limit stopped it before ``epochs``."""
    import torch

    net = run.model
    if job.ctx.active:
        from torch.nn.parallel import DistributedDataParallel

        pin = job.device.startswith("cuda")
        net = DistributedDataParallel(run.model, device_ids=[torch.device(job.device).index] if pin else None)
    step_net = torch.compile(net) if job.cfg["compile"] else net
    job.say(f"training {job.cfg['model']} on {job.cfg['dataset']} ({len(data.train_set)} training segments, "
            f"{len(data.val_set)} validation) on {job.device} x{job.ctx.world}: epochs {run.position.epoch}.."
            f"{job.cfg['epochs']}, {job.cfg['epoch_samples']} segments/epoch, batch {job.cfg['batch_size']}")
    while run.position.epoch <= job.cfg["epochs"]:
        if _session_limit_reached(job, run) or (run.position.batch == 0 and _over_time_budget(job, run)):
            return True
        if not _train_batches(job, run, data, net, step_net):
            return True
        _close_epoch(job, run, data)
    return False


def _over_time_budget(job: _Job, run: _Run) -> bool:
    """Whether another epoch (judged by the last one's duration) would overrun ``max_minutes``, so that a run
    sized to end by a deadline does. Every rank takes the same decision: the durations are the group's."""
    trained = sum(h.get("seconds", 0.0) for h in run.history)
    expected = run.history[-1]["seconds"] if run.history else 0.0
    limit = job.cfg["max_minutes"]
    if limit is None or trained + expected <= 60 * limit:
        return False
    job.say(f"stopping after {trained / 60:.1f} min: another epoch (~{expected / 60:.1f} min) would overrun the "
            f"training budget of {limit} min")
    return True


def _session_limit_reached(job: _Job, run: _Run) -> bool:
    """Whether the run has taken ``steps`` steps or this call has run ``minutes`` (the group's longest)."""
    elapsed = all_reduce_max(time.perf_counter() - job.started, job.ctx)
    if job.steps is not None and run.position.step >= job.steps:
        job.say(f"stopping at step {run.position.step} (--steps {job.steps}); {job.last_path} holds the position")
        return True
    if job.minutes is not None and elapsed >= 60 * job.minutes:
        job.say(f"stopping after {elapsed / 60:.1f} min (--minutes {job.minutes:g}); {job.last_path} holds the "
                f"position")
        return True
    return False


def _train_batches(job: _Job, run: _Run, data: _Data, net: Any, step_net: Any) -> bool:
    """Train the rest of the position's epoch; False when a limit stopped it part-way (``last.pt`` written)."""
    import torch

    cfg, pos = job.cfg, run.position
    data.start_epoch(pos)
    net.train()
    t0 = time.perf_counter() - pos.seconds
    loss_fn = torch.nn.MSELoss()
    bar = _progress(data.batches_per_epoch, f"epoch {pos.epoch}/{cfg['epochs']}", job.progress and job.ctx.is_main)
    bar.update(pos.batch)
    for audio, dist, *heard in data.train_loader:  # heard: the teachers' audio, where it is not the student's
        audio = audio.to(job.device, non_blocking=True)
        target = (dist.to(job.device, non_blocking=True).reshape(-1) if job.teachers is None
                  else job.teachers.target(heard[0].to(job.device, non_blocking=True) if heard else audio))
        run.optimizer.zero_grad(set_to_none=True)
        loss = loss_fn(step_net(audio).reshape(audio.shape[0], -1).mean(dim=1), target)
        if not torch.isfinite(loss):
            raise UserError(f"epoch {pos.epoch}: the training loss became {loss.item()}; lower lr "
                            f"(now {run.optimizer.param_groups[0]['lr']:g}) or check the data")
        loss.backward()
        if cfg["grad_clip"] > 0:
            torch.nn.utils.clip_grad_norm_(run.model.parameters(), cfg["grad_clip"])
        run.optimizer.step()
        pos.batch, pos.step = pos.batch + 1, pos.step + 1
        pos.loss_sum += float(loss.detach()) * audio.shape[0]
        pos.n_seen += audio.shape[0]
        pos.seconds = time.perf_counter() - t0
        bar.update(1)
        bar.set_postfix(loss=f"{pos.loss_sum / max(pos.n_seen, 1):.4f}",
                        lr=f"{run.optimizer.param_groups[0]['lr']:.2e}", refresh=False)
        code = _batch_decision(job, run, pos.batch < data.batches_per_epoch)
        if code >= _SAVE:
            run.save(job)
        if code == _STOP:
            bar.close()
            return False
    bar.close()
    return True


def _batch_decision(job: _Job, run: _Run, epoch_goes_on: bool) -> int:
    """After a batch with more of the epoch to come: go on, write ``last.pt`` (``checkpoint_minutes`` since the
    last write), or stop (a limit reached). After an epoch's last batch: go on, since the epoch's end writes
    ``last.pt`` and the limits are checked before the next epoch."""
    if not epoch_goes_on:
        return _GO
    now = time.perf_counter()
    code = _GO
    every = job.cfg["checkpoint_minutes"]
    if every is not None and now - job.saved >= 60 * every:
        code = _SAVE
    if (job.steps is not None and run.position.step >= job.steps) or \
            (job.minutes is not None and now - job.started >= 60 * job.minutes):
        code = _STOP
    code = int(all_reduce_max(float(code), job.ctx))
    if code == _STOP:
        job.say(f"stopping at epoch {run.position.epoch}, batch {run.position.batch} (step {run.position.step}); "
                f"{job.last_path} holds the position")
    return code


def _close_epoch(job: _Job, run: _Run, data: _Data) -> None:
    """Validate, step the scheduler, append the epoch's row to the history, write the checkpoints."""
    pos, ctx = run.position, job.ctx
    t0 = time.perf_counter() - pos.seconds
    train_seconds = all_reduce_max(pos.seconds, ctx)
    loss_total, n_total = all_reduce_sum([pos.loss_sum, float(pos.n_seen)], ctx)
    pred, truth = predict(run.model, data.val_loader, job.device)
    val_mae, val_mse, n_val = _errors(pred - truth, ctx)
    target_mae, target_mse = val_mae, val_mse
    if job.teachers is not None:  # the objective: the teachers' predictions
        target_mae, target_mse, _ = _errors(pred - data.val_teachers, ctx)
    lr_used = run.optimizer.param_groups[0]["lr"]
    run.scheduler.step(target_mse)
    # Every rank must take the same stop decision (max_minutes), so they share the slowest time.
    seconds = all_reduce_max(time.perf_counter() - t0, ctx)
    improved = target_mae < run.best_mae
    row = {"epoch": pos.epoch, "train_loss": loss_total / max(n_total, 1), "val_mse": val_mse, "val_mae": val_mae,
           "lr": lr_used, "seconds": seconds, "samples_per_s": n_total / max(train_seconds, 1e-9), "time": utc_now()}
    if job.teachers is not None:
        row.update(target_mae=target_mae, target_mse=target_mse)
    run.history.append(row)
    to_teachers = f"  to the teachers {target_mae:.4f} m" if job.teachers is not None else ""
    job.say(f"epoch {pos.epoch:>4}/{job.cfg['epochs']}  train loss {row['train_loss']:.4f} m²  val MAE {val_mae:.4f} m"
            f"{to_teachers}  val MSE {val_mse:.4f} m²  lr {lr_used:.2e}  {row['samples_per_s']:.0f} samples/s  "
            f"{seconds:.0f} s{'  *best*' if improved else ''}")
    pos.next_epoch()
    run.metrics = {"val_mae": val_mae, "val_mse": val_mse, "val_samples": n_val}
    run.save(job, best=improved)


def _errors(err: np.ndarray, ctx: DistContext) -> tuple[float, float, int]:
    """MAE, MSE and count of the validation errors ``err``, over every rank's shard."""
    s_abs, s_sq, n = all_reduce_sum([float(np.abs(err).sum()), float((err**2).sum()), float(err.size)], ctx)
    n = max(int(n), 1)
    return s_abs / n, s_sq / n, n


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, disable=not enabled, dynamic_ncols=True, leave=False,
                mininterval=0.5 if tty else 30.0, file=sys.stderr)
