"""Inference speed of the front-ends: Filter-Attention eager vs folded (vs TorchScript), SeldNet, and toa.

Prints per-segment latency at batch 1 on one thread (best of several repeats, 0.2 s segments) and
batched throughput, for random weights (speed does not depend on them). Outputs of every variant
are checked against the eager model. The ``estimate`` rows are whole ``NeuralFrontend.estimate`` calls
(segment checks + network) with each batch-1 runner; the ``toa`` row is whole ``ToaFrontend.estimate``
calls while tracking (goal: <= 0.2 ms). They and the onnxruntime graphs are timed in interleaved rounds. Usage::

    python benchmarks/frontend.py [--seconds 0.2] [--batch 64] [--repeats 200] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from collections.abc import Callable

# Idle OpenMP threads spin by default. On a shared 2-core machine a spinning thread steals the core
# its partner needs: measured here, 2 threads gave 17.5 samples/s with spinning and 135 with passive
# waiting. Must be set before torch loads OpenMP; an explicit OMP_WAIT_POLICY in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np
import torch

from frontends.checkpoint import save_checkpoint
from frontends.filter_attention import FilterAttentionNet
from frontends.fused import fuse
from frontends.seldnet import SeldNet


def best_time(fn: Callable[[], object], repeats: int, rounds: int = 5) -> float:
    """Best mean wall time (s) of ``fn`` over ``rounds`` rounds of ``repeats`` calls, after a warm-up."""
    for _ in range(max(3, repeats // 10)):
        fn()
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=0.2)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1, help="torch threads for the batch-1 latency")
    parser.add_argument("--batch-threads", type=int, default=2, help="torch threads for batched throughput")
    args = parser.parse_args()
    samples = int(round(args.seconds * 16000))
    torch.manual_seed(0)
    model = FilterAttentionNet().eval()
    literal = FilterAttentionNet().eval()
    literal.load_state_dict(model.state_dict())
    literal.literal = True
    fused = fuse(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.freeze(torch.jit.script(fused).eval())
    seld = SeldNet().eval()
    one = torch.randn(1, samples, generator=torch.Generator().manual_seed(1))
    many = torch.randn(args.batch, samples, generator=torch.Generator().manual_seed(2))
    variants = {"eager literal ops": literal, "eager fast ops": model, "fused": fused,
                "fused TorchScript (frozen)": scripted, "SeldNet eager": seld}
    rows = []
    with torch.inference_mode():
        reference = model(many)
        for name, net in variants.items():
            delta = float((net(many) - reference).abs().max()) if "SeldNet" not in name else float("nan")
            torch.set_num_threads(args.threads)
            latency = best_time(lambda net=net: net(one), args.repeats)
            torch.set_num_threads(args.batch_threads)
            throughput = args.batch / best_time(lambda net=net: net(many), max(3, args.repeats // 20), rounds=3)
            rows.append((name, latency * 1e3, throughput, delta))
    # The whole front-end call (segment checks + network) at batch 1, and the onnxruntime graphs alone:
    # timed in interleaved rounds, so that a slow spell of the shared host hits every row alike.
    from mono_ssl import build_frontend

    torch.set_num_threads(args.threads)
    path = save_checkpoint(os.path.join(os.environ.get("TMPDIR", "/tmp"), f"bench_frontend_{os.getpid()}.pt"),
                           model, extra={"sigma_calibration": {"kind": "affine", "intercept": 0.2, "slope": 0.05,
                                                               "min": 0.1}})
    audio = np.random.default_rng(0).standard_normal(samples) * 0.1
    calls: dict[str, Callable[[], object]] = {}
    deltas: dict[str, float] = {}
    try:
        frontend = build_frontend({"type": "neural", "checkpoint": str(path), "runner": "torchscript"})
        calls["estimate, TorchScript"] = lambda: frontend.estimate(audio, 16000)
        try:
            ort_frontend = build_frontend({"type": "neural", "checkpoint": str(path), "runner": "onnxruntime"})
            runner = ort_frontend.small_batch_model  # the whole network, STFT included, in one onnxruntime graph
            calls["estimate, onnxruntime (default)"] = lambda: ort_frontend.estimate(audio, 16000)
            calls["onnxruntime graph (DFT STFT)"] = lambda: runner.run(one.numpy())
            deltas["onnxruntime graph (DFT STFT)"] = float(np.abs(runner.run(many.numpy()[:4])
                                                                  - reference[:4].numpy()).max())
        except Exception as exc:  # onnxruntime or onnx (dependencies) is not installed
            print(f"(no onnxruntime front-end: {exc})")
    finally:
        os.unlink(path)
    calls["toa estimate (tracking)"] = toa_call(args.seconds)
    exported = onnx_session(fused, one, args.threads)
    if exported is not None:
        session, delta = exported
        feed = {"audio": one.numpy()}
        calls["ONNX Runtime (exported graph)"] = lambda: session.run(None, feed)
        deltas["ONNX Runtime (exported graph)"] = delta
    latencies = interleaved_best(calls, args.repeats)
    print(f"# inference, {args.seconds} s segments, batch-1 latency on {args.threads} thread(s), batch "
          f"{args.batch} throughput on {args.batch_threads} thread(s); torch {torch.__version__}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    print(f"{'variant':<31} {'ms/segment (b=1)':>17} {'segments/s (batched)':>21} {'max |delta| m':>14}")
    for name, ms, rate, delta in rows:
        print(f"{name:<31} {ms:>17.3f} {rate:>21.0f} {delta:>14.2e}")
    for name, latency in latencies.items():
        delta_text = f"{deltas[name]:>14.2e}" if name in deltas else ""
        print(f"{name:<31} {latency * 1e3:>17.3f} {'':>21} {delta_text}".rstrip())


def toa_call(seconds: float) -> Callable[[], object]:
    """One ``toa`` estimate per call on a periodic chirp at 10 dB SNR, segments every 0.1 s (the tracking
    path that runs on every hop once the arrival is acquired)."""
    from frontends.toa import ToaFrontend, chirp_period
    from mono_ssl.types import SegmentContext

    n = int(round(seconds * 16000))
    rng = np.random.default_rng(1)
    period = np.roll(chirp_period(16000, 0.0, 8000.0, 0.1), 97)
    clean = 0.05 * np.tile(period, 8)[:n + 1600 * 8]
    audio = clean + rng.normal(0.0, np.sqrt(np.mean(clean**2) / 10), len(clean))
    frontend = ToaFrontend()
    state = {"i": 0}

    def call() -> object:
        i = state["i"]
        state["i"] += 1
        k = i % 8
        return frontend.estimate(audio[1600 * k:1600 * k + n], 16000, SegmentContext(0.1 * i + 0.5 * seconds))

    return call


def interleaved_best(calls: dict[str, Callable[[], object]], repeats: int, rounds: int = 7) -> dict[str, float]:
    """Best mean wall time (s) per call over ``rounds`` rounds, each round timing every call in turn."""
    best = {name: float("inf") for name in calls}
    for fn in calls.values():
        for _ in range(max(3, repeats // 10)):
            fn()
    for _ in range(rounds):
        for name, fn in calls.items():
            start = time.perf_counter()
            for _ in range(repeats):
                fn()
            best[name] = min(best[name], (time.perf_counter() - start) / repeats)
    return best


def onnx_session(fused: torch.nn.Module, one: torch.Tensor, threads: int):
    """The exported ONNX graph (``mono-ssl export --format onnx``) in a default onnxruntime session and its
    max deviation from ``fused`` on ``one``, or None without onnxruntime."""
    try:
        import onnxruntime
    except ModuleNotFoundError:
        print("(onnxruntime not installed: no ONNX row; pip install onnxruntime onnx)")
        return None
    from pathlib import Path

    from mono_ssl.cli.export import export_module

    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"bench_frontend_{os.getpid()}.onnx"
    try:
        export_module(fused, "onnx", out, seconds=one.shape[-1] / 16000)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        session = onnxruntime.InferenceSession(str(out), options, providers=["CPUExecutionProvider"])
    finally:
        out.unlink(missing_ok=True)
    with torch.inference_mode():
        delta = float(abs(session.run(None, {"audio": one.numpy()})[0] - fused(one).numpy()).max())
    return session, delta


if __name__ == "__main__":
    main()
