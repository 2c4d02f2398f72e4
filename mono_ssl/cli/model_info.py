"""``mono-ssl model-info``: a front-end network's trainable parameters and multiply-accumulates.

MACs are counted with ``torch.utils.flop_counter.FlopCounterMode`` on one segment (MACs = FLOPs / 2)
running the literal operations of the paper (three depth-wise branches, per-head attention); the
folded inference network's count is printed beside it. On CPU the GRU decomposes into matrix
products the counter sees, so it is included; the line "GRU" says whether the counted matrix
products match the GRU's analytic count. Normalisations, activations and the STFT are not counted
(they are not multiply-accumulates of weights), as in the paper's figures.
"""

from __future__ import annotations

import argparse
from typing import Any

PAPER = {"FilterAttentionNet": {"params": 43_000, "macs": 17.4e6}, "SeldNet": {"params": 649_000, "macs": 93.6e6}}
MODEL_NAMES = {"filter_attention": "FilterAttentionNet", "seldnet": "SeldNet"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", choices=sorted(MODEL_NAMES), default="filter_attention",
                        help="network with default arguments (ignored with --checkpoint)")
    parser.add_argument("--checkpoint", metavar="PATH", help="a mono-ssl checkpoint: count its model")
    parser.add_argument("--seconds", type=float, default=0.2, help="segment length for the MAC count (s)")


def count_macs(model: Any, samples: int) -> dict[str, float]:
    """MACs of one forward pass over ``samples`` samples, total and per aten op (FlopCounterMode / 2)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    audio = torch.randn(1, samples, generator=torch.Generator().manual_seed(0))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(audio)
    per_op = {str(k).removeprefix("aten."): v / 2 for k, v in counter.get_flop_counts()["Global"].items()}
    return {"total": counter.get_total_flops() / 2, **per_op}


def gru_macs(gru: Any, frames: int) -> int:
    """Analytic multiply-accumulates of an ``nn.GRU`` over ``frames`` steps for one sequence."""
    total = 0
    directions = 2 if gru.bidirectional else 1
    for layer in range(gru.num_layers):
        inputs = gru.input_size if layer == 0 else gru.hidden_size * directions
        total += directions * frames * 3 * gru.hidden_size * (inputs + gru.hidden_size)
    return total


def model_report(model: Any, seconds: float) -> dict[str, Any]:
    """Parameters and MACs of ``model`` for a ``seconds``-long 16 kHz segment, as a plain dict."""
    from frontends.filter_attention import FilterAttentionNet, count_parameters

    name = type(model).__name__
    samples = int(round(seconds * 16000))
    frames = 1 + samples // model.hop
    model = model.eval()
    report: dict[str, Any] = {"model": name, "params": count_parameters(model), "seconds": seconds,
                              "samples": samples, "frames": frames}
    if isinstance(model, FilterAttentionNet):
        model.literal = True
        report["macs"] = count_macs(model, samples)
        model.literal = False
        from frontends.fused import fuse

        report["fused_macs"] = count_macs(fuse(model), samples)["total"]
    else:
        report["macs"] = count_macs(model, samples)
    matrix = report["macs"].get("mm", 0.0) + report["macs"].get("addmm", 0.0)
    report["gru_macs"] = gru_macs(model.gru, frames)
    report["gru_counted"] = bool(matrix >= report["gru_macs"])
    report["paper"] = PAPER.get(name)
    return report


def run(args: argparse.Namespace) -> int:
    from mono_ssl.errors import UserError

    if not (args.seconds * 16000 >= 512):
        raise UserError(f"--seconds must be at least 0.032 s (one 512-sample STFT frame), got {args.seconds}")
    from frontends.checkpoint import MODEL_CLASSES, build_model, load_checkpoint

    ckpt = None
    if args.checkpoint:
        ckpt = load_checkpoint(args.checkpoint)
        model = build_model(ckpt, args.checkpoint)
    else:
        model = MODEL_CLASSES[MODEL_NAMES[args.model]]()
    rep = model_report(model, args.seconds)
    macs = rep["macs"]
    print(f"model            {rep['model']}" + (f"  (checkpoint {args.checkpoint})" if ckpt else ""))
    paper = rep["paper"] or {}
    if paper:
        print(f"parameters       {rep['params']:,} trainable  (paper: {paper['params'] / 1e3:.0f}k, "
              f"{(rep['params'] / paper['params'] - 1):+.1%})")
    else:
        print(f"parameters       {rep['params']:,} trainable")
    line = f"MACs             {macs['total'] / 1e6:.2f} M for {rep['seconds']:g} s ({rep['frames']} frames)"
    if paper:
        line += f"  (paper: {paper['macs'] / 1e6:.1f} M)"
    print(line)
    parts = ", ".join(f"{op} {v / 1e6:.2f} M" for op, v in macs.items() if op != "total")
    print(f"  by op          {parts}")
    print(f"  GRU            {rep['gru_macs'] / 1e6:.3f} M analytic, "
          + ("included in the count (CPU GRU runs as matrix products)" if rep["gru_counted"]
             else "NOT seen by the counter: add it to the total"))
    if "fused_macs" in rep:
        print(f"  folded         {rep['fused_macs'] / 1e6:.2f} M (inference network, frontends.fused)")
    if ckpt is not None:
        cal = ckpt.get("sigma_calibration")
        print("sigma            " + (f"max({cal['min']:g}, {cal['intercept']:g} + {cal['slope']:g} * range) m"
                                     if cal else "no calibration (front-ends use a constant fallback)"))
        for key in ("epoch", "metrics"):
            if ckpt.get(key) is not None:
                print(f"{key:<16} {ckpt[key]}")
    return 0
