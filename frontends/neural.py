"""Neural range front-ends: the paper's Filter-Attention network (``neural``) and SeldNet (``seldnet``).

Both load a checkpoint (:mod:`frontends.checkpoint`), check each segment (:mod:`frontends.audio`:
silence, clipping, too short -> ``None``; NaN/inf, bad shapes -> MeasurementError; other rates are
resampled to 16 kHz) and return a :class:`~mono_ssl.types.RangeEstimate` in metres.

sigma: from the checkpoint's ``sigma_calibration`` (``max(min, intercept + slope * range)``, fitted
on validation data by the training code). A checkpoint without one falls back to the constant
``fallback_sigma`` (1.0 m by default, deliberately conservative), the front-end's
``sigma_calibrated`` is then False and a warning says so once.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mono_ssl.config import Param, positive
from mono_ssl.errors import ConfigError, UserError
from mono_ssl.types import RangeEstimate

from .audio import MIN_SAMPLES, SegmentChecks, prepare_segment
from .base import RangeFrontend, SegmentContext
from .checkpoint import build_model, load_checkpoint
from .fused import example_segments
from .models import NAMED_MODELS, model_path

#: Batches up to this size go to the small-batch ``runner``; larger ones to the eager training network.
SMALL_BATCH = 4
#: The ``runner`` choices of the neural front-end.
RUNNERS = ("auto", "onnxruntime", "torchscript", "folded", "eager")
#: The shipped Filter-Attention model (written by the training code; see frontends/models/).
SHIPPED_CHECKPOINT = model_path("shipped")

_COMMON_PARAMS: dict[str, Param] = {
    "channel": Param(None, "int", "channel to use for (samples, channels) input; null: mono input only",
                     nullable=True),
    "device": Param("cpu", "str", "torch device to run on, e.g. cpu or cuda:0"),
    "fallback_sigma": Param(1.0, "float", "sigma (m) when the checkpoint has no sigma calibration",
                            check=positive, check_doc="> 0"),
    "silence_level": Param(1e-5, "float", "peak amplitude (full scale 1) below which a segment is silence",
                           check=lambda v: v >= 0, check_doc=">= 0"),
    "clip_fraction": Param(0.05, "float", "fraction of samples at the peak above which a segment is clipped",
                           check=lambda v: 0 < v <= 1, check_doc="in (0, 1]"),
}


def _device(name: str, owner: str) -> torch.device:
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"<config>: key 'device' of {owner} must be a torch device such as 'cpu' or "
                          f"'cuda:0', got {name!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"<config>: key 'device' of {owner} is {name!r} but CUDA is not available here")
    return device


def _frozen_script(model: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """``model`` as frozen TorchScript, warmed up on two 0.2 s segments (TorchScript optimises on its
    first calls, about a second, so that cost is paid here rather than on the first live segment)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated in favour of torch.export
        try:
            scripted = torch.jit.freeze(torch.jit.script(model).eval())
        except RuntimeError as exc:  # pragma: no cover - a torch without TorchScript support
            warnings.warn(f"TorchScript unavailable ({str(exc).splitlines()[0]}); running the eager folded network",
                          stacklevel=3)
            return model
        example = example_segments(1).to(device)
        with torch.inference_mode():
            for _ in range(2):
                scripted(example)
    return scripted


