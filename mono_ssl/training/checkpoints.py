"""Checkpoints of a training run, and what a run needs to go on from one on another machine.

``last.pt`` and ``best.pt`` hold what :mod:`frontends.checkpoint` needs to rebuild the network plus the
optimiser and scheduler state (``optimizer``: ``{"adam": ..., "scheduler": ...}``), the last completed
``epoch``, the ``history``, the ``train_config`` and the package versions, and two entries that make a
run resumable exactly and its cost known:

* ``resume`` (:class:`DataPosition`): the epoch in progress, the global batches of it already trained,
  the optimiser steps in all, the unfinished epoch's running loss sums and seconds, and torch's random
  state. The segments of a batch are a pure function of ``(seed, epoch, batch)``
  (:class:`~mono_ssl.training.data.EpochSubsetSampler`), so a resumed run trains on exactly the batches an
  unbroken one would have;
* ``budget`` (:class:`Budget`): segments seen, wall-clock hours and the machine of every session
  (one call of :func:`~mono_ssl.training.train`) that added to the run.

Files are written atomically (temporary file, then rename). With the paper's 43k-parameter network a
``last.pt`` is about 0.5 MB: weights, two Adam moments, and a few hundred bytes per epoch of history.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mono_ssl.config import plain


def machine_description() -> str:
    """A one-line description of this machine (CPU count and model, or the GPU)."""
    import torch

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    text = f"{os.cpu_count()} CPU cores ({cpu}), {platform.system()} {platform.release()}"
    if torch.cuda.is_available():
        text += f", GPU {torch.cuda.get_device_name(0)}"
    return text


def utc_now() -> str:
    """The current UTC time as ``YYYY-MM-DDTHH:MM:SSZ``."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def save_checkpoint_atomic(path: str | Path, model: Any, extra: Mapping[str, Any]) -> Path:
    """Write a checkpoint of ``model`` with ``extra`` entries to ``path`` atomically.

    :func:`frontends.checkpoint.save_checkpoint` writes a temporary file in the same directory and renames
    it into place, so a reader (or a crash) never sees a half-written checkpoint. The learning-rate
    scheduler's state travels inside the ``optimizer`` entry (``{"adam": ..., "scheduler": ...}``).
    """
    from frontends.checkpoint import save_checkpoint

    return save_checkpoint(path, model, extra=dict(extra))


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load and validate a checkpoint dict (weights_only); a missing or foreign file is a UserError."""
    from frontends.checkpoint import load_checkpoint

    return load_checkpoint(path)


def network_from_checkpoint(ckpt: Mapping[str, Any], source: str = "<checkpoint>") -> Any:
    """Rebuild the network of a checkpoint dict, weights loaded, in eval mode."""
    from frontends.checkpoint import build_model

    return build_model(ckpt, source)


def checkpoint_extras(ckpt: Mapping[str, Any], drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """The entries of ``ckpt`` other than the network itself (format, version, class, arguments, weights) and
    ``drop``: what :func:`save_checkpoint_atomic` needs to write the same checkpoint again."""
    own = ("format", "version", "model_class", "model_args", "state_dict")
    return {k: v for k, v in ckpt.items() if k not in own + drop}


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(plain(data), indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)
    return path


@dataclass
class DataPosition:
    """Where a run stands in its data: ``batch`` global batches of ``epoch`` (1-based) trained, ``step``
    optimiser steps in all, and the unfinished epoch's sums (``loss_sum`` of loss times segments over
    ``n_seen`` segments, ``seconds`` spent). An epoch's end moves it to batch 0 of the next epoch."""

    epoch: int = 1
    batch: int = 0
    step: int = 0
    loss_sum: float = 0.0
    n_seen: int = 0
    seconds: float = 0.0

    def next_epoch(self) -> None:
        self.epoch, self.batch, self.loss_sum, self.n_seen, self.seconds = self.epoch + 1, 0, 0.0, 0, 0.0

    def to_dict(self) -> dict[str, Any]:
        """The position plus torch's random state (and CUDA's, when present), for the ``resume`` entry."""
        import torch

        out: dict[str, Any] = {"epoch": self.epoch, "batch": self.batch, "step": self.step,
                               "loss_sum": self.loss_sum, "n_seen": self.n_seen, "seconds": self.seconds,
                               "rng_torch": torch.get_rng_state()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            out["rng_cuda"] = torch.cuda.get_rng_state()
        return out

    @classmethod
    def restore(cls, ckpt: Mapping[str, Any], batches_per_epoch: int) -> DataPosition:
        """The position of a checkpoint, torch's random state restored from it. A checkpoint without a
        ``resume`` entry stands at the start of the epoch after its ``epoch``, after that many full epochs
        of ``batches_per_epoch`` steps."""
        import torch

        state = ckpt.get("resume")
        if not state:
            done = int(ckpt.get("epoch", 0))
            return cls(epoch=done + 1, step=done * batches_per_epoch)
        if "rng_torch" in state:
            torch.set_rng_state(state["rng_torch"])
        if "rng_cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state(state["rng_cuda"])
        return cls(int(state["epoch"]), int(state["batch"]), int(state["step"]), float(state["loss_sum"]),
                   int(state["n_seen"]), float(state["seconds"]))


@dataclass
class Budget:
    """What a run has cost so far, over every session that added to it.

    ``sessions`` lists ``{"machine", "started", "hours", "segments"}`` per call of the training loop;
    ``segments_seen`` (training segments through the network: steps times the global batch) and
    ``wall_hours`` (wall-clock time from each session's start to its last checkpoint) are their sums.
    """

    segments_seen: int = 0
    wall_hours: float = 0.0
    sessions: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> Budget:
        data = data or {}
        return cls(int(data.get("segments_seen", 0)), float(data.get("wall_hours", 0.0)),
                   [dict(s) for s in data.get("sessions", [])])

    def open_session(self, machine: str) -> None:
        """Start the entry of a new session on ``machine``."""
        self.sessions.append({"machine": machine, "started": utc_now(), "hours": 0.0, "segments": 0})

    def record(self, segments_seen: int, session_hours: float) -> None:
        """Set the current session's figures: the run's ``segments_seen`` so far, the session's hours."""
        before = sum(s["segments"] for s in self.sessions[:-1])
        self.sessions[-1].update(hours=float(session_hours), segments=int(segments_seen) - before)
        self.segments_seen = int(segments_seen)
        self.wall_hours = float(sum(s["hours"] for s in self.sessions))

    @property
    def machines(self) -> list[str]:
        """The distinct machines of the sessions, in order of first use."""
        return list(dict.fromkeys(s["machine"] for s in self.sessions))

    def to_dict(self) -> dict[str, Any]:
        return {"segments_seen": self.segments_seen, "wall_hours": self.wall_hours, "machines": self.machines,
                "sessions": self.sessions}
