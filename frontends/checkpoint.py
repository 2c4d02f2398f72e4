"""Model checkpoints: the class name, constructor arguments and weights, rebuildable without a config.

A checkpoint is a dict of plain types and tensors, loaded with ``torch.load(weights_only=True)``::

    {"format": "mono-ssl-checkpoint", "version": 1,
     "model_class": "FilterAttentionNet" | "SeldNet", "model_args": {...}, "state_dict": {...},
     "sigma_calibration": {"kind": "affine", "intercept": a, "slope": b, "min": m} | None,
     # optional: "optimizer", "epoch", "history", "versions", "train_config", "metrics", "licence",
     #           "resume" (a training run's data position), "budget" (what the run has cost),
    #           "adaptation" (a room fine-tuning: its start model, recordings and figures)}

``sigma_calibration`` maps a predicted range r (m) to its standard deviation
``max(min, intercept + slope * r)`` (m); ``licence`` (optional) is the licence notice of weights
from elsewhere. Files are written to a temporary file in the same directory and renamed into place,
so a crash never leaves a half-written checkpoint.

:func:`load_checkpoint` also reads the paper authors' released checkpoint (a dict with their ``model``
state dict, :mod:`frontends.authors`): it is converted on loading into this format, with the authors'
input front and attention normalisation in ``model_args`` and no sigma calibration.
"""

from __future__ import annotations

import math
import os
import pickle
import platform
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mono_ssl.config import plain
from mono_ssl.errors import UserError

from .authors import from_authors_checkpoint, is_authors_checkpoint
from .filter_attention import FilterAttentionNet
from .seldnet import SeldNet

FORMAT = "mono-ssl-checkpoint"
VERSION = 1
MODEL_CLASSES: dict[str, type[nn.Module]] = {"FilterAttentionNet": FilterAttentionNet, "SeldNet": SeldNet}
OPTIONAL_KEYS = ("optimizer", "epoch", "history", "versions", "train_config", "metrics", "licence", "resume",
                 "budget", "adaptation")
_REQUIRED_KEYS = ("format", "version", "model_class", "model_args", "state_dict", "sigma_calibration")


def model_args(model: nn.Module) -> dict[str, Any]:
    """The constructor arguments a model was built with (stored by the model as ``init_args``)."""
    args = getattr(model, "init_args", None)
    if args is None:
        raise TypeError(f"{type(model).__name__} does not record its constructor arguments (init_args)")
    return plain(dict(args))


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a checkpoint's numerics."""
    import numpy

    from mono_ssl._version import __version__

    return {"mono_ssl": str(__version__), "torch": str(torch.__version__), "numpy": str(numpy.__version__),
            "python": platform.python_version()}


def check_sigma_calibration(calibration: Any, source: str = "sigma_calibration") -> dict[str, float] | None:
    """Validate a sigma calibration dict (or None); ValueError naming the bad field."""
    if calibration is None:
        return None
    if not isinstance(calibration, Mapping):
        raise ValueError(f"{source} must be a mapping or None, got {type(calibration).__name__}")
    if calibration.get("kind") != "affine":
        raise ValueError(f"{source}: kind must be 'affine', got {calibration.get('kind')!r}")
    out: dict[str, float] = {}
    for key in ("intercept", "slope", "min"):
        value = calibration.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{source}: {key} must be a finite number, got {value!r}")
        out[key] = float(value)
    if out["min"] <= 0:
        raise ValueError(f"{source}: min must be > 0 m, got {out['min']!r}")
    return {"kind": "affine", **out}