class _CheckpointFrontend(RangeFrontend):
    """Shared logic: load a checkpoint of ``model_class``, check segments, batch by length, map sigma."""

    model_class = ""

    def __init__(self, checkpoint: str | None, channel: int | None, device: str, fallback_sigma: float,
                 silence_level: float, clip_fraction: float, runner: str = "eager") -> None:
        owner = f"type {self.type_name!r}"
        self.device = _device(device, owner)
        self.channel = channel
        self.checks = SegmentChecks(silence_level=silence_level, clip_fraction=clip_fraction,
                                    min_samples=MIN_SAMPLES)
        path = Path(checkpoint) if checkpoint is not None else self._default_checkpoint()
        self.checkpoint_path = path
        ckpt = load_checkpoint(path)
        if ckpt["model_class"] != self.model_class:
            raise UserError(f"checkpoint {path} holds a {ckpt['model_class']}, but the {self.type_name!r} "
                            f"front-end runs a {self.model_class}")
        model = build_model(ckpt, str(path))
        self.model_args = dict(ckpt["model_args"])
        self.metrics = ckpt.get("metrics")
        self.calibration = ckpt["sigma_calibration"]
        self.sigma_calibrated = self.calibration is not None
        self.fallback_sigma = float(fallback_sigma)
        if not self.sigma_calibrated:
            warnings.warn(f"checkpoint {path} has no sigma calibration; the {self.type_name!r} front-end "
                          f"states the constant fallback sigma {self.fallback_sigma} m", stacklevel=3)
        self.model = model.to(self.device).eval()
        self.runner = self._resolve_runner(runner, owner)
        # The folded network wins at small batches (op count dominates); beyond a few segments the
        # eager network's fused norms are faster on CPU. Both give the same ranges (< 1e-4 m).
        self.small_batch_model = self.model
        if self.runner != "eager":
            from .fused import fuse

            self.small_batch_model = fuse(model).to(self.device)
        if self.runner == "onnxruntime":
            from .onnxrt import OnnxRunner

            self.small_batch_model = OnnxRunner(self.small_batch_model)
        elif self.runner == "torchscript":
            self.small_batch_model = _frozen_script(self.small_batch_model, self.device)

    def _resolve_runner(self, runner: str, owner: str) -> str:
        """``runner`` with ``auto`` resolved: onnxruntime on the CPU, TorchScript on another device."""
        if runner == "auto":
            return "onnxruntime" if self.device.type == "cpu" else "torchscript"
        if runner == "onnxruntime" and self.device.type != "cpu":
            raise ConfigError(f"<config>: key 'runner' of {owner} is 'onnxruntime', which runs on the CPU; set "
                              f"device: cpu or another runner")
        return runner

    def _default_checkpoint(self) -> Path:
        raise UserError(f"the {self.type_name!r} front-end needs a 'checkpoint' path")

    def sigma_for(self, rng: float) -> float:
        """The stated standard deviation (m) of a predicted range ``rng`` (m)."""
        cal = self.calibration
        if cal is None:
            return self.fallback_sigma
        return max(cal["min"], cal["intercept"] + cal["slope"] * rng)

    def _to_estimate(self, rng: float) -> RangeEstimate:
        rng = max(0.0, float(rng))
        return RangeEstimate(rng, self.sigma_for(rng))

    def predict(self, segments: Sequence[np.ndarray]) -> np.ndarray:
        """Raw network output (m) for prepared 16 kHz segments, batched by equal length."""
        runner = self.small_batch_model
        onnx = self.runner == "onnxruntime"  # an OnnxRunner: numpy in, numpy out
        if len(segments) == 1 and onnx:  # the online case: no torch at all, no batching bookkeeping
            return runner.run(segments[0][None]).astype(np.float64)
        out = np.empty(len(segments))
        by_length: dict[int, list[int]] = {}
        for i, seg in enumerate(segments):
            by_length.setdefault(len(seg), []).append(i)
        with torch.inference_mode():
            for idx in by_length.values():
                if len(idx) <= SMALL_BATCH and onnx:
                    out[idx] = runner.run(np.stack([segments[i] for i in idx]))
                    continue
                batch = torch.from_numpy(np.stack([segments[i] for i in idx])).to(self.device)
                model = runner if len(idx) <= SMALL_BATCH else self.model
                out[idx] = model(batch).double().cpu().numpy()
        return out

    def estimate(self, audio: np.ndarray, fs: int, context: SegmentContext | None = None) -> RangeEstimate | None:
        """Range and sigma (m) of one segment sampled at ``fs`` Hz, or None if it has no usable signal."""
        segment, _ = prepare_segment(audio, fs, self.channel, self.checks)
        if segment is None:
            return None
        return self._to_estimate(self.predict([segment])[0])

    def estimate_batch(self, segments: Sequence[np.ndarray], fs: int,
                       contexts: Sequence[SegmentContext | None] | None = None) -> list[RangeEstimate | None]:
        """Like :meth:`estimate` for many segments, in one forward pass per distinct length."""
        prepared = [prepare_segment(seg, fs, self.channel, self.checks)[0] for seg in segments]
        valid = [i for i, seg in enumerate(prepared) if seg is not None]
        results: list[RangeEstimate | None] = [None] * len(prepared)
        if valid:
            ranges = self.predict([prepared[i] for i in valid])  # type: ignore[misc]
            for i, rng in zip(valid, ranges):
                results[i] = self._to_estimate(rng)
        return results

    def describe(self) -> dict[str, Any]:
        """What the front-end runs: checkpoint, model, sigma source and calibration."""
        return {"type": self.type_name, "checkpoint": str(self.checkpoint_path), "model_class": self.model_class,
                "runner": self.runner, "small_batch_runner": type(self.small_batch_model).__name__,
                "sigma": "calibrated" if self.sigma_calibrated else "fallback constant",
                "sigma_calibration": self.calibration, "fallback_sigma": self.fallback_sigma,
                "metrics": self.metrics}


