"""``mono-ssl export``: write a front-end network as TorchScript or ONNX for deployment on a robot.

The exported module maps raw 16 kHz audio (batch, samples) to distances (batch,) in metres; it does
not include the segment checks of :mod:`frontends.audio` (silence, clipping, resampling), which the
deploying code must apply. A Filter-Attention model is exported in its folded inference form
(:mod:`frontends.fused`, same outputs). TorchScript export needs nothing extra; ONNX export needs
the ``onnx`` extra (``pip install 'mono-ssl[onnx]'``) plus ``onnxscript``, which torch's exporter
imports.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", choices=("torchscript", "onnx"), required=True, help="output format")
    parser.add_argument("--checkpoint", metavar="PATH",
                        help="checkpoint to export (default: the shipped Filter-Attention model)")
    parser.add_argument("--out", required=True, metavar="FILE", help="output file (.pt for TorchScript, .onnx)")
    parser.add_argument("--seconds", type=float, default=0.2, help="example segment length for tracing (s)")


def export_module(model: Any, fmt: str, out: Path, seconds: float = 0.2) -> Path:
    """Write ``model`` (eval mode) to ``out`` as ``torchscript`` or ``onnx``; returns ``out``.

    UserError when the ONNX packages are missing; the TorchScript file is checked by reloading it
    and comparing its output on a random segment.
    """
    import warnings

    import torch

    from mono_ssl.errors import UserError

    # torch 2.13 marks torch.jit as deprecated; TorchScript still loads in C++ (libtorch) on a robot.
    warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
    model = model.eval()
    example = torch.randn(1, int(round(seconds * 16000)), generator=torch.Generator().manual_seed(0))
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "torchscript":
        try:
            scripted = torch.jit.script(model)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0]
            raise UserError(f"TorchScript cannot compile {type(model).__name__}: {first}") from None
        tmp = out.with_name(f".{out.name}.tmp")
        torch.jit.save(scripted, str(tmp))
        reloaded = torch.jit.load(str(tmp))
        with torch.no_grad():
            delta = float((reloaded(example) - model(example)).abs().max())
        if not delta < 1e-4:
            tmp.unlink(missing_ok=True)
            raise UserError(f"the TorchScript module differs from the model by {delta:.3g} m; not written")
        tmp.replace(out)
        return out
    for package in ("onnx", "onnxscript"):
        try:
            __import__(package)
        except ModuleNotFoundError:
            raise UserError(f"ONNX export needs the {package!r} package, which is not installed: "
                            f"pip install 'mono-ssl[onnx]' onnxscript (or use --format torchscript)") from None
    batch = torch.export.Dim("batch", min=1)
    samples = torch.export.Dim("samples", min=512)
    try:
        torch.onnx.export(model, (example,), str(out), dynamo=True, input_names=["audio"],
                          output_names=["distance"], dynamic_shapes={"audio": {0: batch, 1: samples}})
    except Exception as exc:  # the exporter raises many types; report one line
        raise UserError(f"ONNX export failed: {type(exc).__name__}: {str(exc).splitlines()[0][:300]}") from None
    return out


def run(args: argparse.Namespace) -> int:
    from frontends.checkpoint import build_model, load_checkpoint
    from frontends.filter_attention import FilterAttentionNet
    from frontends.neural import SHIPPED_CHECKPOINT
    from mono_ssl.errors import UserError

    path = Path(args.checkpoint) if args.checkpoint else SHIPPED_CHECKPOINT
    if not args.checkpoint and not path.is_file():
        raise UserError(f"no --checkpoint given and the shipped model {path} is not installed")
    if not args.seconds * 16000 >= 512:
        raise UserError(f"--seconds must be at least 0.032 s (one 512-sample STFT frame), got {args.seconds}")
    model = build_model(load_checkpoint(path), str(path))
    if isinstance(model, FilterAttentionNet):
        from frontends.fused import fuse

        model = fuse(model)
    out = export_module(model, args.format, Path(args.out), args.seconds)
    print(f"wrote {out} ({args.format}, {type(model).__name__} from {path}, {out.stat().st_size / 1e3:.0f} kB)")
    return 0
