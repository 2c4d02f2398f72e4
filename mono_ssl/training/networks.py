"""The networks a recipe trains: building one by name, starting it from other weights, running it over a
loader, and its size and cost."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mono_ssl.errors import ConfigError

from .checkpoints import read_checkpoint

#: Config name of each network -> its class name in :data:`frontends.checkpoint.MODEL_CLASSES`.
MODEL_CLASS_NAMES = {"filter_attention": "FilterAttentionNet", "seldnet": "SeldNet"}


def model_class(name: str) -> type:
    """The network class trained as ``model: name`` (``filter_attention`` or ``seldnet``)."""
    from frontends.checkpoint import MODEL_CLASSES

    if name not in MODEL_CLASS_NAMES:
        raise ConfigError(f"unknown model {name!r}; choices: {', '.join(MODEL_CLASS_NAMES)}")
    return MODEL_CLASSES[MODEL_CLASS_NAMES[name]]


def build_network(name: str, model_args: Mapping[str, Any]) -> Any:
    """Instantiate the network ``name`` with ``model_args``; a bad argument is a ConfigError."""
    cls = model_class(name)
    try:
        return cls(**dict(model_args))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"model_args {dict(model_args)!r} do not fit model {name!r}: {exc}") from None


def init_checkpoint_path(init: str) -> Path:
    """The checkpoint file behind a recipe's ``init``: a shipped model's name or a path."""
    from frontends.models import NAMED_MODELS, model_path

    return model_path(init) if init in NAMED_MODELS else Path(init)


def load_initial_weights(model: Any, init: str) -> None:
    """Copy into ``model`` the weights of ``init`` (:func:`init_checkpoint_path`). A checkpoint of another
    class or other constructor arguments is a ConfigError naming both."""
    from frontends.checkpoint import model_args

    ckpt = read_checkpoint(init_checkpoint_path(init))
    mine = (type(model).__name__, model_args(model))
    theirs = (ckpt["model_class"], dict(ckpt["model_args"]))
    if mine != theirs:
        raise ConfigError(f"init {init!r} is a {theirs[0]} with model_args {theirs[1]!r}; the recipe builds a "
                          f"{mine[0]} with model_args {mine[1]!r}")
    model.load_state_dict(ckpt["state_dict"])


@contextlib.contextmanager
def eval_mode(model: Any) -> Iterator[None]:
    """``model`` in eval mode for the block, back in its former mode after it."""
    was_training = model.training
    model.eval()
    try:
        yield
    finally:
        model.train(was_training)


def predict(model: Any, loader: Any, device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Predicted and true distances (m) of every sample of ``loader``, in loader order; a prediction is the
    mean of the network's per-frame outputs."""
    import torch

    preds, truths = [], []
    with eval_mode(model), torch.inference_mode():
        for audio, dist in loader:
            out = model(audio.to(device, non_blocking=True))
            preds.append(out.reshape(audio.shape[0], -1).mean(dim=1).float().cpu().numpy())
            truths.append(dist.reshape(-1).float().numpy())
    if not preds:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(preds).astype(float), np.concatenate(truths).astype(float)


@dataclass(frozen=True)
class NetworkCost:
    """Size and cost of a network for one segment: trainable parameters, multiply-accumulates (counted with
    ``torch.utils.flop_counter``, FLOPs / 2) and the median latency (ms) at batch 1 on one thread."""

    parameters: int
    macs: float
    latency_ms: float


def network_cost(model: Any, segment_seconds: float = 0.2, fs: int = 16000, repeats: int = 20) -> NetworkCost:
    """Measure :class:`NetworkCost` of ``model`` on a ``segment_seconds`` random segment (CPU)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    model = model.cpu().eval()
    x = torch.randn(1, int(round(segment_seconds * fs)), generator=torch.Generator().manual_seed(0))
    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    with torch.inference_mode():
        counter = FlopCounterMode(display=False)
        with counter:
            model(x)
        macs = counter.get_total_flops() / 2
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for _ in range(3):
                model(x)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                model(x)
                times.append(time.perf_counter() - t0)
        finally:
            torch.set_num_threads(threads)
    return NetworkCost(int(params), float(macs), 1000 * float(np.median(times)))
