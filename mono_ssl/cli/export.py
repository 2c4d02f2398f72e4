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
import os
from pathlib import Path
from typing import Any

#: ``--out`` DIRECTORY writes ``<checkpoint stem><suffix>`` into it.
SUFFIXES = {"torchscript": ".torchscript.pt", "onnx": ".onnx"}
#: Largest difference (m) between the written file's output and the model's that is accepted.
TOLERANCE = 1e-4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--format", choices=("torchscript", "onnx"), required=True, help="output format")
    parser.add_argument("--checkpoint", metavar="PATH",
                        help="checkpoint to export (default: the shipped Filter-Attention model)")
    parser.add_argument("--out", required=True, metavar="PATH",
                        help="output file (.pt for TorchScript, .onnx), or a directory (an existing one, or a path "
                             "ending in /) to write <checkpoint name>.torchscript.pt or <checkpoint name>.onnx into")
    parser.add_argument("--seconds", type=float, default=0.2,
                        help="segment length (s) of the checks' example; SeldNet's ONNX graph takes exactly this")


def output_file(out: str | Path, fmt: str, checkpoint: Path) -> Path:
    """The file that ``--out out`` names for exporting ``checkpoint`` as ``fmt``.

    An existing directory, or a path ending in a separator, gets ``<checkpoint stem><SUFFIXES[fmt]>``
    inside it; any other path is the file itself. UserError when that file is a directory or is the
    checkpoint itself.
    """
    from mono_ssl.errors import UserError

    text = str(out)
    path = Path(text)
    if path.is_dir() or text.endswith(("/", os.sep)):
        path = path / f"{checkpoint.stem}{SUFFIXES[fmt]}"
    if path.is_dir():
        raise UserError(f"--out {path} is a directory, not a file name")
    if path.resolve() == checkpoint.resolve():
        raise UserError(f"--out {path} is the checkpoint being exported; choose another file name")
    return path


def export_module(model: Any, fmt: str, out: Path, seconds: float = 0.2) -> Path:
    """Write ``model`` (eval mode) to the file ``out`` as ``torchscript`` or ``onnx``; returns ``out``.

    The export goes to a hidden temporary file beside ``out`` and is renamed to ``out`` only once it
    matches the model within :data:`TOLERANCE` m (the TorchScript file reloaded and run on two batch
    sizes and lengths, the ONNX graph run by onnxruntime). On any failure neither ``out`` is written
    nor the temporary file left behind. UserError when ``out`` is a directory or its folder cannot be
    made, when the ONNX packages are missing, when the exporter fails, or when the file's outputs
    differ from the model's.
    """
    import warnings

    import torch

    from mono_ssl.errors import UserError

    out = Path(out)
    if out.is_dir():
        raise UserError(f"cannot write {out}: it is a directory")
    existing = next((folder for folder in (out.parent, *out.parent.parents) if folder.exists()), Path())
    if not existing.is_dir():
        raise UserError(f"cannot write {out}: {existing} is a file, not a directory")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot make the folder {out.parent}: {exc.strerror}") from None
    # torch 2.13 marks torch.jit as deprecated; TorchScript still loads in C++ (libtorch) on a robot.
    warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
    model = model.eval()
    example = torch.randn(1, int(round(seconds * 16000)), generator=torch.Generator().manual_seed(0))
    tmp = out.with_name(f".{out.name}.tmp")  # checked before it becomes ``out``
    try:
        if fmt == "torchscript":
            delta, what = _write_torchscript(model, example, tmp), "the TorchScript module"
        else:
            delta, what = _write_onnx(model, example, tmp), "the ONNX graph under onnxruntime"
        if not delta < TOLERANCE:
            raise UserError(f"{what} differs from the model by {delta:.3g} m; not written")
        try:
            tmp.replace(out)
        except OSError as exc:
            raise UserError(f"cannot write {out}: {exc.strerror}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return out


def _write_torchscript(model: Any, example: Any, tmp: Path) -> float:
    """Script ``model`` into ``tmp``; the largest difference (m) of the reloaded file from the model on
    ``example`` and on another batch size and length."""
    import torch

    from mono_ssl.errors import UserError

    try:
        scripted = torch.jit.script(model)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise UserError(f"TorchScript cannot compile {type(model).__name__}: {first}") from None
    torch.jit.save(scripted, str(tmp))
    reloaded = torch.jit.load(str(tmp))
    other = torch.randn(3, example.shape[-1] + 1000, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        return max(float((reloaded(a) - model(a)).abs().max()) for a in (example, other))


def _write_onnx(model: Any, example: Any, tmp: Path) -> float:
    """Export ``model`` as an ONNX graph into ``tmp``; the largest difference (m) of the graph under
    onnxruntime from the model (a symbolic graph also at another batch size and length)."""
    import warnings

    import numpy as np
    import torch

    from frontends.fused import AudioBody, FusedFilterAttentionNet
    from mono_ssl.errors import UserError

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
    return delta


def run(args: argparse.Namespace) -> int:
    from frontends.checkpoint import build_model, load_checkpoint
    from frontends.filter_attention import FilterAttentionNet
    from frontends.neural import SHIPPED_CHECKPOINT
    from mono_ssl.cli import check_segment_seconds
    from mono_ssl.errors import UserError

    path = Path(args.checkpoint) if args.checkpoint else SHIPPED_CHECKPOINT
    if not args.checkpoint and not path.is_file():
        raise UserError(f"no --checkpoint given and the shipped model {path} is not installed")
    check_segment_seconds(args.seconds)
    target = output_file(args.out, args.format, path)
    model = build_model(load_checkpoint(path), str(path))
    if isinstance(model, FilterAttentionNet):
        from frontends.fused import fuse

        model = fuse(model)
    out = export_module(model, args.format, target, args.seconds)
    print(f"wrote {out} ({args.format}, {type(model).__name__} from {path}, {out.stat().st_size / 1e3:.0f} kB)")
    return 0
