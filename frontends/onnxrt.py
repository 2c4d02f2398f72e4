"""The folded Filter-Attention network run by onnxruntime: the fastest batch-1 path on CPU.

The ``neural`` front-end's ``onnxruntime`` option (``auto``, the default, on the CPU) builds an
:class:`OnnxRunner`: the whole folded network, peak normalisation and STFT included, as one onnxruntime
graph (:class:`~frontends.fused.AudioBody`, the graph ``mono-ssl export --format onnx`` writes). The STFT is a
radix-4 split of the windowed DFT into four small matrix products (onnxruntime's own STFT operator is slow),
whose columns are already the features' layout. The graph is traced once when the front-end is built (about
half a second) with the batch and sample counts symbolic, so one session serves every segment length, and a
call is one ``session.run`` on the numpy segment, with no torch in between. onnxruntime's kernels for this
graph's small convolutions, norms and its GRU cost less per call than torch's. Outputs equal the torch
network's to float rounding wherever the STFT bins hold signal (tests: < 1e-4 m in a room; 8.7e-5 m at most
over the demo recording's 1,569 segments); bins holding only rounding noise get other phases from another FFT
code, and there outputs differ by up to ~8e-3 m (dry synthetic chirps, tests: < 1e-2 m).
Needs onnxruntime and onnx (dependencies of mono-ssl).
"""

from __future__ import annotations

import os
import tempfile
import warnings

import numpy as np
import torch

from mono_ssl.errors import UserError

from .fused import AudioBody, FusedFilterAttentionNet, example_segments


def export_audio_graph(body: AudioBody, path: str) -> None:
    """Write ``body`` to ``path`` as an ONNX graph with input ``audio`` (batch, samples) and output
    ``distance`` (batch,), both sizes symbolic (traced on two 0.2 s segments). Needs the ``onnx`` package."""
    example = example_segments(2)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        # The TorchScript-based exporter keeps the GRU as one ONNX GRU node with symbolic shapes
        # (torch.export's decomposition of it fails when the batch or length is symbolic).
        torch.onnx.export(body.eval(), (example,), path, dynamo=False, opset_version=17, input_names=["audio"],
                          output_names=["distance"],
                          dynamic_axes={"audio": {0: "batch", 1: "samples"}, "distance": {0: "batch"}})


def _session(body: AudioBody, threads: int):  # -> onnxruntime.InferenceSession
    try:
        import onnx  # noqa: F401  (the exporter writes through it)
        import onnxruntime
    except ModuleNotFoundError as exc:
        raise UserError(f"the 'onnxruntime' option needs the {exc.name!r} package, a dependency of mono-ssl that "
                        f"is not installed: pip install onnxruntime onnx (or set onnxruntime: false)") from None
    fd, path = tempfile.mkstemp(suffix=".onnx")
    os.close(fd)
    try:
        export_audio_graph(body, path)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        # Denormal floats (tiny attention weights, far sidelobes) run on a slow path; flushing them to
        # zero changes no output measurably and saves ~1.5 % here.
        options.add_session_config_entry("session.set_denormal_as_zero", "1")
        return onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    finally:
        os.unlink(path)


class OnnxRunner:
    """``runner(audio)``: (batch, samples) float32 tensor -> distances (batch,) tensor, via onnxruntime;
    :meth:`run` the same on numpy arrays."""

    def __init__(self, fused: FusedFilterAttentionNet, threads: int = 1) -> None:
        # One intra-op thread by default: at up to a few segments a second thread costs more in
        # synchronisation than it saves. The peak normalisation is in the graph too, not numpy calls around it.
        self.session = _session(AudioBody(fused.eval()), threads)

    def run(self, audio: np.ndarray) -> np.ndarray:
        """Distances (batch,) float32 for ``audio`` (batch, samples) or (samples,)."""
        audio = np.asarray(audio, dtype=np.float32)
        if audio.ndim == 1:
            audio = audio[None]
        return self.session.run(None, {"audio": np.ascontiguousarray(audio)})[0]

    def __call__(self, audio: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.run(audio.detach().cpu().numpy()))
