"""``mono-ssl export``: write a front-end network as TorchScript or ONNX for deployment on a robot.

The exported module maps raw 16 kHz audio (batch, samples) to distances (batch,) in metres; it does
not include the segment checks of :mod:`frontends.audio` (silence, clipping, resampling), which the
deploying code must apply. A Filter-Attention model is exported in its folded inference form
(:mod:`frontends.fused`, same outputs). TorchScript export needs nothing extra; ONNX export uses onnx
and onnxruntime (dependencies of mono-ssl), and for SeldNet also onnxscript, which ``torch.export``'s
ONNX writer imports (the ``onnx`` extra: ``pip install 'mono-ssl[onnx]'``). Both formats are checked
before the file is written: the TorchScript file is reloaded and run on other batch sizes and lengths
than the example, the ONNX graph is run by onnxruntime, and each must match the model within 1e-4 m.
The TorchScript module takes any batch and any length of at least 512 samples. So does the
Filter-Attention ONNX graph: the graph of the ``neural`` front-end's ``onnxruntime`` runner
(:class:`frontends.fused.AudioBody`, its STFT a radix-4 DFT, peak normalisation included), traced with
the TorchScript-based exporter, which keeps the GRU as one node with symbolic shapes. Other networks
(SeldNet) are exported by ``torch.export`` with one segment of exactly ``--seconds``: torch 2.13's
exporter cannot decompose their GRU when the batch or length is symbolic.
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
    parser.add_argument("--seconds", type=float, default=0.2,
                        help="segment length (s) of the checks' example; SeldNet's ONNX graph takes exactly this")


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
    tmp = out.with_name(f".{out.name}.tmp")  # checked before it becomes ``out``
    if fmt == "torchscript":
        try:
            scripted = torch.jit.script(model)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0]
            raise UserError(f"TorchScript cannot compile {type(model).__name__}: {first}") from None
        torch.jit.save(scripted, str(tmp))
        reloaded = torch.jit.load(str(tmp))
        other = torch.randn(3, example.shape[-1] + 1000, generator=torch.Generator().manual_seed(1))
        with torch.no_grad():
            delta = max(float((reloaded(a) - model(a)).abs().max()) for a in (example, other))
        return _keep_if_equal(tmp, out, delta, "the TorchScript module")
    from frontends.fused import AudioBody, FusedFilterAttentionNet

    symbolic = isinstance(model, FusedFilterAttentionNet)
    needed = [("onnx", "pip install onnx"), ("onnxruntime", "pip install onnxruntime")]
    if not symbolic:  # torch.export's ONNX writer; the Filter-Attention graph's exporter does not use it
        needed.append(("onnxscript", "pip install 'mono-ssl[onnx]'"))
    for package, install in needed:
        try:
            __import__(package)
        except ModuleNotFoundError:
            raise UserError(f"ONNX export of this model needs the {package!r} package, which is not installed: "
                            f"{install} (or use --format torchscript)") from None
    import numpy as np
    import onnxruntime

    from frontends.onnxrt import export_audio_graph

    try:
        if symbolic:
            export_audio_graph(AudioBody(model), str(tmp))
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.onnx.export(model, (example,), str(tmp), dynamo=True, input_names=["audio"],
                                  output_names=["distance"], verbose=False)
    except Exception as exc:  # the exporter raises many types; report one line
        tmp.unlink(missing_ok=True)
        raise UserError(f"ONNX export failed: {type(exc).__name__}: {str(exc).splitlines()[0][:300]}") from None
    session = onnxruntime.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    generator = torch.Generator().manual_seed(1)
    delta = 0.0
    # A symbolic graph is checked at the example's shape and at another batch and length.
    shapes = [example.shape] * 2 + ([(3, example.shape[-1] + 1000)] if symbolic else [example.shape])
    for shape in shapes:
        audio = torch.randn(shape, generator=generator) * torch.rand((), generator=generator)
        with torch.no_grad():
            expected = model(audio).numpy()
        got = session.run(None, {"audio": audio.numpy()})[0]
        delta = max(delta, float(np.abs(got - expected).max()))
    return _keep_if_equal(tmp, out, delta, "the ONNX graph under onnxruntime")


def _keep_if_equal(tmp: Path, out: Path, delta: float, what: str) -> Path:
    """Move the checked export ``tmp`` to ``out`` if it matches the model (``delta`` < 1e-4 m), else delete
    it and raise UserError: a file that gives other ranges is never written."""
    from mono_ssl.errors import UserError

    if not delta < 1e-4:
        tmp.unlink(missing_ok=True)
        raise UserError(f"{what} differs from the model by {delta:.3g} m; not written")
    tmp.replace(out)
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
