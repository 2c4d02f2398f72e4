"""The folded Filter-Attention network run by onnxruntime: the fastest batch-1 path on CPU.

The ``neural`` front-end's ``onnxruntime: true`` builds an :class:`OnnxRunner`: torch computes the STFT
features (:meth:`~frontends.fused.FusedFilterAttentionNet.features`; onnxruntime's STFT is slow) and
onnxruntime runs the rest (:class:`~frontends.fused.FeatureBody`), whose graph is traced once when the
front-end is built (about a second) with the batch and frame counts symbolic, so one session serves
every segment length. onnxruntime's kernels for this graph's small convolutions, norms and its GRU cost
less per call than torch's; outputs equal the torch network's to float rounding (tests: < 1e-4 m).
Needs the ``onnx`` extra (``pip install 'mono-ssl[onnx]'``).
"""

from __future__ import annotations

import os
import tempfile
import warnings

import torch

from mono_ssl.errors import UserError

from .fused import FeatureBody, FusedFilterAttentionNet


def _session(body: FeatureBody, example: torch.Tensor, threads: int):  # -> onnxruntime.InferenceSession
    try:
        import onnx  # noqa: F401  (the exporter writes through it)
        import onnxruntime
    except ModuleNotFoundError as exc:
        raise UserError(f"the 'onnxruntime' option needs the {exc.name!r} package: pip install 'mono-ssl[onnx]' "
                        f"(or set onnxruntime: false)") from None
    fd, path = tempfile.mkstemp(suffix=".onnx")
    os.close(fd)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            # The TorchScript-based exporter keeps the GRU as one ONNX GRU node with symbolic shapes
            # (torch.export's decomposition of it fails when the batch or length is symbolic).
            torch.onnx.export(body, (example,), path, dynamo=False, opset_version=17, input_names=["features"],
                              output_names=["distance"],
                              dynamic_axes={"features": {0: "batch", 1: "frames"}, "distance": {0: "batch"}})
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        return onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    finally:
        os.unlink(path)


class OnnxRunner:
    """``runner(audio)``: (batch, samples) float32 tensor -> distances (batch,) tensor, via onnxruntime."""

    def __init__(self, fused: FusedFilterAttentionNet, threads: int | None = None) -> None:
        self.fused = fused.eval()
        example = torch.zeros(2, 3200)
        example[:, ::7] = 0.5
        with torch.inference_mode():
            features = fused.features(example)
        self.session = _session(FeatureBody(fused).eval(), features, threads or torch.get_num_threads())

    def __call__(self, audio: torch.Tensor) -> torch.Tensor:
        if audio.dim() == 1:
            audio = audio.unsqueeze(0)
        with torch.inference_mode():
            features = self.fused.features(audio.float()).numpy()
        return torch.from_numpy(self.session.run(None, {"features": features})[0])