def save_checkpoint(path: str | Path, model: nn.Module, *, extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``model`` (class, constructor arguments, weights) plus ``extra`` keys atomically to ``path``.

    ``extra`` may hold ``sigma_calibration`` and any of the optional keys (``optimizer``, ``epoch``,
    ``history``, ``versions``, ``train_config``, ``metrics``, ``licence``, ``resume``, ``budget``,
    ``adaptation``);
    ``versions`` defaults to :func:`package_versions`. Returns the path written.
    """
    name = type(model).__name__
    if name not in MODEL_CLASSES:
        raise TypeError(f"cannot checkpoint a {name}; known model classes: {', '.join(MODEL_CLASSES)}")
    extra = dict(extra or {})
    unknown = sorted(set(extra) - set(OPTIONAL_KEYS) - {"sigma_calibration"})
    if unknown:
        raise ValueError(f"unknown checkpoint keys {unknown}; allowed: sigma_calibration, {', '.join(OPTIONAL_KEYS)}")
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    ckpt: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "model_class": name, "model_args": model_args(model),
        "state_dict": state, "sigma_calibration": check_sigma_calibration(extra.pop("sigma_calibration", None)),
    }
    ckpt["versions"] = package_versions()
    for key, value in extra.items():
        # The optimiser's state_dict is torch's own (tuples included) and loads as it is.
        ckpt[key] = value if key == "optimizer" else plain(value)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(ckpt, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a checkpoint (the project's format, or the authors' converted by
    :func:`frontends.authors.from_authors_checkpoint`); UserError naming the path and the reason if it is
    neither."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"checkpoint {path} not found")
    if not path.is_file():
        raise UserError(f"checkpoint {path} is not a file")
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise UserError(f"checkpoint {path} cannot be read: {exc.strerror}") from None
    if not head:
        raise UserError(f"checkpoint {path} is empty")
    if head != b"PK\x03\x04":  # torch.save writes a zip archive
        raise UserError(f"checkpoint {path} is not a torch checkpoint (no zip archive header; a text file, "
                        f"a legacy pickle or another format)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, RuntimeError, ValueError, UnicodeDecodeError,
            OSError, AttributeError, KeyError, IndexError, TypeError) as exc:
        text = str(exc).strip()
        if "Weights only load failed" in text:
            raise UserError(f"checkpoint {path} holds objects other than plain types and tensors, which "
                            f"weights_only loading refuses (not a mono-ssl checkpoint, or an unsafe file)") from None
        reason = text.splitlines()[0].split(". ")[0] if text else type(exc).__name__
        raise UserError(f"checkpoint {path} cannot be read (corrupted, truncated, or not a torch file): "
                        f"{reason[:200]}") from None
    if is_authors_checkpoint(ckpt):
        ckpt = {"format": FORMAT, "version": VERSION, **from_authors_checkpoint(ckpt, str(path))}
    return validate_checkpoint(ckpt, str(path))


def validate_checkpoint(ckpt: Any, source: str = "<checkpoint>") -> dict[str, Any]:
    """Check a loaded checkpoint dict's format, version, class and keys; UserError otherwise."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        if not isinstance(ckpt, dict):
            found = f"a {type(ckpt).__name__}"
        elif "format" in ckpt:
            found = f"format {ckpt['format']!r}"
        else:
            found = f"a dict with keys {', '.join(map(repr, list(ckpt)[:4]))}{', ...' if len(ckpt) > 4 else ''}"
        raise UserError(f"checkpoint {source} is not a mono-ssl checkpoint (format {FORMAT!r}) nor the paper "
                        f"authors' release (a dict whose 'model' holds their state dict): found {found}")
    if ckpt.get("version") != VERSION:
        raise UserError(f"checkpoint {source} has format version {ckpt.get('version')!r}; "
                        f"this mono-ssl reads version {VERSION}")
    missing = [k for k in _REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise UserError(f"checkpoint {source} is missing keys: {', '.join(missing)}")
    if ckpt["model_class"] not in MODEL_CLASSES:
        raise UserError(f"checkpoint {source} has unknown model_class {ckpt['model_class']!r}; "
                        f"known: {', '.join(MODEL_CLASSES)}")
    if not isinstance(ckpt["model_args"], dict):
        raise UserError(f"checkpoint {source}: model_args must be a dict, got {type(ckpt['model_args']).__name__}")
    if not isinstance(ckpt["state_dict"], dict):
        raise UserError(f"checkpoint {source}: state_dict must be a dict, got {type(ckpt['state_dict']).__name__}")
    try:
        ckpt["sigma_calibration"] = check_sigma_calibration(ckpt["sigma_calibration"])
    except ValueError as exc:
        raise UserError(f"checkpoint {source}: {exc}") from None
    return ckpt


def build_model(ckpt: Mapping[str, Any], source: str = "<checkpoint>") -> nn.Module:
    """Rebuild the checkpoint's model with its constructor arguments and weights, in eval mode.

    UserError if the arguments do not fit the class or the weights do not fit the model.
    """
    cls = MODEL_CLASSES.get(ckpt.get("model_class"))  # type: ignore[arg-type]
    if cls is None:
        raise UserError(f"checkpoint {source} has unknown model_class {ckpt.get('model_class')!r}; "
                        f"known: {', '.join(MODEL_CLASSES)}")
    try:
        model = cls(**ckpt["model_args"])
    except (TypeError, ValueError) as exc:
        raise UserError(f"checkpoint {source}: model_args do not fit {cls.__name__}: {exc}") from None
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except (RuntimeError, KeyError, TypeError) as exc:
        first = str(exc).strip().splitlines()
        raise UserError(f"checkpoint {source}: weights do not fit {cls.__name__}: "
                        f"{' '.join(line.strip() for line in first[:3])[:300]}") from None
    model.eval()
    return model