class NeuralFrontend(_CheckpointFrontend):
    """The paper's Filter-Attention network (:class:`~frontends.filter_attention.FilterAttentionNet`).

    ``checkpoint: null`` loads a named model of ``frontends/models/`` (``model``: ``shipped``, the default,
    ``frontends/models/filter_attention.pt``; ``paper-room``, the paper authors' weights; ``distilled``, one
    network trained toward the mean of the two; ``distilled-wide``, that network distilled further on rooms from
    offices to halls; ``distilled-omni``, that one taught to read a directional loudspeaker as its teachers read
    an omnidirectional one); a ``checkpoint``
    may be a mono-ssl checkpoint or the authors' released file (converted on loading, no sigma calibration);
    ``runner`` chooses what runs batches of up to :data:`SMALL_BATCH` segments: the folded inference
    network (:mod:`frontends.fused`, the same outputs) as one onnxruntime graph (:mod:`frontends.onnxrt`,
    the CPU default), as frozen TorchScript, or eagerly, or the training network itself. The onnxruntime
    graph's STFT is a DFT by matrix products: its ranges equal torch's to < 1e-4 m on room audio, but on dry
    synthetic audio, whose frames leave most bins at rounding level, the phase features of those bins
    differ by up to millimetres.
    """

    type_name = "neural"
    model_class = "FilterAttentionNet"
    params = {
        "checkpoint": Param(None, "str", "checkpoint path (a mono-ssl checkpoint or the paper authors' released "
                                         "file); null: the named model", nullable=True),
        "model": Param(None, "str", "a model shipped in frontends/models/ (with checkpoint null): shipped (the "
                                    "project's, the default), paper-room (the paper authors' weights), "
                                    "distilled (one network trained toward the two models' mean), "
                                    "distilled-wide (that one distilled further on rooms from offices to halls) "
                                    "or distilled-omni (that one reading a directional loudspeaker as its "
                                    "teachers read an omnidirectional one)",
                       choices=tuple(NAMED_MODELS), nullable=True),
        **_COMMON_PARAMS,
        "runner": Param("auto", "str", "what runs batches of up to 4 segments (the online case): onnxruntime "
                                       "(the folded network, STFT included, as one onnxruntime graph; CPU only), "
                                       "torchscript (the folded network, frozen TorchScript), folded (the folded "
                                       "network, eager torch) or eager (the training network); auto: onnxruntime "
                                       "on the CPU, torchscript on another device",
                        choices=RUNNERS),
    }

    def __init__(self, *, checkpoint: str | None, model: str | None, channel: int | None, device: str,
                 fallback_sigma: float, silence_level: float, clip_fraction: float, runner: str) -> None:
        if checkpoint is not None and model is not None:
            raise ConfigError(f"<config>: keys 'checkpoint' and 'model' of type {self.type_name!r} exclude each "
                              f"other; give one (got checkpoint {checkpoint!r} and model {model!r})")
        if model is not None and model not in NAMED_MODELS:
            raise ConfigError(f"<config>: key 'model' of type {self.type_name!r} must be one of "
                              f"{', '.join(map(repr, NAMED_MODELS))}; got {model!r}")
        #: The named model loaded (None when a ``checkpoint`` path was given).
        self.model_name = (model or "shipped") if checkpoint is None else None
        super().__init__(checkpoint, channel, device, fallback_sigma, silence_level, clip_fraction, runner)

    def _default_checkpoint(self) -> Path:
        name = self.model_name or "shipped"
        path = model_path(name)
        if not path.is_file():
            raise UserError(f"the {name} model {path} is not installed; train one "
                            f"(mono-ssl train) and pass its path as the front-end's 'checkpoint'")
        return path

    def describe(self) -> dict[str, Any]:
        """As :meth:`_CheckpointFrontend.describe`, plus the named model (None for a ``checkpoint`` path)."""
        return {**super().describe(), "model": self.model_name}


class SeldNetFrontend(_CheckpointFrontend):
    """The SeldNet baseline (:class:`~frontends.seldnet.SeldNet`); ``checkpoint`` is required."""

    type_name = "seldnet"
    model_class = "SeldNet"
    params = {
        "checkpoint": Param(doc="checkpoint path of a trained SeldNet", kind="str"),
        **_COMMON_PARAMS,
    }

    def __init__(self, *, checkpoint: str, channel: int | None, device: str, fallback_sigma: float,
                 silence_level: float, clip_fraction: float) -> None:
        super().__init__(checkpoint, channel, device, fallback_sigma, silence_level, clip_fraction)
